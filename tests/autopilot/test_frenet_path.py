"""FrenetReference.update's own path through eqs. 9-12 (frenet._path_reference) against
frenet_frame, the reference form: the same values bit for bit (repr of every float, so signed
zeros and NaN count), on random, degenerate and non-finite inputs."""
import math
import random

import pytest

from autopilot.estimation import frenet
from autopilot.estimation.frenet import FrenetReference, frenet_frame, tilt_for_acceleration
from autopilot.estimation.types import AttitudeReference


def _value(rng):
    r = rng.random()
    if r < 0.03:
        return rng.choice((0.0, -0.0, 1e-300, -1e-300, 1e300))
    if r < 0.06:
        return rng.choice((-1.0, 1.0)) * rng.random() * 0.3     # near v_min
    return rng.gauss(0.0, 1.5)


def _via_frenet_frame(ref: FrenetReference, t_s, target_vel_ne) -> AttitudeReference:
    """FrenetReference.update as it was written on frenet_frame (before _path_reference)."""
    vn, ve = float(target_vel_ne[0]), float(target_vel_ne[1])
    an, ae = ref.diff.update(t_s, vn, ve)
    if not (math.isfinite(vn) and math.isfinite(ve)):
        return AttitudeReference(False, ref._yaw, 0.0, 0.0, (0.0, 0.0), 0.0, 0.0)
    frame = frenet_frame((vn, ve, 0.0), (an, ae, 0.0), ref.v_min, ref.cross_min)
    if frame is None:
        return AttitudeReference(False, ref._yaw, 0.0, 0.0, (0.0, 0.0), 0.0, math.hypot(vn, ve))
    ref._yaw = frame.yaw
    t = frame.tangent
    acc_n = frame.centripetal[0] + frame.tangential_accel * t[0]
    acc_e = frame.centripetal[1] + frame.tangential_accel * t[1]
    roll, pitch = tilt_for_acceleration(acc_n, acc_e, 0.0, frame.yaw, ref.gravity, ref.tilt_max)
    return AttitudeReference(True, frame.yaw, roll, pitch, (acc_n, acc_e), frame.curvature, frame.speed)


def test_path_reference_is_frenet_frame_bit_for_bit():
    rng = random.Random(7)
    for k in range(40000):
        v = (_value(rng), _value(rng), 0.0 if k % 2 else _value(rng))
        a = (_value(rng), _value(rng), 0.0 if k % 2 else _value(rng))
        if k % 11 == 0:                              # a straight line: a parallel to v
            s = rng.gauss(0.0, 2.0)
            a = (s * v[0], s * v[1], s * v[2])
        v_min, cross_min = rng.choice(((0.3, 0.05), (0.1, 1e-3), (0.0, 0.0)))
        try:
            want = frenet_frame(v, a, v_min, cross_min)
        except ZeroDivisionError:                    # v_min 0 and a standstill: both divide by 0
            with pytest.raises(ZeroDivisionError):
                frenet._path_reference(*v, *a, v_min, cross_min)
            continue
        got = frenet._path_reference(*v, *a, v_min, cross_min)
        if want is None:
            assert got is None, (v, a)
            continue
        assert repr(got) == repr((want.yaw, want.tangent, want.curvature, want.centripetal,
                                  want.tangential_accel, want.speed)), (v, a)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_path_reference_refuses_what_frenet_frame_refuses(bad):
    with pytest.raises(ValueError) as got:
        frenet._path_reference(1.0, 0.5, 0.0, bad, 0.2, 0.0, 0.3, 0.05)
    with pytest.raises(ValueError) as want:
        frenet_frame((1.0, 0.5, 0.0), (bad, 0.2, 0.0), 0.3, 0.05)
    assert str(got.value) == str(want.value)


def test_reference_updates_as_on_frenet_frame():
    rng = random.Random(3)
    fast = FrenetReference(v_min=0.3, cutoff_hz=2.0)
    slow = FrenetReference(v_min=0.3, cutoff_hz=2.0)
    t = 0.0
    for k in range(20000):
        t += 0.004 if rng.random() > 0.01 else rng.choice((0.0, -0.01, 0.7))   # repeats, backwards, gaps
        phase = 0.002 * k
        vel = (math.cos(phase) + 0.05 * rng.gauss(0, 1), math.sin(2 * phase) + 0.05 * rng.gauss(0, 1))
        if k % 500 < 20:
            vel = (0.01 * rng.gauss(0, 1), -0.0)     # hover: below v_min
        elif k % 997 == 0:
            vel = (math.nan, 0.3)
        if k % 4000 == 0:
            fast.reset(0.3)
            slow.reset(0.3)
        assert repr(fast.update(t, vel)) == repr(_via_frenet_frame(slow, t, vel)), k
