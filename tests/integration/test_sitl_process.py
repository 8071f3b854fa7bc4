"""quad-sitl as a real process on free loopback ports, driven by a small pymavlink peer
that plays the autopilot (and one that plays the ground station)."""
from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import time

import pytest

from mavio.link import mavlink, open_link
from tests.integration.conftest import console_command, cpu_used, free_udp_ports, sitl_command

pytestmark = pytest.mark.integration

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
RESET = 1 << 31
# Hover needs about 0.5; a little more climbs steadily to where the target is in view.
CLIMB = 0.56


class Peer:
    """One MAVLink endpoint of the test (udpout to the SITL's udpin port)."""

    def __init__(self, port: int, system: int, component: int):
        self.link = open_link(f"udpout:127.0.0.1:{port}", system=system, component=component)
        self.mav = self.link.mav
        self.inbox: list = []

    def heartbeat(self, gcs: bool = False):
        if gcs:
            self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        else:
            self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)

    def drain(self, timeout: float = 0.0) -> list:
        msgs = self.link.recv(timeout)
        while True:
            more = self.link.recv(0.0)
            if not more:
                break
            msgs.extend(more)
        self.inbox.extend(msgs)
        return msgs

    def settle(self, quiet: float = 0.15, limit: float = 3.0) -> None:
        """Read until nothing has arrived for ``quiet`` seconds (a burst has fully landed)."""
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline and self.drain(quiet):
            pass

    def wait_for(self, pred, timeout: float):
        """The first message (arriving from now on) with pred(msg); None after timeout."""
        deadline = time.monotonic() + timeout
        pending: list = []
        while True:
            for m in pending:
                if pred(m):
                    return m
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            pending = self.drain(min(left, 0.05))

    def sensor_times(self, seconds: float) -> list[int]:
        """The time_usec of every HIL_SENSOR that arrives over the next ``seconds``."""
        t0 = time.monotonic()
        seen = []
        while time.monotonic() - t0 < seconds:
            seen += [m.time_usec for m in self.drain(0.05) if is_sensor(m)]
        return seen

    def echo(self, time_usec: int, command: float = 0.0, armed: bool = False):
        self.mav.hil_actuator_controls_send(time_usec, [command] * 4 + [0.0] * 12, ARMED if armed else 0, 1)

    def close(self):
        self.link.close()


def is_sensor(m):
    return m.get_type() == "HIL_SENSOR"


def start_sitl(start_process, *extra, ports=None):
    ap_port, ctl_port = ports or free_udp_ports(2)
    proc = start_process(sitl_command(ap_port, ctl_port, *extra), name="quad-sitl")
    assert proc.wait_for_output("quad-sitl: ", 20.0), proc.output()
    assert proc.popen.poll() is None, proc.output()
    return proc, ap_port, ctl_port


def start_sitl_with_peers(start_process):
    """A quad-sitl with a peer for its autopilot port (not heard yet) and a ground station on its
    control port that it has answered; returns (autopilot port, autopilot peer, ground station)."""
    _, ap_port, ctl_port = start_sitl(start_process)
    ap = Peer(ap_port, 1, 1)
    gcs = Peer(ctl_port, 255, 190)
    try:
        gcs.heartbeat(gcs=True)
        assert gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", 3.0) is not None
    except BaseException:
        ap.close()
        gcs.close()
        raise
    return ap_port, ap, gcs


def lockstep(ap: Peer, ticks: int, command: float = 0.0, armed: bool = False, gcs: Peer | None = None):
    """Echo ``ticks`` samples in order; returns the sample times seen. Every message that
    arrives stays in ``ap.inbox``."""
    times = []
    last_hb = time.monotonic()
    sample = ap.wait_for(is_sensor, 5.0)
    for k in range(ticks):
        if gcs is not None and k % 10 == 0:
            gcs.drain()   # a socket's buffer holds only a few hundred small datagrams
        assert sample is not None, "the SITL stopped streaming"
        times.append(sample.time_usec)
        ap.echo(sample.time_usec, command, armed)
        expected = sample.time_usec + 4000
        sample = ap.wait_for(lambda m: is_sensor(m) and m.time_usec == expected, 5.0)
        if time.monotonic() - last_hb > 0.5:
            ap.heartbeat()
            if gcs is not None:
                gcs.heartbeat(gcs=True)
            last_hb = time.monotonic()
    return times


