"""``quad-gcs run`` end to end: a short scripted tracking flight (report.json and tlogs),
redrawing from the tlogs, and an interrupted run leaving no child behind."""
from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from mavio.tlog import read_tlog

from .conftest import console_command
from .gcs_helpers import GcsRun, pid_alive

pytestmark = [pytest.mark.integration, pytest.mark.timeout(170)]


def _run(*args, timeout=140):
    cmd = [*console_command("quad-gcs", "groundstation.cli"), *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "run"
    proc = _run("run", "--trajectory", "figure8", "--speed", "1.0", "--altitude", "1.0", "--wind", "0.45,0.15",
                "--duration", "15", "--seed", "3", "--out", out, "--no-progress")
    return out, proc


def test_short_flight_tracks_the_target(flight):
    out, proc = flight
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"report: {out / 'report.json'}" in proc.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok"
    for section in ("scenario", "params", "version", "tracking", "altitude", "estimation", "timing"):
        assert section in report
    assert report["scenario"]["trajectory"] == "figure8" and report["scenario"]["wind_ne_mps"] == [0.45, 0.15]
    assert report["params"]["sim"]["SIM_WIND_N"] == pytest.approx(0.45)
    assert "TKO_HEIGHT" in report["params"]["autopilot"]
    tr = report["tracking"]
    assert tr["in_view_pct"] >= 95.0, tr
    assert tr["rms_m"] < 0.15, tr
    assert tr["max_m"] >= tr["rms_m"]
    assert report["timing"]["track_s"] >= 15.0
    assert report["timing"]["rtf"] > 0
    for key in ("attitude_rms_deg", "rel_pos_rms_m", "height_rms_m"):
        assert report["estimation"][key] is not None
    for name in ("top_view.png", "wind_response.png", "tracking_error.png"):
        assert (out / name).stat().st_size > 10_000


def test_tlogs_parse_and_hold_the_report_messages(flight):
    out, _ = flight
    counts = {}
    for name in ("sim.tlog", "autopilot.tlog"):
        for _, m in read_tlog(str(out / name)):
            key = (name, m.get_srcSystem(), m.get_type())
            counts[key] = counts.get(key, 0) + 1
    report = json.loads((out / "report.json").read_text())
    # 15 s of TRACK at 50 Hz truth and ~30 Hz camera
    assert counts[("sim.tlog", 200, "LOCAL_POSITION_NED")] >= 15 * 50
    assert counts[("sim.tlog", 201, "LOCAL_POSITION_NED")] >= 15 * 50
    assert counts[("sim.tlog", 200, "HIL_STATE_QUATERNION")] >= 15 * 50
    assert counts[("sim.tlog", 200, "CAMERA_IMAGE_CAPTURED")] >= report["tracking"]["frames"] >= 15 * 29
    assert counts[("sim.tlog", 200, "LANDING_TARGET")] >= report["tracking"]["frames_detected"]
    assert counts[("autopilot.tlog", 1, "HEARTBEAT")] >= 15
    assert counts[("autopilot.tlog", 1, "ATTITUDE")] >= 15 * 50
    assert counts[("autopilot.tlog", 1, "LANDING_TARGET")] >= report["estimation"]["target_estimate_samples"] > 0
    assert counts[("autopilot.tlog", 255, "COMMAND_LONG")] >= 3  # our own frames are recorded too


def test_report_and_plots_are_recomputed_from_the_tlogs_alone(flight, tmp_path):
    out, _ = flight
    before = json.loads((out / "report.json").read_text())
    for name in ("top_view.png", "wind_response.png", "tracking_error.png"):
        (out / name).unlink()
    proc = _run("plot", out, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for name in ("top_view.png", "wind_response.png", "tracking_error.png"):
        assert (out / name).exists()
    proc = _run("--json", "report", out, timeout=60)
    assert proc.returncode == 0, proc.stderr
    after = json.loads((out / "report.json").read_text())
    for section in ("tracking", "altitude", "estimation", "params", "scenario"):
        assert after[section] == before[section]


def test_interrupting_a_run_leaves_no_child_and_a_readable_tlog(tmp_path):
    out = tmp_path / "interrupted"
    run = GcsRun(["--duration", "60", "--out", out, "--no-progress"], tmp_path)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until it is flying (TRACK engaged)
            if (out / "processes.json").exists() and (out / "sim.tlog").exists() \
                    and (out / "sim.tlog").stat().st_size > 200_000:
                break
            assert run.popen.poll() is None, run.output()
            time.sleep(0.2)
        pids = [c["pid"] for c in json.loads((out / "processes.json").read_text())["children"]]
        assert len(pids) == 2 and all(pid_alive(p) for p in pids)
        run.popen.send_signal(signal.SIGINT)
        code = run.popen.wait(30)
    finally:
        run.kill()
    assert code == 130, run.output()
    assert "interrupted" in run.output()
    assert not any(pid_alive(p) for p in pids)
    frames = list(read_tlog(str(out / "sim.tlog")))
    assert len(frames) > 1000
    assert any(m.get_type() == "HEARTBEAT" for _, m in read_tlog(str(out / "autopilot.tlog")))
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "interrupted"
