"""Height loop: hold the height above the target from the target's image size (eqs. 14-16, corrected)
blended with the rangefinder; output the vertical acceleration demand u_z (NED, down +).

Eq. 14, corrected (BRIEF): the pinhole camera gives the target's depth along the optical
axis from its image length eps [px], focal length f [px] and true length L [m]:
    Z = f L / eps                                                         # eq. 14
and, near the image centre, the height is h = Z cos(phi) cos(theta).  The paper's
differentiated form of eq. 14 is wrong and not used.
Eq. 15 is a PID on the size error e_eps = eps_d - eps, with eps_d = f L cos(phi) cos(theta) / h_sp.
Eq. 16, corrected: linearising Z(eps), dZ/deps = -f L / eps^2, so the height error is
    h_sp - h ~= -(f L / eps^2) cos(phi) cos(theta) e_eps                  # eq. 16
and the size PID scaled by f L / eps^2 is the linearised height PID: with NED's u_z
(down positive),
    u_z = (f L / eps^2) c(phi) c(theta) [Kp e_eps + Ki int e_eps] + Kd dh/dt  # eq. 16
(the paper's extra 2 f L / eps term came from the wrong derivative and is dropped; its
derivative term is taken on the measured climb rate).

One PID runs on the blended height error
    e_h = w e_h,vision + (1 - w) e_h,range     (w = TRK_Z_VIS_W in view, 0 out of view)
so the integrator is shared and the hand-over when the target leaves the image is bumpless.
The PID's derivative is d(e_h)/dt = dh_sp/dt - dh/dt: the setpoint ramp's rate is the
climb-rate feed-forward.

Set-point shaping: the tracked setpoint moves toward ``height_sp`` on a trapezoidal
velocity profile, at most at MPC_Z_VEL_MAX_UP / _DN and accelerating at MPC_Z_SP_ACC
(take-off is a smooth ramp, not a step); LAND (``height_sp`` None) moves
it down at the descent rate from wherever the vehicle is.
"""
from __future__ import annotations

import math

from .pid import Pid

__all__ = ["AltitudeControl", "vision_depth", "vision_height"]


def vision_depth(size_px: float, focal_px: float, length_m: float) -> float:
    """Depth of the target along the optical axis, Z = f L / eps (eq. 14, corrected)."""
    return focal_px * length_m / size_px   # eq. 14


def vision_height(size_px: float, focal_px: float, length_m: float, roll: float, pitch: float) -> float:
    """Height above the target, h = Z cos(phi) cos(theta) (near the image centre)."""
    return vision_depth(size_px, focal_px, length_m) * math.cos(roll) * math.cos(pitch)


