"""quad-autopilot alone as a process: its ground-station services, the lockstep handshake with
a pymavlink peer in the simulator's place, and the command line's errors and signals."""
import math
import signal
import socket
import subprocess
import time

import pytest

from mavio.link import mavlink, open_link

from .conftest import autopilot_command, console_command, free_udp_ports, wait_for_peer
from .flight_helpers import AP, STANDBY, Station

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

M = mavlink
AP_CMD = console_command("quad-autopilot", "autopilot.app")


@pytest.fixture
def autopilot(start_process, tmp_path):
    """An autopilot with a udpin GCS port and a udpin 'simulator' socket owned by the test."""
    sim_port, gcs_port = free_udp_ports(2)
    params = tmp_path / "ap.parm"
    proc = start_process(autopilot_command(sim_port, gcs_port, "--params", str(params)), name="quad-autopilot")
    gcs = Station(f"udpout:127.0.0.1:{gcs_port}")
    gcs.wait_for(lambda: gcs.msg(AP, "HEARTBEAT"), 15.0, "the autopilot's heartbeat")
    yield proc, gcs, sim_port, params
    gcs.close()


def test_heartbeat_and_identity_without_a_simulator(autopilot):
    _, gcs, _, _ = autopilot
    hb = gcs.msg(AP, "HEARTBEAT")
    assert hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == STANDBY and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    n0 = len(gcs.messages("HEARTBEAT", AP))
    gcs.pump(3.1)
    n = len(gcs.messages("HEARTBEAT", AP)) - n0
    assert 2 <= n <= 5                 # 1 Hz on the wall-clock fallback
    st = gcs.msg(AP, "SYS_STATUS")
    assert st.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
    assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK   # no sensors: not armable
    assert gcs.msg(AP, "EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_commands_are_acked_within_half_a_second(autopilot):
    _, gcs, _, _ = autopilot
    checks = [
        ((M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), M.MAV_RESULT_DENIED),          # pre-arm fails: no sensors
        ((M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)), M.MAV_RESULT_DENIED),     # disarmed
        ((M.MAV_CMD_DO_FOLLOW, 201.0), M.MAV_RESULT_DENIED),                  # no target estimate / disarmed
        ((M.MAV_CMD_DO_SET_MODE, 1.0, 3.0, 0.0), M.MAV_RESULT_DENIED),        # PX4 POSCTL: not ours
        ((M.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 1.0), M.MAV_RESULT_ACCEPTED),      # AUTO.READY = STANDBY
        ((M.MAV_CMD_NAV_LAND,), M.MAV_RESULT_DENIED),
        ((M.MAV_CMD_NAV_LOITER_UNLIM,), M.MAV_RESULT_DENIED),
        ((M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0), M.MAV_RESULT_ACCEPTED),       # already disarmed
        ((M.MAV_CMD_SET_MESSAGE_INTERVAL, 1.0, 100000.0), M.MAV_RESULT_ACCEPTED),
        ((M.MAV_CMD_SET_MESSAGE_INTERVAL, 148.0, 100000.0), M.MAV_RESULT_DENIED),
        ((M.MAV_CMD_REQUEST_MESSAGE, 148.0), M.MAV_RESULT_ACCEPTED),
        ((M.MAV_CMD_REQUEST_MESSAGE, 242.0), M.MAV_RESULT_ACCEPTED),
        ((M.MAV_CMD_REQUEST_MESSAGE, 9999.0), M.MAV_RESULT_DENIED),
        ((520, 1.0), M.MAV_RESULT_ACCEPTED),                                  # REQUEST_AUTOPILOT_CAPABILITIES
        ((M.MAV_CMD_PREFLIGHT_STORAGE, 1.0), M.MAV_RESULT_ACCEPTED),
        ((M.MAV_CMD_DO_SET_HOME, 1.0), M.MAV_RESULT_UNSUPPORTED),
    ]
    for (cmd, *params), expected in checks:
        result, dt = gcs.command(cmd, *params)
        assert result == expected, (cmd, params, result)
        assert dt < 0.5, (cmd, dt)
    gcs.pump(0.2)
    assert gcs.text_seen("arming refused", AP) and gcs.text_seen("take-off refused", AP)
    ver = gcs.msg(AP, "AUTOPILOT_VERSION")
    assert ver is not None and ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    home = gcs.msg(AP, "HOME_POSITION")
    assert home.latitude == 473977420 and home.longitude == 85455940
    # SYS_STATUS now at 10 Hz (wall-clock fallback while no simulator runs)
    n0 = len(gcs.messages("SYS_STATUS", AP))
    gcs.pump(1.0)
    assert len(gcs.messages("SYS_STATUS", AP)) - n0 >= 6


