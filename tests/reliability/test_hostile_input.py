"""The autopilot alone against bad values: NaN, infinite and out-of-range command parameters
(COMMAND_ACK DENIED, with the reason), parameter values (the old value answered back), an
unsafe request while disarmed, and a hostile simulator: its own peer, sending sensor messages
with random, NaN, infinite and absurd fields (refused, counted, still answered in lockstep)."""
import math
import random
import time

import pytest

from mavio.link import mavlink, open_link

from tests.integration.conftest import autopilot_command, free_udp_ports, wait_for_peer
from tests.integration.flight_helpers import AP, Station

from .fuzzer import Fuzzer

M = mavlink
pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]
INF, NAN = math.inf, math.nan


@pytest.fixture(scope="module")
def lone(module_processes):
    sim_port, gcs_port = free_udp_ports(2)
    sim = open_link(f"udpin:127.0.0.1:{sim_port}", system=200, component=1, max_clients=1)
    proc = module_processes(autopilot_command(sim_port, gcs_port), name="quad-autopilot")
    gcs = Station(f"udpout:127.0.0.1:{gcs_port}")
    gcs.wait_for(lambda: gcs.msg(AP, "HEARTBEAT"), 20.0, "the autopilot's heartbeat")
    yield proc, gcs, sim
    gcs.close()
    sim.close()


@pytest.mark.parametrize("command, params, reason", [
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (INF,), "param1 is inf"),
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (2.0,), "must be 0 or 1"),
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (NAN,), "must be 0 or 1"),
    (M.MAV_CMD_NAV_TAKEOFF, (NAN,) * 6 + (-INF,), "param7 is -inf"),
    (M.MAV_CMD_NAV_TAKEOFF, (NAN,) * 6 + (100.0,), "outside 0.2..3 m"),
    (M.MAV_CMD_DO_SET_MODE, (1.0, INF, 3.0), "param2 is inf"),
    (M.MAV_CMD_DO_SET_MODE, (1.0, 4.0, 99.0), "not supported"),
    (M.MAV_CMD_DO_FOLLOW, (NAN,), "is not the target"),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (30.0, 1.0), "outside -1 (off)"),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (30.0, 1e12), "outside -1 (off)"),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (0.0, 1e6), "HEARTBEAT stays at 1 Hz"),
    (M.MAV_CMD_REQUEST_MESSAGE, (1e30,), "not supported"),
    (M.MAV_CMD_NAV_TAKEOFF, (NAN,) * 7, "take-off refused: disarmed"),     # unsafe: take-off while disarmed
])
def test_bad_command_values_are_denied_with_the_reason(lone, command, params, reason):
    _, gcs, _ = lone
    mark = time.monotonic()
    result, dt = gcs.command(command, *params)
    assert result == M.MAV_RESULT_DENIED and dt < 0.5
    gcs.wait_for(lambda: gcs.text_seen(reason, AP, since=mark - 0.01), 2.0, f"the reason {reason!r}")


def test_command_int_with_an_infinite_field_is_denied(lone):
    _, gcs, _ = lone
    mark = len(gcs.log)
    gcs.link.mav.command_int_send(1, 1, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_DO_SET_MODE, 0, 0, 1.0, INF, 3.0, 0.0,
                                  0, 0, 0.0)
    gcs.wait_for(lambda: any(m.get_type() == "COMMAND_ACK" for _, m in gcs.log[mark:]), 2.0, "the ACK")
    ack = [m for _, m in gcs.log[mark:] if m.get_type() == "COMMAND_ACK"][0]
    assert ack.result == M.MAV_RESULT_DENIED


@pytest.mark.parametrize("value", [NAN, INF, -INF, 1e30, -5.0, 3.5])
def test_bad_parameter_values_leave_the_value_unchanged(lone, value):
    _, gcs, _ = lone
    before = gcs.param_get("TKO_HEIGHT").param_value
    mark = time.monotonic()
    reply = gcs.param_set("TKO_HEIGHT", value)
    assert reply.param_value == before
    gcs.wait_for(lambda: gcs.text_seen("param set refused: TKO_HEIGHT", AP, since=mark - 0.01), 2.0, "the reason")
    assert gcs.param_set("FS_GCS_ENABLE", 0.5).param_value == 0.0               # a whole number parameter


