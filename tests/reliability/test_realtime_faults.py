"""Real-time pacing (quad-sitl --speed 1) over a lossy, jittery simulator link, one flight:
tracking through 5 % loss and 20 ms of jitter, unsafe requests refused in the air, hostile
input while hovering (test_fuzz.py has the fuzzer), and 30 % loss ending in the sensor-link
failsafe (HOLD, then LAND).

The jitter: 20 ms (uniform 0-20 ms, first in first out) on the sensor direction, 5 % loss on
both. docs/reliability.md has what happens with 20 ms on *each* direction (0-40 ms of round
trip): the vision height loop limit-cycles, so that case is a documented limit, not a test.
"""
import math
import time

import pytest

from mavio.link import mavlink
from mavio.proxy import Faults

from tests.integration.flight_helpers import AP, HOLD, LAND, STANDBY, TARGET, TRACK, circle_through_origin, upload_target_path

from .stack import Stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
M = mavlink
COMMANDS_LINK = Faults(loss=0.05)                 # autopilot -> simulator
SENSOR_LINK = Faults(loss=0.05, jitter=0.020)     # simulator -> autopilot


@pytest.fixture(scope="module")
def flight(module_processes):
    stack = Stack(module_processes, module_processes.log_dir, speed=1.0, sim_faults=(COMMANDS_LINK, SENSOR_LINK),
                  ap_params={"FS_LINK_LAND_T": 3.0})
    try:
        t0 = time.monotonic()
        stack.arm_and_take_off(timeout=40.0)
        print(f"airborne after {time.monotonic() - t0:.1f} s wall")
        yield stack
    finally:
        stack.close()


def test_tracks_through_5_percent_loss_and_20_ms_jitter_at_real_time(flight):
    s = flight
    upload_target_path(s.sim, circle_through_origin(1.0), 1.0)
    s.wait(lambda: s.gcs.msg(AP, "LANDING_TARGET") is not None, 5.0, "the target estimate")
    assert s.command(M.MAV_CMD_DO_FOLLOW, float(TARGET)) == M.MAV_RESULT_ACCEPTED
    s.wait(lambda: s.mode() == TRACK, 3.0, "TRACK")
    s.wait_sim(2.0, 10.0)
    before = s.sim_proxy.stats()
    since = time.monotonic()
    s.wait_sim(8.0, 20.0)
    after = s.sim_proxy.stats()
    seen, frames = s.in_view(since)
    errors = s.horizontal_errors(since)
    lost = {d: (after[d]["dropped"] - before[d]["dropped"]) / max(1, after[d]["received"] - before[d]["received"])
            for d in ("up", "down")}
    print(f"real time, lossy link: target in view {100 * seen / frames:.1f}% of {frames} frames, horizontal rms "
          f"{math.sqrt(sum(e * e for e in errors) / len(errors)) * 100:.1f} cm; datagrams lost up "
          f"{100 * lost['up']:.1f}%, down {100 * lost['down']:.1f}%")
    assert 0.03 < lost["up"] < 0.07 and 0.03 < lost["down"] < 0.07     # the faults were there
    assert frames >= 8 * 25
    assert seen / frames >= 0.95
    assert s.mode() == TRACK
    assert "sensor link degraded" not in " ".join(t for _, _, t in s.gcs.texts)   # 5 % is no failsafe


def test_unsafe_requests_in_the_air_are_refused_with_a_reason(flight):
    s = flight
    mark = time.monotonic()
    assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == M.MAV_RESULT_DENIED      # no force
    assert s.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == M.MAV_RESULT_DENIED  # already flying
    assert s.command(M.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 1.0) == M.MAV_RESULT_DENIED    # STANDBY in the air
    s.wait(lambda: s.gcs.text_seen("disarming refused: in the air", AP, since=mark)
           and s.gcs.text_seen("take-off refused: already in the air", AP, since=mark)
           and s.gcs.text_seen("STANDBY refused: in the air", AP, since=mark), 3.0, "the refusals' reasons")
    assert s.armed() and s.mode() == TRACK


def test_30_percent_loss_is_the_sensor_link_failsafe_hold_then_land(flight):
    s = flight
    mark = time.monotonic()
    s.sim_proxy.set("both", Faults(loss=0.3))
    s.wait(lambda: s.gcs.text_seen("sensor link degraded", AP, since=mark), 5.0, "the link failsafe")
    t_hold = time.monotonic()
    s.wait(lambda: s.mode() == HOLD, 2.0, "HOLD")
    s.wait(lambda: s.mode() == LAND, 10.0, "LAND after FS_LINK_LAND_T")
    assert time.monotonic() - t_hold >= 2.5                 # FS_LINK_LAND_T = 3 s of flight time
    assert s.gcs.text_seen("still degraded after 3 s", AP)
    s.wait(lambda: not s.armed() and s.mode() == STANDBY, 30.0, "touchdown and disarm")
    v = s.truth()
    assert -v.z < 0.1
    assert s.ap.popen.poll() is None and s.sitl.popen.poll() is None     # nothing crashed
    st = s.sim_proxy.stats()
    print(f"30 % loss: {st['down']['dropped']} of {st['down']['received']} sensor datagrams dropped so far")
