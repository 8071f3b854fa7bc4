"""The EKF's compiled covariance kernels against the numpy forms they replace."""
import math

import numpy as np
import pytest

from autopilot.estimation import ekf_model as m
from autopilot.estimation import ekf_kernels

KERNELS = ekf_kernels._compile()      # this module's own handle: the Ekf's stays as it is
pytestmark = pytest.mark.skipif(KERNELS is None, reason="numba not available")


def _random_cov(rng, n=m.N_STATES):
    a = rng.normal(size=(n, n))
    return a @ a.T * 0.01 + np.eye(n) * 1e-3


def test_propagate_is_f_p_ft_plus_q():
    rng = np.random.default_rng(1)
    for _ in range(20):
        P = _random_cov(rng)
        q = m.quat_normalize(tuple(rng.normal(size=4)))
        r = m.quat_to_dcm(q)
        f_ned = tuple(rng.normal(size=3) * 3.0 + (0.0, 0.0, -9.8))
        dt = float(rng.uniform(0.001, 0.02))
        noise = (0.01, 0.3, 1e-4, 1e-3, 0.8)
        F, Q = np.eye(m.N_STATES), np.zeros((m.N_STATES, m.N_STATES))
        m.fill_transition(F, r, f_ned, dt)
        m.fill_process_noise(Q, dt, *noise)
        want = F @ P @ F.T + Q
        got = KERNELS["propagate"](P, r, *f_ned, dt, *(v * v for v in noise))
        assert np.allclose(got, want, rtol=1e-12, atol=1e-15)


def test_fuse_scalar_is_the_kalman_update_and_gates():
    rng = np.random.default_rng(2)
    for trial in range(20):
        P = _random_cov(rng)
        x = rng.normal(size=m.N_STATES)
        h = np.zeros(m.N_STATES)
        h[rng.integers(m.N_STATES, size=3)] = rng.normal(size=3)
        r_var, y, g2 = 0.01, float(rng.normal()) * 0.1, 25.0
        pht = P @ h
        s = float(h @ pht) + r_var
        K = pht / s
        want_x = x + K * y
        want_P = P - np.outer(K, pht)
        want_P = 0.5 * (want_P + want_P.T)
        Pk, xk = P.copy(), x.copy()
        ratio, s_k = KERNELS["fuse_scalar"](Pk, xk, h, r_var, y, g2)
        assert s_k == pytest.approx(s, rel=1e-12)
        assert ratio == pytest.approx(y * y / (g2 * s), rel=1e-12)
        assert np.allclose(xk, want_x, rtol=1e-12, atol=1e-15)
        assert np.allclose(Pk, want_P, rtol=1e-12, atol=1e-15)
        assert np.array_equal(Pk, Pk.T)
    # a gated-out innovation changes nothing
    P = _random_cov(rng)
    x = rng.normal(size=m.N_STATES)
    h = np.zeros(m.N_STATES)
    h[2] = 1.0
    Pk, xk = P.copy(), x.copy()
    ratio, _ = KERNELS["fuse_scalar"](Pk, xk, h, 1e-6, 100.0, 9.0)
    assert ratio > 1.0 and np.array_equal(Pk, P) and np.array_equal(xk, x)


def test_stats_match_numpy():
    rng = np.random.default_rng(3)
    P = _random_cov(rng)
    P[3, 4] += 1e-3
    d, finite, asym = KERNELS["stats"](P)
    assert np.array_equal(d, P.diagonal()) and finite
    assert asym == pytest.approx(float(np.abs(P - P.T).max()))
    P[5, 5] = math.nan
    assert not KERNELS["stats"](P)[1]


def test_the_filter_is_the_same_with_and_without_the_kernels(monkeypatch):
    """The same samples through Ekf with the kernels and with the numpy forms."""
    from autopilot.estimation import Ekf, EkfParams

    def run():
        ekf = Ekf(EkfParams())
        t = 1_000_000
        for k in range(600):
            t += 4000
            ekf.predict(t, (0.002, -0.001, 0.01), (0.05 * math.sin(k / 50), -0.02, -9.80665))
            ekf.update_mag((0.21, 0.01, 0.42))
            if k % 5 == 0:
                ekf.update_range(0.01 + 0.002 * k)
                ekf.update_flow(0.001, -0.002, 0.0, 0.0, 0.02, 255, 0.01 + 0.002 * k)
        return ekf.output()

    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    with_kernels = run()
    monkeypatch.setattr(ekf_kernels, "KERNELS", None)
    without = run()
    for name in ("roll", "pitch", "yaw", "height", "std_attitude", "std_yaw", "std_vel", "std_height"):
        assert getattr(with_kernels, name) == pytest.approx(getattr(without, name), rel=1e-9, abs=1e-12), name
    assert with_kernels.healthy == without.healthy and with_kernels.converged == without.converged