def test_a_hostile_simulator_is_refused_counted_and_still_answered(lone):
    """The autopilot's own sensor peer sends garbage: every HIL_SENSOR still gets its echo (the
    lockstep wants one), nothing bad reaches the estimator, the counters say why."""
    proc, gcs, sim = lone
    sim.mav.heartbeat_send(0, 8, 0, 0, 0)
    wait_for_peer(sim, 10.0, poll=0.05)
    fz = Fuzzer(seed=21)
    rng = random.Random(21)
    sensor_types = [M.MAVLink_hil_sensor_message, M.MAVLink_hil_optical_flow_message, M.MAVLink_distance_sensor_message,
                    M.MAVLink_landing_target_message, M.MAVLink_battery_status_message]
    times = []
    echoes = set()
    t = 10_000
    for i in range(3000):
        if i % 3 == 0:                 # a hostile sample with a valid, increasing time stamp
            t += 4000
            acc = [rng.choice((NAN, INF, -INF, 1e9, rng.uniform(-20, 20))) for _ in range(3)]
            gyro = [rng.choice((NAN, 1e6, rng.uniform(-1, 1))) for _ in range(3)]
            sim.mav.hil_sensor_send(t, *acc, *gyro, NAN, INF, 1e9, 0, 0, 0, 25.0, rng.getrandbits(32) & ~(1 << 31))
            times.append(t)
            wait_until = time.monotonic() + 0.05       # lockstep-like: the answer before the next sample
            while t not in echoes and time.monotonic() < wait_until:
                echoes |= {m.time_usec for m in sim.recv(0.005) if m.get_type() == "HIL_ACTUATOR_CONTROLS"}
        elif i % 3 == 1:               # a random sensor message with random fields
            cls = rng.choice(sensor_types)
            frame = _random_message(fz, cls)
            sim._sock.sendto(frame, sim.live_clients()[0])
        else:
            _, data, _ = fz.datagram()
            sim._sock.sendto(data, sim.live_clients()[0])
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not set(times) <= echoes:
        echoes |= {m.time_usec for m in sim.recv(0.05) if m.get_type() == "HIL_ACTUATOR_CONTROLS"}
    missing = set(times) - echoes
    assert len(missing) <= 0.02 * len(times), f"{len(missing)} of {len(times)} samples not answered"
    counts = gcs.counters(AP, "errors")
    print(f"hostile simulator: {len(times)} bad samples + {3000 - len(times)} other frames; refused {counts}")
    assert proc.popen.poll() is None
    assert counts["in_nan"] > 0 and counts["in_absurd"] > 0 and counts["errors"] == 0
    # and a good sample afterwards is taken as usual
    sim.mav.hil_sensor_send(t + 4000, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 0, 0, 0, 25.0, 0x1FF)
    got = []
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and t + 4000 not in got:
        got += [m.time_usec for m in sim.recv(0.05) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert t + 4000 in got


def _random_message(fz: Fuzzer, cls) -> bytes:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    values = [fz._value(t, lengths[n], n, None) for n, t in zip(cls.fieldnames, cls.fieldtypes)]
    mav = fz._mav(200, 1)
    try:
        return cls(*values).pack(mav)
    except Exception:
        return cls(*[(INF if isinstance(v, float) and abs(v) > 3.4e38 else v) for v in values]).pack(mav)


def test_gate_refuses_a_time_stamp_hours_ahead_and_keeps_its_clock():
    from autopilot.inputs import InputGate, Verdict

    gate = InputGate()
    g = (0.0, 0.0, -9.80665)
    assert gate.imu(4000, g, (0.0, 0.0, 0.0), None, 0x3F)[0] == Verdict.NEW
    assert gate.imu(2**63, g, (0.0, 0.0, 0.0), None, 0x3F)[0] == Verdict.REJECT     # as the fuzzer sent
    assert gate.last_t_usec == 4000 and gate.counters["absurd"] == 1
    assert gate.imu(8000, g, (0.0, 0.0, 0.0), None, 0x3F)[0] == Verdict.NEW         # the stream goes on
    assert gate.imu(8000 + 5_000_000, g, (0.0, 0.0, 0.0), None, 0x3F)[0] == Verdict.GAP   # a gap is still a gap
