"""``quad-gcs sweep`` end to end: a small sweep flown by local workers and again on a Dask
LocalCluster, a flight that fails for real (a target speed the SITL refuses) as a failed
row, and a resumed sweep that skips the flights already done.

Every flight is a real ``quad-gcs run`` (quad-sitl + quad-autopilot on free ports), 8 s of
TRACK; the grid is two speeds x one wind x Frenet on/off."""
from __future__ import annotations

import json
import math
import os
import subprocess

import pytest

from groundstation.sweep import read_results

from ..integration.conftest import console_command

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

GRID = ["--trajectories", "figure8", "--speeds", "0.5,1.0", "--wind", "0.3", "--frenet", "on,off",
        "--seeds", "1", "--duration", "8", "--workers", "2"]


def _sweep(*args, timeout=200):
    cmd = [*console_command("quad-gcs", "groundstation.cli"), "sweep", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    proc = _sweep(*GRID, "--out", out, "--no-progress")
    return out, proc


def _check_rows(rows, out_dir=None):
    assert len(rows) == 4
    assert {(r["speed_mps"], r["frenet"]) for r in rows} == {(0.5, "on"), (0.5, "off"), (1.0, "on"), (1.0, "off")}
    for r in rows:
        assert r["status"] == "ok", r["error"]
        assert r["error"] == ""
        assert r["trajectory"] == "figure8" and r["wind_mps"] == 0.3 and r["seed"] == 1
        # 0.3 m/s toward 45 degrees
        assert r["wind_n_mps"] == pytest.approx(0.3 / math.sqrt(2), abs=1e-6)
        assert r["wind_e_mps"] == pytest.approx(0.3 / math.sqrt(2), abs=1e-6)
        # the report's figures, flattened with dots
        assert 0.0 < r["tracking.rms_m"] <= r["tracking.max_m"] < 0.5, r
        assert r["tracking.in_view_pct"] >= 90.0, r
        assert r["tracking.samples"] >= 8 * 50 * 0.9
        assert r["timing.track_s"] >= 8.0
        assert r["timing.rtf"] > 0 and r["altitude.rms_err_m"] is not None
        assert r["estimation.attitude_rms_deg"] is not None
        report = json.loads(open(os.path.join(r["run_dir"], "report.json")).read())
        # the scenario reached the programs: wind on the SITL, Frenet on the autopilot
        assert report["params"]["sim"]["SIM_WIND_N"] == pytest.approx(r["wind_n_mps"], abs=1e-6)
        assert report["params"]["autopilot"]["TRK_FRENET"] == (1.0 if r["frenet"] == "on" else 0.0)
        assert report["tracking"]["rms_m"] == r["tracking.rms_m"]
        if out_dir is not None:
            assert r["run_dir"].startswith(str(out_dir))


def test_local_sweep_writes_a_row_per_flight_summary_and_plots(local_sweep):
    out, proc = local_sweep
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = read_results(str(out / "results.csv"))
    _check_rows(rows, out)
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    for col in ("trajectory", "speed_mps", "wind_mps", "frenet", "seed", "status", "error",
                "tracking.rms_m", "tracking.in_view_pct", "tracking.loss_events"):
        assert col in header
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["planned"] == 4 and summary["counts"]["ok"] == 4 and summary["counts"]["failed"] == 0
    groups = summary["groups"]
    assert len(groups) == 4
    by = {(g["speed_mps"], g["frenet"]): g for g in groups}
    row_by = {(r["speed_mps"], r["frenet"]): r for r in rows}
    for key, g in by.items():
        assert g["rms_m_mean"] == pytest.approx(row_by[key]["tracking.rms_m"], abs=1e-4)
    # ITE: the Frenet-off flight at the slowest speed is the baseline
    base = row_by[(0.5, "off")]["tracking.rms_m"]
    assert by[(0.5, "off")]["ite_pct"] == 0.0
    assert by[(1.0, "on")]["ite_pct"] == pytest.approx(100 * (row_by[(1.0, "on")]["tracking.rms_m"] - base) / base, abs=0.2)
    assert len(summary["frenet_comparison"]) == 2
    for name in ("fig11_incremental_error.png", "rms_vs_speed.png", "in_view_vs_speed.png", "error_vs_wind.png"):
        assert (out / name).stat().st_size > 10_000


def test_the_same_sweep_on_a_dask_local_cluster(local_sweep, tmp_path):
    distributed = pytest.importorskip("distributed")
    out_local, _ = local_sweep
    out = tmp_path / "dask"
    # threads in this process: the worker's tasks each start a quad-gcs run child
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        proc = _sweep(*GRID, "--out", out, "--no-progress", "--scheduler", cluster.scheduler_address)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Dask scheduler" in proc.stderr
    rows = read_results(str(out / "results.csv"))
    _check_rows(rows, out)
    local_ids = {r["flight_id"] for r in read_results(str(out_local / "results.csv"))}
    assert {r["flight_id"] for r in rows} == local_ids   # the same scenarios, flown elsewhere


def test_failed_flight_is_a_row_and_a_resumed_sweep_skips_done_flights(local_sweep):
    out, first = local_sweep
    assert first.returncode == 0
    before = {r["flight_id"]: r for r in read_results(str(out / "results.csv"))}
    mtimes = {fid: os.stat(os.path.join(r["run_dir"], "report.json")).st_mtime_ns for fid, r in before.items()}
    # 9 m/s is beyond the SITL's target speed range (5 m/s): those two flights fail for real
    grid = [a if a != "0.5,1.0" else "0.5,1.0,9" for a in GRID]
    proc = _sweep(*grid, "--out", out, "--no-progress", "--no-plots")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "skipped (done before) 4, flown 2 (ok 0, failed 2)" in proc.stderr + proc.stdout
    rows = read_results(str(out / "results.csv"))
    assert len(rows) == 6
    failed = [r for r in rows if r["speed_mps"] == 9.0]
    assert len(failed) == 2 and {r["frenet"] for r in failed} == {"on", "off"}
    for r in failed:
        assert r["status"] == "error"
        assert "SIM_TGT_SPEED" in r["error"] and "refused" in r["error"]
    for fid, r in before.items():
        now = next(x for x in rows if x["flight_id"] == fid)
        assert now == r   # the done flights were not flown again
        assert os.stat(os.path.join(r["run_dir"], "report.json")).st_mtime_ns == mtimes[fid]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["skipped_done"] == 4 and summary["counts"]["failed"] == 2
    g9 = [g for g in summary["groups"] if g["speed_mps"] == 9.0]
    assert all(g["failed"] == 1 and g["lost"] == 1 and g["rms_m_mean"] is None for g in g9)
    # the same sweep again: every flight has its row, nothing is flown; --retry-failed flies the 2
    again = _sweep(*grid, "--out", out, "--no-progress", "--no-plots")
    assert "skipped (done before) 6 of which failed 2" in again.stderr + again.stdout and "flown 0" in again.stderr
    assert again.returncode == 1   # the failed rows are still there
    retry = _sweep(*grid, "--out", out, "--no-progress", "--no-plots", "--retry-failed")
    assert "skipped (done before) 4, flown 2 (ok 0, failed 2)" in retry.stderr + retry.stdout
    assert len(read_results(str(out / "results.csv"))) == 6
