"""Frenet-Serret frame (eqs. 9-12) on analytic curves, its fallbacks, and the references."""
from __future__ import annotations

import math

import pytest

from autopilot.estimation import ekf_model as m
from autopilot.estimation.frenet import (FilteredDifferentiator, FrenetReference, frenet_frame,
                                         tilt_for_acceleration)


def _close(a, b, tol=1e-9):
    return all(abs(x - y) < tol for x, y in zip(a, b))


def _circle(R, v, s, cw=True):
    """Horizontal circle about the origin, angle s; clockwise seen from above (NED: right turn)."""
    w = (v / R) * (1 if cw else -1)
    pos = (R * math.cos(s), R * math.sin(s), 0.0)
    vel = (-R * w * math.sin(s), R * w * math.cos(s), 0.0)
    acc = (-R * w * w * math.cos(s), -R * w * w * math.sin(s), 0.0)
    return pos, vel, acc


@pytest.mark.parametrize("cw", [True, False])
@pytest.mark.parametrize("s", [0.0, 0.7, 2.5, -1.9])
def test_horizontal_circle(cw, s):
    R, v = 0.9, 1.3
    pos, vel, acc = _circle(R, v, s, cw)
    f = frenet_frame(vel, acc)
    assert f.valid
    assert f.speed == pytest.approx(v)
    assert f.curvature == pytest.approx(1.0 / R)
    assert _close(f.tangent, tuple(c / v for c in vel))
    to_centre = tuple(-c / R for c in pos)
    assert _close(f.normal, to_centre)
    assert _close(f.binormal, (0.0, 0.0, 1.0 if cw else -1.0))
    assert _close(f.centripetal, tuple(v * v / R * c for c in to_centre))
    assert f.tangential_accel == pytest.approx(0.0, abs=1e-12)
    # eq. 12 of the level path frame: no roll or pitch, yaw along the tangent
    assert f.roll == pytest.approx(0.0, abs=1e-12) and f.pitch == pytest.approx(0.0, abs=1e-12)
    assert m.wrap_pi(f.yaw - math.atan2(vel[1], vel[0])) == pytest.approx(0.0, abs=1e-12)


def test_helix_triad_and_attitude_consistent():
    R, w, c = 1.0, 1.2, -0.4  # climbing helix (down decreasing), right-handed about -down
    s = 0.8
    vel = (-R * w * math.sin(s), R * w * math.cos(s), c)
    acc = (-R * w * w * math.cos(s), -R * w * w * math.sin(s), 0.0)
    f = frenet_frame(vel, acc)
    assert f.valid
    assert f.curvature == pytest.approx(R / (R * R + c * c / (w * w)) * 1.0, rel=1e-9)  # R/(R^2+h^2)
    # orthonormal, right-handed
    t, n, b = f.tangent, f.normal, f.binormal
    dot = lambda a, b_: sum(x * y for x, y in zip(a, b_))
    assert dot(t, n) == pytest.approx(0, abs=1e-12) and dot(t, b) == pytest.approx(0, abs=1e-12)
    cr = (t[1] * n[2] - t[2] * n[1], t[2] * n[0] - t[0] * n[2], t[0] * n[1] - t[1] * n[0])
    assert _close(cr, b)
    # normal points toward the helix axis (horizontal, toward the centre)
    assert _close(n, (-math.cos(s), -math.sin(s), 0.0))
    # eq. 12 angles rebuild R_i^r: R(roll, pitch, yaw)^T == R_i^r
    r_body = m.quat_to_dcm(m.quat_from_euler(f.roll, f.pitch, f.yaw))
    for i in range(3):
        for j in range(3):
            assert r_body[j][i] == pytest.approx(f.r_i_r[i][j], abs=1e-9)
    # the reference x axis is the tangent, z points down; climbing pitches the nose up
    assert _close(f.r_i_r[0], t)
    assert f.r_i_r[2][2] > 0.0
    assert f.pitch == pytest.approx(math.atan2(-c, R * w))


def test_sideslip_and_angle_of_attack_from_body_attitude():
    vel, acc = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    q = m.quat_from_euler(0.0, math.radians(10.0), math.radians(20.0))
    f = frenet_frame(vel, acc, body_q=q)
    vb = m.rotate_t(m.quat_to_dcm(q), *vel)
    assert f.beta == pytest.approx(math.asin(vb[1]))
    assert f.alpha == pytest.approx(math.atan2(vb[2], vb[0]))
    # the reference attitude is then the body attitude: R_c^r rotates the path frame into it
    assert f.yaw == pytest.approx(math.radians(20.0)) and f.pitch == pytest.approx(math.radians(10.0))


@pytest.mark.parametrize("vel,acc", [
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),      # hover
    ((0.05, 0.0, 0.0), (0.0, 3.0, 0.0)),     # too slow for a tangent
])
def test_degenerate_without_speed_returns_none(vel, acc):
    assert frenet_frame(vel, acc, v_min=0.1) is None