# the lockstep contract holds with the blocking wait and with the adaptive spin (mavio.spin)
WAITS = pytest.mark.parametrize("wait", [("--spin-us", "0"), ("--spin-us", "500")], ids=["block", "spin"])


@WAITS
def test_lockstep_handshake(start_process, wait):
    proc, ap_port, _ = start_sitl(start_process, *wait)
    ap = Peer(ap_port, 1, 1)
    try:
        # A valid frame that is not a HEARTBEAT makes us known but does not start the stream.
        ap.echo(0)
        assert ap.wait_for(lambda m: True, 0.5) is None
        ap.heartbeat()
        first = ap.wait_for(is_sensor, 5.0)
        assert first is not None and first.time_usec == 0
        assert first.fields_updated & RESET and first.fields_updated & 0x1FF == 0x1FF

        # One echo, one step of one IMU period.
        ap.echo(0)
        nxt = ap.wait_for(is_sensor, 2.0)
        assert nxt.time_usec == 4000

        # A stale echo (of 0) and a duplicate of nothing do not advance: only resends of 4000 come.
        ap.echo(0)
        ap.echo(12345)
        seen = ap.sensor_times(0.3)
        assert seen and set(seen) == {4000}, seen     # resent (same time_usec), never advanced

        # The echo of 4000 sent twice advances exactly once.
        ap.echo(4000)
        ap.echo(4000)
        seen = ap.sensor_times(0.2)
        # a resend of 4000 may have left just before the echoes arrived (its 50 ms period can
        # fall right there); after the step only 8000 (resent), never 12000
        assert 8000 in seen and set(seen[seen.index(8000):]) == {8000} and set(seen) <= {4000, 8000}, seen

        # A dropped actuator message: the same sample comes again after about SIM_LOCKSTEP_TMO.
        ap.drain(0.0)
        ap.echo(8000)
        s12 = ap.wait_for(lambda m: is_sensor(m) and m.time_usec == 12000, 2.0)
        t_first = time.monotonic()
        again = ap.wait_for(is_sensor, 2.0)
        gap = time.monotonic() - t_first
        assert again is not None and again.time_usec == 12000 and s12 is not None
        assert 0.03 <= gap <= 0.5, gap

        # Reset bit: on the first 0.1 s of simulated time, not after.
        ap.drain(0.0)
        times = lockstep(ap, 40)
        flags = {m.time_usec: m.fields_updated for m in ap.inbox if is_sensor(m)}
        assert times[0] == 12000
        assert all(flags[t] & RESET for t in times if t < 100_000)
        assert not any(flags[t] & RESET for t in times if t >= 100_000)
        # Sensor messages due at a tick come before its HIL_SENSOR: flow and range at 50 Hz.
        kinds = [m.get_type() for m in ap.inbox]
        i40 = next(i for i, m in enumerate(ap.inbox) if is_sensor(m) and m.time_usec == 40000)
        assert {"HIL_OPTICAL_FLOW", "DISTANCE_SENSOR"} <= set(kinds[i40 - 3:i40])
    finally:
        ap.close()
    assert proc.terminate_and_wait(2.0) == 0


