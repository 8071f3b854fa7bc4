"""quad-gcs commands against running quad-sitl and quad-autopilot processes (free ports),
including their failure paths."""
from __future__ import annotations

import signal
import subprocess
import time

import pytest

from mavio.tlog import read_tlog

from .conftest import console_command, free_udp_port
from .gcs_helpers import gcs, start_stack, wait_prearm

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = start_stack(tmp_path_factory.mktemp("gcs-stack"))
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            code, out, _ = gcs(s, "status")
            if code == 0:
                break
            time.sleep(0.3)
        else:
            pytest.fail(f"the stack did not come up\n{s.logs()}")
        yield s
    finally:
        s.stop()


def test_status_reports_standby_disarmed(stack):
    code, out, err = gcs(stack, "status")
    assert code == 0, err
    assert out["ok"] and out["mode"] == "STANDBY" and out["armed"] is False
    code, text, _ = gcs(stack, "status", json_out=False)
    assert code == 0 and text.startswith("mode STANDBY, disarmed") and len(text.strip().splitlines()) == 1


def test_no_vehicle_on_the_port_fails_within_a_few_seconds():
    port = free_udp_port()
    t0 = time.monotonic()
    code, out, _ = gcs(None, "arm", urls=["--vehicle-url", f"udpout:127.0.0.1:{port}"])
    assert code == 1 and time.monotonic() - t0 < 8.0
    assert "no vehicle" in out["message"] and "HEARTBEAT" in out["message"]


def test_denied_commands_give_the_reason(stack):
    code, out, _ = gcs(stack, "takeoff", "1.0")
    assert code == 1
    assert "DENIED" in out["message"] and "disarm" in out["message"].lower()
    code, out, _ = gcs(stack, "track")
    assert code == 1 and "DENIED" in out["message"]
    code, out, _ = gcs(stack, "mode", "NOSUCH")
    assert code == 1 and "unknown mode" in out["message"]


def test_autopilot_params_get_set_refuse_unknown(stack, tmp_path):
    code, out, err = gcs(stack, "param", "get", "TKO_HEIGHT")
    assert code == 0, err
    original = out["value"]
    code, out, _ = gcs(stack, "param", "set", "TKO_HEIGHT", "1.25")
    assert code == 0 and out["value"] == pytest.approx(1.25) and out["previous"] == pytest.approx(original)
    code, out, _ = gcs(stack, "param", "set", "TKO_HEIGHT", "99")
    assert code == 1 and "refused" in out["message"] and "1.25" in out["message"]
    t0 = time.monotonic()
    code, out, _ = gcs(stack, "param", "get", "NO_SUCH_PARAM")
    assert code == 1 and "unknown parameter NO_SUCH_PARAM" in out["message"]
    assert time.monotonic() - t0 < 6.0
    code, out, _ = gcs(stack, "param", "set", "NO_SUCH_PARAM", "1")
    assert code == 1 and "NO_SUCH_PARAM" in out["message"]
    # list, save to a file, change, load the file back
    code, out, _ = gcs(stack, "param", "list")
    assert code == 0 and "TKO_HEIGHT" in out["params"] and len(out["params"]) > 20
    listed = len(out["params"])
    f = tmp_path / "ap.parm"
    code, out, _ = gcs(stack, "param", "save", f)
    assert code == 0 and out["count"] == listed
    assert "TKO_HEIGHT 1.25" in f.read_text()
    assert gcs(stack, "param", "set", "TKO_HEIGHT", "1.0")[0] == 0
    small = tmp_path / "small.parm"
    small.write_text("# a comment\nTKO_HEIGHT 1.25\n")
    code, out, _ = gcs(stack, "param", "load", small)
    assert code == 0 and out["count"] == 1
    assert gcs(stack, "param", "get", "TKO_HEIGHT")[1]["value"] == pytest.approx(1.25)
    bad = tmp_path / "bad.parm"
    bad.write_text("TKO_HEIGHT 99\n")
    code, out, _ = gcs(stack, "param", "load", bad)
    assert code == 1 and "loaded 0 of 1" in out["message"]
    assert gcs(stack, "param", "set", "TKO_HEIGHT", str(original))[0] == 0