def test_command_int_nan_and_int32_max_mean_unset(autopilot):
    _, gcs, _, _ = autopilot
    start = time.monotonic()
    mark = len(gcs.log)
    gcs.link.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_TAKEOFF, 0, 0, math.nan, math.nan,
                                  math.nan, math.nan, 2**31 - 1, 2**31 - 1, math.nan)
    ack = gcs.wait_for(lambda: next((m for _, m in gcs.log[mark:] if m.get_type() == "COMMAND_ACK"), None), 2.0, "ack")
    assert ack.command == M.MAV_CMD_NAV_TAKEOFF and ack.result == M.MAV_RESULT_DENIED   # disarmed
    assert time.monotonic() - start < 0.5


def test_parameter_protocol_ranges_aliases_and_save(autopilot):
    _, gcs, _, params_file = autopilot
    v = gcs.param_get("TKO_HEIGHT")
    assert v.param_value == pytest.approx(1.0) and v.param_type == M.MAV_PARAM_TYPE_REAL32
    count = v.param_count
    # out of range: refused, old value reported, STATUSTEXT says why
    v = gcs.param_set("TKO_HEIGHT", 50.0)
    assert v.param_value == pytest.approx(1.0)
    gcs.wait_for(lambda: gcs.text_seen("outside its range", AP), 2.0, "refusal text")
    v = gcs.param_set("FS_TGT_TMO", math.nan)
    assert v.param_value == pytest.approx(1.0)
    # alias: MAVSDK's set_takeoff_altitude writes MIS_TAKEOFF_ALT
    v = gcs.param_set("MIS_TAKEOFF_ALT", 1.5)
    assert v.param_id == "MIS_TAKEOFF_ALT" and v.param_value == pytest.approx(1.5)
    assert gcs.param_get("TKO_HEIGHT").param_value == pytest.approx(1.5)
    # list: every parameter once, all REAL32
    mark = len(gcs.log)
    gcs.link.mav.param_request_list_send(1, 1)
    gcs.wait_for(lambda: len({m.param_id for _, m in gcs.log[mark:] if m.get_type() == "PARAM_VALUE"}) >= count,
                 5.0, "the whole parameter list")
    values = [m for _, m in gcs.log[mark:] if m.get_type() == "PARAM_VALUE"]
    assert {m.param_index for m in values} == set(range(count))
    assert all(m.param_type == M.MAV_PARAM_TYPE_REAL32 and len(m.param_id) <= 16 for m in values)
    # read by index
    mark = len(gcs.log)
    gcs.link.mav.param_request_read_send(1, 1, b"", 3)
    m = gcs.wait_for(lambda: next((m for _, m in gcs.log[mark:] if m.get_type() == "PARAM_VALUE"), None), 2.0, "read")
    assert m.param_index == 3
    # save (PREFLIGHT_STORAGE) writes the --params file atomically
    result, _ = gcs.command(M.MAV_CMD_PREFLIGHT_STORAGE, 1.0)
    assert result == M.MAV_RESULT_ACCEPTED
    text = params_file.read_text()
    assert any(line.split()[:1] == ["TKO_HEIGHT"] and float(line.split()[1]) == 1.5 for line in text.splitlines())


def test_mavftp_is_answered_with_a_nak(autopilot):
    _, gcs, _, _ = autopilot
    payload = bytearray(251)
    payload[0:2] = (7).to_bytes(2, "little")
    payload[3] = 4                      # OpenFileRO
    mark = len(gcs.log)
    gcs.link.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
    m = gcs.wait_for(lambda: next((m for _, m in gcs.log[mark:] if m.get_type() == "FILE_TRANSFER_PROTOCOL"), None),
                     2.0, "MAVFTP reply")
    data = bytes(m.payload)
    assert int.from_bytes(data[0:2], "little") == 8 and data[3] == 129 and data[5] == 4   # NAK of OpenFileRO


