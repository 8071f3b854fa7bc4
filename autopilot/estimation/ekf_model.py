"""Pure model functions of the EKF: rotations, nominal-state integration, Jacobians.

Everything here is plain floats and `math` (hot path: one call per IMU sample), except the
functions that fill a preallocated numpy matrix in place.  The state layout is documented
in docs/estimation.md; indices are the constants below.

The rotations and the camera's ray geometry (line of sight, the ground intersection of
eq. 7 in its exact pinhole form) are `autopilot.geometry`'s, the one copy the vision code
uses too; they are imported here so the filter reads them as `ekf_model.<name>`.
"""
from __future__ import annotations

import math

from autopilot.geometry import (Mat3, dcm_to_euler, line_of_sight, quat_from_euler, quat_from_rotvec,  # noqa: F401
                                quat_mul, quat_normalize, quat_to_dcm, ray_to_floor, rotate, rotate_t, wrap_pi)

# error-state indices (the attitude is a 3-vector rotation error in NED, see ekf.py)
I_TH = 0     # 0,1,2: attitude error (rotation vector, NED axes)
I_V = 3      # 3,4,5: velocity NED
I_P = 6      # 6,7,8: position NED
I_BG = 9     # 9,10,11: gyro bias, body
I_BAZ = 12   # 12: accelerometer z bias, body
I_R = 13     # 13,14: target minus vehicle, NED north/east
I_VT = 15    # 15,16: target velocity, NED north/east
N_STATES = 17


def tilt_from_accel(ax, ay, az):
    """Roll and pitch from a specific force at rest (accel reads (0, 0, -g) level).

    f_body = R^T (0, 0, -g)  ->  f = -g (-s(theta), c(theta) s(phi), c(theta) c(phi)).
    """
    roll = math.atan2(-ay, -az)
    pitch = math.atan2(ax, math.hypot(ay, az))
    return roll, pitch


