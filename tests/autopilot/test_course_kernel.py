"""ekf_kernels.course (the arrow's course fusion in one compiled call) against
Ekf._fuse_target_course's Python form (ekf_model's model, Ekf._fuse with the fuse_scalar
kernel, Ekf._fused's fold): bit for bit, accepted and gated out, over a flight's states; and
ekf_kernels.fold, and Ekf.output's positional NavEstimate."""
import copy
import dataclasses
import math

import numpy as np
import pytest

from autopilot.estimation import Ekf, EkfParams, ekf_kernels
from autopilot.estimation import ekf_model as m

from .test_aiding_kernels import _same      # the two filters' whole state, bit for bit
from .test_ekf import Sim, circle_scenario

KERNELS = ekf_kernels._compile()      # this module's own handle
pytestmark = pytest.mark.skipif(KERNELS is None, reason="numba not available")


def test_the_compiled_course_update_is_the_python_one_bit_for_bit(monkeypatch):
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=11)
    rng = np.random.default_rng(11)
    seen = {"accepted": 0, "rejected": 0, "folded": 0}
    tight = dataclasses.replace(ekf.params, target_heading_noise=1e-3, target_gate=1.0)
    for k in range(1500):
        sim.step()
        if not ekf.aligned or k % 6:
            continue
        a = copy.deepcopy(ekf)
        a._kf.x[m.I_VT:m.I_VT + 2] = rng.normal(size=2) * 1.5       # a moving target (and now and then a slow one)
        if k % 4 == 0:
            a.params = tight                                         # gated out more often
        b = copy.deepcopy(a)
        heading = float(rng.uniform(-math.pi, math.pi))
        q_capture = m.quat_normalize(tuple(rng.normal(size=4))) if k % 3 else None
        before = dict(a.counters)
        a._fuse_target_course(heading, q_capture)                    # the kernel
        monkeypatch.setattr(ekf_kernels, "KERNELS", {n: v for n, v in KERNELS.items() if n != "course"})
        b._fuse_target_course(heading, q_capture)                    # the Python form
        monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
        _same(a, b)
        if a.counters["target_heading_accepted"] > before["target_heading_accepted"]:
            seen["accepted"] += 1
            seen["folded"] += a._q != ekf._q
        elif a.counters["target_heading_rejected"] > before["target_heading_rejected"]:
            seen["rejected"] += 1
    assert seen["accepted"] > 20 and seen["rejected"] > 10 and seen["folded"] > 10


def test_the_compiled_fold_is_the_python_one_bit_for_bit(monkeypatch):
    """ekf_kernels.fold (Ekf._fused's attitude-error fold) against the Python fold: the same
    filter after every update of a flight (range, flow, camera, fake velocity), with random
    attitude errors left in x before each fold, and the same refusal of a folded quaternion
    with no direction."""
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=12)
    rng = np.random.default_rng(12)
    folded = 0
    for k in range(1200):
        sim.step()
        if not ekf.aligned or k % 5:
            continue
        a = copy.deepcopy(ekf)
        dth = rng.normal(size=3) * (0.05 if k % 2 else 1e-10)       # and a tiny rotation (first-order branch)
        a._kf.x[m.I_TH:m.I_TH + 3] = dth if k % 7 else 0.0
        b = copy.deepcopy(a)
        assert a._fused("range", None, 0.5)                         # the kernel
        monkeypatch.setattr(ekf_kernels, "KERNELS", None)
        assert b._fused("range", None, 0.5)                         # the Python form
        monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
        assert np.array_equal(a._kf.x, b._kf.x) and a._q == b._q and a.counters == b.counters
        folded += a._q != ekf._q
    assert folded > 50
    # a quaternion the fold cannot normalise: both refuse it, x untouched
    a = copy.deepcopy(ekf)
    a._q = (0.0, 0.0, 0.0, 0.0)
    a._kf.x[m.I_TH] = 0.01
    b = copy.deepcopy(a)
    with pytest.raises(ValueError, match="no direction"):
        a._fused("flow", None, 0.1)
    monkeypatch.setattr(ekf_kernels, "KERNELS", None)
    with pytest.raises(ValueError, match="no direction"):
        b._fused("flow", None, 0.1)
    assert np.array_equal(a._kf.x, b._kf.x)


def test_output_is_the_keyword_built_estimate():
    """Ekf.output builds NavEstimate positionally: field for field the keyword-built record."""
    import dataclasses as dc

    from autopilot.estimation.types import NavEstimate, TestRatios

    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=14)
    for k in range(700):
        sim.step()
        if k % 50:
            continue
        out = ekf.output()
        want = NavEstimate(**{f.name: getattr(out, f.name) for f in dc.fields(NavEstimate) if f.name != "test_ratios"},
                           test_ratios=TestRatios(**ekf._ratios))
        assert out == want
        assert out.t_usec == ekf.t_usec and out.q == ekf._q and out.aligned == ekf.aligned
        assert out.pos_ned == tuple(ekf._kf.x[m.I_P:m.I_P + 3].tolist())
        assert out.gyro_bias == tuple(ekf._kf.x[m.I_BG:m.I_BG + 3].tolist())
        assert out.target_vel_ne == tuple(ekf._kf.x[m.I_VT:m.I_VT + 2].tolist())
        assert out.vel_ned == tuple(ekf._kf.x[m.I_V:m.I_V + 3].tolist()) and out.height == -ekf._kf.x[m.I_P + 2]
        assert out.target_rel_ne == tuple(ekf._kf.x[m.I_R:m.I_R + 2].tolist())
        assert out.accel_bias == (0.0, 0.0, ekf._kf.x[m.I_BAZ]) and out.rates == ekf._rates
        roll, pitch, yaw, s_tilt, s_yaw, s_vel, s_h, s_t, _bg, healthy, age, valid = ekf._health()
        assert (out.roll, out.pitch, out.yaw, out.std_attitude, out.std_yaw, out.std_vel, out.std_height,
                out.std_target, out.healthy, out.target_valid) == (roll, pitch, yaw, s_tilt, s_yaw, s_vel, s_h, s_t,
                                                                   healthy, valid)
        assert out.target_age_s == age or (math.isinf(age) and math.isinf(out.target_age_s))
