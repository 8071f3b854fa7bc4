"""Attitude loop: quaternion attitude error -> body-rate setpoints.

As PX4's mc_att_control (AttitudeControl, after Brescianini, Hehn and D'Andrea 2013,
"Nonlinear quadrocopter attitude control"): the tilt (thrust direction) is corrected
first at full gain and the yaw only with the weight ``yaw_weight`` (reduced yaw
priority, because yaw authority comes from the rotors' small reaction torque); the
error quaternion's vector part times two, by per-axis P gains, gives the rate setpoint,
then the rate limits.  The paper (section IV.B) specifies PIDs on roll, pitch and yaw
angles; a P on the quaternion error followed by the rate PIDs of rate.py is the same
cascade without Euler singularities (our deviation, see docs/control.md).

Quaternions are (w, x, y, z), Hamilton, body -> NED.  Plain floats; the product and eq. 1 are
autopilot.geometry's (the one copy the estimator and the vision code use too).
"""
from __future__ import annotations

import math

# the one copy of the quaternion product and eq. 1 (autopilot.geometry), re-exported here
from autopilot.geometry import quat_from_euler, quat_mul

__all__ = ["AttitudeControl", "quat_mul", "quat_conj", "quat_from_euler", "quat_to_euler", "quat_rotate"]

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_to_euler(q: Quat) -> Vec3:
    """Body-to-NED quaternion -> (roll, pitch, yaw), Z-Y-X (eq. 1)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """R(q) v: a body vector expressed in NED."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def _body_z_in_ned(q: Quat) -> Vec3:
    w, x, y, z = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _shortest_rotation(u: Vec3, v: Vec3) -> Quat:
    """Unit quaternion rotating unit vector u onto unit vector v (u, v not opposite)."""
    cx = u[1] * v[2] - u[2] * v[1]
    cy = u[2] * v[0] - u[0] * v[2]
    cz = u[0] * v[1] - u[1] * v[0]
    w = 1.0 + u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
    return (w / n, cx / n, cy / n, cz / n)


class AttitudeControl:
    """P control on the quaternion error with reduced yaw priority and rate limits."""

    __slots__ = ("_gain", "_yaw_weight", "_rate_limit")

    def __init__(self, gains: Vec3 = (7.0, 7.0, 3.0), *, yaw_weight: float = 0.4,
                 rate_limits: Vec3 = (6.0, 6.0, 2.0)) -> None:
        self._gain = (0.0, 0.0, 0.0)
        self._yaw_weight = 1.0
        self._rate_limit = (math.inf,) * 3
        self.set_gains(gains)
        self.set_yaw_weight(yaw_weight)
        self.set_rate_limits(rate_limits)

    def set_gains(self, gains: Vec3) -> None:
        if not all(math.isfinite(g) and g >= 0.0 for g in gains):
            raise ValueError(f"AttitudeControl gains must be finite and >= 0, got {gains!r}")
        self._gain = tuple(float(g) for g in gains)

    def set_yaw_weight(self, yaw_weight: float) -> None:
        if not (0.0 <= yaw_weight <= 1.0):
            raise ValueError(f"AttitudeControl yaw_weight must be in [0, 1], got {yaw_weight!r}")
        self._yaw_weight = float(yaw_weight)

    def set_rate_limits(self, rate_limits: Vec3) -> None:
        if not all(lim > 0.0 for lim in rate_limits):
            raise ValueError(f"AttitudeControl rate limits must be > 0, got {rate_limits!r}")
        self._rate_limit = tuple(float(v) for v in rate_limits)

    def update(self, q_sp: Quat, q: Quat, yawrate_ff: float = 0.0) -> Vec3:
        """Body-rate setpoint (p, q, r) [rad/s] that turns attitude ``q`` toward ``q_sp``."""
        # reduced attitude: the rotation that tilts the current thrust axis onto the desired one
        e_z = _body_z_in_ned(q)
        e_z_d = _body_z_in_ned(q_sp)
        q_red = _shortest_rotation(e_z, e_z_d)
        if abs(q_red[1]) > 1.0 - 1e-5 or abs(q_red[2]) > 1.0 - 1e-5:
            q_red = q_sp                      # thrust axes opposite: no unique tilt, take the full attitude
        else:
            q_red = quat_mul(q_red, q)        # the desired attitude with the current heading
        # the yaw part that remains, applied only with the yaw weight
        q_mix = quat_mul(quat_conj(q_red), q_sp)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        mw = min(1.0, max(-1.0, q_mix[0]))
        mz = min(1.0, max(-1.0, q_mix[3]))
        yw = self._yaw_weight
        q_des = quat_mul(q_red, (math.cos(yw * math.acos(mw)), 0.0, 0.0, math.sin(yw * math.asin(mz))))
        # the error in the body frame
        qe = quat_mul(quat_conj(q), q_des)
        sign = 2.0 if qe[0] >= 0.0 else -2.0
        kr, kp, ky = self._gain
        # yaw gain divided by the weight so the final yaw response keeps MC_YAW_P (as PX4)
        ky_eff = ky / yw if yw > 1e-6 else 0.0
        rates = [sign * qe[1] * kr, sign * qe[2] * kp, sign * qe[3] * ky_eff]
        if yawrate_ff != 0.0:
            # a yaw rate about the NED down axis, expressed in the body frame
            zb = quat_rotate(quat_conj(q), (0.0, 0.0, 1.0))
            rates[0] += zb[0] * yawrate_ff
            rates[1] += zb[1] * yawrate_ff
            rates[2] += zb[2] * yawrate_ff
        lr, lp, ly = self._rate_limit
        return (min(lr, max(-lr, rates[0])), min(lp, max(-lp, rates[1])), min(ly, max(-ly, rates[2])))