def mag_heading(mx, my, mz, roll, pitch, declination):
    """Tilt-compensated heading (yaw of the body nose from true north) from a body field.

    Levels the field with Ry(pitch) Rx(roll) (the tilt part of eq. 1), then
    heading = atan2(-m_e, m_n) of the levelled field plus the declination.
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # Rx(roll) m, then Ry(pitch) of that: components in the yaw-only frame
    my1 = cr * my - sr * mz
    mz1 = sr * my + cr * mz
    mx2 = cp * mx + sp * mz1
    return wrap_pi(math.atan2(-my1, mx2) + declination)


def integrate_nominal(q, vel, pos, rel, tvel, gyro_c, accel_c, dt, gravity):
    """Strapdown step of the nominal state with bias-corrected gyro and accel.

    q <- q (x) Exp(w dt); a = R f + g e_d; p += v dt + a dt^2/2; v += a dt;
    target relative position r += (v_t - v_ne) dt (the target moves on the floor, constant
    velocity between samples: its random acceleration is the process noise).
    Returns (q, vel, pos, rel, acc_ned) with the acceleration evaluated at the start
    attitude (first-order; 250 Hz makes the difference sub-micro-g).
    """
    r = quat_to_dcm(q)
    an, ae, ad = rotate(r, accel_c[0], accel_c[1], accel_c[2])
    ad += gravity
    dq = quat_from_rotvec(gyro_c[0] * dt, gyro_c[1] * dt, gyro_c[2] * dt)
    q_new = quat_normalize(quat_mul(q, dq))
    vn, ve, vd = vel
    half_dt2 = 0.5 * dt * dt
    pos_new = (pos[0] + vn * dt + an * half_dt2,
               pos[1] + ve * dt + ae * half_dt2,
               pos[2] + vd * dt + ad * half_dt2)
    vel_new = (vn + an * dt, ve + ae * dt, vd + ad * dt)
    # mean vehicle velocity over the step, so r follows p exactly
    vn_mid, ve_mid = vn + 0.5 * an * dt, ve + 0.5 * ae * dt
    rel_new = (rel[0] + (tvel[0] - vn_mid) * dt, rel[1] + (tvel[1] - ve_mid) * dt)
    return q_new, vel_new, pos_new, rel_new, (an, ae, ad), r


def fill_transition(F, r: Mat3, f_ned, dt: float) -> None:
    """Fill the discrete error-state transition F = I + A dt in place.

    F must be a preallocated N_STATES x N_STATES identity whose entries below are the
    only ones that change.  Continuous model (attitude error d_theta in NED:
    R_true = (I + [d_theta x]) R):
      d_theta' = -R d_bg
      dv'      = -[R f x] d_theta - R[:, 2] d_baz
      dp'      = dv
      dr'      = dv_t - dv_ne
    """
    for i in range(3):
        for j in range(3):
            F[I_TH + i, I_BG + j] = -r[i][j] * dt
    fn, fe, fd = f_ned  # specific force in NED (R f), gravity not included
    # -[f x] = [[0, fd, -fe], [-fd, 0, fn], [fe, -fn, 0]]
    F[I_V + 0, I_TH + 1] = fd * dt
    F[I_V + 0, I_TH + 2] = -fe * dt
    F[I_V + 1, I_TH + 0] = -fd * dt
    F[I_V + 1, I_TH + 2] = fn * dt
    F[I_V + 2, I_TH + 0] = fe * dt
    F[I_V + 2, I_TH + 1] = -fn * dt
    F[I_V + 0, I_BAZ] = -r[0][2] * dt
    F[I_V + 1, I_BAZ] = -r[1][2] * dt
    F[I_V + 2, I_BAZ] = -r[2][2] * dt
    F[I_P + 0, I_V + 0] = dt
    F[I_P + 1, I_V + 1] = dt
    F[I_P + 2, I_V + 2] = dt
    F[I_R + 0, I_VT + 0] = dt
    F[I_R + 1, I_VT + 1] = dt
    F[I_R + 0, I_V + 0] = -dt
    F[I_R + 1, I_V + 1] = -dt


def fill_process_noise(Q, dt: float, gyro_noise, accel_noise, gyro_bias_rw, accel_bias_rw,
                       target_accel_noise) -> None:
    """Discrete process noise (diagonal white-noise densities times dt; random-acceleration
    block for the target: [[dt^3/3, dt^2/2], [dt^2/2, dt]] sigma^2 per axis).  In place."""
    qa = gyro_noise * gyro_noise * dt
    qv = accel_noise * accel_noise * dt
    qbg = gyro_bias_rw * gyro_bias_rw * dt
    qba = accel_bias_rw * accel_bias_rw * dt
    s2 = target_accel_noise * target_accel_noise
    for i in range(3):
        Q[I_TH + i, I_TH + i] = qa
        Q[I_V + i, I_V + i] = qv
        Q[I_BG + i, I_BG + i] = qbg
    Q[I_BAZ, I_BAZ] = qba
    for i in range(2):
        Q[I_R + i, I_R + i] = s2 * dt * dt * dt / 3.0
        Q[I_R + i, I_VT + i] = s2 * dt * dt / 2.0
        Q[I_VT + i, I_R + i] = s2 * dt * dt / 2.0
        Q[I_VT + i, I_VT + i] = s2 * dt


# ---------------------------------------------------------------- measurement models
# Each model returns the predicted measurement and fills the rows of a preallocated H.
# For a vector u_ned seen in the body, u_b = R^T u_ned; with R_true = (I + [d_theta x]) R,
# u_b_true = R^T u_ned + R^T [u_ned x] d_theta, so d(u_b)/d(d_theta) = R^T [u_ned x].

def _rt_cross_row(r: Mat3, row: int, ux, uy, uz):
    """Row `row` of R^T [u x] (as a 3-tuple)."""
    c0, c1, c2 = r[0][row], r[1][row], r[2][row]  # row of R^T = column of R
    # [u x] = [[0, -uz, uy], [uz, 0, -ux], [-uy, ux, 0]]
    return (c1 * uz - c2 * uy, -c0 * uz + c2 * ux, c0 * uy - c1 * ux)


def range_model(H, r: Mat3, pos_d: float):
    """Rangefinder: distance along body +z to the floor, d = h / R33 with h = -p_d.

    H (1 x N): dd/dp_d = -1/R33; the tilt enters through R33 = (R e3)_d, whose
    perturbation is (d_theta x R e3)_d = d_theta_n R23 - d_theta_e R13.
    Returns the predicted distance, or None when the body z axis does not meet the floor.
    """
    c = r[2][2]
    if c < 0.1:
        return None
    h = -pos_d
    d = h / c
    H.fill(0.0)
    H[0, I_P + 2] = -1.0 / c
    H[0, I_TH + 0] = -h * r[1][2] / (c * c)
    H[0, I_TH + 1] = h * r[0][2] / (c * c)
    return d


def body_velocity_model(H, r: Mat3, vel):
    """Flow-derived body velocity (v_x, v_y) = first two rows of R^T v_ned.  H is 2 x N."""
    vn, ve, vd = vel
    vb = rotate_t(r, vn, ve, vd)
    H.fill(0.0)
    for row in range(2):
        for j in range(3):
            H[row, I_V + j] = r[j][row]
        a, b, c = _rt_cross_row(r, row, vn, ve, vd)
        H[row, I_TH + 0] = a
        H[row, I_TH + 1] = b
        H[row, I_TH + 2] = c
    return vb[0], vb[1]


def velocity_ned_model(H):
    """Zero-velocity (fake) fusion: the measurement is v_ned itself.  H is 3 x N."""
    H.fill(0.0)
    for i in range(3):
        H[i, I_V + i] = 1.0


def target_body_vector(r: Mat3, rel_n, rel_e, pos_d):
    """Target minus vehicle in the body frame; the target is on the floor (down = 0)."""
    return rotate_t(r, rel_n, rel_e, -pos_d)


def line_of_sight_model(H, r: Mat3, rel_n, rel_e, pos_d, with_depth: bool):
    """Camera: normalised image coordinates (tan angle_x, tan angle_y) and optionally the depth.

    The exact pinhole form of eq. 7: the target t_b = R^T (r_n, r_e, h) seen in the body;
    tan(angle_x) = t_y / t_z, tan(angle_y) = -t_x / t_z (image x = body +y, image y = -x),
    depth along the optical axis Z = t_z (eq. 14 corrected: Z = f L / eps).
    H has 2 (or 3 with depth) rows.  Returns the predicted tuple or None if the target is
    not in front of the camera.
    """
    rn, re, rd = rel_n, rel_e, -pos_d
    tx, ty, tz = rotate_t(r, rn, re, rd)
    if tz < 0.05:
        return None
    H.fill(0.0)
    inv_z = 1.0 / tz
    # d t_b / d state: rel_n -> column 0 of R^T, rel_e -> column 1, pos_d -> -column 2,
    # d_theta -> R^T [t_ned x] (_rt_cross_row's expressions). Written out, not looped: the
    # products and sums of the loop form in its order (0.0 + first term, then the second;
    # a zero coefficient's term skipped as it skipped it), so the same values bit for bit
    # (tests/autopilot/test_los_model.py), at a fraction of the interpreter's work
    r0, r1, r2 = r
    a0, a1, a2 = r0[0], r1[0], r2[0]
    b0, b1, b2 = r0[1], r1[1], r2[1]
    c0, c1, c2 = r0[2], r1[2], r2[2]
    tha = (a1 * rd - a2 * re, -a0 * rd + a2 * rn, a0 * re - a1 * rn)
    thb = (b1 * rd - b2 * re, -b0 * rd + b2 * rn, b0 * re - b1 * rn)
    thc = (c1 * rd - c2 * re, -c0 * rd + c2 * rn, c0 * re - c1 * rn)
    # u1 = ty / tz: du1/dt = (0, 1/z, -ty/z^2); u2 = -tx / tz: du2/dt = (-1/z, 0, tx/z^2)
    _set_los_row(H, 0, _los_row(inv_z, (b0, b1, b2), thb, -ty * inv_z * inv_z, (c0, c1, c2), thc))
    _set_los_row(H, 1, _los_row(-inv_z, (a0, a1, a2), tha, tx * inv_z * inv_z, (c0, c1, c2), thc))
    if with_depth:
        # the depth Z = t_z: du/dt = (0, 0, 1)
        _set_los_row(H, 2, (0.0 + 1.0 * c0, 0.0 + 1.0 * c1, 0.0 + 1.0 * -c2,
                            0.0 + 1.0 * thc[0], 0.0 + 1.0 * thc[1], 0.0 + 1.0 * thc[2]))
        return ty * inv_z, -tx * inv_z, tz
    return ty * inv_z, -tx * inv_z


def _los_row(k, e, the, cz, c, thc):
    """One line-of-sight Jacobian row, du/dt = (0 or k, k or 0, cz) in the camera frame, through
    its axis ``e`` (position and target columns) and ``the`` (attitude columns), plus ``cz``
    times the optical axis ``c`` / ``thc``: the loop form's products and sums in its order
    (a zero ``cz`` term is left out, as the loop skips a zero derivative)."""
    if cz != 0.0:
        return (0.0 + k * e[0] + cz * c[0], 0.0 + k * e[1] + cz * c[1], 0.0 + k * -e[2] + cz * -c[2],
                0.0 + k * the[0] + cz * thc[0], 0.0 + k * the[1] + cz * thc[1], 0.0 + k * the[2] + cz * thc[2])
    return (0.0 + k * e[0], 0.0 + k * e[1], 0.0 + k * -e[2], 0.0 + k * the[0], 0.0 + k * the[1], 0.0 + k * the[2])


def _set_los_row(H, m: int, row) -> None:
    """Row m of the line-of-sight H: (rel_n, rel_e, pos_d, d_theta 0..2)."""
    H[m, I_R + 0] = row[0]
    H[m, I_R + 1] = row[1]
    H[m, I_P + 2] = row[2]
    H[m, I_TH + 0] = row[3]
    H[m, I_TH + 1] = row[4]
    H[m, I_TH + 2] = row[5]


def target_course_model(H, tvel_n, tvel_e, yaw):
    """Arrow heading relative to the nose as a measurement of the target's course:
    h = atan2(v_te, v_tn) - yaw (level approximation); H is 1 x N."""
    s2 = tvel_n * tvel_n + tvel_e * tvel_e
    H.fill(0.0)
    H[0, I_VT + 0] = -tvel_e / s2
    H[0, I_VT + 1] = tvel_n / s2
    H[0, I_TH + 2] = -1.0
    return wrap_pi(math.atan2(tvel_e, tvel_n) - yaw)


def ground_intersection(r: Mat3, ray_b, height: float):
    """Eq. 7 exact: a body ray rotated by the attitude, intersected with the floor.

    Returns the (north, east) offset of the ground point from the vehicle, or None when the
    ray does not point below the horizon.
    """
    if height <= 0.0:
        return None
    # a ray within ~0.06 degrees of the horizon would put the target a kilometre or more away
    return ray_to_floor(r, ray_b, height, 1e-3)


def yaw_of_quat(q) -> float:
    """``dcm_to_euler(quat_to_dcm(q))[2]`` from the two matrix elements it reads, with
    quat_to_dcm's expressions: the same value bit for bit, without the other seven elements,
    the roll and the pitch (the camera's course fusion needs the yaw alone)."""
    w, x, y, z = q
    return math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def heading_from_quat_z(q) -> float:
    """Angle of a rotation about body z given as a quaternion (w, x, y, z)."""
    w, x, y, z = q
    return wrap_pi(2.0 * math.atan2(z, w))