def test_control_link_truth_target_and_landing_target_copies_and_wind_param(start_process):
    _, ap, gcs = start_sitl_with_peers(start_process)
    try:
        ap.heartbeat()
        # Climb for 1.6 s of simulated time with the motors armed: the target below comes into view.
        lockstep(ap, 400, CLIMB, True, gcs)
        gcs.settle()
        by = {}
        for m in gcs.inbox:
            by.setdefault((m.get_srcSystem(), m.get_type()), []).append(m)
        hb = {s for (s, k) in by if k == "HEARTBEAT"}
        assert hb == {200, 201}
        assert by[(201, "HEARTBEAT")][0].type == mavlink.MAV_TYPE_GROUND_ROVER
        for key in [(200, "HIL_STATE_QUATERNION"), (200, "LOCAL_POSITION_NED"), (201, "LOCAL_POSITION_NED"),
                    (201, "ATTITUDE"), (200, "CAMERA_IMAGE_CAPTURED")]:
            assert key in by, key
        # truth at 50 Hz of simulated time: 1.6 s -> 80 samples
        assert 78 <= len(by[(200, "LOCAL_POSITION_NED")]) <= 81
        assert by[(200, "LOCAL_POSITION_NED")][-1].z < -0.3          # it climbed
        frames = by[(200, "CAMERA_IMAGE_CAPTURED")]
        assert [f.image_index for f in frames] == list(range(len(frames))) and 46 <= len(frames) <= 49
        # Each LANDING_TARGET to the autopilot has its copy on the control link.
        to_ap = {m.time_usec: m for m in ap.inbox if m.get_type() == "LANDING_TARGET"}
        copies = {m.time_usec: m for m in by.get((200, "LANDING_TARGET"), [])}
        assert to_ap, "the target came into view while climbing"
        assert copies.keys() == to_ap.keys()
        for t, m in to_ap.items():
            c = copies[t]
            assert (c.angle_x, c.angle_y, c.distance, c.frame, c.position_valid) == (
                m.angle_x, m.angle_y, m.distance, m.frame, 1)

        # Wind over the control link: an east wind makes the airborne vehicle drift east.
        ve_before = by[(200, "LOCAL_POSITION_NED")][-1].vy
        assert abs(ve_before) < 0.01
        gcs.inbox.clear()
        gcs.mav.param_set_send(200, 1, b"SIM_WIND_E", 2.0, mavlink.MAV_PARAM_TYPE_REAL32)
        val = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_WIND_E", 2.0)
        assert val is not None and val.param_value == 2.0
        lockstep(ap, 125, CLIMB, True, gcs)
        gcs.settle()
        pos = [m for m in gcs.inbox if m.get_srcSystem() == 200 and m.get_type() == "LOCAL_POSITION_NED"]
        assert pos[-1].vy > 0.05 and pos[-1].y > 0.0
        # Out of range: refused, value unchanged, with a reason.
        gcs.inbox.clear()
        gcs.mav.param_set_send(200, 1, b"SIM_WIND_E", 100.0, mavlink.MAV_PARAM_TYPE_REAL32)
        val = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_WIND_E", 2.0)
        assert val is not None and val.param_value == 2.0
        gcs.settle()
        texts = [m.text for m in gcs.inbox if m.get_type() == "STATUSTEXT"]
        assert any("refused" in t and "SIM_WIND_E" in t for t in texts), texts
    finally:
        ap.close()
        gcs.close()


def _upload(gcs: Peer, items) -> object:
    gcs.mav.mission_count_send(201, 1, len(items), 0)
    while True:
        m = gcs.wait_for(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 3.0)
        assert m is not None, "no answer to the mission upload"
        if m.get_type() == "MISSION_ACK":
            return m
        assert m.get_srcSystem() == 201
        gcs.mav.send(items[m.seq])


def _mission(speed, waypoints, jump_p2=-1.0):
    enc = mavlink.MAVLink(None)
    items = [enc.mission_item_int_encode(201, 1, 0, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                                         0, 1, 1.0, speed, -1.0, 0.0, 0, 0, 0.0, 0)]
    for i, (n, e) in enumerate(waypoints):
        items.append(enc.mission_item_int_encode(201, 1, i + 1, mavlink.MAV_FRAME_LOCAL_NED,
                                                 mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                                                 int(round(n * 1e4)), int(round(e * 1e4)), 0.0, 0))
    items.append(enc.mission_item_int_encode(201, 1, len(items), mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP,
                                             0, 1, 1.0, jump_p2, 0.0, 0.0, 0, 0, 0.0, 0))
    return items


