"""Rotations and the camera's ray geometry, one copy for the onboard code (estimation, vision).

Quaternions are (w, x, y, z), Hamilton, body -> NED; R(q) is the body -> NED matrix
(v_ned = R v_body), the Z-Y-X Euler convention is eq. 1.  Plain floats and ``math`` only:
the estimator calls these once per IMU sample.  The SITL may use it through
``autopilot.vision``; it imports nothing of ``sitl`` or ``groundstation``.

Camera convention (BRIEF): the optical axis is body +z, image x is body +y and image y is
body -x, so a LANDING_TARGET's body line of sight is (-tan angle_y, tan angle_x, 1).
"""
from __future__ import annotations

import math

__all__ = ["Quaternion", "Mat3", "quat_normalize", "quat_mul", "quat_from_rotvec", "quat_to_dcm", "quat_from_euler",
           "dcm_to_euler", "wrap_pi", "rotate", "rotate_t", "rotation_matrix", "line_of_sight", "ray_to_floor"]

Quaternion = tuple[float, float, float, float]
Mat3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def quat_normalize(q):
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"quaternion {q!r} has no direction")
    if w < 0.0:  # keep the scalar part positive: one representative per attitude
        n = -n
    return (w / n, x / n, y / n, z / n)


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_from_rotvec(rx, ry, rz):
    """Exponential map: rotation vector [rad] -> unit quaternion."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-9:
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)  # first order, renormalised by callers
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), rx * s, ry * s, rz * s)


def quat_to_dcm(q) -> Mat3:
    """Body -> NED rotation matrix R(q) (v_ned = R v_body) of a unit quaternion."""
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def rotation_matrix(q: Quaternion) -> Mat3:
    """R(q), body to NED, for any finite non-zero q (normalised first: a quaternion read off
    a message need not be exactly unit)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"quaternion must be finite and non-zero, got {q!r}")
    return quat_to_dcm((w / n, x / n, y / n, z / n))


def quat_from_euler(roll, pitch, yaw):
    """Z-Y-X Euler angles (eq. 1: R = Rz(yaw) Ry(pitch) Rx(roll)) -> quaternion body->NED."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def dcm_to_euler(r: Mat3):
    """Z-Y-X Euler angles (roll, pitch, yaw) of a body->NED matrix (eq. 1)."""
    roll = math.atan2(r[2][1], r[2][2])
    pitch = math.asin(max(-1.0, min(1.0, -r[2][0])))
    yaw = math.atan2(r[1][0], r[0][0])
    return roll, pitch, yaw


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def rotate(r: Mat3, x, y, z):
    """R (x, y, z): body -> NED."""
    return (r[0][0] * x + r[0][1] * y + r[0][2] * z,
            r[1][0] * x + r[1][1] * y + r[1][2] * z,
            r[2][0] * x + r[2][1] * y + r[2][2] * z)


def rotate_t(r: Mat3, x, y, z):
    """R^T (x, y, z): NED -> body."""
    return (r[0][0] * x + r[1][0] * y + r[2][0] * z,
            r[0][1] * x + r[1][1] * y + r[2][1] * z,
            r[0][2] * x + r[1][2] * y + r[2][2] * z)


def line_of_sight(angle_x: float, angle_y: float) -> tuple[float, float, float]:
    """Body-frame direction to the target (z = 1) from LANDING_TARGET's angles (the BRIEF's
    convention, as ArduPilot reads it)."""
    return (-math.tan(angle_y), math.tan(angle_x), 1.0)


def ray_to_floor(r: Mat3, ray_b, height: float, min_down: float):
    """Eq. 7, exact form: the body ray rotated by the attitude R and scaled to reach the floor
    ``height`` below; its (north, east) offset from the vehicle, or None when the ray's NED
    down component is not above ``min_down`` (at or above the horizon, or too shallow to
    trust: the callers choose)."""
    dn, de, dd = rotate(r, ray_b[0], ray_b[1], ray_b[2])
    if dd <= min_down:
        return None
    s = height / dd              # eq. 7, exact: scale the NED ray to reach the floor
    return dn * s, de * s
