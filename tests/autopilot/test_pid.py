"""Unit tests of the one PID class every loop uses."""
import math

import pytest

from autopilot.control.pid import Pid

DT = 0.004


def test_proportional_response_is_kp_times_error():
    pid = Pid(2.5, 0.0, 0.0)
    assert pid.update(0.4, DT) == pytest.approx(1.0)
    assert pid.update(-0.2, DT) == pytest.approx(-0.5)


def test_integral_accumulates_ki_error_dt():
    pid = Pid(0.0, 3.0, 0.0)
    for _ in range(250):                 # 1 s of a constant error
        out = pid.update(0.5, DT)
    # the output of a sample uses the integral up to the previous sample
    assert out == pytest.approx(3.0 * 0.5 * (1.0 - DT), rel=1e-9)
    assert pid.integral == pytest.approx(1.5)


def test_derivative_of_a_ramp_is_its_slope():
    pid = Pid(0.0, 0.0, 0.1)
    for k in range(10):
        out = pid.update(2.0 * k * DT, DT)     # error grows at 2 /s
    assert out == pytest.approx(0.2)


def test_derivative_on_measurement_ignores_setpoint_steps():
    pid = Pid(1.0, 0.0, 0.5)
    pid.update(0.0, DT, derivative=0.0)
    # the error jumps but the measurement is still: the caller passes -d(measurement)/dt = 0
    assert pid.update(1.0, DT, derivative=0.0) == pytest.approx(1.0)
    # differencing the error instead would have kicked by kd * 1 / dt = 125
    kicked = Pid(1.0, 0.0, 0.5)
    kicked.update(0.0, DT)
    assert kicked.update(1.0, DT) == pytest.approx(1.0 + 0.5 / DT)


def test_derivative_filter_attenuates_noise_and_passes_slow_signals():
    raw = Pid(0.0, 0.0, 1.0)
    filtered = Pid(0.0, 0.0, 1.0, d_cutoff_hz=10.0)
    raw_out, filt_out = [], []
    for k in range(500):
        t = k * DT
        error = 0.001 * (1 if k % 2 else -1) + math.sin(2 * math.pi * 0.5 * t)   # 125 Hz jitter + 0.5 Hz
        raw_out.append(raw.update(error, DT))
        filt_out.append(filtered.update(error, DT))
    def jitter(values):   # the sample-to-sample alternation (the 125 Hz part)
        return max(abs(values[k] - 0.5 * (values[k - 1] + values[k + 1])) for k in range(300, 499))

    assert jitter(raw_out) > 0.4          # the jitter's derivative, 2 * 0.001 / dt = 0.5
    # a first-order low-pass at 10 Hz passes alpha / (2 - alpha) ~ 0.11 of a 125 Hz (Nyquist) signal
    alpha = DT / (DT + 1.0 / (2 * math.pi * 10.0))
    assert jitter(filt_out) == pytest.approx(alpha / (2 - alpha) * jitter(raw_out), rel=0.05)
    true_slope = [2 * math.pi * 0.5 * math.cos(2 * math.pi * 0.5 * k * DT) for k in range(500)]
    assert max(abs(filt_out[k] - true_slope[k]) for k in range(300, 500)) < 0.25   # the slow part passes


def test_derivative_filter_cutoff_sets_the_time_constant():
    pid = Pid(0.0, 0.0, 1.0, d_cutoff_hz=5.0)
    pid.update(0.0, DT, derivative=0.0)
    tau = 1.0 / (2 * math.pi * 5.0)
    steps = int(round(tau / DT))
    for _ in range(steps):
        out = pid.update(0.0, DT, derivative=1.0)
    assert out == pytest.approx(1.0 - math.exp(-1.0), abs=0.03)


def test_output_limits_clamp():
    pid = Pid(10.0, 0.0, 0.0, out_min=-1.0, out_max=2.0)
    assert pid.update(1.0, DT) == 2.0
    assert pid.update(-1.0, DT) == -1.0


def test_anti_windup_stops_integration_into_saturation_and_recovers_at_once():
    pid = Pid(1.0, 5.0, 0.0, out_min=-1.0, out_max=1.0)
    for _ in range(2500):                   # 10 s saturated
        pid.update(2.0, DT)
    assert pid.integral < 1.0               # not 5 * 2 * 10 = 100
    # the error reverses: the output leaves the limit on the first sample (no wound-up tail)
    out = pid.update(-0.5, DT)
    assert out < 1.0


def test_integrator_limit_is_respected():
    pid = Pid(0.0, 10.0, 0.0, i_limit=0.3)
    for _ in range(1000):
        pid.update(1.0, DT)
    assert pid.integral == pytest.approx(0.3)


def test_feed_forward_adds_to_the_output():
    pid = Pid(1.0, 0.0, 0.0, out_max=5.0)
    assert pid.update(0.5, DT, ff=1.25) == pytest.approx(1.75)


def test_freeze_integral_holds_the_integrator():
    pid = Pid(0.0, 1.0, 0.0)
    pid.update(1.0, DT)
    before = pid.integral
    pid.update(1.0, DT, freeze_integral=True)
    assert pid.integral == before


def test_reset_forgets_history():
    pid = Pid(1.0, 1.0, 1.0)
    for _ in range(10):
        pid.update(1.0, DT)
    pid.reset()
    assert pid.integral == 0.0
    assert pid.update(0.0, DT) == 0.0       # no stale derivative either


@pytest.mark.parametrize("bad", [dict(error=math.nan), dict(error=math.inf), dict(dt=0.0), dict(dt=-DT),
                                 dict(dt=math.nan), dict(ff=math.nan), dict(derivative=math.nan)])
def test_bad_input_returns_the_last_output_and_keeps_the_state(bad):
    pid = Pid(1.0, 2.0, 0.1, d_cutoff_hz=20.0)
    for _ in range(5):
        last = pid.update(0.3, DT)
    integral = pid.integral
    args = dict(error=0.3, dt=DT, ff=0.0, derivative=None)
    args.update(bad)
    assert pid.update(args["error"], args["dt"], ff=args["ff"], derivative=args["derivative"]) == last
    assert pid.integral == integral
    # and the next good sample carries on as if nothing happened
    assert math.isfinite(pid.update(0.3, DT))


def test_bad_gains_and_limits_are_clear_errors():
    with pytest.raises(ValueError, match="kp"):
        Pid(math.nan, 0.0, 0.0)
    with pytest.raises(ValueError, match="out_min"):
        Pid(1.0, 0.0, 0.0, out_min=1.0, out_max=0.0)
    with pytest.raises(ValueError, match="i_limit"):
        Pid(1.0, 0.0, 0.0, i_limit=-1.0)
    with pytest.raises(ValueError, match="d_cutoff"):
        Pid(1.0, 0.0, 0.0, d_cutoff_hz=-5.0)


def test_setters_change_the_response():
    pid = Pid(1.0, 0.0, 0.0)
    pid.set_gains(3.0, 0.0, 0.0)
    pid.set_output_limits(-0.5, 0.5)
    assert pid.update(0.1, DT) == pytest.approx(0.3)
    assert pid.update(1.0, DT) == 0.5