def test_lockstep_handshake_with_a_pymavlink_peer(autopilot):
    _, gcs, sim_port, _ = autopilot
    sim = open_link(f"udpin:127.0.0.1:{sim_port}", system=200, component=1, max_clients=1)
    try:
        wait_for_peer(sim, 5.0)       # the autopilot speaks first

        def sample(t, acc=(0.0, 0.0, -9.80665), bits=0x1FF):
            sim.mav.hil_sensor_send(t, acc[0], acc[1], acc[2], 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 0, 0, 0, 25.0, bits)

        def answers(timeout=1.0):
            out, end = [], time.monotonic() + timeout
            while time.monotonic() < end:
                out += [m for m in sim.recv(0.02) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
                if out:
                    time.sleep(0.02)
                    out += [m for m in sim.recv(0.0) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
                    return out
            return out

        sample(4000, bits=0x1FF | (1 << 31))
        a = answers()
        assert [m.time_usec for m in a] == [4000] and a[0].flags & 1 and not a[0].mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        sample(4000, bits=0x1FF | (1 << 31))          # a resend: answered again, with the last command
        b = answers()
        assert [m.time_usec for m in b] == [4000] and list(b[0].controls) == list(a[0].controls)
        sample(8000, acc=(math.nan, 0.0, 0.0))         # NaN: rejected but still answered
        assert [m.time_usec for m in answers()] == [8000]
        sample(6000)                                   # out of order: answered, not fed
        assert [m.time_usec for m in answers()] == [6000]
        sample(12000)
        c = answers()
        assert [m.time_usec for m in c] == [12000] and all(v == 0.0 for v in c[0].controls)   # disarmed
    finally:
        sim.close()


def _run_cli(args, timeout=20.0):
    return subprocess.run(AP_CMD + args, capture_output=True, text=True, timeout=timeout)


def test_taken_port_bad_args_and_corrupt_params_exit_2_with_one_line(tmp_path):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        sim_port, = free_udp_ports(1)
        r = _run_cli(["--sim", f"udpout:127.0.0.1:{sim_port}", "--gcs", f"udpin:127.0.0.1:{port}"])
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "already in use" in lines[0] and str(port) in lines[0]
    finally:
        holder.close()
    bad = tmp_path / "bad.parm"
    bad.write_text("TKO_HEIGHT 1.0\nFS_TGT_TMO banana\n")
    r = _run_cli(["--params", str(bad), "--gcs", "udpout:127.0.0.1:9"])
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{bad}:2:" in lines[0] and "FS_TGT_TMO" in lines[0]
    r = _run_cli(["--profile", "px4"])
    assert r.returncode == 2 and "--profile" in r.stderr
    r = _run_cli(["--sim", "carrier-pigeon:1"])
    assert r.returncode == 2 and "unsupported connection string" in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signals_end_it_within_two_seconds(start_process, sig):
    sim_port, gcs_port = free_udp_ports(2)
    proc = start_process(autopilot_command(sim_port, gcs_port), name="quad-autopilot")
    gcs = Station(f"udpout:127.0.0.1:{gcs_port}")
    try:
        gcs.wait_for(lambda: gcs.msg(AP, "HEARTBEAT"), 15.0, "heartbeat")
    finally:
        gcs.close()
    start = time.monotonic()
    proc.popen.send_signal(sig)
    code = proc.popen.wait(5.0)
    assert time.monotonic() - start < 2.0
    assert code == 0


@pytest.mark.parametrize("profile", ["hardware", "sitl"])
def test_hardware_profile_takes_highres_imu_and_sitl_ignores_it(start_process, profile):
    sim_port, gcs_port = free_udp_ports(2)
    start_process(autopilot_command(sim_port, gcs_port, "--profile", profile), name="quad-autopilot")
    board = open_link(f"udpin:127.0.0.1:{sim_port}", system=1, component=2, max_clients=1)
    try:
        wait_for_peer(board, 15.0)
        board.mav.highres_imu_send(4000, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 0, 0, 0, 25.0, 0x1FF)
        # a board gets SET_ATTITUDE_TARGET (docs/hardware.md), the SITL an echo; HIGHRES_IMU is
        # only a sample in the hardware profile
        answer = "SET_ATTITUDE_TARGET" if profile == "hardware" else "HIL_ACTUATOR_CONTROLS"
        got, end = [], time.monotonic() + 1.0
        while time.monotonic() < end and not got:
            got = [m for m in board.recv(0.05) if m.get_type() in ("HIL_ACTUATOR_CONTROLS", "SET_ATTITUDE_TARGET")]
        if profile == "hardware":
            assert [m.get_type() for m in got] == [answer] and got[0].thrust == 0.0   # disarmed: no thrust
        else:
            assert got == []
    finally:
        board.close()
