"""Horizontal position and velocity loops (TRACK and HOLD): position error -> NE acceleration demand.

As PX4's mc_pos_control (PositionControl): a PI on the position error (the I only near
the setpoint) gives a velocity setpoint, the feed-forward velocity is added (TRACK: the target's estimated velocity,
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
    __slots__ = ("_pos_p", "_pos_i", "_i_zone", "_pos_integral", "_vel_max", "_acc_max", "_pid_n", "_pid_e", "_prev_vel", "_has_prev", "vel_sp",
                 "limited")

    def __init__(self, pos_p: float = 1.8, vel_pid: tuple[float, float, float] = (4.0, 0.0, 0.0), *,
                 pos_i: float = 0.6, pos_i_zone: float = 0.15, pos_i_limit: float = 1.0,
                 vel_i_limit: float = 2.0, vel_max: float = 2.0, acc_max: float = 5.5,
                 d_cutoff_hz: float = 10.0) -> None:
        kp, ki, kd = vel_pid
        self._pid_n = Pid(kp, ki, kd, i_limit=vel_i_limit, d_cutoff_hz=d_cutoff_hz)
        self._pid_e = Pid(kp, ki, kd, i_limit=vel_i_limit, d_cutoff_hz=d_cutoff_hz)
        self._pos_p = 0.0
        self._pos_i = 0.0
        self._i_zone = 0.0
        self._pos_integral = [0.0, 0.0, 1.0]     # north, east, limit [m/s]
        self.set_position_integrator(pos_i, pos_i_zone, pos_i_limit)
        self._vel_max = math.inf
        self._acc_max = math.inf
        self.set_position_gain(pos_p)
        self.set_limits(vel_max, acc_max)
        self._prev_vel = (0.0, 0.0)
        self._has_prev = False
        self.vel_sp: Vec2 = (0.0, 0.0)
        self.limited = False          # the last demand was cut by the acceleration limit

    def set_position_gain(self, pos_p: float) -> None:
        if not (math.isfinite(pos_p) and pos_p >= 0.0):
            raise ValueError(f"HorizontalControl position gain must be finite and >= 0, got {pos_p!r}")
        self._pos_p = float(pos_p)

    def set_position_integrator(self, pos_i: float, zone: float, limit: float) -> None:
        """I on the position error, integrated only within ``zone`` metres of the setpoint.

        The integrator sits in the position loop, not the velocity loop, because a
        velocity integrator also integrates -v over a reposition (it "remembers" the
        distance flown, 1 m x ki) and then creeps back for many seconds; the zone keeps a
        large step or a target acquisition from winding it up.  0 zone = everywhere.
        """
        for name, value in (("pos_i", pos_i), ("zone", zone), ("limit", limit)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"HorizontalControl.{name} must be finite and >= 0, got {value!r}")
        self._pos_i = float(pos_i)
        self._i_zone = float(zone)
        self._pos_integral[2] = float(limit)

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
        # no per-axis output limits: clipping each axis would turn the demand; the vector
        # limit is applied after, and the integrators hold while it binds (self.limited)

    def reset(self) -> None:
        self._pid_n.reset()
        self._pid_e.reset()
        self._pos_integral[0] = self._pos_integral[1] = 0.0
        self._has_prev = False
        self.vel_sp = (0.0, 0.0)
        self.limited = False

    def update(self, pos_err_ne: Vec2, vel_ne: Vec2, vel_ff_ne: Vec2, acc_ff_ne: Vec2, dt: float,
               *, freeze_integral: bool = False) -> Vec2:
        """Horizontal acceleration demand (north, east) [m/s^2].

        ``freeze_integral``: hold the velocity integrators, e.g. while a downstream limit
        (tilt) cut the last demand; they also hold while this loop's own limit binds.
        """
        # position P -> velocity setpoint (the feedback part limited, the feed-forward not:
        # the vehicle must be allowed to keep up with a fast target)
        en, ee = pos_err_ne
        integral = self._pos_integral
        if (self._pos_i > 0.0 and dt > 0.0 and not freeze_integral and not self.limited
                and (self._i_zone == 0.0 or math.hypot(en, ee) < self._i_zone)):
            lim = integral[2]
            integral[0] = max(-lim, min(lim, integral[0] + self._pos_i * en * dt))
            integral[1] = max(-lim, min(lim, integral[1] + self._pos_i * ee * dt))
        fb_n, fb_e = _limit_norm(self._pos_p * en + integral[0], self._pos_p * ee + integral[1], self._vel_max)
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
        freeze = freeze_integral or self.limited
        a_n = self._pid_n.update(vsp_n - vn, dt, derivative=dn, ff=acc_ff_ne[0], freeze_integral=freeze)
        a_e = self._pid_e.update(vsp_e - ve, dt, derivative=de, ff=acc_ff_ne[1], freeze_integral=freeze)
        self.limited = math.hypot(a_n, a_e) > self._acc_max
        return _limit_norm(a_n, a_e, self._acc_max)
