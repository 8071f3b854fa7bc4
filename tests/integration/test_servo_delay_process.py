"""quad-sitl with an actuator latency (``--servo-delay``, SIM_SERVO_DELAY) as a real process,
driven by a pymavlink peer playing the autopilot: the pipelined lockstep (the next tick computed
before the echo) sends, whatever the echo's timing and with lost echoes resent, the very stream
of an undelayed quad-sitl whose autopilot answers each sample with the command of N ticks
before (armed flag included): the command answered to sample k drives the motors from tick
k + N on, and the ground stations' copies are the same too."""
from __future__ import annotations

import json
import random
import re
import subprocess
import time

import pytest

from tests.integration.conftest import console_command
from tests.integration.test_sitl_process import CLIMB, Peer, is_sensor, lockstep, start_sitl

pytestmark = [pytest.mark.integration, pytest.mark.timeout(170)]

TICKS = 300
DROPS = (90, 200, 251)            # echoes not sent the first time: the sample comes again


def command(k: int) -> tuple[float, bool]:
    """What the test's autopilot answers to sample k: arm and climb, ease off, disarm, re-arm."""
    if k < 10:
        return 0.0, False
    if k < 200:
        return CLIMB, True
    if k < 240:
        return 0.45, True
    if k < 260:
        return 0.0, False
    return CLIMB, True


def _fly(start_process, delay_s: float, shift: int, seed: int | None, frames=None):
    """Answer TICKS samples, sample k with command(k - shift) (disarmed before 0); with ``seed``
    after random delays (0 to 0.6 ms) and with the DROPS lost once. Returns per tick the
    HIL_SENSOR's time and payload and the other messages of its datagram, the ground station's
    truth copies, and quad-sitl's stderr (``frames``: --save-frames there)."""
    extra = ("--save-frames", str(frames)) if frames is not None else ()
    proc, ap_port, ctl_port = start_sitl(start_process, "--servo-delay", repr(delay_s), "--spin-us", "500", *extra)
    ap = Peer(ap_port, 1, 1)
    gcs = Peer(ctl_port, 255, 190)
    rng = random.Random(seed)
    ticks, resent = [], []
    try:
        gcs.heartbeat(gcs=True)
        assert gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", 3.0) is not None
        ap.heartbeat()
        sample = ap.wait_for(is_sensor, 5.0)
        others = []
        for k in range(TICKS):
            assert sample is not None and sample.time_usec == 4000 * k, (k, sample)
            ticks.append((sample.time_usec, bytes(sample.get_payload()), others))
            if seed is not None:
                t_end = time.perf_counter() + rng.choice([0.0, 0.0, 0.0001, 0.0006])
                while time.perf_counter() < t_end:
                    pass
                if k in DROPS:           # lost: quad-sitl resends the same sample after SIM_LOCKSTEP_TMO
                    again = ap.wait_for(is_sensor, 2.0)
                    assert again is not None
                    resent.append((again.time_usec, bytes(again.get_payload())) == ticks[-1][:2])
            c, armed = command(k - shift) if k >= shift else (0.0, False)
            ap.echo(sample.time_usec, c, armed)
            others, sample = [], None
            deadline = time.monotonic() + 5.0
            while sample is None and time.monotonic() < deadline:
                for m in ap.drain(0.05):
                    if is_sensor(m) and m.time_usec == 4000 * (k + 1):
                        sample = m
                    elif not is_sensor(m):
                        others.append((m.get_type(), bytes(m.get_payload())))   # (sequence numbers count resends)
            if k % 10 == 0:
                gcs.drain()
            if k % 100 == 0:
                ap.heartbeat()
                gcs.heartbeat(gcs=True)
        gcs.settle()
    finally:
        ap.close()
        gcs.close()
    assert proc.terminate_and_wait(5.0) == 0
    truth = [(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz) for m in gcs.inbox
             if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == 200]
    return ticks, truth, resent, proc.stderr()


