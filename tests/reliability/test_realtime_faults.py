"""Real-time pacing (quad-sitl --speed 1) with quad-proxy on the simulator link, one flight, in
this order: hostile input on every port while hovering (tests/reliability/fuzzer.py), tracking
through 5 % loss and 20 ms of jitter, unsafe requests refused in the air, and 30 % loss ending
in the sensor-link failsafe (HOLD, then LAND).

The jitter: 20 ms (uniform 0-20 ms, first in first out) on the sensor direction, 5 % loss on
both. docs/reliability.md has what happens with 20 ms on *each* direction (0-40 ms of round
trip): the vision height loop limit-cycles, so that case is a documented limit, not a test.
"""
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavio.link import mavlink
from mavio.proxy import Faults

from tests.integration.flight_helpers import AP, HOLD, LAND, SIM, STANDBY, TRACK, circle_through_origin

from .fuzzer import udp_ports_of
from .stack import Stack, loss_between

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
M = mavlink
ROOT = Path(__file__).resolve().parents[2]
COMMANDS_LINK = Faults(loss=0.05)                 # autopilot -> simulator
SENSOR_LINK = Faults(loss=0.05, jitter=0.020)     # simulator -> autopilot


@pytest.fixture(scope="module")
def flight(module_processes):
    stack = Stack(module_processes, module_processes.log_dir, speed=1.0, sim_faults=Faults(),
                  ap_params={"FS_LINK_LAND_T": 2.0})
    try:
        t0 = time.monotonic()
        stack.arm_and_take_off(timeout=40.0)
        print(f"airborne after {time.monotonic() - t0:.1f} s wall")
        yield stack
    finally:
        stack.close()


FUZZ_FRAMES = 60_000          # the suite's budget is under 100,000 (bench/bench_fuzz.py: 1,000,000)
FUZZ_RATE = 10_000.0          # frames per second, spread over every port


def test_hostile_input_on_every_port_while_hovering(flight):
    """The fuzzer (tests/reliability/fuzzer.py) on every UDP port of the simulator, the
    autopilot and the proxy while the vehicle holds: nobody dies or stalls, the control loop
    keeps its rate, the vehicle stays within 10 cm, and the counters say what was refused."""
    s = flight                                   # first in the module: holding after the take-off
    assert s.mode() == HOLD
    s.sim_proxy.set("both", Faults())                                     # a clean link: only the fuzz
    s.wait_sim(1.5, 10.0)
    ref = s.sim.messages("LOCAL_POSITION_NED", SIM, time.monotonic() - 1.0)
    hold = tuple(sum(getattr(m, k) for m in ref) / len(ref) for k in "xyz")
    ports = sorted(udp_ports_of(s.sitl.pid) | udp_ports_of(s.ap.pid) | udp_ports_of(s.sim_proxy.pid))
    assert len(ports) >= 5          # SITL: autopilot + control; autopilot: sim + GCS; proxy: listen + upstream
    before = s.sim_proxy.stats()
    hb0 = len(s.gcs.messages("HEARTBEAT", AP))
    since = time.monotonic()
    fuzzer = subprocess.Popen([sys.executable, "-m", "tests.reliability.fuzzer", *[str(p) for _, p in ports],
                               "--frames", str(FUZZ_FRAMES), "--seconds", "15", "--rate", str(FUZZ_RATE),
                               "--seed", "11"], stdout=subprocess.PIPE, text=True, cwd=ROOT,
                              preexec_fn=lambda: os.nice(19))   # the attacker's CPU is not the vehicle's
    try:
        s.wait(lambda: fuzzer.poll() is not None, 30.0, "the fuzzer to finish")
    finally:
        if fuzzer.poll() is None:
            fuzzer.kill()
    report = json.loads(fuzzer.stdout.read().strip().splitlines()[-1])
    wall = time.monotonic() - since
    s.pump(0.5)
    after = s.sim_proxy.stats()
    # alive, and not stalled: heartbeats at 1 Hz, truth streaming
    assert s.ap.popen.poll() is None and s.sitl.popen.poll() is None
    assert len(s.gcs.messages("HEARTBEAT", AP)) - hb0 >= int(wall) - 1
    # the control loop's rate: HIL_ACTUATOR_CONTROLS per simulated second, against before the fuzz
    acts = after["up"]["sources"]["HIL_ACTUATOR_CONTROLS/1"] - before["up"]["sources"]["HIL_ACTUATOR_CONTROLS/1"]
    sim_s = (after["down"]["types"]["HIL_SENSOR"]["time_usec"] - before["down"]["types"]["HIL_SENSOR"]["time_usec"]) * 1e-6
    rate = acts / sim_s
    # the hover, from the simulator's truth
    during = s.sim.messages("LOCAL_POSITION_NED", SIM, since)
    worst = max(math.dist(hold, (m.x, m.y, m.z)) for m in during)
    ap_counts = s.gcs.counters(AP, "rx_foreign", tries=3, timeout=1.0)
    sim_counts = s.sim.counters(SIM, "rx_foreign", tries=3, timeout=1.0)
    print(f"fuzz: {report['frames']} frames in {report['datagrams']} datagrams to {len(ports)} ports in "
          f"{report['wall_s']:.1f} s ({report['kinds']}); control loop {rate:.1f} Hz over {sim_s:.1f} s simulated; "
          f"hover within {100 * worst:.1f} cm; autopilot refused {ap_counts}; simulator refused {sim_counts}")
    assert report["frames"] >= 0.9 * FUZZ_FRAMES and report["frames"] < 100_000
    assert sim_s >= 0.8 * wall                                  # real time kept (no stall)
    assert rate >= 0.97 * 250.0                                 # every IMU sample answered
    assert worst <= 0.10
    assert s.mode() == HOLD and s.armed()
    # the GCS port parsed and refused what it got; the sensor socket (connected to the
    # simulator) never saw the strangers at all: the kernel dropped them
    assert ap_counts["rx_bad"] > 0 and ap_counts["cmd_refuse"] > 0 and ap_counts["prm_refuse"] > 0
    assert ap_counts["rx_foreign"] == 0 and ap_counts["errors"] == 0
    # the simulator's single-client autopilot port dropped the strangers unread, its control port parsed them
    assert sim_counts["rx_bad"] > 0 and sim_counts["rx_foreign"] > 0