def test_sim_params_and_wind(stack):
    code, out, _ = gcs(stack, "param", "--sim", "list")
    assert code == 0 and {"SIM_WIND_N", "SIM_WIND_E", "SIM_GUST"} <= set(out["params"])
    code, out, _ = gcs(stack, "wind", "0.3", "-0.2", "--gust", "0.05")
    assert code == 0 and out["params"]["SIM_WIND_E"] == pytest.approx(-0.2)
    code, out, _ = gcs(stack, "param", "get", "SIM_WIND_N", "--sim")
    assert code == 0 and out["value"] == pytest.approx(0.3)
    code, out, _ = gcs(stack, "wind", "40", "0")  # beyond the SITL's range
    assert code == 1 and "SIM_WIND_N refused" in out["message"]
    code, out, _ = gcs(stack, "param", "--sim", "set", "SIM_NOPE", "1")
    assert code == 1 and "SIM_NOPE" in out["message"]
    assert gcs(stack, "wind", "0", "0", "--gust", "0")[0] == 0


def test_target_upload_accepted_and_refused(stack, tmp_path):
    code, out, err = gcs(stack, "target", "circle", "--speed", "0", "--size", "0.5", "--center", "0.5,0")
    assert code == 0, err
    assert out["result"] == "ACCEPTED" and out["waypoints"] >= 63
    assert f"{out['waypoints']} waypoints" in out["statustext"]
    f = tmp_path / "path.csv"
    f.write_text("x_m,y_m\n0,0\n0.5,0\n0.5,0.5\n")
    code, out, _ = gcs(stack, "target", "waypoints", f, "--speed", "0")
    assert code == 0 and out["result"] == "ACCEPTED"
    code, out, _ = gcs(stack, "target", "line", "--speed", "50")  # the SITL's limit is a few m/s
    assert code == 1 and "refused" in out["message"] and "INVALID_PARAM2" in out["message"]


def test_log_records_both_links_until_sigint(stack, tmp_path):
    path = tmp_path / "both.tlog"
    cmd = [*console_command("quad-gcs", "groundstation.cli"), "--vehicle-url", stack.vehicle_url,
           "--sim-url", stack.sim_url, "log", str(path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "wrote" in out
    systems = {m.get_srcSystem() for _, m in read_tlog(str(path))}
    assert {1, 200, 201, 255} <= systems


def test_watch_prints_updates(stack):
    code, text, _ = gcs(stack, "watch", "--duration", "1.2", "--interval", "0.3", json_out=False)
    assert code == 0
    lines = [ln for ln in text.splitlines() if ln.startswith("mode ")]
    assert len(lines) >= 3


def test_flight_commands_arm_takeoff_hold_track_mode_land(stack):
    wait_prearm(stack)
    assert gcs(stack, "target", "circle", "--speed", "0", "--size", "0.5", "--center", "0.5,0")[0] == 0
    code, out, err = gcs(stack, "arm")
    assert code == 0 and out["armed"] is True, err
    code, out, err = gcs(stack, "takeoff", "1.0")
    assert code == 0, out
    assert out["height_m"] >= 0.9 and out["mode"] == "HOLD"
    code, out, _ = gcs(stack, "track")
    assert code == 0 and out["mode"] == "TRACK", out
    code, out, _ = gcs(stack, "hold")
    assert code == 0 and out["mode"] == "HOLD"
    code, out, _ = gcs(stack, "mode", "TRACK")
    assert code == 0 and out["mode"] == "TRACK"
    code, out, _ = gcs(stack, "status")
    assert out["armed"] is True and out["mode"] == "TRACK" and out["height_m"] > 0.8
    code, out, _ = gcs(stack, "disarm")  # in the air, without --force: refused
    assert code == 1 and "DENIED" in out["message"]
    code, out, _ = gcs(stack, "land")
    assert code == 0 and out["armed"] is False, out