@pytest.mark.parametrize("acc", [(0.0, 0.0, 0.0), (2.0, 2.0, 0.0), (-1.0, -1.0, 0.0)])
def test_straight_line_and_parallel_acceleration_fall_back(acc):
    vel = (1.0, 1.0, 0.0)
    f = frenet_frame(vel, acc)
    assert f is not None and not f.valid
    assert f.normal is None and f.binormal is None and f.curvature == 0.0
    assert f.yaw == pytest.approx(math.pi / 4) and f.roll == 0.0
    vals = (*f.tangent, f.speed, f.yaw, f.pitch, f.tangential_accel, *f.centripetal)
    assert all(math.isfinite(x) for x in vals)
    assert f.tangential_accel == pytest.approx((acc[0] + acc[1]) / math.sqrt(2))


def test_non_finite_input_is_an_error():
    with pytest.raises(ValueError, match="frenet_frame"):
        frenet_frame((float("nan"), 0.0, 0.0), (0.0, 0.0, 0.0))


def test_tilt_for_acceleration_matches_thrust_direction():
    g = 9.80665
    for yaw in (0.0, 1.0, -2.5):
        roll, pitch = tilt_for_acceleration(1.2, -0.7, 0.0, yaw, g, math.radians(30))
        r = m.quat_to_dcm(m.quat_from_euler(roll, pitch, yaw))
        zb = (r[0][2], r[1][2], r[2][2])
        thrust = g / zb[2]  # the vertical component holds the height
        a = (-thrust * zb[0], -thrust * zb[1], g - thrust * zb[2])
        assert _close(a, (1.2, -0.7, 0.0), 1e-9)
    roll, pitch = tilt_for_acceleration(30.0, 0.0, 0.0, 0.0, g, math.radians(30))
    assert pitch == pytest.approx(-math.radians(30))


def test_differentiator_recovers_a_ramp_and_restarts():
    d = FilteredDifferentiator(cutoff_hz=5.0)
    for k in range(300):
        t = k * 0.01
        an, ae = d.update(t, 0.5 * t, -2.0 * t)
    assert an == pytest.approx(0.5, rel=1e-6) and ae == pytest.approx(-2.0, rel=1e-6)
    assert d.update(t - 1.0, 0.0, 0.0) == (0.0, 0.0)  # time going back restarts


def test_reference_on_a_turning_target():
    R, v = 0.9, 1.5
    ref = FrenetReference(cutoff_hz=3.0)
    out = None
    for k in range(400):  # 4 s at 100 Hz
        s = k * 0.01 * v / R
        _, vel, acc = _circle(R, v, s, cw=True)
        out = ref.update(k * 0.01, vel[:2])
    assert out.valid
    assert m.wrap_pi(out.yaw - math.atan2(vel[1], vel[0])) == pytest.approx(0.0, abs=0.03)
    assert out.curvature == pytest.approx(1.0 / R, rel=0.05)
    # a right turn at this speed: roll right by atan(v^2 / (R g)), no pitch
    assert out.roll == pytest.approx(math.atan(v * v / (R * 9.80665)), abs=0.01)
    # the low-pass lags the rotating acceleration by about w tau (0.09 rad here), which shows
    # up as a small nose-down pitch: the earlier centripetal vector leans forward by w tau
    w_tau = (v / R) / (2 * math.pi * 3.0)
    assert out.pitch == pytest.approx(-math.atan(v * v / R * math.sin(w_tau) / 9.80665), abs=0.006)


def test_reference_holds_yaw_when_target_stops():
    ref = FrenetReference()
    for k in range(50):
        out = ref.update(k * 0.01, (0.0, 1.0))
    assert out.valid and out.yaw == pytest.approx(math.pi / 2)
    out = ref.update(0.51, (0.0, 0.0))
    assert not out.valid and out.yaw == pytest.approx(math.pi / 2)
    assert out.roll == 0.0 and out.pitch == 0.0


def test_differentiator_cutoff_sets_the_lag_and_can_change_in_flight():
    # a velocity that turns at w: the filtered acceleration lags the true one by atan(w tau)
    w, dt = 2.5, 0.004
    lags = {}
    for fc in (2.0, 6.0):
        d = FilteredDifferentiator(cutoff_hz=fc)
        for k in range(1000):
            t = k * dt
            an, ae = d.update(t, math.cos(w * t), math.sin(w * t))
        true = math.atan2(math.cos(w * t), -math.sin(w * t))
        lags[fc] = m.wrap_pi(true - math.atan2(ae, an))
    for fc, lag in lags.items():
        assert lag == pytest.approx(math.atan(w / (2 * math.pi * fc)), abs=0.02)
    assert lags[6.0] < lags[2.0] / 2.5
    d = FilteredDifferentiator(cutoff_hz=2.0)
    d.update(0.0, 1.0, 0.0)
    d.update(0.01, 1.1, 0.0)
    before = d.value
    d.set_cutoff(6.0)                       # the parameter changed: the state is kept
    assert d.value == before and d.cutoff_hz == 6.0
    assert d.tau == pytest.approx(1.0 / (2 * math.pi * 6.0))
    with pytest.raises(ValueError):
        d.set_cutoff(0.0)
    with pytest.raises(ValueError):
        d.set_cutoff(float("nan"))