class AltitudeControl:
    __slots__ = ("_pid", "_vel_up", "_vel_dn", "_err_max", "_acc_up", "_acc_dn", "_vis_w",
                 "_focal", "_length", "_sp", "_sp_valid", "_sp_rate", "_sp_acc", "vision_height")

    def __init__(self, gains: tuple[float, float, float] = (6.0, 2.0, 4.0), *, i_limit: float = 3.0,
                 vel_max_up: float = 0.6, vel_max_down: float = 0.5, err_max: float = 0.5,
                 acc_up_max: float = 4.0, acc_down_max: float = 3.0, vision_weight: float = 0.5,
                 focal_px: float = 160.0, target_length_m: float = 0.2, sp_acc: float = 1.0) -> None:
        kp, ki, kd = gains
        self._pid = Pid(kp, ki, kd, i_limit=i_limit)
        self._vel_up = self._vel_dn = self._err_max = 1.0
        self._acc_up = self._acc_dn = 1.0
        self._sp_acc = 1.0
        self._vis_w = 0.0
        self._focal = focal_px
        self._length = target_length_m
        self.set_limits(vel_max_up, vel_max_down, err_max, acc_up_max, acc_down_max, sp_acc)
        self.set_vision(vision_weight, focal_px, target_length_m)
        self._sp = 0.0
        self._sp_valid = False
        self._sp_rate = 0.0
        self.vision_height: float | None = None

    # -- setters -------------------------------------------------------------------
    def set_gains(self, kp: float, ki: float, kd: float, i_limit: float | None = None) -> None:
        self._pid.set_gains(kp, ki, kd)
        if i_limit is not None:
            self._pid.set_integrator_limit(i_limit)

    def set_limits(self, vel_max_up: float, vel_max_down: float, err_max: float,
                   acc_up_max: float, acc_down_max: float, sp_acc: float = 1.0) -> None:
        values = dict(vel_max_up=vel_max_up, vel_max_down=vel_max_down, err_max=err_max,
                      acc_up_max=acc_up_max, acc_down_max=acc_down_max, sp_acc=sp_acc)
        for name, value in values.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"AltitudeControl.{name} must be finite and > 0, got {value!r}")
        self._vel_up, self._vel_dn, self._err_max = vel_max_up, vel_max_down, err_max
        self._acc_up, self._acc_dn = acc_up_max, acc_down_max
        self._sp_acc = sp_acc
        # u_z is down-positive: climbing is negative
        self._pid.set_output_limits(-acc_up_max, acc_down_max)

    def set_vision(self, weight: float, focal_px: float, target_length_m: float) -> None:
        if not (0.0 <= weight <= 1.0):
            raise ValueError(f"AltitudeControl vision weight must be in [0, 1], got {weight!r}")
        if not (focal_px > 0.0 and target_length_m > 0.0):
            raise ValueError("AltitudeControl focal length and target length must be > 0")
        self._vis_w, self._focal, self._length = float(weight), float(focal_px), float(target_length_m)

    @property
    def setpoint(self) -> float:
        """The ramped height setpoint being tracked [m]."""
        return self._sp

    def reset(self) -> None:
        self._pid.reset()
        self._sp_valid = False
        self._sp_rate = 0.0
        self.vision_height = None

    def update(self, height: float, climb_rate: float, dt: float, *, height_sp: float | None,
               descend_rate: float | None = None, target_size_px: float | None = None,
               roll: float = 0.0, pitch: float = 0.0, freeze_integral: bool = False) -> float:
        """Vertical acceleration demand u_z [m/s^2], NED (down positive)."""
        if not (dt > 0.0 and math.isfinite(height) and math.isfinite(climb_rate)):
            return self._pid.output
        if not self._sp_valid:
            self._sp = height
            self._sp_valid = True
        # -- set-point shaping (take-off ramp, landing descent)
        if height_sp is not None and math.isfinite(height_sp):
            # trapezoidal profile: accelerate at sp_acc up to the climb / descent limit and
            # brake in time to stop on height_sp (a bare rate-limited ramp ends in a
            # velocity step that the integrator turns into overshoot)
            remaining = height_sp - self._sp
            v_brake = math.sqrt(2.0 * self._sp_acc * abs(remaining))
            if remaining >= 0.0:
                rate_wanted = min(self._vel_up, v_brake)
            else:
                rate_wanted = -min(self._vel_dn, v_brake)
        else:
            rate = descend_rate if descend_rate is not None and math.isfinite(descend_rate) else 0.0
            rate_wanted = -max(0.0, rate)
            remaining = math.inf
        dv = self._sp_acc * dt
        rate = self._sp_rate
        rate = min(rate_wanted, rate + dv) if rate_wanted > rate else max(rate_wanted, rate - dv)
        step = rate * dt
        if abs(step) >= abs(remaining):         # arrive exactly
            step = remaining
            rate = 0.0
        self._sp += step
        sp_accel = (rate - self._sp_rate) / dt     # the profile's acceleration, fed forward
        self._sp_rate = rate
        # do not let the setpoint run away from a vehicle that cannot follow (on the ground)
        if self._sp < height - self._err_max:
            self._sp = height - self._err_max
        elif self._sp > height + self._err_max:
            self._sp = height + self._err_max

        # -- height error: rangefinder, blended with the target size when in view
        err_range = self._sp - height
        err = err_range
        self.vision_height = None
        if target_size_px is not None and math.isfinite(target_size_px) and target_size_px > 0.0 and self._vis_w > 0.0:
            tilt = math.cos(roll) * math.cos(pitch)
            fl = self._focal * self._length
            size_sp = fl * tilt / max(self._sp, 0.05)                   # eps_d for the height setpoint
            err_vision = -(fl / (target_size_px * target_size_px)) * tilt * (size_sp - target_size_px)  # eq. 16
            self.vision_height = fl * tilt / target_size_px             # eq. 14
            err = self._vis_w * err_vision + (1.0 - self._vis_w) * err_range
        if err > self._err_max:
            err = self._err_max
        elif err < -self._err_max:
            err = -self._err_max
        # the PID runs on the NED (down) error -e_h, so its output is u_z directly
        return self._pid.update(-err, dt, derivative=-(self._sp_rate - climb_rate), ff=-sp_accel,
                                freeze_integral=freeze_integral)
