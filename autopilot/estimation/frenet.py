"""Frenet-Serret frame of a path (paper eqs. 9-12) and the attitude references it gives.

Plain floats and `math` (called at the control rate).  What differs from the paper:
- eq. 11's R_i^c = R_x(180 deg) [e_t e_n e_b]: we read [e_t e_n e_b] as the rows of the
  NED -> Frenet matrix and apply R_x(180 deg) only when the binormal points up (a left turn
  in NED), so that the reference frame is FRD-like (z toward the floor) for both turn
  directions; the paper's unconditional flip belongs to a z-up world frame.
- eq. 11's beta and alpha are the aerodynamic angles of the velocity *in the body frame*;
  with no body attitude given they are 0 (coordinated flight: body x along the tangent).
- where the frame is undefined (speed below `v_min`, or |v x a| small: hover, straight
  lines, acceleration parallel to the velocity) a frame with valid=False is returned: the
  tangent and its yaw/pitch only, curvature 0, no normal or binormal, never NaN.
"""
from __future__ import annotations

import math

from .ekf_model import quat_to_dcm, rotate_t
from .types import AttitudeReference, FrenetFrame


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _matmul(a, b):
    # unrolled: the same sums, in the same order, as the loops (frenet_frame; the control sample
    # runs _path_reference, which needs none of it)
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return ((a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22),
            (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22),
            (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22))


def frenet_frame(vel_ned, acc_ned, v_min: float = 0.1, cross_min: float = 1e-3,
                 body_q=None) -> FrenetFrame | None:
    """Frenet-Serret frame from a velocity and an acceleration (NED).

    Returns None below `v_min` (no tangent), a valid=False frame when |v x a| / |v| <
    `cross_min` (m/s^2 of normal acceleration: a straight line), otherwise the full frame.
    """
    # unpacked and checked without generator expressions (as _path_reference, which the control
    # sample runs, does: the two are held bit for bit by tests/autopilot/test_frenet_path.py)
    vx, vy, vz = vel_ned
    ax, ay, az = acc_ned
    vx, vy, vz, ax, ay, az = float(vx), float(vy), float(vz), float(ax), float(ay), float(az)
    isfinite = math.isfinite
    if not (isfinite(vx) and isfinite(vy) and isfinite(vz) and isfinite(ax) and isfinite(ay) and isfinite(az)):
        raise ValueError(f"frenet_frame: non-finite input vel={vel_ned!r} acc={acc_ned!r}")
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)                       # eq. 9
    if speed < v_min:
        return None
    t = (vx / speed, vy / speed, vz / speed)                              # eq. 10: e_t
    yaw_t = math.atan2(t[1], t[0])
    pitch_t = math.atan2(-t[2], math.hypot(t[0], t[1]))  # climb (up = -down) pitches the nose up
    a_t = ax * t[0] + ay * t[1] + az * t[2]
    vxa = _cross((vx, vy, vz), (ax, ay, az))
    n_vxa = _norm(vxa)
    if n_vxa / speed < cross_min:
        return FrenetFrame(False, speed, t, None, None, 0.0, (0.0, 0.0, 0.0), a_t, 0.0, 0.0,
                           0.0, pitch_t, yaw_t, None)
    b = (vxa[0] / n_vxa, vxa[1] / n_vxa, vxa[2] / n_vxa)                 # eq. 10: e_b
    n = _cross(b, t)                                                      # eq. 10: e_n
    kappa = n_vxa / (speed * speed * speed)
    a_c = speed * speed * kappa
    centripetal = (a_c * n[0], a_c * n[1], a_c * n[2])
    # eq. 11: R_i^c (NED -> Frenet), rows e_t, e_n, e_b, flipped by R_x(180 deg) when the
    # binormal points up so that the reference z axis points down (FRD)
    if b[2] < 0.0:
        r_i_c = (t, (-n[0], -n[1], -n[2]), (-b[0], -b[1], -b[2]))
    else:
        r_i_c = (t, n, b)
    # eq. 11: beta = asin(v_y / V), alpha = atan(v_z / v_x) of the velocity in the body
    if body_q is not None:
        vb = rotate_t(quat_to_dcm(body_q), vx, vy, vz)
        beta = math.asin(max(-1.0, min(1.0, vb[1] / speed)))
        alpha = math.atan2(vb[2], vb[0])
    else:
        beta = alpha = 0.0
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    ry_a_t = ((ca, 0.0, -sa), (0.0, 1.0, 0.0), (sa, 0.0, ca))            # R_y(alpha)^T
    rz_mb_t = ((cb, -sb, 0.0), (sb, cb, 0.0), (0.0, 0.0, 1.0))           # R_z(-beta)^T
    r_c_r = _matmul(ry_a_t, rz_mb_t)                                      # eq. 11
    r = _matmul(r_c_r, r_i_c)                                             # eq. 11: R_i^r
    # eq. 12 (r_ij of the NED -> reference matrix, i.e. the transpose of body -> NED)
    roll = math.atan2(r[1][2], r[2][2])
    pitch = math.atan2(-r[0][2], math.hypot(r[1][2], r[2][2]))
    yaw = math.atan2(r[0][1], r[0][0])
    return FrenetFrame(True, speed, t, n, b, kappa, centripetal, a_t, beta, alpha, roll, pitch,
                       yaw, r)


