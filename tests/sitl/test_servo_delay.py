"""The actuator latency (``SIM_SERVO_DELAY``, ``[esc] delay_s``): the command answered to the
sample of tick k drives the motors from tick k + N on. Held to the undelayed simulation fed the
same commands N ticks later (the noise is drawn per tick, so the two are the same flight bit for
bit), through ``advance`` (free-running, the board) and through the pipelined lockstep's order
(``step`` right after the sample, ``command`` at the echo)."""
from __future__ import annotations

import math

import pytest

from sitl.config import ConfigError
from sitl.dynamics import command_for_omega, hover_omega
from sitl.simulation import EscConfig, Simulation, servo_delay_ticks
from sitl.vehicle import load_vehicle
from sitl.world import load_world

DISARMED = ((0.0,) * 4, False)


@pytest.fixture(scope="module")
def configs():
    return load_vehicle(), load_world()


def make(configs, delay_s=0.0, seed=3):
    vehicle, world = configs
    sim = Simulation(vehicle, world, seed)
    sim.params.set("SIM_GUST", 0.3)            # wind draws that follow the airspeed: the state matters
    sim.params.set("SIM_SERVO_DELAY", delay_s)
    return sim


def commands(configs, ticks):
    """Armed from tick 20 (a climb, then motors that differ), disarmed at tick 260, armed again at 300."""
    vehicle, world = configs
    hover = command_for_omega(vehicle.airframe, hover_omega(vehicle.airframe, world.gravity))
    out = []
    for k in range(ticks):
        armed = 20 <= k < 260 or k >= 300
        out.append((tuple(hover * (1.15 if k < 120 else 1.0) + 0.02 * math.sin(0.07 * k + i) for i in range(4)), armed))
    return out


def outputs(sim, cmds, pipelined=False):
    """Fly ``cmds`` (cmds[k] answers the sample of tick k); the HIL_SENSOR and truth per tick."""
    seen = []
    for k, (c, armed) in enumerate(cmds):
        out = sim.sample()
        seen.append((out.hil_sensor, sim.dynamics.position, sim.dynamics.velocity))
        if pipelined:                        # quad-sitl's order with N >= 1: step first, the echo after
            sim.step()
            sim.sample()
            sim.command(c, armed, out.time_usec)
        else:
            sim.advance(c, armed)
    return seen


@pytest.mark.parametrize("ticks_delay", [1, 2])
def test_a_delay_of_n_ticks_is_the_undelayed_flight_fed_n_ticks_later(configs, ticks_delay):
    cmds = commands(configs, 400)
    delayed = outputs(make(configs, 0.004 * ticks_delay), cmds)
    pipelined = outputs(make(configs, 0.004 * ticks_delay), cmds, pipelined=True)
    shifted = outputs(make(configs, 0.0), [DISARMED] * ticks_delay + cmds[:-ticks_delay])
    assert delayed == shifted
    assert pipelined == shifted


@pytest.mark.parametrize("ticks_delay", [0, 1, 2])
def test_a_step_in_the_commands_shows_n_ticks_later(configs, ticks_delay):
    """In the air, motor 1 stepped up from tick 150 on: the accelerometer (and the state) leave
    the unstepped flight's at the sample after tick 150 + N's period, not before."""
    cmds = commands(configs, 200)
    stepped = [((c[0] + 0.1,) + c[1:], a) if k >= 150 else (c, a) for k, (c, a) in enumerate(cmds)]
    base = outputs(make(configs, 0.004 * ticks_delay), cmds)
    step = outputs(make(configs, 0.004 * ticks_delay), stepped)
    first = next(k for k, (a, b) in enumerate(zip(base, step)) if a != b)
    assert first == 151 + ticks_delay
    assert step[first][0].zacc != base[first][0].zacc      # the accelerometer shows it at once


def test_no_delay_is_the_simulation_as_before(configs):
    """N = 0: advance() drives the period with the command it is given (what every caller did)."""
    cmds = commands(configs, 200)
    a = make(configs, 0.0)
    b = make(configs, 0.0)
    for c, armed in cmds:
        assert a.sample().hil_sensor == b.sample().hil_sensor
        a.advance(c, armed)
        b.command(c, armed)                  # stamped now: delivered in this very period
        b.step()
    assert a.dynamics.position == b.dynamics.position and a.servo_delay_ticks == 0


