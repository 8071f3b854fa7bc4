"""The camera's latency (``[camera] latency_ms``, ``SIM_CAM_LAT_MS``): a frame captured at tick t
is the frame a latency-free camera gives at t, published at the first tick at or after
t + latency, stamped t; its stages (``Simulation.camera_work``) may run at any moment in
between, or not at all, and the flight is the same."""
import dataclasses
import math
import random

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
    """Carried above the moving target, tilting: detections on most frames, and now and then
    the target leaves the window (a full search) or the view (a frame not drawn)."""
    t = k * 0.004
    north, east = sim.target.north, sim.target.east
    q = quat_from_euler(0.15 * math.sin(1.7 * t), 0.12 * math.cos(1.1 * t), 0.3 * t)
    off = 1.6 if (k // 200) % 4 == 3 else 0.0          # out of view for a while
    sim.dynamics.set_state(position=(north + 0.2 * math.sin(t) + off, east + 0.15 * math.cos(0.7 * t), -1.0),
                           quaternion=q)


def _sim(configs, seed, latency_ms):
    vehicle, world = configs
    sim = Simulation(vehicle, world, seed)
    sim.warm()
    sim.params.set("SIM_CAM_LAT_MS", latency_ms)
    sim.params.set("SIM_TGT_SPEED", 0.7)
    sim.target.set_path([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)])
    return sim


def _frame_key(fr):
    return None if fr is None else (fr.index, fr.time_usec, fr.features, fr.landing_target, fr.position,
                                    fr.quaternion)


def _fly(sim, ticks, work=None, on_tick=None):
    """(time, HIL_SENSOR, frame key) per tick; ``work(sim, k)`` after each sample (the wait)."""
    out = []
    for k in range(ticks):
        _pose(sim, k)
        if on_tick is not None:
            on_tick(sim, k)
        s = sim.sample()
        assert sim.sample() is s                       # a resend's sample is the same
        out.append((s.time_usec, s.hil_sensor, _frame_key(s.frame)))
        if work is not None:
            work(sim, k)
        sim.advance([0.0] * 4, False)
    return out


def test_a_frame_is_the_latency_free_frame_published_later_stamped_at_its_capture(configs):
    plain, late = _sim(configs, 6, 0.0), _sim(configs, 6, 10.0)
    a, b = _fly(plain, 1500), _fly(late, 1500)
    assert [x[:2] for x in a] == [x[:2] for x in b]       # the IMU stream does not move
    frames_a = [(t, f) for t, _, f in a if f is not None]
    frames_b = [(t, f) for t, _, f in b if f is not None]
    # latency 0: each frame at its capture tick
    assert all(f[1] == t for t, f in frames_a)
    # latency 10 ms on the 4 ms grid: the first tick at or after capture + 10 ms, 12 ms later
    assert [f for _, f in frames_b] == [f for _, f in frames_a[:len(frames_b)]]
    assert all(t == f[1] + 12000 for t, f in frames_b)
    assert len(frames_b) >= len(frames_a) - 1
    detected = sum(f[3] is not None for _, f in frames_a)
    assert len(frames_a) > 170 and detected > 120 and len(frames_a) - detected > 20   # 180 and 151


@pytest.mark.parametrize("latency_ms", [12.0, 70.0])   # 70: two or three frames in flight at once
def test_the_stages_run_whenever_give_the_same_flight(configs, latency_ms):
    sync = _fly(_sim(configs, 4, latency_ms), 1200)
    rng = random.Random(9)
    idle = _sim(configs, 4, latency_ms)

    def some_stages(sim, k):
        for _ in range(rng.choice([0, 0, 1, 2, 3, 8, 40])):
            if not sim.camera_work():
                break

    assert _fly(idle, 1200, some_stages) == sync
    # most of the work ran in the waits: ~420 stages (a tracked frame is three with the compiled
    # window pass, sitl.frame_kernel; six without)
    assert idle.camera_idle_stages > 300


def test_a_camera_setting_applies_from_the_next_capture_whatever_ran_before(configs):
    """A SIM_* change of the camera (here SIM_CAM_FAIL = stop, then SIM_NOISE_SCALE) while
    frames are in flight: those are finished with the settings of their capture."""
    def change(sim, k):
        if k == 301:
            sim.params.set("SIM_CAM_FAIL", 1)
        elif k == 420:
            sim.params.set("SIM_CAM_FAIL", 0)
        elif k == 600:
            sim.params.set("SIM_NOISE_SCALE", 0.5)

    runs = []
    for stages in (0, 2, 50):
        sim = _sim(configs, 5, 30.0)

        def work(s, k, n=stages):
            for _ in range(n):
                s.camera_work()

        runs.append(_fly(sim, 800, work, change))
    assert runs[0] == runs[1] == runs[2]
    published = [(t, f) for t, _, f in runs[0] if f is not None]
    # the frame captured before the stop (t <= 1.204 s) still comes, 32 ms later; none captured
    # while stopped; frames again after
    captured = [f[1] for _, f in published]
    assert any(1_170_000 <= c <= 1_204_000 for c in captured)
    assert not any(1_208_000 <= c < 1_680_000 for c in captured)
    assert any(c >= 1_680_000 for c in captured)


def test_latency_from_the_vehicle_file_and_its_parameter(configs):
    vehicle, world = configs
    raw = dict(vehicle.raw)
    raw["camera"] = dict(raw.get("camera", {}), latency_ms=8.0)
    sim = Simulation(dataclasses.replace(vehicle, raw=raw), world, 1)
    assert sim.camera_latency_us == 8000
    sim.params.set("SIM_CAM_LAT_MS", 20.0)
    assert sim.camera_latency_us == 20000
    sim.params.set("SIM_CAM_LAT_MS", -1.0)                 # back to the vehicle file's
    assert sim.camera_latency_us == 8000


class _Capture:
    def __init__(self):
        self.datagrams = []

    def write(self, buf):
        self.datagrams.append(bytes(buf))


def test_the_landing_target_leaves_in_the_publish_tick_stamped_with_the_capture(configs):
    vehicle, world = configs
    sim = Simulation(vehicle, world, 3)
    sim.params.set("SIM_CAM_LAT_MS", 8.0)
    sim.dynamics.set_state(position=(0.0, 0.0, -1.0))   # over the target, at rest at the origin
    link = AutopilotLink("udpin:127.0.0.1:0")
    try:
        cap = _Capture()
        link.link.write = cap.write                  # the datagrams, not the socket
        for _ in range(12):
            link.send_tick(sim.sample())
            while sim.camera_work():
                pass
            sim.advance([0.0] * 4, False)
        parser = mavlink.MAVLink(None)
        kinds = [[(m.get_type(), getattr(m, "time_usec", None)) for m in parser.parse_buffer(d) or []]
                 for d in cap.datagrams]
    finally:
        link.link.close()
    targets = [(i, t) for i, d in enumerate(kinds) for k, t in d if k == "LANDING_TARGET"]
    # captured at 0 and 36 ms (30 Hz on the 4 ms grid), published 8 ms later, before the HIL_SENSOR
    assert targets == [(2, 0), (11, 36000)]
    for i, _ in targets:
        assert kinds[i][-1] == ("HIL_SENSOR", i * 4000)