def test_mission_upload_moves_the_target_and_a_malformed_one_is_refused(start_process):
    _, ap, gcs = start_sitl_with_peers(start_process)
    try:
        # Malformed first (DO_JUMP not forever): refused with a reason, the target stays still.
        ack = _upload(gcs, _mission(0.5, [(0.0, 0.0), (2.0, 0.0)], jump_p2=3.0))
        assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM2 and ack.get_srcSystem() == 201
        gcs.settle()
        texts = [m.text for m in gcs.inbox if m.get_type() == "STATUSTEXT"]
        assert any("refused" in t for t in texts), texts

        ap.heartbeat()
        lockstep(ap, 50, gcs=gcs)
        gcs.settle()
        tgt = [m for m in gcs.inbox if m.get_srcSystem() == 201 and m.get_type() == "LOCAL_POSITION_NED"]
        assert tgt and all(m.x == 0.0 and m.y == 0.0 for m in tgt)

        # A square of 2 m sides at 0.5 m/s.
        square = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]
        gcs.inbox.clear()
        ack = _upload(gcs, _mission(0.5, square))
        assert ack.type == mavlink.MAV_MISSION_ACCEPTED
        gcs.settle()
        texts = [m.text for m in gcs.inbox if m.get_type() == "STATUSTEXT"]
        assert "target: 4 waypoints, 8.00 m loop, 0.5 m/s" in texts
        gcs.inbox.clear()
        lockstep(ap, 1250, gcs=gcs)     # 5 s: 2 m north, then 0.5 m east
        gcs.settle()
        tgt = [m for m in gcs.inbox if m.get_srcSystem() == 201 and m.get_type() == "LOCAL_POSITION_NED"]
        path = sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(tgt, tgt[1:]))
        dt = (tgt[-1].time_boot_ms - tgt[0].time_boot_ms) / 1000.0
        assert path / dt == pytest.approx(0.5, rel=0.02)
        assert all(math.hypot(m.vx, m.vy) == pytest.approx(0.5, abs=1e-3) for m in tgt[1:])
        last = tgt[-1]
        assert (last.x, last.y) == pytest.approx((2.0, 0.5), abs=0.05)
        att = [m for m in gcs.inbox if m.get_srcSystem() == 201 and m.get_type() == "ATTITUDE"]
        assert att[-1].yaw == pytest.approx(math.pi / 2, abs=1e-3)    # heading east along the side
        # SIM_TGT_SPEED follows the mission's DO_CHANGE_SPEED.
        gcs.mav.param_request_read_send(200, 1, b"SIM_TGT_SPEED", -1)
        val = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_TGT_SPEED", 2.0)
        assert val.param_value == pytest.approx(0.5)
    finally:
        ap.close()
        gcs.close()


def test_stopped_actuator_stream_is_announced_and_a_restarted_autopilot_takes_over(start_process):
    ap_port, ap, gcs = start_sitl_with_peers(start_process)
    try:
        ap.heartbeat()
        times = lockstep(ap, 30, gcs=gcs)
        pending = times[-1] + 4000
        ap.drain(0.0)
        # The autopilot falls silent: announced after 1 s, resends slow down to 0.5 s.
        text = gcs.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "actuator stream stopped" in m.text, 3.0)
        assert text is not None
        assert {m.time_usec for m in ap.drain(0.0) if is_sensor(m)} == {pending}   # the fast resends so far
        arrivals = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.6:
            arrivals += [(time.monotonic(), m.time_usec) for m in ap.drain(0.05) if is_sensor(m)]
        assert {t for _, t in arrivals} == {pending}
        gaps = [b[0] - a[0] for a, b in zip(arrivals, arrivals[1:])]
        assert gaps and all(0.35 < g < 0.8 for g in gaps), gaps
        # A restarted autopilot (a new socket, a new address) takes the stream over.
        ap.close()
        ap = Peer(ap_port, 1, 1)
        ap.heartbeat()
        s = ap.wait_for(is_sensor, 2.0)
        assert s is not None and s.time_usec == pending
        more = lockstep(ap, 10, gcs=gcs)
        assert more[0] == pending and more[-1] == pending + 9 * 4000
        gcs.settle()
        texts = [m.text for m in gcs.inbox if m.get_type() == "STATUSTEXT"]
        assert any("resumed" in t for t in texts), texts
    finally:
        ap.close()
        gcs.close()


def test_second_instance_on_the_same_ports_refuses_and_sigterm_is_quick(start_process):
    proc, ap_port, ctl_port = start_sitl(start_process)
    second = start_process(sitl_command(ap_port, ctl_port), name="second")
    assert second.popen.wait(20.0) == 2
    err = second.stderr()
    assert "already in use" in err and str(ap_port) in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    # The first one still works; SIGTERM while streaming ends it within 2 s.
    ap = Peer(ap_port, 1, 1)
    try:
        ap.heartbeat()
        lockstep(ap, 20)
        t0 = time.monotonic()
        code = proc.terminate_and_wait(2.0)
        assert code == 0 and time.monotonic() - t0 < 2.0
        assert "stopped at" in proc.stderr()
    finally:
        ap.close()


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="needs Linux /proc for CPU times")
@WAITS
def test_idle_and_stalled_loops_do_not_spin_and_sigint_is_quick(start_process, wait):
    proc, ap_port, _ = start_sitl(start_process, *wait)
    time.sleep(0.3)
    # Waiting for an autopilot: blocked in select.
    assert cpu_used(proc.pid, 1.0) < 0.2
    # Streaming to an autopilot that never answers: resends, but no busy wait.
    ap = Peer(ap_port, 1, 1)
    try:
        ap.heartbeat()
        assert ap.wait_for(is_sensor, 5.0) is not None
        assert cpu_used(proc.pid, 1.0) < 0.2
    finally:
        ap.close()
    t0 = time.monotonic()
    proc.popen.send_signal(signal.SIGINT)
    assert proc.popen.wait(2.0) == 0 and time.monotonic() - t0 < 2.0


