"""The sweep's pure parts: the plan and flight identity, results.csv round trip, the
statistics (groups, incremental tracking error, Frenet comparison, quality targets) and
argument errors. No processes are started."""
from __future__ import annotations

import math

import pytest

from groundstation import cli, sweep
from groundstation.sweep import Scenario


def _row(traj="figure8", v=1.0, w=0.55, frenet="on", seed=1, rms=0.05, view=100.0, loss=0, status="ok", gust=0.0,
         track_s=40.2):
    s = Scenario(traj, v, w, frenet, seed, gust_mps=gust)   # duration 40 s
    row = {"flight_id": s.flight_id, **s.columns(), "status": status, "error": "" if status == "ok" else "boom"}
    if status == "ok" or track_s is not None:
        row.update({"tracking.rms_m": rms, "tracking.max_m": rms * 3, "tracking.in_view_pct": view,
                    "tracking.loss_events": loss, "altitude.rms_err_m": 0.01, "timing.rtf": 7.0,
                    "timing.track_s": track_s})
    return row


def test_plan_is_every_combination_in_a_stable_order():
    p = sweep.plan(["circle", "figure8"], [0.5, 1.0], [0.0, 0.55], ["on", "off"], [1, 2, 3])
    assert len(p) == 2 * 2 * 2 * 2 * 3
    assert p[0] == Scenario("circle", 0.5, 0.0, "on", 1)
    assert p[1].seed == 2 and p[3].frenet == "off"
    assert len({s.flight_id for s in p}) == len(p)


def test_flight_id_is_readable_and_changes_with_any_field():
    s = Scenario("figure8", 1.0, 0.55, "on", 2)
    assert s.flight_id.startswith("figure8-v1-w0.55-d45-on-s2-")
    assert Scenario("figure8", 1.0, 0.55, "on", 2).flight_id == s.flight_id
    assert Scenario("figure8", 1.0, 0.55, "on", 2, duration_s=10).flight_id != s.flight_id
    assert Scenario("figure8", 1.0, 0.55, "on", 2, params=(("MPC_XY_P", 2.0),)).flight_id != s.flight_id
    assert Scenario.from_fields(s.fields()) == s


def test_wind_blows_toward_its_direction_and_paths_start_at_the_origin():
    assert Scenario("circle", 1, 1.0, "on", 1, wind_dir_deg=90).wind_ne == (0.0, 1.0)
    n, e = Scenario("circle", 1, 0.55, "on", 1).wind_ne
    assert n == pytest.approx(0.55 / math.sqrt(2)) and e == pytest.approx(n)
    # a circle of radius 1 starts 1 m in front of its centre: centred at (-1, 0) it starts at the origin
    assert Scenario("circle", 1, 0, "on", 1).center_ne == (-1.0, 0.0)
    assert Scenario("figure8", 1, 0, "on", 1).center_ne == (0.0, 0.0)
    argv = Scenario("circle", 2.0, 0.55, "off", 3, params=(("MPC_XY_P", 2.5),)).run_argv("/tmp/x")
    assert argv[:2] == ["--json", "run"]
    assert "--center=-1.0,0.0" in argv and "--frenet" in argv and argv[argv.index("--frenet") + 1] == "off"
    params = [argv[i + 1] for i, a in enumerate(argv) if a == "--param"]
    assert params == ["FS_IMU_TMO=5.0", "MPC_XY_P=2.5"]   # the harness's, then the scenario's
    assert cli.build_parser().parse_args(argv[1:]).center == (-1.0, 0.0)   # quad-gcs run accepts them all


def test_results_csv_round_trip_keeps_types_and_unions_columns(tmp_path):
    rows = [_row(rms=0.0512), _row(v=2.0, status="error", track_s=None)]
    rows[1]["error"] = 'refused, "quoted"\nsecond line'
    path = tmp_path / "results.csv"
    sweep.write_results(str(path), rows)
    back = sweep.read_results(str(path))
    assert back[0]["tracking.rms_m"] == 0.0512 and back[0]["tracking.loss_events"] == 0
    assert back[0]["seed"] == 1 and back[0]["speed_mps"] == 1.0 and back[0]["params"] == ""
    assert back[1]["tracking.rms_m"] is None and back[1]["error"] == rows[1]["error"]
    header = path.read_text().splitlines()[0].split(",")
    assert header[0] == "flight_id" and header.index("status") < header.index("tracking.rms_m")
    assert not list(tmp_path.glob(".*tmp"))   # atomic write leaves no temporary file
    assert sweep.read_results(str(tmp_path / "none.csv")) == []


