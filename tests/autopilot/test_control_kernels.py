"""The compiled cascade step (autopilot/control/kernels.py) against the loop objects it mirrors."""
import math
import random

import pytest

from autopilot.control import Cascade, ControlInput, ControlParams, ControlSetpoint, Mixer, frame_rotors
from autopilot.control import kernels
from autopilot.control.attitude import quat_from_euler

KERNELS = kernels._compile()
pytestmark = pytest.mark.skipif(KERNELS is None, reason="numba not available")


def _pair(frame="plus", **params):
    p = ControlParams().with_values(**params) if params else ControlParams()
    ref = Cascade(p, Mixer.from_geometry(frame_rotors(frame, 0.05), 0.0086))
    fast = Cascade(p, Mixer.from_geometry(frame_rotors(frame, 0.05), 0.0086))
    return ref, fast


def _close(a, b, name):
    if a is None or b is None:
        assert a is None and b is None, name
    elif isinstance(a, tuple):
        assert len(a) == len(b), name
        for x, y in zip(a, b):
            _close(x, y, name)
    elif isinstance(a, bool):
        assert a == b, name
    else:
        assert b == pytest.approx(a, rel=1e-9, abs=1e-12), name


def _inputs(rng, k):
    t = k * 0.004
    roll, pitch, yaw = 0.08 * math.sin(3 * t) + rng.gauss(0, 0.01), 0.06 * math.cos(2 * t), 0.5 * math.sin(0.3 * t)
    inp = ControlInput(q=quat_from_euler(roll, pitch, yaw), roll=roll, pitch=pitch, yaw=yaw,
                       rates=(rng.gauss(0, 0.5), rng.gauss(0, 0.5), rng.gauss(0, 0.2)),
                       vel_ned=(0.8 * math.cos(t) + rng.gauss(0, 0.05), 0.8 * math.sin(t), rng.gauss(0, 0.05)),
                       height=max(0.0, 1.0 + 0.3 * math.sin(0.5 * t) + rng.gauss(0, 0.01)),
                       climb_rate=rng.gauss(0, 0.1),
                       target_size_px=rng.choice((None, 30.0 + rng.gauss(0, 3.0))))
    phase = (k // 150) % 5
    big = 3.0 if phase == 3 else 0.2           # phase 3: errors that saturate the tilt and the mixer
    sp = ControlSetpoint(("track", "hold", "level", "track", "hold")[phase],
                         pos_err_ne=(big * math.sin(t) + rng.gauss(0, 0.02), big * math.cos(t)),
                         vel_ff_ne=(0.8 * math.cos(t), 0.8 * math.sin(t)),
                         acc_ff_ne=(-0.8 * math.sin(t), 0.8 * math.cos(t)),
                         height_sp=None if phase == 4 else 1.0 + 0.5 * (phase == 1),
                         descend_rate=0.3 if phase == 4 and k % 2 else None,
                         yaw_sp=0.4 * math.sin(0.2 * t),
                         attitude_ff=(0.1 * math.sin(t), -0.05) if phase in (0, 3) else None)
    return inp, sp


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_compiled_step_follows_the_loop_objects(monkeypatch, frame):
    monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    ref, fast = _pair(frame)
    assert fast.use_kernel()
    rng = random.Random(11)
    for k in range(3000):
        inp, sp = _inputs(rng, k)
        if k == 1000:
            ref.reset()
            fast.reset()
        if k == 2000:                               # a parameter change in flight
            p = ref.params.with_values(MPC_XY_P=2.0, MC_ROLL_P=8.0, MPC_Z_I=4.0)
            ref.set_params(p)
            fast.set_params(p)
        if k == 2500:
            sp = ControlSetpoint("hold", thrust_cut=True)
        m_ref, s_ref = ref.update(0.004, inp, sp)
        m_fast, s_fast = fast.update(0.004, inp, sp)
        _close(m_ref, m_fast, f"motors at {k}")
        for name in s_ref.__dataclass_fields__:
            _close(getattr(s_ref, name), getattr(s_fast, name), f"{name} at {k}")
    assert ref.rejected == fast.rejected


def test_a_bad_input_holds_the_last_command_in_both(monkeypatch):
    monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    ref, fast = _pair()
    fast.use_kernel()
    rng = random.Random(3)
    for k in range(50):
        inp, sp = _inputs(rng, k)
        ref.update(0.004, inp, sp)
        fast.update(0.004, inp, sp)
    bad = ControlInput((1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 0.0)
    assert ref.update(0.004, bad, sp)[0] == fast.update(0.004, bad, sp)[0]
    assert ref.rejected == fast.rejected == 1


def test_without_numba_the_loop_objects_run(monkeypatch):
    monkeypatch.setattr(kernels, "KERNELS", None)
    ref, _ = _pair()
    assert ref.use_kernel() is False and ref._kernel is None
