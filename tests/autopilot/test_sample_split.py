"""The lockstep sample split (docs/performance.md): the command from the propagated state,
the covariance step and the magnetometer after the send, the full NavEstimate after it.

The filter must do the same arithmetic in the same order as ``predict``: bit for bit.
"""
import math

import numpy as np
import pytest

from autopilot.estimation import Ekf, EkfParams
from autopilot.estimation import ekf_kernels
from autopilot.estimation.types import FlightEstimate, NavEstimate

from .test_ekf import Sim, circle_scenario

# every field the command path reads (commander, navigator, control_input)
_COMMAND_FIELDS = ("t_usec", "q", "roll", "pitch", "yaw", "rates", "vel_ned", "acc_ned", "pos_ned", "height",
                   "target_rel_ne", "target_vel_ne", "target_valid", "target_rel_heading", "target_age_s",
                   "healthy", "aligned")


class SplitEkf(Ekf):
    """``predict`` as quad-autopilot runs it in lockstep: state, command estimate, covariance."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.flight_estimates = 0

    def predict(self, t_usec, gyro, accel):
        owed = self.predict_state(t_usec, gyro, accel)
        self.flight_estimate()
        self.flight_estimates += 1
        if owed:
            self.predict_covariance()


def _same_filter(a: Ekf, b: Ekf) -> None:
    assert np.array_equal(a._kf.x, b._kf.x)
    assert np.array_equal(a._kf.P, b._kf.P)
    assert a._q == b._q
    assert a.counters == b.counters


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
def test_split_predict_is_the_same_filter_bit_for_bit(monkeypatch, kernels):
    if kernels == "numba":
        compiled = ekf_kernels._compile()
        if compiled is None:
            pytest.skip("numba not available")
        monkeypatch.setattr(ekf_kernels, "KERNELS", compiled)
    else:
        monkeypatch.setattr(ekf_kernels, "KERNELS", None)
    a, b = Ekf(EkfParams()), SplitEkf(EkfParams())
    sa, sb = Sim(a, circle_scenario, seed=3), Sim(b, circle_scenario, seed=3)
    for k in range(1500):          # 6 s: alignment, zero-velocity fusion, flow, range, camera
        sa.step()
        sb.step()
        if k % 50 == 0:
            _same_filter(a, b)
    _same_filter(a, b)
    assert b.flight_estimates == 1500 and a.aligned and a.counters["target_accepted"] > 0
    oa, ob = a.output(), b.output()
    assert oa == ob


def test_an_owed_covariance_step_is_paid_before_anything_reads_the_covariance():
    a, b = Ekf(EkfParams()), Ekf(EkfParams())
    sa = Sim(a, circle_scenario, seed=4)
    while not a.aligned:
        tr = sa.step()
    # bring b to the same state
    sb = Sim(b, circle_scenario, seed=4)
    while sb.k < sa.k:
        sb.step()
    _same_filter(a, b)
    t = sa.t_us + 4000
    gyro, accel = (0.01, -0.02, 0.2), (0.1, -0.05, -9.7)
    a.predict(t, gyro, accel)
    a.update_mag((0.2, 0.01, 0.43))
    a.update_range(1.0)
    assert b.predict_state(t, gyro, accel) is True
    b.update_mag((0.2, 0.01, 0.43))     # pays the owed step first
    b.update_range(1.0)
    _same_filter(a, b)
    # the P property and output() pay it too
    t += 4000
    a.predict(t, gyro, accel)
    b.predict_state(t, gyro, accel)
    assert np.array_equal(b.P, a.P)
    t += 4000
    a.predict(t, gyro, accel)
    b.predict_state(t, gyro, accel)
    assert b.output() == a.output()
    # and the next predict_state, when nobody paid it
    t += 4000
    a.predict(t, gyro, accel)
    b.predict_state(t, gyro, accel)
    t += 4000
    a.predict(t, gyro, accel)
    b.predict_state(t, gyro, accel)
    b.predict_covariance()
    b.predict_covariance()               # a second call owes nothing
    _same_filter(a, b)


def test_flight_estimate_has_the_values_of_output():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=5)
    seen_target = False
    for k in range(1200):
        sim.step()
        if k % 10:
            continue
        full = ekf.output()
        light = ekf.flight_estimate()
        assert isinstance(full, NavEstimate) and isinstance(light, FlightEstimate)
        for name in _COMMAND_FIELDS:
            assert getattr(light, name) == getattr(full, name), name
        seen_target |= full.target_valid
    assert seen_target and ekf.flight_estimate() is ekf.flight_estimate()   # one record, reused


def test_flight_estimate_before_the_covariance_step_judges_health_on_the_previous_covariance():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=6)
    while not ekf.aligned:
        sim.step()
    sim.run(1.0)
    before = ekf.output()
    t = sim.t_us + 4000
    assert ekf.predict_state(t, (0.0, 0.0, 0.2), (0.0, 0.0, -9.80665))
    light = ekf.flight_estimate()
    assert light.t_usec == t and light.healthy == before.healthy
    assert math.isfinite(light.yaw) and light.vel_ned != before.vel_ned     # the state did move on


@pytest.mark.parametrize("profile", ["sitl", "hardware"])
def test_the_compiled_paths_only_in_the_sitl_profile(profile):
    """sitl: the EKF's and the cascade's kernels (when numba is there), the split sample;
    hardware (a companion computer): neither numba nor the split (its board link reads the
    estimate while sending)."""
    import socket
    import subprocess
    import sys

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    code = (
        "import sys\n"
        "from autopilot.app import Autopilot\n"
        "from autopilot.params import ParamTable\n"
        f"ap = Autopilot(ParamTable(), sim_url='udpout:127.0.0.1:{ports[0]}', "
        f"gcs_urls=('udpin:127.0.0.1:{ports[1]}',), profile='{profile}', log=None, spin_us=300)\n"
        "print('numba' in sys.modules, ap.cascade._kernel is not None, ap._split_sample, ap.spin_s,\n"
        "      ap.navigator._k_step is not None)\n"
        "ap.close()\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    numba_loaded, kernel, split, spin, frenet = res.stdout.split()
    if profile == "hardware":
        assert (numba_loaded, kernel, split, float(spin), frenet) == ("False", "False", "False", 0.0, "False")
    else:
        assert split == "True" and float(spin) == pytest.approx(300e-6)
        if ekf_kernels._compile() is not None:
            assert numba_loaded == "True" and kernel == "True" and frenet == "True"
