"""Trajectory sampling, waypoint files and the BRIEF's mission items."""
import math

import pytest

from groundstation import trajectory as tr


def _max_gap(points):
    return max(math.dist(points[i], points[(i + 1) % len(points)]) for i in range(len(points)))


@pytest.mark.parametrize("shape", tr.SHAPES)
def test_every_shape_is_closed_with_points_at_most_5cm_apart(shape):
    pts = tr.shape_path(shape)
    assert len(pts) > 10
    assert _max_gap(pts) <= tr.MAX_SPACING_M + 1e-12


def test_circle_radius_and_length():
    pts = tr.shape_path("circle", 1.5, center=(2.0, -1.0))
    radii = [math.hypot(n - 2.0, e + 1.0) for n, e in pts]
    assert max(radii) == pytest.approx(1.5) and min(radii) == pytest.approx(1.5)
    assert tr.path_length(pts) == pytest.approx(2 * math.pi * 1.5, rel=1e-3)


def test_circle_turns_clockwise_seen_from_above():
    pts = tr.shape_path("circle")
    (n0, e0), (n1, e1) = pts[0], pts[1]
    assert (n0, e0) == pytest.approx((1.0, 0.0))
    assert e1 > e0  # from north toward east: clockwise with north up, east right


def test_figure8_starts_at_the_crossing_and_has_two_lobes():
    r = 0.8
    pts = tr.shape_path("figure8", r)
    assert pts[0] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert tr.path_length(pts) == pytest.approx(2 * 2 * math.pi * r, rel=1e-3)
    norths = [n for n, _ in pts]
    assert max(norths) == pytest.approx(2 * r, abs=1e-3) and min(norths) == pytest.approx(-2 * r, abs=1e-3)
    # each lobe is a circle of radius r about (+-r, 0)
    for n, e in pts:
        d = min(math.hypot(n - r, e), math.hypot(n + r, e))
        assert d == pytest.approx(r, abs=1e-9)


def test_heading_rotates_the_main_axis():
    pts = tr.shape_path("figure8", 0.8, heading_deg=90.0)
    easts = [e for _, e in pts]
    norths = [n for n, _ in pts]
    assert max(easts) == pytest.approx(1.6, abs=1e-3)
    assert max(abs(n) for n in norths) == pytest.approx(0.8, abs=1e-3)


def test_square_side_and_line_out_and_back():
    sq = tr.shape_path("square", 2.0)
    assert tr.path_length(sq) == pytest.approx(8.0, rel=1e-9)
    assert max(abs(n) for n, _ in sq) == pytest.approx(1.0)
    line = tr.shape_path("line", 3.0, heading_deg=0.0)
    assert tr.path_length(line) == pytest.approx(6.0, rel=1e-9)
    assert line[0] == (0.0, 0.0)
    assert all(e == pytest.approx(0.0, abs=1e-12) for _, e in line)
    assert max(n for n, _ in line) == pytest.approx(1.5) and min(n for n, _ in line) == pytest.approx(-1.5)


@pytest.mark.parametrize("kwargs, text", [
    ({"shape": "hexagon"}, "unknown shape"),
    ({"shape": "circle", "size": -1.0}, "--size"),
    ({"shape": "circle", "size": math.nan}, "--size"),
    ({"shape": "circle", "center": (math.inf, 0.0)}, "--center"),
])
def test_bad_shape_arguments_are_clear_errors(kwargs, text):
    with pytest.raises(tr.TrajectoryError, match=text):
        tr.shape_path(**kwargs)


def test_mission_items_follow_the_brief():
    pts = [(0.0, 0.0), (0.03, 0.0), (0.03, 0.04)]
    items = tr.mission_items(pts, 1.25)
    assert len(items) == len(pts) + 2
    first, last = items[0], items[-1]
    assert (first.seq, first.command, first.param1, first.param2) == (0, tr.MAV_CMD_DO_CHANGE_SPEED, 1.0, 1.25)
    for i, it in enumerate(items[1:-1], start=1):
        assert it.seq == i and it.command == tr.MAV_CMD_NAV_WAYPOINT and it.frame == tr.MAV_FRAME_LOCAL_NED
        assert (it.x, it.y) == (round(pts[i - 1][0] * 1e4), round(pts[i - 1][1] * 1e4))
    assert (last.seq, last.command, last.param1, last.param2) == (len(pts) + 1, tr.MAV_CMD_DO_JUMP, 1.0, -1.0)


def test_mission_speed_must_be_non_negative_and_finite():
    with pytest.raises(tr.TrajectoryError, match="--speed"):
        tr.mission_items([(0, 0)], -0.1)
    with pytest.raises(tr.TrajectoryError, match="--speed"):
        tr.mission_items([(0, 0)], math.nan)


def test_csv_file_with_header_is_densified_and_closed(tmp_path):
    f = tmp_path / "path.csv"
    f.write_text("x_m,y_m\n0,0\n1,0\n1,1\n")
    pts = tr.load_waypoint_file(str(f))
    assert pts[0] == (0.0, 0.0)
    assert _max_gap(pts) <= tr.MAX_SPACING_M + 1e-12
    assert tr.path_length(pts) == pytest.approx(2.0 + math.sqrt(2.0), rel=1e-9)


def test_qgc_wpl_file_local_and_global(tmp_path):
    f = tmp_path / "m.waypoints"
    lat0, lon0 = tr.DEFAULT_ORIGIN
    dlat = math.degrees(1.0 / 6378137.0)  # 1 m north
    f.write_text("QGC WPL 110\n"
                 f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0}\t{lon0}\t0\t1\n"          # home: skipped
                 f"1\t0\t3\t16\t0\t0\t0\t0\t{lat0 + dlat}\t{lon0}\t1\t1\n"    # 1 m north
                 "2\t0\t3\t178\t1\t2\t-1\t0\t0\t0\t0\t1\n"                     # speed: ignored
                 "3\t0\t1\t16\t0\t0\t0\t0\t1.0\t1.0\t0\t1\n")                  # local 1,1
    pts = tr.load_waypoint_file(str(f))
    assert pts[0] == pytest.approx((1.0, 0.0), abs=1e-6)
    assert (1.0, 1.0) in [tuple(round(c, 6) for c in p) for p in pts]


@pytest.mark.parametrize("content, text", [
    ("x_m,y_m\n0,0\nabc,1\n", ":3:"),
    ("0,0\n", "at least 2"),
    ("QGC WPL 110\n1\t0\t1\t16\t0\n", ":2: expected 12"),
    ("QGC WPL 120\n", "unsupported version"),
    ("0,0\nnan,1\n", ":2:"),
])
def test_bad_waypoint_files_name_the_file_and_line(tmp_path, content, text):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    with pytest.raises(tr.TrajectoryError, match=text) as exc:
        tr.load_waypoint_file(str(f))
    assert str(f) in str(exc.value)


def test_missing_waypoint_file(tmp_path):
    with pytest.raises(tr.TrajectoryError, match="cannot read"):
        tr.load_waypoint_file(str(tmp_path / "none.csv"))