def test_a_changed_delay_acts_at_once_repeating_or_skipping_commands(configs):
    """1 -> 2 ticks: the command driving the motors is held one more period; 2 -> 1: the command
    overtaken is never applied; -> 0 while a tick ahead: the next echo's command drives its period."""
    cmds = commands(configs, 300)
    sim = make(configs, 0.004)
    applied = []                             # what the undelayed simulation must be fed
    ref = make(configs, 0.0)
    for k, (c, armed) in enumerate(cmds):
        if k == 100:
            sim.params.set("SIM_SERVO_DELAY", 0.008)
        elif k == 180:
            sim.params.set("SIM_SERVO_DELAY", 0.004)
        elif k == 250:
            sim.params.set("SIM_SERVO_DELAY", 0.0)
        n = sim.servo_delay_ticks
        if k < 100:
            want = cmds[k - 1] if k >= 1 else DISARMED
        elif k == 100:
            want = cmds[98]                  # held: tick 98's command again
        elif k < 180:
            want = cmds[k - 2]
        elif k == 180:
            want = cmds[179]                 # tick 178's is skipped
        elif k < 250:
            want = cmds[k - 1]
        else:
            want = cmds[k]
        assert n == (1 if k < 100 else 2 if k < 180 else 1 if k < 250 else 0)
        assert sim.sample().hil_sensor == ref.sample().hil_sensor, k
        sim.advance(c, armed)
        ref.advance(*want)
        applied.append(want)
    assert sim.dynamics.position == ref.dynamics.position


def test_a_new_autopilot_starts_from_disarmed_zero(configs):
    cmds = commands(configs, 200)
    sim = make(configs, 0.008)               # two ticks
    ref = make(configs, 0.0)
    for k, (c, armed) in enumerate(cmds):
        if k == 120:
            sim.reset_commands()             # ticks 118 and 119's commands are dropped
        want = DISARMED if k < 2 or k in (120, 121) else cmds[k - 2]
        assert sim.sample().hil_sensor == ref.sample().hil_sensor, k
        sim.advance(c, armed)
        ref.advance(*want)


def test_seconds_to_ticks_and_the_vehicle_files_default(configs, tmp_path):
    assert servo_delay_ticks(0.0, 0.004) == 0
    assert servo_delay_ticks(0.004, 0.004) == 1
    assert servo_delay_ticks(0.0001, 0.004) == 1          # positive: at least one period
    assert servo_delay_ticks(0.0081, 0.004) == 2
    assert servo_delay_ticks(0.004, 0.001) == 4
    vehicle, world = configs
    sim = Simulation(vehicle, world, 0)
    assert sim.params["SIM_SERVO_DELAY"] == -1.0 and sim.servo_delay_ticks == 0   # the file's 0
    sim.params.set("SIM_SERVO_DELAY", 0.012)
    assert sim.servo_delay_ticks == 3
    # a vehicle file with an [esc] delay: the default; SIM_SERVO_DELAY = -1 comes back to it
    text = open(vehicle.path).read().replace("delay_s = 0.0 ", "delay_s = 0.008 ")
    assert "delay_s = 0.008" in text
    path = tmp_path / "delayed.toml"
    path.write_text(text)
    sim = Simulation(load_vehicle(path), world, 0)
    assert sim.servo_delay_ticks == 2
    sim.params.set("SIM_SERVO_DELAY", 0.0)
    assert sim.servo_delay_ticks == 0
    sim.params.set("SIM_SERVO_DELAY", -1.0)
    assert sim.servo_delay_ticks == 2
    path.write_text(text.replace("delay_s = 0.008 ", "delay_s = 0.5 "))
    with pytest.raises(ConfigError, match=r"esc\.delay_s"):
        Simulation(load_vehicle(path), world, 0)
    assert EscConfig().delay_s == 0.0


@pytest.mark.parametrize("camera_latency_ms", [0.0, 8.0])
def test_frames_left_to_the_waits_are_the_same_frames(configs, camera_latency_ms):
    """Two ticks ahead, quad-sitl leaves a due frame to finish_sample (publish_later) and runs
    its stages in the waits, any number of them: the samples it sends are those of a
    simulation that renders each frame in sample()."""
    import random

    rng = random.Random(5)
    cmds = commands(configs, 330)
    plain, held = make(configs, 0.008), make(configs, 0.008)
    for sim in (plain, held):
        sim.params.set("SIM_CAM_LAT_MS", camera_latency_ms)
    held.publish_later = True
    ready = []
    frames = 0
    for k, (c, armed) in enumerate(cmds):
        want = plain.sample()
        plain.advance(c, armed)
        # held runs ahead: samples k+1 and k+2 built before sample k is "sent"
        while len(ready) < 3:
            if ready:
                held.step()
            ready.append(held.sample())
        for _ in range(rng.choice([0, 0, 1, 3, 30])):
            held.camera_work()
        got = held.finish_sample(ready.pop(0))
        held.command(c, armed, got.time_usec)
        assert _same(got, want), k
        frames += got.frame is not None and got.frame.landing_target is not None
    assert frames > 10                       # the target was in view: frames with detections compared


def _same(a, b) -> bool:
    """TickOutputs equal, a frame's image compared pixel for pixel."""
    import dataclasses

    import numpy as np

    if (a.frame is None) != (b.frame is None):
        return False
    if a.frame is not None:
        fa, fb = a.frame, b.frame
        if (fa.image is None) != (fb.image is None) or (fa.image is not None and not np.array_equal(fa.image, fb.image)):
            return False
        if dataclasses.replace(fa, image=None) != dataclasses.replace(fb, image=None):
            return False
    return dataclasses.replace(a, frame=None) == dataclasses.replace(b, frame=None)