# eq. 11's R_c^r = R_y(alpha)^T R_z(-beta)^T with alpha = beta = 0 (no body attitude): its first
# row, by frenet_frame's own expressions (_matmul's sums, in order), for _path_reference
_C0, _C1, _C2 = _matmul(((math.cos(0.0), 0.0, -math.sin(0.0)), (0.0, 1.0, 0.0), (math.sin(0.0), 0.0, math.cos(0.0))),
                        ((math.cos(0.0), -math.sin(0.0), 0.0), (math.sin(0.0), math.cos(0.0), 0.0), (0.0, 0.0, 1.0)))[0]


def _path_reference(vx: float, vy: float, vz: float, ax: float, ay: float, az: float, v_min: float,
                    cross_min: float):
    """What FrenetReference.update reads of ``frenet_frame((vx, vy, vz), (ax, ay, az), v_min,
    cross_min)`` (floats, no body attitude): None where that is None, else (yaw, tangent,
    curvature, centripetal, tangential_accel, speed), by frenet_frame's own statements (the
    same values bit for bit: tests/autopilot/test_frenet_path.py) without the FrenetFrame, the
    reference's roll and pitch and the rows of R_i^r the yaw does not read (every TRACK sample)."""
    isfinite = math.isfinite
    if not (isfinite(vx) and isfinite(vy) and isfinite(vz) and isfinite(ax) and isfinite(ay) and isfinite(az)):
        raise ValueError(f"frenet_frame: non-finite input vel={(vx, vy, vz)!r} acc={(ax, ay, az)!r}")
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)                       # eq. 9
    if speed < v_min:
        return None
    t = (vx / speed, vy / speed, vz / speed)                              # eq. 10: e_t
    a_t = ax * t[0] + ay * t[1] + az * t[2]
    vxa = _cross((vx, vy, vz), (ax, ay, az))
    n_vxa = _norm(vxa)
    if n_vxa / speed < cross_min:
        return math.atan2(t[1], t[0]), t, 0.0, (0.0, 0.0, 0.0), a_t, speed
    b = (vxa[0] / n_vxa, vxa[1] / n_vxa, vxa[2] / n_vxa)                 # eq. 10: e_b
    n = _cross(b, t)                                                      # eq. 10: e_n
    kappa = n_vxa / (speed * speed * speed)
    a_c = speed * speed * kappa
    centripetal = (a_c * n[0], a_c * n[1], a_c * n[2])
    if b[2] < 0.0:                                                        # eq. 11, as frenet_frame
        r1, r2 = (-n[0], -n[1], -n[2]), (-b[0], -b[1], -b[2])
    else:
        r1, r2 = n, b
    # eq. 12's yaw from the first row of R_i^r = R_c^r R_i^c
    r00 = _C0 * t[0] + _C1 * r1[0] + _C2 * r2[0]
    r01 = _C0 * t[1] + _C1 * r1[1] + _C2 * r2[1]
    return math.atan2(r01, r00), t, kappa, centripetal, a_t, speed


