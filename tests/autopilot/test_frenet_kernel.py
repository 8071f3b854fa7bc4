"""autopilot.estimation.frenet_kernel.reference_step against frenet.FrenetReference.update (the
Python form, the reference): the same references, value for value, over random, hovering,
straight, curving, repeated, gapped, NaN and reset sequences; the same error on a non-finite
acceleration; and a Navigator with the compiled step gives the same setpoints as one without."""
import math
import random

import pytest

from autopilot.commander import Mode
from autopilot.estimation import frenet_kernel as fk
from autopilot.estimation.frenet import FrenetReference
from autopilot.navigator import Navigator

KERNELS = fk._compile()
pytestmark = pytest.mark.skipif(KERNELS is None, reason="numba not installed (or QUADTRACK_NO_NUMBA)")


def _kernel_update(S, C, t, tv):
    import numpy as np

    out = np.zeros(fk.N_OUT)
    KERNELS["reference_step"](S, C, t, float(tv[0]), float(tv[1]), out)
    return out.tolist()


def _tilt_limited(ref, tilt_max, gravity=9.80665):
    """tilt_for_acceleration scaled the reference's acceleration to the tilt limit (by math.hypot)."""
    cy, sy = math.cos(ref.yaw), math.sin(ref.yaw)
    an, ae = ref.accel_ne
    return math.hypot(cy * an + sy * ae, -sy * an + cy * ae) > gravity * math.tan(tilt_max)


def _same(ref, o, tilt_max):
    """The kernel's OUT list against an AttitudeReference: every value bit for bit (repr), except
    where math.hypot (CPython's own against the C library's) is read: roll and pitch of a
    reference at the tilt limit, an invalid reference's speed (to an ulp or two). Returns
    whether it was bit for bit."""
    assert (o[0] == 1.0) == ref.valid
    got = (o[1], o[4], o[5], o[6])
    want = (ref.yaw, ref.accel_ne[0], ref.accel_ne[1], ref.curvature)
    assert repr(got) == repr(want)
    if ref.valid and _tilt_limited(ref, tilt_max):
        assert (o[2], o[3]) == (pytest.approx(ref.roll, rel=1e-14), pytest.approx(ref.pitch, rel=1e-14))
        return False
    assert repr((o[2], o[3])) == repr((ref.roll, ref.pitch))
    if ref.valid:
        assert repr(o[7]) == repr(ref.speed)
    else:
        assert o[7] == pytest.approx(ref.speed, rel=1e-15, abs=0.0)
    return True


def _sequence(rng, n):
    t = 0.0
    phase = rng.uniform(0, 6.3)
    for k in range(n):
        r = rng.random()
        if r < 0.02:
            t += rng.choice((0.0, -0.004, 0.6, 2.0))        # repeated, backwards, gaps
        else:
            t += 0.004
        kind = (k // 300) % 5
        if kind == 0:      # a figure-8 / circle at 1 m/s
            v = (math.cos(phase + t), math.sin(2 * (phase + t)))
        elif kind == 1:    # straight line
            v = (0.8, -0.3)
        elif kind == 2:    # hover with noise around v_min
            v = (rng.gauss(0, 0.2), rng.gauss(0, 0.2))
        elif kind == 3:    # random jumps (saturating the tilt)
            v = (rng.uniform(-5, 5), rng.uniform(-5, 5))
        else:
            v = (rng.choice((math.nan, 0.5, -0.0, 0.0, math.inf)), rng.uniform(-1, 1))
        yield t, v, rng.random() < 0.003


def test_reference_step_is_frenet_reference_update():
    rng = random.Random(21)
    for v_min, tilt in ((0.3, math.radians(30.0)), (0.05, math.radians(10.0))):
        ref = FrenetReference(v_min=v_min, cutoff_hz=2.0, tilt_max=tilt)
        S, C = fk.new_state(0.0), fk.constants(ref)
        counts = {"valid": 0, "invalid": 0, "limited": 0}
        for t, v, reset in _sequence(rng, 6000):
            if reset:
                yaw = rng.uniform(-3, 3)
                ref.reset(yaw)
                S[:] = fk.new_state(yaw)
            r = ref.update(t, v)
            exact = _same(r, _kernel_update(S, C, t, v), tilt)
            counts["valid" if r.valid else "invalid"] += 1
            counts["limited"] += not exact
            assert repr(float(S[fk.S_YAW])) == repr(float(ref._yaw))
        assert counts["valid"] - counts["limited"] > 1500 and counts["invalid"] > 500 and counts["limited"] > 0


def test_a_non_finite_acceleration_is_reported_as_frenet_frame_raises_it():
    ref = FrenetReference(v_min=0.1)
    S, C = fk.new_state(), fk.constants(ref)
    ref.update(0.0, (1e308, 0.0))
    _kernel_update(S, C, 0.0, (1e308, 0.0))
    with pytest.raises(ValueError):
        ref.update(0.004, (-1e308, 0.0))        # the differentiator overflows
    o = _kernel_update(S, C, 0.004, (-1e308, 0.0))
    assert o[0] == 2.0 and not math.isfinite(o[4])
    assert (S[fk.S_AN], S[fk.S_VN]) == (ref.diff.value[0], ref.diff._v[0])   # both moved on first


class _Est:
    """What the navigator reads of an estimate."""

    def __init__(self, rng, t):
        self.pos_ned = (rng.uniform(-1, 1), rng.uniform(-1, 1), -1.0)
        self.vel_ned = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-0.2, 0.2))
        self.yaw = rng.uniform(-3, 3)
        self.height = rng.uniform(0.0, 1.2)
        self.target_rel_ne = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3))
        self.target_vel_ne = (math.cos(t), math.sin(2 * t)) if rng.random() < 0.9 else (0.1, 0.0)
        self.target_valid = rng.random() < 0.9


@pytest.mark.parametrize("lead", [0.0, 0.5])
def test_navigator_with_the_compiled_reference_gives_the_same_setpoints(lead, monkeypatch):
    from autopilot.navigator import NavigatorConfig

    monkeypatch.setattr(fk, "KERNELS", KERNELS)
    cfg = NavigatorConfig(lead_gain=lead)
    python, compiled = Navigator(cfg), Navigator(cfg)
    assert compiled.use_kernel()
    rng = random.Random(4)
    modes = [Mode.TAKEOFF] * 200 + [Mode.TRACK] * 1500 + [Mode.HOLD] * 100 + [Mode.TRACK] * 1500 + [Mode.LAND] * 50
    t = 0.0
    for k, mode in enumerate(modes):
        t += 0.004
        est = _Est(rng, t)
        if k == 2500:
            compiled.configure(NavigatorConfig(lead_gain=lead, frenet_fc=4.0, tilt_max=0.3))
            python.configure(NavigatorConfig(lead_gain=lead, frenet_fc=4.0, tilt_max=0.3))
        a = python.setpoint(mode, True, est, t, takeoff_height=1.0, range_m=0.9, last_thrust=0.5)
        b = compiled.setpoint(mode, True, est, t, takeoff_height=1.0, range_m=0.9, last_thrust=0.5)
        assert repr(a) == repr(b)
        ra, rb = python.last_reference, compiled.last_reference
        assert (ra is None) == (rb is None)
        if ra is not None:
            assert repr((ra.valid, ra.yaw, ra.roll, ra.pitch, ra.accel_ne, ra.curvature)) == \
                repr((rb.valid, rb.yaw, rb.roll, rb.pitch, rb.accel_ne, rb.curvature))
