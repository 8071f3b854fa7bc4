import math

import pytest

from sitl.target import GroundTarget, polyline_loop_length

SQUARE = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)]  # north, east: 8 m loop


def _run(t: GroundTarget, seconds: float, dt: float = 0.004):
    """Step and collect positions; returns the list of (n, e, heading) after each step."""
    out = []
    for _ in range(int(round(seconds / dt))):
        t.step(dt)
        out.append((t.north, t.east, t.heading))
    return out


def test_loop_length_closes_the_polyline():
    assert polyline_loop_length(SQUARE) == pytest.approx(8.0)
    assert polyline_loop_length([(0, 0), (3, 4)]) == pytest.approx(10.0)  # out and back
    assert polyline_loop_length([(1, 1)]) == 0.0


def test_arc_length_per_second_equals_speed_on_a_circle():
    r, n = 1.0, 126
    circle = [(r * math.cos(2 * math.pi * k / n), r * math.sin(2 * math.pi * k / n)) for k in range(n)]
    t = GroundTarget(*circle[0], speed=0.8)
    t.set_path(circle)
    pts = _run(t, 5.0)
    travelled = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:]))
    travelled += math.hypot(pts[0][0] - circle[0][0], pts[0][1] - circle[0][1])
    # chords cut corners by at most a hair; the path length is the polyline's
    assert travelled == pytest.approx(0.8 * 5.0, rel=2e-3)
    assert all(abs(math.hypot(n_, e_) - r) < 1e-3 for n_, e_, _ in pts)


def test_loops_back_to_the_first_waypoint_and_keeps_going():
    t = GroundTarget(0.0, 0.0, speed=1.0)
    t.set_path(SQUARE)
    _run(t, 8.0)          # one full loop of 8 m
    assert (t.north, t.east) == pytest.approx((0.0, 0.0), abs=1e-9)
    _run(t, 3.0)          # 2 m north, then 1 m east
    assert (t.north, t.east) == pytest.approx((2.0, 1.0), abs=1e-9)


def test_corners_are_followed_not_cut():
    t = GroundTarget(0.0, 0.0, speed=1.0)
    t.set_path(SQUARE)
    pts = _run(t, 8.0, dt=0.01)
    # every point lies on an edge of the square
    for n, e, _ in pts:
        on_edge = min(abs(n), abs(n - 2.0), abs(e), abs(e - 2.0))
        assert on_edge < 1e-9 and -1e-9 <= n <= 2 + 1e-9 and -1e-9 <= e <= 2 + 1e-9


def test_a_large_step_crosses_several_corners_exactly():
    t = GroundTarget(0.0, 0.0, speed=1.0)
    t.set_path(SQUARE)
    t.step(5.0)            # 2 north, 2 east, 1 south
    assert (t.north, t.east) == pytest.approx((1.0, 2.0))
    assert t.heading == pytest.approx(math.pi)          # heading south
    t.step(8.0 * 3 + 0.5)  # whole loops drop out
    assert (t.north, t.east) == pytest.approx((0.5, 2.0))


def test_heading_is_the_direction_of_travel():
    t = GroundTarget(0.0, 0.0, speed=1.0)
    t.set_path(SQUARE)
    expected = [(0.5, 0.0), (2.5, math.pi / 2), (4.5, math.pi), (6.5, -math.pi / 2)]
    elapsed = 0.0
    for when, heading in expected:
        _run(t, when - elapsed, dt=0.01)   # small steps: the velocity of the last one is along an edge
        elapsed = when
        assert math.atan2(math.sin(t.heading - heading), math.cos(t.heading - heading)) == pytest.approx(0.0, abs=1e-9)
        vn, ve = t.velocity
        assert math.hypot(vn, ve) == pytest.approx(1.0)
        assert math.atan2(ve, vn) == pytest.approx(math.atan2(math.sin(t.heading), math.cos(t.heading)), abs=1e-9)


def test_speed_zero_holds_still_and_keeps_heading():
    t = GroundTarget(1.0, 2.0, heading=0.3, speed=0.0)
    t.set_path(SQUARE)
    _run(t, 2.0)
    assert (t.north, t.east, t.heading) == (1.0, 2.0, 0.3)
    assert t.velocity == (0.0, 0.0)


def test_new_path_goes_straight_from_where_it_is_to_waypoint_1():
    t = GroundTarget(0.0, 0.0, speed=1.0)
    t.set_path(SQUARE)
    t.step(1.0)                                   # (1, 0), heading north
    t.set_path([(1.0, 3.0), (4.0, 3.0)])          # waypoint 1 is 3 m east
    t.step(1.5)
    assert (t.north, t.east) == pytest.approx((1.0, 1.5))
    assert t.heading == pytest.approx(math.pi / 2)
    t.step(1.5 + 3.0 + 1.0)                       # reach wp1, go to wp2, then back toward wp1
    assert (t.north, t.east) == pytest.approx((3.0, 3.0))
    assert t.heading == pytest.approx(math.pi)


def test_single_waypoint_goes_there_and_stays():
    t = GroundTarget(0.0, 0.0, speed=2.0)
    t.set_path([(3.0, 4.0)])
    _run(t, 10.0)
    assert (t.north, t.east) == pytest.approx((3.0, 4.0))


def test_clear_path_stops_the_target():
    t = GroundTarget(0.0, 0.0, speed=1.0)
    t.set_path(SQUARE)
    t.step(0.5)
    t.clear_path()
    t.step(1.0)
    assert (t.north, t.east) == pytest.approx((0.5, 0.0))


@pytest.mark.parametrize("bad", [float("nan"), -1.0, float("inf")])
def test_bad_speed_is_a_clear_error(bad):
    t = GroundTarget()
    with pytest.raises(ValueError, match="speed"):
        t.set_speed(bad)


def test_bad_waypoint_is_a_clear_error():
    t = GroundTarget()
    with pytest.raises(ValueError, match="waypoint 2"):
        t.set_path([(0.0, 0.0), (float("nan"), 1.0)])
    with pytest.raises(ValueError, match="waypoint 1"):
        t.set_path([(0.0,)])