@pytest.mark.parametrize("n", [1, 2])
def test_the_latency_is_exact_and_the_flight_does_not_depend_on_the_echo_timing(start_process, tmp_path, n):
    delayed, truth_d, resent, log = _fly(start_process, 0.004 * n, 0, seed=n, frames=tmp_path / "d")
    shifted, truth_s, _, log0 = _fly(start_process, 0.0, n, seed=None, frames=tmp_path / "s")
    assert f"actuator latency {n} ticks" in log and "actuator latency 0 ticks" in log0
    assert resent == [True] * len(DROPS)           # a lost echo: the same prepared sample again
    assert [t for t, _, _ in delayed] == [4000 * k for k in range(TICKS)]
    assert delayed == shifted                      # every HIL_SENSOR, flow, range, battery byte
    # the vehicle flew (the climb shows in the accelerometer), and the ground stations' truth
    # copies are those of the shifted flight, every one, in order
    assert len(truth_d) >= TICKS * 50 // 250 - 2
    assert truth_d == truth_s[:len(truth_d)] and max(-z for *_, z, _, _, _ in truth_d) > 0.05
    # the saved frames too (each rendered while the autopilot computed, saved once its sample is out)
    csv_d, csv_s = ((tmp_path / d / "frames.csv").read_text().splitlines() for d in ("d", "s"))
    assert len(csv_d) > 30 and csv_d == csv_s[:len(csv_d)]
    assert sum(line.split(",")[2] == "1" for line in csv_d[1:]) > 5      # frames with the target detected
    pngs = sorted(p.name for p in (tmp_path / "d").glob("frame_*.png"))
    assert len(pngs) == len(csv_d) - 1
    assert all((tmp_path / "d" / p).read_bytes() == (tmp_path / "s" / p).read_bytes() for p in pngs)


def test_a_new_autopilot_and_run_time_changes_of_the_latency(start_process):
    """A tick ahead when its autopilot falls silent: the new one (a new address) gets the pending
    sample and the stream goes on; SIM_SERVO_DELAY set while streaming (0 -> 2 -> 1 -> 0 ticks)
    acts without a hang or a double step."""
    proc, ap_port, ctl_port = start_sitl(start_process, "--servo-delay", "0.004")
    ap = Peer(ap_port, 1, 1)
    gcs = Peer(ctl_port, 255, 190)
    try:
        gcs.heartbeat(gcs=True)
        ap.heartbeat()
        times = lockstep(ap, 40, CLIMB, True, gcs)
        pending = times[-1] + 4000
        time.sleep(1.3)                            # silent past the link's takeover time
        ap.close()
        ap = Peer(ap_port, 1, 1)
        ap.heartbeat()
        s = ap.wait_for(is_sensor, 2.0)
        assert s is not None and s.time_usec == pending
        more = lockstep(ap, 20, CLIMB, True, gcs)
        assert more[0] == pending and more[-1] == pending + 19 * 4000
        for value in (0.0, 0.008, 0.004, 0.0):
            gcs.mav.param_set_send(200, 1, b"SIM_SERVO_DELAY", value, 9)
            got = gcs.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_SERVO_DELAY", 2.0)
            assert got is not None and abs(got.param_value - value) < 1e-6
            nxt = lockstep(ap, 15, CLIMB, True, gcs)
            assert nxt[0] == more[-1] + 4000 and nxt == [nxt[0] + 4000 * i for i in range(15)]
            more = nxt
    finally:
        ap.close()
        gcs.close()
    assert proc.terminate_and_wait(5.0) == 0
    assert "internal error" not in proc.stderr()


def test_quad_gcs_run_sets_the_latency_and_the_demo_flight_tracks(tmp_path):
    """``quad-gcs run --sim-param SIM_SERVO_DELAY=0.004``: set before take-off, quad-sitl runs
    pipelined (one tick ahead) and the demo scenario tracks as without the latency."""
    out = tmp_path / "run"
    cmd = [*console_command("quad-gcs", "groundstation.cli"), "run", "--trajectory", "figure8", "--speed", "1.0",
           "--altitude", "1.0", "--wind", "0.45,0.15", "--duration", "10", "--seed", "2", "--out", str(out),
           "--sim-param", "SIM_SERVO_DELAY=0.004", "--no-plots", "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=140)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads((out / "report.json").read_text())
    assert abs(report["params"]["sim"]["SIM_SERVO_DELAY"] - 0.004) < 1e-6, report["params"]["sim"]
    log = (out / "sitl.log").read_text()
    m = re.search(r"pipelined lockstep \(actuator latency 1 ticks at exit\): next tick computed before the echo: "
                  r".*? over (\d+) samples", log)
    assert m and int(m[1]) > 10 * 250, log[-1500:]
    tr = report["tracking"]
    assert tr["in_view_pct"] >= 98.5 and tr["rms_m"] < 0.05, tr
