"""The compiled 2-3-row EKF update (autopilot/estimation/fuse_kernel.py) against Ekf._fuse's numpy
form, and a whole filter with it against the filter without the kernels."""
import numpy as np
import pytest

from autopilot.estimation import Ekf, EkfParams
from autopilot.estimation import ekf_kernels, fuse_kernel

from .test_ekf import Sim, circle_scenario

COMPILED = fuse_kernel.compiled()
pytestmark = pytest.mark.skipif(COMPILED is None, reason="numba not available")


def _numpy_form(P, x, H, R, y, g2):
    """Ekf._fuse's numpy lines for n rows (the reference)."""
    PHT = P @ H.T
    S = H @ PHT
    S += R
    ratio = 0.0
    for i in range(len(y)):
        ratio = max(ratio, float(y[i]) ** 2 / (g2 * float(S[i, i])))
    if not ratio <= 1.0:
        return ratio, S, x, P
    K = PHT @ np.linalg.inv(S)
    x = x + K @ y
    P = P - K @ PHT.T
    P += P.T
    P *= 0.5
    return ratio, S, x, P


@pytest.mark.parametrize("n", [2, 3])
def test_fuse_vector_is_the_numpy_form(n):
    rng = np.random.default_rng(n)
    accepted = 0
    for _ in range(300):
        A = rng.normal(0.0, 0.3, (17, 17))
        P = A @ A.T + np.eye(17) * 1e-4
        x = rng.normal(0.0, 1.0, 17)
        H = np.zeros((n, 17))
        for i in range(n):
            H[i, rng.choice(17, 3, replace=False)] = rng.normal(0.0, 1.0, 3)
        R = np.diag(rng.uniform(0.01, 0.2, n))
        y = rng.normal(0.0, 0.5, n)
        g2 = float(rng.choice((1.0, 9.0, 25.0)))
        want_ratio, want_S, want_x, want_P = _numpy_form(P.copy(), x.copy(), H, R, y, g2)
        Pk, xk = P.copy(), x.copy()
        ratio, S = COMPILED(Pk, xk, H, R, y, g2)
        assert ratio == pytest.approx(want_ratio, rel=1e-12)
        assert np.allclose(S, want_S, rtol=1e-12, atol=1e-15)
        if want_ratio <= 1.0:
            accepted += 1
            assert np.allclose(xk, want_x, rtol=1e-12, atol=1e-13)
            assert np.allclose(Pk, want_P, rtol=1e-10, atol=1e-13)
            assert np.array_equal(Pk, Pk.T)
        else:                                     # refused: nothing changed
            assert np.array_equal(Pk, P) and np.array_equal(xk, x)
    assert 30 < accepted < 300


def test_nan_residual_as_the_numpy_form():
    P, x, H = np.eye(17), np.zeros(17), np.zeros((2, 17))
    H[0, 3] = H[1, 4] = 1.0
    y = np.array([np.nan, 0.1])
    ratio, _S = COMPILED(P, x, H, np.eye(2) * 0.01, y, 25.0)
    assert ratio == _numpy_form(np.eye(17), np.zeros(17), H, np.eye(2) * 0.01, y, 25.0)[0]


def test_a_filter_with_it_follows_the_numpy_filter(monkeypatch):
    compiled = ekf_kernels._compile()
    monkeypatch.setattr(ekf_kernels, "KERNELS", None)
    plain = Ekf(EkfParams())
    monkeypatch.setattr(ekf_kernels, "KERNELS", compiled)
    fast = Ekf(EkfParams())
    sims = []
    for ekf in (plain, fast):
        sims.append(Sim(ekf, circle_scenario, seed=4))
    for k in range(1500):                    # 6 s: alignment, flow, range, camera updates
        monkeypatch.setattr(ekf_kernels, "KERNELS", None)
        sims[0].step()
        monkeypatch.setattr(ekf_kernels, "KERNELS", compiled)
        sims[1].step()
    a, b = plain.output(), fast.output()
    assert fast.counters == plain.counters and plain.counters["flow_accepted"] > 100
    assert plain.counters["target_accepted"] > 50
    for name in ("vel_ned", "pos_ned", "target_rel_ne", "target_vel_ne", "q", "std_vel", "std_target"):
        va, vb = np.atleast_1d(getattr(a, name)), np.atleast_1d(getattr(b, name))
        assert np.allclose(vb, va, rtol=1e-7, atol=1e-9), name


@pytest.mark.parametrize("with_depth", [True, False])
def test_the_compiled_line_of_sight_update_is_the_python_one(monkeypatch, with_depth):
    """ekf_kernels.los (model, H, innovation, fusion in one call) against update_target's Python
    model with the compiled fuse_vector: the same filter after each of 40 updates, at the
    capture time (tau > 0) and now, accepted and gated (bit for bit on this machine; held to
    1e-12: the compiled arithmetic is the same statements, not promised the same rounding)."""
    import copy

    from tests.autopilot.test_target_delay import _aligned_ekf, _seen

    compiled = ekf_kernels._compile()
    without = {k: v for k, v in compiled.items() if k not in ("los", "target_update")}
    rng = np.random.default_rng(5)
    base, sim = _aligned_ekf()
    seen = _seen(sim)
    outcomes = set()
    for trial in range(40):
        a, b = copy.deepcopy(base), copy.deepcopy(base)
        lag = 0 if trial % 2 else int(rng.integers(1, 10)) * 4000
        ax, ay, dist = (seen[0] + rng.normal(0, 0.01), seen[1] + rng.normal(0, 0.01), seen[2])
        if trial % 5 == 4:
            ax += 0.3                                 # far off: the gate refuses it
        args = (ax, ay, dist if with_depth else None, (1.0, 0.0, 0.0, 0.0), None, None, base.t_usec - lag)
        monkeypatch.setattr(ekf_kernels, "KERNELS", without)
        ok_a = a.update_target(*args)
        monkeypatch.setattr(ekf_kernels, "KERNELS", compiled)
        ok_b = b.update_target(*args)
        assert ok_a == ok_b
        outcomes.add((ok_a, lag > 0))
        np.testing.assert_allclose(b._kf.x, a._kf.x, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b._kf.P, a._kf.P, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(b._q, a._q, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b._kf.y, a._kf.y, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b._kf.S, a._kf.S, rtol=1e-12, atol=1e-18)
        assert a.counters == b.counters and a._ratios == pytest.approx(b._ratios, rel=1e-12)
    assert outcomes == {(True, True), (True, False), (False, True), (False, False)}
