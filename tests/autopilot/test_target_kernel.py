"""ekf_kernels.target_update (APCAM9: Ekf.update_target's line of sight, its fold and the
arrow's course in one compiled call) against the calls it replaces (ekf_kernels.los, Ekf._fused
with the compiled fold, Ekf._fuse_target_course with ekf_kernels.course): the whole filter bit
for bit after each update, with and without depth, at the capture time and now, accepted, gated
out, re-initialised after persistent rejection, the course accepted, gated and skipped (slow
target, no heading), and at the speed threshold (the kernel leaves the decision to Python)."""
import copy
import math

import numpy as np
import pytest

from autopilot.estimation import ekf_kernels
from autopilot.estimation import ekf_model as m

from .test_aiding_kernels import _same      # the two filters' whole state, bit for bit
from .test_target_delay import _aligned_ekf, _seen

KERNELS = ekf_kernels._compile()      # this module's own handle
pytestmark = pytest.mark.skipif(KERNELS is None, reason="numba not available")
WITHOUT = {k: v for k, v in (KERNELS or {}).items() if k != "target_update"}


def _both(monkeypatch, ekf, args):
    """update_target(*args) on two copies: the fused kernel and the calls it replaces."""
    a, b = copy.deepcopy(ekf), copy.deepcopy(ekf)
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ok_a = a.update_target(*args)
    monkeypatch.setattr(ekf_kernels, "KERNELS", WITHOUT)
    ok_b = b.update_target(*args)
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    assert ok_a == ok_b
    _same(a, b)
    assert (a._t_target, a._target_init, a.target_delay_sum_s, a.target_delay_max_s) == \
        (b._t_target, b._target_init, b.target_delay_sum_s, b.target_delay_max_s)
    return ok_a, a


@pytest.mark.parametrize("with_depth", [True, False])
def test_the_fused_target_update_is_the_separate_calls_bit_for_bit(monkeypatch, with_depth):
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    base, sim = _aligned_ekf()
    rng = np.random.default_rng(7 if with_depth else 8)
    seen = {"accepted": 0, "rejected": 0, "course accepted": 0, "course rejected": 0, "course skipped": 0,
            "delayed": 0, "reset": 0}
    ekf = base
    for trial in range(120):
        sim.step()
        ekf = sim.ekf
        state = copy.deepcopy(ekf)
        state._kf.x[m.I_VT:m.I_VT + 2] = rng.normal(size=2) * (0.05 if trial % 7 == 0 else 1.2)   # slow now and then
        if trial % 11 == 5:
            state._reject_since["target"] = state.t_usec - 5_000_000      # rejected long enough: re-initialised
        ax, ay, dist = _seen(sim)
        ax, ay = ax + rng.normal(0, 0.01), ay + rng.normal(0, 0.01)
        if trial % 5 == 4:
            ax += 0.3                                 # far off: the gate refuses it
        heading = None if trial % 6 == 3 else tuple(m.quat_from_euler(0.0, 0.0, float(rng.uniform(-3, 3))))
        lag = int(rng.integers(1, 8)) * 4000 if trial % 2 else 0
        before = dict(state.counters)
        ok, a = _both(monkeypatch, state, (ax, ay, dist if with_depth else None, heading, None, None,
                                           state.t_usec - lag))
        c = a.counters
        seen["accepted"] += ok
        seen["rejected"] += c["target_rejected"] > before["target_rejected"]
        seen["reset"] += c["target_reset"] > before["target_reset"]
        seen["delayed"] += c["target_delayed"] > before["target_delayed"]
        seen["course accepted"] += c["target_heading_accepted"] > before["target_heading_accepted"]
        seen["course rejected"] += c["target_heading_rejected"] > before["target_heading_rejected"]
        seen["course skipped"] += ok and c["target_heading_accepted"] + c["target_heading_rejected"] == \
            before["target_heading_accepted"] + before["target_heading_rejected"]
    assert all(v > 0 for v in seen.values()), seen


def test_at_the_speed_threshold_python_decides(monkeypatch):
    """The target's speed after the line of sight within 1e-9 of target_heading_min_speed: the
    kernel does not decide (code -2) and update_target runs the course as the Python form does."""
    import dataclasses

    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ekf, sim = _aligned_ekf()
    ax, ay, dist = _seen(sim)
    ekf._kf.x[m.I_VT:m.I_VT + 2] = (0.6, 0.8)
    # the line of sight does not move the target's velocity: no correlation with it
    P = ekf.P
    for i in (m.I_VT, m.I_VT + 1):
        keep = P[i, i]
        P[i, :] = 0.0
        P[:, i] = 0.0
        P[i, i] = keep
    speed = math.hypot(0.6, 0.8)
    ekf.params = dataclasses.replace(ekf.params, target_heading_min_speed=speed)
    heading = tuple(m.quat_from_euler(0.0, 0.0, 0.4))
    calls = []
    from autopilot.estimation.ekf import Ekf

    original = Ekf._fuse_target_course

    def spy(self, *args):
        calls.append(args)
        return original(self, *args)

    monkeypatch.setattr(Ekf, "_fuse_target_course", spy)
    ok, a = _both(monkeypatch, ekf, (ax, ay, dist, heading, None, None, ekf.t_usec))
    assert ok and len(calls) == 2       # both forms ran the Python course (the fused kernel handed it over)
    y = np.zeros(3)
    out = KERNELS["target_update"](ekf.P.copy(), ekf._kf.x.copy(), np.zeros((3, m.N_STATES)), np.zeros((3, 3)), y,
                                   np.zeros(m.N_STATES), *ekf._q, *ekf._q, 0.0, math.tan(ax), math.tan(ay),
                                   dist / math.sqrt(1 + math.tan(ax) ** 2 + math.tan(ay) ** 2),
                                   ekf.params.target_angle_noise ** 2, 1e-4, 25.0, True, 0.4, speed, 0.04)
    assert out[3] in (0, 1) and out[8] == -2