def test_flatten_drops_lists_and_dots_nested_keys():
    assert sweep.flatten({"tracking": {"rms_m": 1.0, "x": {"y": 2}}, "phases": [1], "status": "ok"}) == \
        {"tracking.rms_m": 1.0, "tracking.x.y": 2, "status": "ok"}


def test_groups_average_over_seeds_and_leave_failures_out():
    rows = [_row(seed=1, rms=0.04), _row(seed=2, rms=0.06),
            _row(seed=3, status="error", rms=1.5, track_s=4.0)]     # lost the target after 4 s of TRACK
    (g,) = sweep.aggregate(rows)
    assert g["flights"] == 3 and g["failed"] == 1 and g["lost"] == 1 and g["errors"] == ["boom"]
    assert g["rms_m_mean"] == pytest.approx(0.05) and g["rms_m_std"] == pytest.approx(math.sqrt(2e-4), abs=1e-4)
    assert g["rms_m_worst"] == 0.06 and g["in_view_pct_worst"] == 100.0


def test_track_complete_needs_track_ended_by_land_after_the_duration():
    scn = Scenario("figure8", 1.0, 0.3, "on", 1, duration_s=8.0)
    phases = lambda *modes: [{"mode": m, "t_s": float(i)} for i, m in enumerate(modes)]
    ok = {"status": "ok", "phases": phases("STANDBY", "TAKEOFF", "HOLD", "TRACK", "LAND", "STANDBY"),
          "timing": {"track_s": 8.1}, "tracking": {"rms_m": 0.03}}
    assert sweep.row_from_report(scn, ok, "/x")["track_complete"] == 1
    ramp_refused = dict(ok, status="error", phases=phases("HOLD", "TRACK"), timing={"track_s": 9.0})
    assert sweep.row_from_report(scn, ramp_refused, "/x")["track_complete"] == 0
    lost = dict(ok, status="error", phases=phases("TRACK", "HOLD", "LAND", "STANDBY"), timing={"track_s": 3.0})
    assert not sweep.tracked(sweep.row_from_report(scn, lost, "/x"))
    landing_timeout = dict(ok, status="error")
    assert sweep.tracked(sweep.row_from_report(scn, landing_timeout, "/x"))


def test_a_failure_after_the_track_phase_keeps_its_tracking_figures():
    rows = [_row(seed=1, rms=0.04), _row(seed=2, rms=0.06, status="error")]   # e.g. a landing timeout
    (g,) = sweep.aggregate(rows)
    assert g["failed"] == 1 and g["lost"] == 0 and g["rms_m_mean"] == pytest.approx(0.05)
    assert not sweep.tracked(_row(status="error", track_s=None))


def test_incremental_error_is_relative_to_frenet_off_at_the_slowest_speed():
    rows = [_row(v=0.5, frenet="off", rms=0.04), _row(v=0.5, frenet="on", rms=0.03),
            _row(v=1.0, frenet="off", rms=0.10), _row(v=1.0, frenet="on", rms=0.05),
            _row(v=0.0, frenet="on", rms=0.01),                      # hover: no ITE
            _row(v=1.0, w=0.0, frenet="off", rms=0.08)]              # another wind: its own baseline
    g = {(x["speed_mps"], x["frenet"], x["wind_mps"]): x for x in sweep.aggregate(rows)}
    assert g[(0.5, "off", 0.55)]["ite_pct"] == 0.0
    assert g[(0.5, "on", 0.55)]["ite_pct"] == pytest.approx(-25.0)
    assert g[(1.0, "off", 0.55)]["ite_pct"] == pytest.approx(150.0)
    assert g[(1.0, "on", 0.55)]["ite_pct"] == pytest.approx(25.0)
    assert g[(0.0, "on", 0.55)]["ite_pct"] is None
    assert g[(1.0, "off", 0.0)]["ite_pct"] == 0.0


def test_frenet_comparison_and_the_papers_claim():
    rows = [_row(v=0.5, frenet="off", rms=0.04), _row(v=0.5, frenet="on", rms=0.03),
            _row(v=1.0, frenet="off", rms=0.10), _row(v=1.0, frenet="on", rms=0.12)]
    comp = sweep.frenet_comparison(sweep.aggregate(rows))
    assert [(c["speed_mps"], c["frenet_better"]) for c in comp] == [(0.5, True), (1.0, False)]
    assert [c["verdict"] for c in comp] == ["better", "worse"]
    assert comp[0]["rms_change_pct"] == pytest.approx(-25.0)
    (claim,) = sweep.paper_claim(comp)
    assert claim["holds"] == "no" and [s["speed_mps"] for s in claim["speeds"]] == [0.5, 1.0]