def tilt_for_acceleration(acc_n: float, acc_e: float, acc_d: float, yaw: float, gravity: float,
                          tilt_max: float):
    """Roll and pitch whose thrust (along -body z) gives the NED acceleration at this yaw.

    The exact form of eqs. 17-18 with the horizontal command rotated by the yaw first:
    a_x, a_y in the heading frame; pitch = atan(-a_x / (g - a_d)),
    roll = atan(a_y cos(pitch) / (g - a_d)); the total tilt is limited to tilt_max.
    """
    cy, sy = math.cos(yaw), math.sin(yaw)
    a_x = cy * acc_n + sy * acc_e
    a_y = -sy * acc_n + cy * acc_e
    vert = max(gravity - acc_d, 0.1 * gravity)
    h = math.hypot(a_x, a_y)
    h_max = vert * math.tan(tilt_max)
    if h > h_max:
        a_x, a_y = a_x * h_max / h, a_y * h_max / h
    pitch = math.atan2(-a_x, vert)
    roll = math.atan2(a_y * math.cos(pitch), vert)
    return roll, pitch


class FilteredDifferentiator:
    """Derivative of a 2-D signal through a first-order low-pass (cutoff in Hz).

    a_k = a_{k-1} + k (dv/dt - a_{k-1}), k = dt / (dt + 1 / (2 pi fc)); a repeated or
    backwards time restarts it.
    """

    def __init__(self, cutoff_hz: float = 2.0, max_gap_s: float = 0.5):
        self.set_cutoff(cutoff_hz)
        self.max_gap_s = max_gap_s
        self.reset()

    def set_cutoff(self, cutoff_hz: float) -> None:
        """Change the cutoff (the parameter TRK_FRENET_FC); the filter state is kept."""
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError(f"FilteredDifferentiator.cutoff_hz: {cutoff_hz!r} must be > 0")
        self.cutoff_hz = float(cutoff_hz)
        self.tau = 1.0 / (2.0 * math.pi * cutoff_hz)

    def reset(self) -> None:
        self._t = None
        self._v = (0.0, 0.0)
        self.value = (0.0, 0.0)

    def update(self, t_s: float, vn: float, ve: float):
        if not (math.isfinite(t_s) and math.isfinite(vn) and math.isfinite(ve)):
            return self.value
        if self._t is None or not 0.0 < t_s - self._t <= self.max_gap_s:
            self._t, self._v, self.value = t_s, (vn, ve), (0.0, 0.0)
            return self.value
        dt = t_s - self._t
        k = dt / (dt + self.tau)
        dn = (vn - self._v[0]) / dt
        de = (ve - self._v[1]) / dt
        an, ae = self.value
        self.value = (an + k * (dn - an), ae + k * (de - ae))
        self._t, self._v = t_s, (vn, ve)
        return self.value


class FrenetReference:
    """Yaw along the target's path and the roll/pitch feed-forward of its acceleration.

    Feed it the estimated target velocity (NED north/east) at the control rate; the
    acceleration comes from a FilteredDifferentiator.  Below `v_min` the yaw is held (no
    tangent) and the feed-forward is zero; on straight segments only the tangential part.
    """

    def __init__(self, *, v_min: float = 0.2, cross_min: float = 0.05, cutoff_hz: float = 2.0,
                 tilt_max: float = math.radians(30.0), gravity: float = 9.80665):
        self.v_min = v_min
        self.cross_min = cross_min
        self.tilt_max = tilt_max
        self.gravity = gravity
        self.diff = FilteredDifferentiator(cutoff_hz)
        self.reset()

    def reset(self, yaw: float = 0.0) -> None:
        self.diff.reset()
        self._yaw = yaw

    def update(self, t_s: float, target_vel_ne) -> AttitudeReference:
        vn, ve = float(target_vel_ne[0]), float(target_vel_ne[1])
        an, ae = self.diff.update(t_s, vn, ve)
        if not (math.isfinite(vn) and math.isfinite(ve)):
            return AttitudeReference(False, self._yaw, 0.0, 0.0, (0.0, 0.0), 0.0, 0.0)
        # frenet_frame((vn, ve, 0.0), (an, ae, 0.0), ...)'s values this reads (the same, bit for bit)
        frame = _path_reference(vn, ve, 0.0, float(an), float(ae), 0.0, self.v_min, self.cross_min)
        if frame is None:
            return AttitudeReference(False, self._yaw, 0.0, 0.0, (0.0, 0.0), 0.0, math.hypot(vn, ve))
        yaw, t, curvature, centripetal, tangential_accel, speed = frame
        self._yaw = yaw
        acc_n = centripetal[0] + tangential_accel * t[0]
        acc_e = centripetal[1] + tangential_accel * t[1]
        roll, pitch = tilt_for_acceleration(acc_n, acc_e, 0.0, yaw, self.gravity, self.tilt_max)
        return AttitudeReference(True, yaw, roll, pitch, (acc_n, acc_e), curvature, speed)