def test_the_compiled_magnetometer_update_is_the_python_one_bit_for_bit(monkeypatch):
    """ekf_kernels.mag against Ekf._update_mag_numpy (which uses the fuse_scalar kernel): the
    same x, P, attitude, counters and ratios, accepted and gated out, over a flight's states."""
    import copy

    from autopilot.estimation import Ekf, EkfParams

    from .test_ekf import Sim, circle_scenario

    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=9)
    rng = np.random.default_rng(9)
    seen = {"accepted": 0, "rejected": 0}
    for k in range(1500):
        sim.step()
        if not ekf.aligned or k % 7:
            continue
        # a plausible field, and now and then one far off (gated out)
        mag = tuple(rng.normal(size=3) * 0.02 + (0.2, 0.0, 0.43)) if k % 5 else tuple(rng.normal(size=3) * 0.4)
        a, b = copy.deepcopy(ekf), copy.deepcopy(ekf)
        ok_a = a.update_mag(mag)                              # the kernel
        monkeypatch.setattr(ekf_kernels, "KERNELS", {k: v for k, v in KERNELS.items() if k != "mag"})
        ok_b = b.update_mag(mag)                              # the numpy form (fuse_scalar compiled)
        monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
        assert ok_a == ok_b
        assert np.array_equal(a._kf.x, b._kf.x) and np.array_equal(a._kf.P, b._kf.P)
        assert a._q == b._q and a.counters == b.counters and a._ratios == b._ratios
        assert a._reject_since == b._reject_since and float(a._kf.S[0, 0]) == float(b._kf.S[0, 0])
        seen["accepted" if ok_a else "rejected"] += 1
    assert seen["accepted"] > 20 and seen["rejected"] > 5



def test_the_compiled_strapdown_is_the_python_one_bit_for_bit(monkeypatch):
    """ekf_kernels.nominal against predict_state's Python form (ekf_model.integrate_nominal):
    the same state, attitude, rates, acceleration and R(q) for the covariance step."""
    import copy

    from autopilot.estimation import Ekf, EkfParams

    from .test_ekf import Sim, circle_scenario

    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=10)
    rng = np.random.default_rng(10)
    checked = 0
    for k in range(800):
        sim.step()
        if not ekf.aligned or k % 9:
            continue
        gyro = tuple(rng.normal(size=3) * (0.5 if k % 2 else 1e-9))      # and a near-zero rotation
        accel = tuple(rng.normal(size=3) + (0.0, 0.0, -9.8))
        t = ekf._last_t + 4000
        a, b = copy.deepcopy(ekf), copy.deepcopy(ekf)
        assert a.predict_state(t, gyro, accel)
        monkeypatch.setattr(ekf_kernels, "KERNELS", {k: v for k, v in KERNELS.items() if k != "nominal"})
        assert b.predict_state(t, gyro, accel)
        monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
        assert np.array_equal(a._kf.x, b._kf.x) and a._q == b._q
        assert a._rates == b._rates and a._acc_ned == b._acc_ned and a._cov_owed == b._cov_owed
        checked += 1
    assert checked > 50


def test_the_compiled_health_is_the_python_one_bit_for_bit(monkeypatch):
    """ekf_kernels.health against Ekf._health's Python form (with the stats kernel): Euler
    angles, stds and the verdict, over a flight's covariances and broken ones."""
    from autopilot.estimation import Ekf, EkfParams

    from .test_ekf import Sim, circle_scenario

    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=12)
    without = {k: v for k, v in KERNELS.items() if k != "health"}
    verdicts = set()
    for k in range(900):
        sim.step()
        if k % 11:
            continue
        P = ekf._kf.P
        saved = P.copy()
        for broken in (None, "asym", "negative", "nan"):
            if broken == "asym":
                P[3, 4] += 1e-3
            elif broken == "negative":
                P[7, 7] = -1e-6
            elif broken == "nan":
                P[2, 9] = math.nan
            monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
            a = ekf._health()
            monkeypatch.setattr(ekf_kernels, "KERNELS", without)
            b = ekf._health()
            assert a == b or (repr(a) == repr(b)), (broken, a, b)      # NaN stds compare by repr
            verdicts.add(a[9])
            P[:] = saved
    monkeypatch.setattr(ekf_kernels, "KERNELS", KERNELS)
    assert verdicts == {True, False}