def test_frenet_verdict_needs_a_difference_beyond_the_seed_noise():
    # 0.5 m/s: 3 % apart (no clear difference); 1 m/s: means 0.05 / 0.10 with a large spread
    rows = [_row(v=0.5, frenet="off", rms=0.040, seed=1), _row(v=0.5, frenet="on", rms=0.0388, seed=1),
            _row(v=1.0, frenet="off", rms=0.02, seed=1), _row(v=1.0, frenet="off", rms=0.18, seed=2),
            _row(v=1.0, frenet="on", rms=0.05, seed=1), _row(v=1.0, frenet="on", rms=0.05, seed=2),
            _row(v=0.75, frenet="off", rms=0.06), _row(v=0.75, frenet="on", rms=0.03)]
    comp = {c["speed_mps"]: c for c in sweep.frenet_comparison(sweep.aggregate(rows))}
    assert comp[0.5]["verdict"] == "no clear difference"
    assert comp[1.0]["verdict"] == "no clear difference"    # 2 standard errors = 0.08 m > 0.05 m
    assert comp[0.75]["verdict"] == "better"
    (claim,) = sweep.paper_claim(list(comp.values()))
    assert claim["holds"] == "partly"


def test_quality_targets_compare_the_worst_flight_and_fail_on_a_failed_one():
    rows = [_row(seed=1, rms=0.05), _row(seed=2, rms=0.09)]
    (t,) = [x for x in sweep.check_targets(rows) if x["target"] == "paper conditions"]
    assert t["passed"] and t["rms_m_worst"] == 0.09 and t["flights"] == 2
    rows.append(_row(seed=3, rms=0.05, view=99.5))
    (t,) = sweep.check_targets(rows)
    assert not t["passed"] and t["in_view_pct_worst"] == 99.5
    (t,) = sweep.check_targets([_row(seed=1, rms=0.05), _row(seed=2, status="error", track_s=None)])
    assert not t["passed"] and t["failed"] == 1 and t["lost"] == 1
    hover = sweep.check_targets([_row(traj="circle", v=0.0, w=1.0, gust=0.3, rms=0.02, frenet="off")])
    assert [(x["target"], x["passed"]) for x in hover] == [("hover in gusty wind", True)]
    assert sweep.check_targets([_row(v=1.5)]) == []


@pytest.mark.parametrize("argv, text", [
    (["--trajectories", "spiral"], "unknown shape"),
    (["--frenet", "maybe"], "--frenet"),
    (["--speeds", "1,x"], "--speeds"),
    (["--wind", "-1"], "--wind"),
    (["--seeds", "0"], "--seeds"),
    (["--speeds", "1,1"], "same flight twice"),
])
def test_bad_sweep_arguments_are_clear_errors(argv, text, tmp_path, capsys):
    code = cli.main(["sweep", "--out", str(tmp_path / "s"), "--no-progress", *argv])
    assert code == 1
    assert text in capsys.readouterr().err


def test_sweep_without_out_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["sweep"])
    assert exc.value.code == 2


def test_results_tables_and_plots_from_rows(tmp_path):
    from groundstation import sweep_plots
    rows = [_row(v=v, frenet=f, rms=r, seed=s) for v, f, r in ((0.5, "off", 0.04), (0.5, "on", 0.03),
                                                               (1.0, "off", 0.10), (1.0, "on", 0.05))
            for s in (1, 2)]
    rows.append(_row(v=2.0, frenet="on", status="error", rms=1.2, track_s=5.0))
    summary = sweep.summarize(rows, {}, {})
    text = sweep_plots.results_tables(summary)
    assert "| 1 | off | 0.100 (100.0 %) |" in text
    assert "lost 1/1" in text
    assert "| figure8 | 1 | 0.050 / 0.100, -50 % |" in text
    assert "| figure8 | 0.55 | 0.5 m/s: -25 % (better), 1 m/s: -50 % (better) | holds |" in text
    files = sweep_plots.make_sweep_plots(str(tmp_path), rows, summary["groups"])
    assert [p.rsplit("/", 1)[1] for p in files] == ["fig11_incremental_error.png", "rms_vs_speed.png",
                                                    "in_view_vs_speed.png", "error_vs_wind.png"]
    assert all((tmp_path / p.rsplit("/", 1)[1]).stat().st_size > 10_000 for p in files)
