"""Horizontal position and velocity loops (TRACK and HOLD): position error -> NE acceleration demand.

As PX4's mc_pos_control (PositionControl): a P on the position error gives a velocity
setpoint, the feed-forward velocity is added (TRACK: the target's estimated velocity,
so the vehicle moves with it instead of lagging), a PID on the velocity error gives an
acceleration demand, the feed-forward acceleration is added, and the horizontal
magnitude is limited.  The limits act on the vector (the direction is kept).

TRACK and HOLD run the same loops; only the meaning of the inputs changes:
  TRACK: pos_err = the target's position relative to the vehicle, vel_ff / acc_ff = the
         target's estimated velocity / acceleration;
  HOLD:  pos_err = held point - dead-reckoned (flow) position, feed-forwards zero.
The paper's "target position tracking" PID (section IV.B) becomes this P-PID cascade
with feed-forward (deviation noted in docs/control.md).
"""
from __future__ import annotations

import math

from .pid import Pid

__all__ = ["HorizontalControl"]

Vec2 = tuple[float, float]


def _limit_norm(x: float, y: float, limit: float) -> Vec2:
    n = math.hypot(x, y)
    if n > limit:
        s = limit / n
        return x * s, y * s
    return x, y


class HorizontalControl:
    __slots__ = ("_pos_p", "_vel_max", "_acc_max", "_pid_n", "_pid_e", "_prev_vel", "_has_prev", "vel_sp")

    def __init__(self, pos_p: float = 1.8, vel_pid: tuple[float, float, float] = (4.0, 1.0, 0.0), *,
                 vel_i_limit: float = 2.0, vel_max: float = 2.0, acc_max: float = 5.5,
                 d_cutoff_hz: float = 10.0) -> None:
        kp, ki, kd = vel_pid
        self._pid_n = Pid(kp, ki, kd, i_limit=vel_i_limit, d_cutoff_hz=d_cutoff_hz)
        self._pid_e = Pid(kp, ki, kd, i_limit=vel_i_limit, d_cutoff_hz=d_cutoff_hz)
        self._pos_p = 0.0
        self._vel_max = math.inf
        self._acc_max = math.inf
        self.set_position_gain(pos_p)
        self.set_limits(vel_max, acc_max)
        self._prev_vel = (0.0, 0.0)
        self._has_prev = False
        self.vel_sp: Vec2 = (0.0, 0.0)

    def set_position_gain(self, pos_p: float) -> None:
        if not (math.isfinite(pos_p) and pos_p >= 0.0):
            raise ValueError(f"HorizontalControl position gain must be finite and >= 0, got {pos_p!r}")
        self._pos_p = float(pos_p)

    def set_velocity_gains(self, kp: float, ki: float, kd: float, i_limit: float | None = None) -> None:
        for pid in (self._pid_n, self._pid_e):
            pid.set_gains(kp, ki, kd)
            if i_limit is not None:
                pid.set_integrator_limit(i_limit)

    def set_limits(self, vel_max: float, acc_max: float) -> None:
        if not (vel_max > 0.0 and acc_max > 0.0):
            raise ValueError(f"HorizontalControl limits must be > 0, got vel_max={vel_max!r}, acc_max={acc_max!r}")
        self._vel_max = float(vel_max)
        self._acc_max = float(acc_max)
        # per-axis output limits so the PIDs' conditional integration stops at the limit
        self._pid_n.set_output_limits(-acc_max, acc_max)
        self._pid_e.set_output_limits(-acc_max, acc_max)

    def reset(self) -> None:
        self._pid_n.reset()
        self._pid_e.reset()
        self._has_prev = False
        self.vel_sp = (0.0, 0.0)

    def update(self, pos_err_ne: Vec2, vel_ne: Vec2, vel_ff_ne: Vec2, acc_ff_ne: Vec2, dt: float,
               *, freeze_integral: bool = False) -> Vec2:
        """Horizontal acceleration demand (north, east) [m/s^2]."""
        # position P -> velocity setpoint (the feedback part limited, the feed-forward not:
        # the vehicle must be allowed to keep up with a fast target)
        fb_n, fb_e = _limit_norm(self._pos_p * pos_err_ne[0], self._pos_p * pos_err_ne[1], self._vel_max)
        vsp_n = fb_n + vel_ff_ne[0]
        vsp_e = fb_e + vel_ff_ne[1]
        self.vel_sp = (vsp_n, vsp_e)
        vn, ve = vel_ne
        # velocity PID, derivative on the measured velocity (no kick when the setpoint jumps)
        if self._has_prev and dt > 0.0:
            dn = -(vn - self._prev_vel[0]) / dt
            de = -(ve - self._prev_vel[1]) / dt
        else:
            dn = de = 0.0
        if dt > 0.0:
            self._prev_vel = (vn, ve)
            self._has_prev = True
        a_n = self._pid_n.update(vsp_n - vn, dt, derivative=dn, ff=acc_ff_ne[0], freeze_integral=freeze_integral)
        a_e = self._pid_e.update(vsp_e - ve, dt, derivative=de, ff=acc_ff_ne[1], freeze_integral=freeze_integral)
        return _limit_norm(a_n, a_e, self._acc_max)
