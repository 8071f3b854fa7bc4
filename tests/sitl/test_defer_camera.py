"""``quad-sitl --defer-camera``: the camera frame rendered after its tick's HIL_SENSOR is out
(``Simulation.defer_camera``, ``render_frame``) is the frame ``sample()`` would have given,
and its LANDING_TARGET leaves before the next tick's HIL_SENSOR (``AutopilotLink.carry_frame``)."""
import math

import pytest

from mavio.link import mavlink
from sitl.link import AutopilotLink
from sitl.simulation import Simulation
from sitl.vehicle import load_vehicle
from sitl.world import load_world

from tests.helpers import quat_from_euler


@pytest.fixture(scope="module")
def configs():
    return load_vehicle(), load_world()


def _pose(sim, k):
    """Carried above the moving target, tilting: detections on most frames."""
    t = k * 0.004
    north, east = sim.target.north, sim.target.east
    q = quat_from_euler(0.15 * math.sin(1.7 * t), 0.12 * math.cos(1.1 * t), 0.3 * t)
    sim.dynamics.set_state(position=(north + 0.2 * math.sin(t), east + 0.15 * math.cos(0.7 * t), -1.0), quaternion=q)


def test_a_deferred_frame_is_the_frame_sample_gives(configs):
    vehicle, world = configs
    plain, deferred = Simulation(vehicle, world, 6), Simulation(vehicle, world, 6)
    deferred.defer_camera = True
    for sim in (plain, deferred):
        sim.warm()
        sim.params.set("SIM_TGT_SPEED", 0.7)
        sim.target.set_path([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)])
    frames = detected = 0
    for k in range(1500):
        for sim in (plain, deferred):
            _pose(sim, k)
        a = plain.sample()
        b = deferred.sample()
        assert a.hil_sensor == b.hil_sensor and b.frame is None
        if a.frame is None:
            assert not deferred.frame_pending
        else:
            assert deferred.frame_pending
            b = deferred.render_frame()
            assert not deferred.frame_pending
            assert deferred.sample() is b                      # a resend's sample has it too
            fa, fb = a.frame, b.frame
            assert (fa.index, fa.time_usec, fa.features, fa.landing_target, fa.position, fa.quaternion) == \
                   (fb.index, fb.time_usec, fb.features, fb.landing_target, fb.position, fb.quaternion)
            frames += 1
            detected += fa.features is not None
        for sim in (plain, deferred):
            sim.advance([0.0] * 4, False)
    assert frames > 150 and detected > 100


def test_advance_renders_a_pending_frame_from_the_state_it_was_due_at(configs):
    vehicle, world = configs
    plain, deferred = Simulation(vehicle, world, 2), Simulation(vehicle, world, 2)
    deferred.defer_camera = True
    for sim in (plain, deferred):
        sim.warm()
        sim.dynamics.set_state(position=(0.0, 0.0, -1.0))
    a, _ = plain.sample(), deferred.sample()
    assert deferred.frame_pending
    for sim in (plain, deferred):
        sim.advance([0.0] * 4, False)                # no render_frame() call in between
    assert not deferred.frame_pending
    assert deferred.frame_index == plain.frame_index == 1
    assert plain.sample().hil_sensor == deferred.sample().hil_sensor


class _Capture:
    def __init__(self):
        self.datagrams = []

    def write(self, buf):
        self.datagrams.append(bytes(buf))


def test_the_carried_landing_target_leaves_before_the_next_hil_sensor(configs):
    vehicle, world = configs
    sim = Simulation(vehicle, world, 3)
    sim.defer_camera = True
    sim.warm()
    sim.dynamics.set_state(position=(0.0, 0.0, -1.0))
    link = AutopilotLink("udpin:127.0.0.1:0")
    try:
        cap = _Capture()
        link.link.write = cap.write                  # the datagrams, not the socket
        out = sim.sample()
        link.send_tick(out)
        out = sim.render_frame()
        assert out.frame.landing_target is not None
        link.carry_frame(out.frame)
        sim.advance([0.0] * 4, False)
        link.send_tick(sim.sample())
        sim.advance([0.0] * 4, False)
        link.send_tick(sim.sample())
        parser = mavlink.MAVLink(None)
        kinds = [[(m.get_type(), getattr(m, "time_usec", None)) for m in parser.parse_buffer(d) or []] for d in cap.datagrams]
    finally:
        link.link.close()
    t0 = out.time_usec
    assert [k for k, _ in kinds[0]].count("LANDING_TARGET") == 0          # not in its own tick's datagram
    assert ("LANDING_TARGET", t0) in kinds[1] and kinds[1][-1] == ("HIL_SENSOR", t0 + 4000)
    assert kinds[1].index(("LANDING_TARGET", t0)) < len(kinds[1]) - 1
    assert [k for k, _ in kinds[2]].count("LANDING_TARGET") == 0          # sent once