def test_bad_vehicle_file_is_a_clear_error(tmp_path):
    from sitl.vehicle import DEFAULT_VEHICLE

    text = DEFAULT_VEHICLE.read_text().replace("tau = 0.03", "tau = 'fast'")
    assert "tau = 'fast'" in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    ap_port, ctl_port = free_udp_ports(2)
    res = subprocess.run(sitl_command(ap_port, ctl_port, "--vehicle", str(bad)), capture_output=True, text=True,
                         timeout=30)
    assert res.returncode == 2
    assert "motor.tau" in res.stderr and str(bad) in res.stderr and "Traceback" not in res.stderr


def test_bad_arguments_exit_2(tmp_path):
    res = subprocess.run(console_command("quad-sitl", "sitl.app") + ["--speed", "-3"], capture_output=True,
                         text=True, timeout=30)
    assert res.returncode == 2 and "--speed" in res.stderr and "Traceback" not in res.stderr
    res = subprocess.run(console_command("quad-sitl", "sitl.app") + ["--world", str(tmp_path / "none.toml")],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "none.toml" in res.stderr and "not found" in res.stderr


def test_free_running_streams_on_the_clock_and_saves_frames(start_process, tmp_path):
    frames = tmp_path / "frames"
    proc, ap_port, _ = start_sitl(start_process, "--speed", "2", "--save-frames", str(frames))
    ap = Peer(ap_port, 1, 1)
    try:
        ap.heartbeat()
        first = ap.wait_for(is_sensor, 5.0)
        assert first is not None
        # Let start-up (first frames written, caches warmed) pass.  After a host stall the
        # pacer slips (sitl/lockstep.py: at most 20 ms of catch-up), so the clock's rate is the
        # median over 0.25 s windows: a stall slows one window, it does not change the rate.
        settle = time.monotonic()
        while time.monotonic() - settle < 0.5:
            ap.drain(0.05)
        t0 = time.monotonic()
        times, marks = [], []                           # every sample; (wall, newest sample) per window
        while time.monotonic() - t0 < 2.0:
            times += [m.time_usec for m in ap.drain(0.05) if is_sensor(m)]   # never echoed
            if times and (not marks or time.monotonic() - marks[-1][0] >= 0.25):
                marks.append((time.monotonic(), times[-1]))
        rates = sorted((b[1] - a[1]) * 1e-6 / (b[0] - a[0]) for a, b in zip(marks, marks[1:]))
        assert len(rates) >= 5
        assert times == sorted(set(times))               # no resends when free-running
    finally:
        ap.close()
    assert proc.terminate_and_wait(2.0) == 0
    # The clock runs at 2x whenever the host keeps up; when a tick comes later than the pacer's
    # catch-up allows (a CPU taken by other processes), it slips, and the exit line says by how
    # much. Net of the slips the whole stream ran at 2x; without any, so did the windows.
    out = proc.output()
    stopped = re.search(r"stopped at ([0-9.]+) s simulated in ([0-9.]+) s wall", out)
    pacer = re.search(r"free-running pacer: (\d+) slips, ([0-9.]+) s of wall time given up", out)
    assert stopped and pacer, out
    # the collector's pauses while streaming are booked (mavio.gcbooks), in a sane sum
    gcl = re.search(r"garbage collector since the autopilot came: (\d+) collections, ([0-9.]+) ms", out)
    assert gcl and float(gcl.group(2)) < 1000.0 * float(stopped.group(2)), out
    sim_s, wall_s = float(stopped.group(1)), float(stopped.group(2))
    slips, slipped_s = int(pacer.group(1)), float(pacer.group(2))
    assert sim_s / (wall_s - slipped_s) == pytest.approx(2.0, rel=0.15), out
    if slips == 0:
        assert rates[len(rates) // 2] == pytest.approx(2.0, rel=0.15), rates
    csv_lines = (frames / "frames.csv").read_text().splitlines()
    assert csv_lines[0].startswith("index,time_s,detected")
    n = len(csv_lines) - 1
    assert n >= 30 and (frames / "frame_000000.png").exists() and (frames / f"frame_{n - 1:06d}.png").exists()
