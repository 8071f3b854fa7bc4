"""Body-rate loop: rate setpoints -> normalised torque commands for the mixer.

As PX4's mc_rate_control (RateControl): one PID per axis on the rate error, the
derivative taken on the measurement (minus the gyro's rate of change, filtered) so a
rate-setpoint step does not kick the motors, an optional feed-forward on the rate
setpoint, and integrators frozen while the mixer saturates (anti-windup).  The paper
(section IV.B, "attitude (roll, pitch, yaw)" PIDs) gives no inner rate loop; we add it,
as every flight stack does, because the motor lag makes a single angle PID on this
100 g airframe poorly damped.

This module imports nothing but ``pid``: the SITL reuses it when it plays a
flight-control board.
"""
from __future__ import annotations

import math

from .pid import Pid

__all__ = ["RateControl"]

Vec3 = tuple[float, float, float]


class RateControl:
    """Three PIDs on (p, q, r); output (roll, pitch, yaw) torque, each limited to +-1."""

    __slots__ = ("_pids", "_ff", "_prev_rates", "_has_prev", "_output")

    def __init__(self, gains: tuple[Vec3, Vec3, Vec3] = ((0.04, 0.06, 0.0012),) * 2 + ((0.15, 0.1, 0.0),),
                 *, i_limits: Vec3 = (0.15, 0.15, 0.15), d_cutoff_hz: float = 40.0,
                 feed_forward: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self._pids = tuple(Pid(kp, ki, kd, i_limit=lim, out_min=-1.0, out_max=1.0, d_cutoff_hz=d_cutoff_hz)
                           for (kp, ki, kd), lim in zip(gains, i_limits))
        self._ff = (0.0, 0.0, 0.0)
        self.set_feed_forward(feed_forward)
        self._prev_rates = (0.0, 0.0, 0.0)
        self._has_prev = False
        self._output = (0.0, 0.0, 0.0)

    # -- setters -------------------------------------------------------------------
    def set_gains(self, axis: int, kp: float, ki: float, kd: float) -> None:
        self._pids[axis].set_gains(kp, ki, kd)

    def set_integrator_limits(self, i_limits: Vec3) -> None:
        for pid, lim in zip(self._pids, i_limits):
            pid.set_integrator_limit(lim)

    def set_derivative_cutoff(self, d_cutoff_hz: float) -> None:
        for pid in self._pids:
            pid.set_derivative_cutoff(d_cutoff_hz)

    def set_feed_forward(self, feed_forward: Vec3) -> None:
        if not all(math.isfinite(v) and v >= 0.0 for v in feed_forward):
            raise ValueError(f"RateControl feed-forward gains must be finite and >= 0, got {feed_forward!r}")
        self._ff = tuple(float(v) for v in feed_forward)

    @property
    def integrals(self) -> Vec3:
        return tuple(pid.integral for pid in self._pids)

    def reset(self) -> None:
        for pid in self._pids:
            pid.reset()
        self._has_prev = False
        self._output = (0.0, 0.0, 0.0)

    def update(self, rates_sp: Vec3, rates: Vec3, dt: float, *, freeze_integral: bool = False) -> Vec3:
        """Normalised torque (roll, pitch, yaw) in -1..1 for the mixer."""
        p, q, r = rates
        if not (dt > 0.0) or not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r)):
            return self._output
        if self._has_prev:
            pp, pq, pr = self._prev_rates
            # derivative on the measurement: d(error)/dt = -d(rate)/dt for a constant setpoint
            d = (-(p - pp) / dt, -(q - pq) / dt, -(r - pr) / dt)
        else:
            d = (0.0, 0.0, 0.0)
        self._prev_rates = (p, q, r)
        self._has_prev = True
        pids = self._pids
        ff = self._ff
        out = (
            pids[0].update(rates_sp[0] - p, dt, derivative=d[0], ff=ff[0] * rates_sp[0], freeze_integral=freeze_integral),
            pids[1].update(rates_sp[1] - q, dt, derivative=d[1], ff=ff[1] * rates_sp[1], freeze_integral=freeze_integral),
            pids[2].update(rates_sp[2] - r, dt, derivative=d[2], ff=ff[2] * rates_sp[2], freeze_integral=freeze_integral),
        )
        self._output = out
        return out
