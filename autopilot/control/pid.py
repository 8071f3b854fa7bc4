"""One PID controller reused by every loop of the cascade.

Modelled on ArduPilot's AC_PID and PX4's PID library: proportional, integral with a
clamp and conditional integration (anti-windup), derivative on the error or on the
measurement (pass ``derivative=``) through a first-order low-pass filter, feed-forward,
and output limits.  Plain floats and ``math`` only: it runs several times per IMU
sample (250 Hz) on the hot path.

Anti-windup: the integrator is clamped to ``+-i_limit`` and, when the output is
saturated, it is not allowed to grow further in the direction of the saturation
(conditional integration / clamping), so it unwinds immediately once the error
changes sign.

Bad input (``dt <= 0``, NaN or infinite error / derivative / feed-forward) returns the
last output and leaves the state untouched, so one bad sample cannot poison the loop.
"""
from __future__ import annotations

import math

__all__ = ["Pid"]


def _finite(value: float) -> bool:
    return not (math.isnan(value) or math.isinf(value))


class Pid:
    """u = kp e + i + kd d_filtered + ff, limited to [out_min, out_max].

    ``i`` integrates ``ki e dt`` (the gain is applied before integration, as PX4
    does, so changing ki in flight does not jump the output).
    """

    __slots__ = (
        "kp", "ki", "kd", "i_limit", "out_min", "out_max", "d_cutoff_hz",
        "_integral", "_prev_error", "_d_filtered", "_has_prev", "_output", "_d_tau",
    )

    def __init__(
        self,
        kp: float = 0.0,
        ki: float = 0.0,
        kd: float = 0.0,
        *,
        i_limit: float = math.inf,
        out_min: float = -math.inf,
        out_max: float = math.inf,
        d_cutoff_hz: float = 0.0,
    ) -> None:
        self.set_gains(kp, ki, kd)
        self.set_integrator_limit(i_limit)
        self.set_output_limits(out_min, out_max)
        self.set_derivative_cutoff(d_cutoff_hz)
        self._integral = 0.0
        self._prev_error = 0.0
        self._d_filtered = 0.0
        self._has_prev = False
        self._output = 0.0

    # -- setters (validated: a bad gain is a clear error, never a silent NaN) ------
    def set_gains(self, kp: float, ki: float, kd: float) -> None:
        for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not _finite(float(value)):
                raise ValueError(f"Pid.{name} must be finite, got {value!r}")
        self.kp = float(kp)
        self.ki = float(ki)
        self.kd = float(kd)

    def set_integrator_limit(self, i_limit: float) -> None:
        i_limit = float(i_limit)
        if math.isnan(i_limit) or i_limit < 0.0:
            raise ValueError(f"Pid.i_limit must be >= 0, got {i_limit!r}")
        self.i_limit = i_limit

    def set_output_limits(self, out_min: float, out_max: float) -> None:
        out_min = float(out_min)
        out_max = float(out_max)
        if math.isnan(out_min) or math.isnan(out_max) or out_min > out_max:
            raise ValueError(f"Pid output limits must satisfy out_min <= out_max, got ({out_min!r}, {out_max!r})")
        self.out_min = out_min
        self.out_max = out_max

    def set_derivative_cutoff(self, d_cutoff_hz: float) -> None:
        """Cut-off of the derivative's first-order low-pass; 0 disables the filter."""
        d_cutoff_hz = float(d_cutoff_hz)
        if math.isnan(d_cutoff_hz) or d_cutoff_hz < 0.0:
            raise ValueError(f"Pid.d_cutoff_hz must be >= 0, got {d_cutoff_hz!r}")
        self.d_cutoff_hz = d_cutoff_hz
        # the filter's time constant, computed once (the same expression update() used per call)
        self._d_tau = 1.0 / (2.0 * math.pi * d_cutoff_hz) if d_cutoff_hz > 0.0 else 0.0

    # -- state -------------------------------------------------------------------
    @property
    def integral(self) -> float:
        return self._integral

    @property
    def output(self) -> float:
        return self._output

    def reset(self, integral: float = 0.0) -> None:
        """Forget the history; optionally preload the integrator (bumpless transfer)."""
        self._integral = max(-self.i_limit, min(self.i_limit, float(integral)))
        self._prev_error = 0.0
        self._d_filtered = 0.0
        self._has_prev = False
        self._output = 0.0

    # -- the loop ------------------------------------------------------------------
    def update(self, error: float, dt: float, *, derivative: float | None = None, ff: float = 0.0,
               freeze_integral: bool = False) -> float:
        """One step.

        ``derivative``: the time derivative of the error when the caller has a better
        one than differencing (derivative on measurement: pass ``-d(measurement)/dt``,
        e.g. minus the gyro rate, so setpoint steps do not kick the output).
        ``freeze_integral``: hold the integrator (e.g. on the ground).
        """
        # finiteness inline (it runs six times a sample): x - x is 0.0 for a finite x and NaN
        # for an infinite or NaN one
        if not (dt > 0.0 and dt - dt == 0.0 and error - error == 0.0 and ff - ff == 0.0):
            return self._output
        if derivative is None:
            d_raw = (error - self._prev_error) / dt if self._has_prev else 0.0
        elif derivative - derivative == 0.0:
            d_raw = derivative
        else:
            return self._output
        self._prev_error = error

        # first-order low-pass on the derivative (bilinear-free exponential form)
        if self.d_cutoff_hz > 0.0 and self._has_prev:
            alpha = dt / (dt + self._d_tau)
            self._d_filtered += alpha * (d_raw - self._d_filtered)
        else:
            self._d_filtered = d_raw
        self._has_prev = True

        p_term = self.kp * error
        d_term = self.kd * self._d_filtered
        unsat = p_term + self._integral + d_term + ff
        # min(out_max, max(out_min, unsat)), as the builtins compare
        out = unsat if unsat > self.out_min else self.out_min
        if not out < self.out_max:
            out = self.out_max

        # conditional integration: integrate unless the output is saturated and the
        # error would push it further into the saturation
        if self.ki != 0.0 and not freeze_integral:
            step = self.ki * error * dt
            if not ((unsat >= self.out_max and step > 0.0) or (unsat <= self.out_min and step < 0.0)):
                integral = self._integral + step
                if integral > self.i_limit:
                    integral = self.i_limit
                elif integral < -self.i_limit:
                    integral = -self.i_limit
                self._integral = integral

        self._output = out
        return out
