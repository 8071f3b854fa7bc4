"""report.json figures from tlogs of a synthetic run with known errors."""
import math

import numpy as np
import pytest

from groundstation import metrics
from groundstation.runner import load_run

from .synthetic import write_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    write_run(str(d))
    return load_run(str(d))


def test_mode_timeline_uses_the_acks_for_exact_boundaries(run):
    track = metrics.phase_intervals(run.modes, "TRACK", t_end=10.0)
    assert track == [(pytest.approx(2.0, abs=0.021), pytest.approx(8.0, abs=0.021))]


def test_report_figures_match_the_constructed_errors(run):
    rep = metrics.compute_report(run, altitude_sp=1.0)
    tr = rep["tracking"]
    assert tr["rms_m"] == pytest.approx(0.1, abs=1e-4)
    assert tr["max_m"] == pytest.approx(0.1, abs=1e-4)
    # frames every 34 ms in [2, 8); the 0.7 s gap holds about 21 of them
    frames_in = tr["frames"]
    assert 170 <= frames_in <= 178
    missing = frames_in - tr["frames_detected"]
    assert 19 <= missing <= 22
    assert tr["in_view_pct"] == pytest.approx(100.0 * tr["frames_detected"] / frames_in, abs=0.01)
    assert tr["loss_events"] == 1
    assert rep["altitude"]["rms_err_m"] == pytest.approx(0.05, abs=1e-4)
    est = rep["estimation"]
    assert est["attitude_rms_deg"] == pytest.approx(2.0, abs=1e-3)
    assert est["height_rms_m"] == pytest.approx(0.05, abs=1e-4)
    assert est["rel_pos_rms_m"] == pytest.approx(0.05, abs=1e-4)
    tim = rep["timing"]
    assert tim["sim_s"] == pytest.approx(10.0, abs=0.03)
    assert tim["rtf"] == pytest.approx(10.0, rel=0.01)
    assert tim["track_s"] == pytest.approx(6.0, abs=0.05)


def test_params_are_taken_from_param_values(run):
    assert run.params[1]["CAM_WIDTH"] == 320.0


def test_phase_boundaries_come_from_the_acks_not_the_1hz_heartbeat(tmp_path):
    # heartbeats at x.5 s; the ACKs of DO_FOLLOW and NAV_LAND at 2.2 and 7.7 s
    write_run(str(tmp_path), t_track=(2.2, 7.7), heartbeat_phase_ms=500)
    run = load_run(str(tmp_path))
    assert metrics.phase_intervals(run.modes, "TRACK", 10.0) == [(pytest.approx(2.2, abs=0.021),
                                                                 pytest.approx(7.7, abs=0.021))]
    timeline = metrics.mode_timeline(run.modes)
    assert [m for _, m in timeline] == ["STANDBY", "TRACK", "LAND"]


def test_short_gaps_are_not_loss_events(tmp_path):
    write_run(str(tmp_path), gap=(4.0, 4.3))
    rep = metrics.compute_report(load_run(str(tmp_path)), 1.0)
    assert rep["tracking"]["loss_events"] == 0
    assert rep["tracking"]["in_view_pct"] < 100.0


def test_loss_event_at_the_end_of_the_phase_counts():
    ft = np.arange(0.0, 2.0, 0.1)
    det = ft < 1.2
    assert metrics.loss_events(ft, det, [(0.0, 2.0)]) == 1
    assert metrics.loss_events(ft, np.ones_like(det), [(0.0, 2.0)]) == 0
    assert metrics.loss_events(ft, np.zeros_like(det), [(0.0, 2.0)]) == 1


def test_tracking_error_interpolates_the_target():
    truth = np.array([[0.0, 0.0, 0.0, -1.0], [0.5, 0.5, 0.0, -1.0], [1.0, 1.0, 0.0, -1.0]])
    target = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.4, 0.0]])  # east offset grows to 0.4
    t, err = metrics.tracking_error(truth, target, [(0.0, 2.0)])
    assert err == pytest.approx([0.0, 0.2, 0.4])


def test_quaternion_angle_and_euler():
    q1 = metrics.euler_to_quat(0.0, 0.0, 0.0)
    q2 = metrics.euler_to_quat(0.0, math.radians(10), 0.0)
    assert math.degrees(metrics.quat_angle(q1, q2)) == pytest.approx(10.0)
    q3 = [-c for c in q2]  # same rotation
    assert metrics.quat_angle(q2, q3) == pytest.approx(0.0, abs=1e-6)


def test_unknown_custom_mode_is_named():
    assert metrics._mode(12345) == "UNKNOWN(12345)"


def test_empty_run_gives_none_not_a_crash():
    rep = metrics.compute_report(metrics.RunData(), 1.0)
    assert rep["tracking"]["rms_m"] is None and rep["tracking"]["in_view_pct"] is None
    assert rep["timing"]["rtf"] is None


def test_track_rtf_counts_the_tracking_phase_alone():
    # wall time runs 1 s a simulated second for the first 10 s (the set-up), then 0.05 s a
    # simulated second (20x) in TRACK from 10 to 30 s, then 1 s again
    sim = np.arange(0.0, 40.001, 0.1)
    wall = np.where(sim <= 10.0, sim, np.where(sim <= 30.0, 10.0 + 0.05 * (sim - 10.0), 11.0 + (sim - 30.0)))
    ws = np.column_stack([wall + 1.7e9, sim])
    assert metrics.track_rtf(ws, [(10.0, 30.0)]) == pytest.approx(20.0, rel=1e-6)
    # two intervals: the sums, not the mean of the factors
    assert metrics.track_rtf(ws, [(10.0, 20.0), (30.0, 35.0)]) == pytest.approx(15.0 / (0.5 + 5.0), rel=1e-6)
    # an interval beyond the stream is cut to it; nothing left: None
    assert metrics.track_rtf(ws, [(25.0, 99.0)]) == pytest.approx(15.0 / (0.25 + 10.0), rel=1e-6)
    assert metrics.track_rtf(ws, [(50.0, 60.0)]) is None and metrics.track_rtf(ws, []) is None
    # a simulator restarted in the run: the last clock counts
    restarted = np.vstack([np.column_stack([np.arange(0.0, 5.0, 0.1) + 1.7e9 - 100.0, np.arange(0.0, 5.0, 0.1)]), ws])
    assert metrics.track_rtf(restarted, [(10.0, 30.0)]) == pytest.approx(20.0, rel=1e-6)


def test_report_has_the_tracking_rtf(run):
    timing = metrics.compute_report(run, 1.0)["timing"]
    track = metrics.phase_intervals(run.modes, "TRACK", float(run.truth_pos[-1, 0]))
    assert track and timing["track_rtf"] == round(metrics.track_rtf(run.wall_sim, track), 2) > 0


def test_summary_table_shows_both_real_time_factors():
    from groundstation.runner import summary_table

    text = summary_table({"timing": {"rtf": 20.25, "track_rtf": 18.5, "sim_s": 81.0, "wall_s": 4.0}})
    rows = dict(line.split("  ", 1) for line in text.splitlines())
    assert rows["real-time factor"].strip() == "20.250x"
    assert rows["real-time factor in TRACK"].strip() == "18.500x"
    assert "n/a" in summary_table({"timing": {"rtf": 20.25}}).splitlines()[-1]
