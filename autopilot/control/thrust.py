"""Acceleration demand -> attitude setpoint and collective thrust (paper eqs. 13, 17, 18, corrected).

Eq. 13 (small Coriolis terms, yaw = 0), NED, u = acceleration of the vehicle:
    u_x = -cos(phi) sin(theta) F/m,   u_y = sin(phi) F/m,   u_z = g - cos(phi) cos(theta) F/m
It is right: the thrust acts along -z_body and the third column of eq. 1's R at yaw 0 is
(cos(phi) sin(theta), -sin(phi), cos(phi) cos(theta)), so a nose-down pitch (theta < 0)
accelerates the vehicle north.  Eq. 17 then drops a sign: substituting
F/m = (g - u_z) / (cos(phi) cos(theta)) gives u_x = -tan(theta) (g - u_z), not +.  Eq. 18's
theta_d = atan(u_x / (u_z - g)) is the inverse of the corrected eq. 17 (and of eq. 13),
so we keep eqs. 13 and 18 and correct eq. 17.

At any yaw psi the same holds in the heading frame (x forward, y right, level): rotate
the NED horizontal demand by -psi first (BRIEF).  The tilt of the thrust axis is
tan(tilt) = |u_h| / (g - u_z); limiting |u_h| to (g - u_z) tan(tilt_max) limits the tilt
exactly while keeping the vertical demand (altitude first).

Collective: T_i = cmd_i T_max is linear, so cmd = thr_hover (F/m) / g.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .attitude import quat_from_euler

__all__ = ["AttitudeSetpoint", "attitude_from_acceleration", "acceleration_from_attitude"]

# the thrust-axis demand never goes below this fraction of g (no commanded free fall)
_MIN_SPECIFIC_THRUST_G = 0.2


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    q: tuple[float, float, float, float]   # body -> NED
    roll: float
    pitch: float
    yaw: float
    thrust: float                          # collective 0..1
    acc_ne_used: tuple[float, float]       # the horizontal demand after the tilt limit [m/s^2]


def attitude_from_acceleration(acc_n: float, acc_e: float, acc_d: float, yaw: float, *,
                               gravity: float = 9.80665, thr_hover: float = 0.5,
                               tilt_max: float = math.radians(30.0), thr_min: float = 0.0,
                               thr_max: float = 1.0) -> AttitudeSetpoint:
    """Roll/pitch/yaw setpoint and collective for the NED acceleration demand (acc_d = u_z, down +)."""
    g = gravity
    # vertical demand first: keep at least a fraction of g along the thrust axis
    g_minus_uz = g - acc_d
    if g_minus_uz < _MIN_SPECIFIC_THRUST_G * g:
        g_minus_uz = _MIN_SPECIFIC_THRUST_G * g
    # tilt limit: |u_h| <= (g - u_z) tan(tilt_max)
    acc_h = math.hypot(acc_n, acc_e)
    acc_h_max = g_minus_uz * math.tan(tilt_max)
    if acc_h > acc_h_max:
        scale = acc_h_max / acc_h
        acc_n *= scale
        acc_e *= scale
    # rotate the horizontal demand into the heading frame (eqs. 13, 17, 18 hold for yaw = 0)
    cy, sy = math.cos(yaw), math.sin(yaw)
    u_x = cy * acc_n + sy * acc_e          # forward
    u_y = -sy * acc_n + cy * acc_e         # right
    pitch = math.atan(-u_x / g_minus_uz)   # eq. 18: theta_d = atan(u_x / (u_z - g)), u_z floored above
    roll = math.atan(u_y * math.cos(pitch) / g_minus_uz)   # eq. 18: phi_d = atan(u_y cos(theta) / (g - u_z))
    specific_thrust = g_minus_uz / (math.cos(roll) * math.cos(pitch))   # eq. 17: F/m = (g - u_z) / (c phi c theta)
    thrust = thr_hover * specific_thrust / g        # linear thrust map: cmd = thr_hover (F/m) / g
    if thrust > thr_max:
        thrust = thr_max
    elif thrust < thr_min:
        thrust = thr_min
    return AttitudeSetpoint(quat_from_euler(roll, pitch, yaw), roll, pitch, yaw, thrust, (acc_n, acc_e))


def acceleration_from_attitude(roll: float, pitch: float, yaw: float, specific_thrust: float,
                               gravity: float = 9.80665) -> tuple[float, float, float]:
    """The forward model the setpoint inverts: NED acceleration for an attitude and F/m.

    Eq. 13 generalised to any yaw (the thrust axis is the third column of eq. 1's R);
    at yaw 0 it is exactly eq. 13.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    u_n = -(cr * sp * cy + sr * sy) * specific_thrust   # eq. 13: u_x = -c phi s theta F/m at yaw 0
    u_e = -(cr * sp * sy - sr * cy) * specific_thrust   # eq. 13: u_y = s phi F/m at yaw 0
    u_d = gravity - cr * cp * specific_thrust            # eq. 13: u_z = g - c phi c theta F/m
    return u_n, u_e, u_d
