"""ekf_kernels.range_update and flow_update (the rangefinder's and the optical flow's
updates in one compiled call each) against Ekf.update_range / update_flow's Python forms
(ekf_model's models, Ekf._fuse with the fuse_scalar / fuse_vector kernels): bit for bit,
accepted, gated out, persistently rejected (the resets) and refused, over a flight's states."""
import copy
import dataclasses

import numpy as np
import pytest

from autopilot.estimation import Ekf, EkfParams, ekf_kernels
from autopilot.estimation import ekf_model as m

from .test_ekf import Sim, circle_scenario

KERNELS = ekf_kernels._compile()      # this module's own handle
pytestmark = pytest.mark.skipif(KERNELS is None, reason="numba not available")


def _same(a: Ekf, b: Ekf) -> None:
    assert np.array_equal(a._kf.x, b._kf.x) and np.array_equal(a._kf.P, b._kf.P)
    assert a._q == b._q and a.counters == b.counters and a._ratios == b._ratios
    assert a._reject_since == b._reject_since
    assert np.array_equal(a._kf.S, b._kf.S) and np.array_equal(a._kf.y, b._kf.y)
    for n in (1, 2):
        assert np.array_equal(a._H[n], b._H[n]) and np.array_equal(a._Rm[n], b._Rm[n])


def _both(monkeypatch, ekf, kernel, call):
    """call(copy) with the kernel and with the Python form, on two copies of ekf."""
    a, b = copy.deepcopy(ekf), copy.deepcopy(ekf)
    ra = call(a)
    monkeypatch.setattr(ekf_kernels, "KERNELS", {n: v for n, v in KERNELS.items() if n != kernel})
    rb = call(b)
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    assert ra == rb
    _same(a, b)
    return ra, a


@pytest.mark.parametrize("kernel", ["range_update", "flow_update"])
def test_the_compiled_aiding_update_is_the_python_one_bit_for_bit(monkeypatch, kernel):
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=13)
    rng = np.random.default_rng(13)
    tight = dataclasses.replace(ekf.params, range_gate=1.0, flow_gate=1.0, reset_after_reject_s=0.05)
    seen = {"ok": 0, "no": 0, "reset": 0}
    for k in range(1500):
        sim.step()
        if not ekf.aligned or k % 6:
            continue
        state = copy.deepcopy(ekf)
        state._kf.x[m.I_TH:m.I_TH + 3] = rng.normal(size=3) * 0.01      # an error to fold (as after a predict)
        if k % 4 == 0:
            state.params = tight                                         # gated out, and reset at once
            state._reject_since = dict(state._reject_since, range=state._t_usec - 100_000, flow=state._t_usec - 100_000)
        if kernel == "range_update":
            d = float(rng.uniform(0.5, 1.6)) if k % 5 else float(rng.uniform(3.0, 3.9))
            if k % 23 == 0:
                state._q = m.quat_normalize((0.3, 0.95, 0.0, 0.0))     # body z not meeting the floor
            ok, a = _both(monkeypatch, state, kernel, lambda e: e.update_range(d))
        else:
            # the flow the estimate predicts (plus noise: most accepted), or noise alone (mostly refused)
            d = float(rng.uniform(0.4, 1.5)) if k % 5 else -1.0
            dd = d if d > 0 else -float(state._kf.x[m.I_P + 2])
            vbx, vby, _ = m.rotate_t(m.quat_to_dcm(state._q), *state._kf.x[m.I_V:m.I_V + 3].tolist())
            T = 0.02
            ix, iy = (-vby / dd * T, vbx / dd * T) if rng.uniform() < 0.7 else (0.0, 0.0)
            n = rng.normal(size=4) * 2e-5
            args = (ix + n[0], iy + n[1], n[2], n[3], T, 200, d)
            ok, a = _both(monkeypatch, state, kernel, lambda e: e.update_flow(*args))
        seen["ok" if ok else "no"] += 1
        seen["reset"] += sum(v for n, v in a.counters.items() if n.endswith("_reset")) > \
            sum(v for n, v in state.counters.items() if n.endswith("_reset"))
    assert seen["ok"] > 20 and seen["no"] > 10 and seen["reset"] > 5, seen