def test_tracks_through_5_percent_loss_and_20_ms_jitter_at_real_time(flight):
    s = flight
    s.sim_proxy.set("up", COMMANDS_LINK)
    s.sim_proxy.set("down", SENSOR_LINK)
    s.follow_target(circle_through_origin(1.0), 1.0)
    before = s.sim_proxy.stats()
    since = time.monotonic()
    s.wait_sim(8.0, 20.0)
    after = s.sim_proxy.stats()
    seen, frames = s.in_view(since)
    errors = s.horizontal_errors(since)
    lost = loss_between(before, after)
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
    mode = s.mode()                     # TRACK, or HOLD if the tracking above lost the target
    mark = time.monotonic()
    assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == M.MAV_RESULT_DENIED      # no force
    assert s.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == M.MAV_RESULT_DENIED  # already flying
    assert s.command(M.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 1.0) == M.MAV_RESULT_DENIED    # STANDBY in the air
    s.wait(lambda: s.gcs.text_seen("disarming refused: in the air", AP, since=mark)
           and s.gcs.text_seen("take-off refused: already in the air", AP, since=mark)
           and s.gcs.text_seen("STANDBY refused: in the air", AP, since=mark), 3.0, "the refusals' reasons")
    assert s.armed() and s.mode() == mode


def test_30_percent_loss_is_the_sensor_link_failsafe_hold_then_land(flight):
    s = flight
    mark = time.monotonic()
    s.sim_proxy.set("both", Faults(loss=0.3))
    s.wait(lambda: s.gcs.text_seen("sensor link degraded", AP, since=mark), 5.0, "the link failsafe")
    t_hold = time.monotonic()
    s.wait(lambda: s.mode() == HOLD, 2.0, "HOLD")
    s.wait(lambda: s.mode() == LAND, 10.0, "LAND after FS_LINK_LAND_T")
    assert time.monotonic() - t_hold >= 1.6                 # FS_LINK_LAND_T = 2 s of flight time
    assert s.gcs.text_seen("still degraded after 2 s", AP)
    s.wait(lambda: not s.armed() and s.mode() == STANDBY, 30.0, "touchdown and disarm")
    v = s.vehicle_truth()
    assert -v.z < 0.1
    assert s.ap.popen.poll() is None and s.sitl.popen.poll() is None     # nothing crashed
    st = s.sim_proxy.stats()
    print(f"30 % loss: {st['down']['dropped']} of {st['down']['received']} sensor datagrams dropped so far")
