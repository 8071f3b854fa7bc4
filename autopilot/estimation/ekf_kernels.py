"""The EKF's covariance algebra per IMU sample, compiled with numba (cost only).

Three kernels replace runs of small numpy calls (each 0.5-1 us of call overhead on a 17x17
array, so the algebra itself was a small part of the time):

* ``propagate(P, r, fn, fe, fd, dt, qa, qv, qbg, qba, s2)``: P <- F P F^T + Q with F and Q
  exactly those of ``ekf_model.fill_transition`` / ``fill_process_noise``; F = I + A with A's
  25 non-zeros, so F P F^T = M + M A^T with M = P + A P (a few hundred multiply-adds
  instead of two dense 17x17 products).
* ``fuse_scalar(P, x, h, r_var, y, g2)``: a scalar update (S = h P h^T + r, gate
  y^2 / (g2 S) <= 1, x += K y, P <- P - K S K^T symmetrised), in place; returns (ratio, S).
* ``stats(P)``: the diagonal, whether P is finite and its largest asymmetry (``output``).
* ``health(P, q, aligned, limits)``: what ``output`` and ``flight_estimate`` read of them and
  of the attitude: the Euler angles, the stds and the ``healthy`` verdict.
* ``nominal(x, q, gyro, accel, dt, gravity)``: the nominal-state half of ``Ekf.predict_state``
  (bias correction and ``ekf_model.integrate_nominal``: R(q), the strapdown step, the
  quaternion's exponential map and normalisation), x updated in place; returns the new
  attitude, the corrected rates, the NED acceleration and R(q) for the covariance step.
* ``los(P, x, H, R, y, q, tau, u1, u2, depth, ang_var, depth_var, g2)``: the camera's line of
  sight (and depth) of ``Ekf.update_target`` after its checks, at the capture time: R(q), the
  model and H of ``ekf_model.line_of_sight_model`` (and ``Ekf._line_of_sight_at``'s velocity
  columns), the innovation and ``fuse_kernel.fuse_vector``, statement for statement; the
  attitude fold and the bookkeeping stay in ``Ekf._fused``.
* ``course(P, x, h, q_capture, q, rel_heading, r_var, g2)``: the arrow's course of
  ``Ekf._fuse_target_course`` after its speed check (the yaw at the capture, the model and its
  row, the wrapped innovation, ``fuse_scalar``, the attitude fold), statement for statement.
* ``target_update(P, x, H, R, y, h, q_capture, q, tau, u1, u2, depth, ..., with_course, rel_heading, ...)``:
  ``los``, the fold and the course of ``Ekf.update_target`` in one call (APCAM9), statement for
  statement as the three calls in that order; the bookkeeping stays in ``update_target``.
* ``range_update(P, x, h, q, distance, r_var, g2)`` and ``flow_update(P, x, H, R, y, q, vb, var, g2)``:
  ``Ekf.update_range`` / ``update_flow`` after their checks (R(q), the model and its rows, the
  innovation, ``fuse_scalar`` / ``fuse_vector``), statement for statement.
* ``fold(x, q)``: ``Ekf._fused``'s attitude-error fold (the updates that go through it).
* ``mag(P, x, h, q, m, declination, noise2, g2)``: the whole magnetic-heading update of
  ``Ekf.update_mag`` after its checks (Euler angles of the attitude, the tilt-compensated
  heading, the tilt-inflated noise, ``fuse_scalar``, the attitude error folded into the
  quaternion), the same arithmetic statement for statement (``ekf_model`` / ``geometry``
  are the reference); returns what the bookkeeping needs.

Off until ``enable()``: the numpy forms in ``ekf.py`` are the default, and quad-autopilot
enables the kernels for its ``sitl`` profile only. On a desktop beside the simulator the
~17 us a sample they save count; on a companion computer (``--profile hardware``) numba's
LLVM would cost about 140 MB of its memory for them (docs/performance.md).
``QUADTRACK_NO_NUMBA=1`` (or numba missing) keeps them off. ``tests/autopilot/test_ekf_kernels.py``
holds the two forms together. Cached on disk like ``sitl.dynamics_kernel`` (``make venv`` warms both).
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import KernelSet

from .ekf_model import I_BAZ, I_BG, I_P, I_R, I_TH, I_V, I_VT, N_STATES
from .fuse_kernel import fuse_vector

__all__ = ["KERNELS", "enable", "warm"]


def propagate(P, r, fn, fe, fd, dt, qa, qv, qbg, qba, s2):
    n = P.shape[0]
    rows = np.empty(25, np.int64)
    cols = np.empty(25, np.int64)
    vals = np.empty(25)
    k = 0
    for i in range(3):                       # d_theta' = -R d_bg
        for j in range(3):
            rows[k], cols[k], vals[k] = I_TH + i, I_BG + j, -r[i][j] * dt
            k += 1
    # dv' = -[R f x] d_theta - R e_3 d_baz
    rows[k], cols[k], vals[k] = I_V + 0, I_TH + 1, fd * dt
    rows[k + 1], cols[k + 1], vals[k + 1] = I_V + 0, I_TH + 2, -fe * dt
    rows[k + 2], cols[k + 2], vals[k + 2] = I_V + 1, I_TH + 0, -fd * dt
    rows[k + 3], cols[k + 3], vals[k + 3] = I_V + 1, I_TH + 2, fn * dt
    rows[k + 4], cols[k + 4], vals[k + 4] = I_V + 2, I_TH + 0, fe * dt
    rows[k + 5], cols[k + 5], vals[k + 5] = I_V + 2, I_TH + 1, -fn * dt
    k += 6
    for i in range(3):
        rows[k], cols[k], vals[k] = I_V + i, I_BAZ, -r[i][2] * dt
        k += 1
    for i in range(3):                       # dp' = dv
        rows[k], cols[k], vals[k] = I_P + i, I_V + i, dt
        k += 1
    for i in range(2):                       # dr' = dv_t - dv_ne
        rows[k], cols[k], vals[k] = I_R + i, I_VT + i, dt
        rows[k + 1], cols[k + 1], vals[k + 1] = I_R + i, I_V + i, -dt
        k += 2
    M = P.copy()                             # M = (I + A) P
    for e in range(k):
        a, b, v = rows[e], cols[e], vals[e]
        for j in range(n):
            M[a, j] += v * P[b, j]
    out = M.copy()                           # out = M (I + A)^T
    for e in range(k):
        a, b, v = rows[e], cols[e], vals[e]
        for i in range(n):
            out[i, a] += M[i, b] * v
    for i in range(3):                       # Q (fill_process_noise)
        out[I_TH + i, I_TH + i] += qa * dt
        out[I_V + i, I_V + i] += qv * dt
        out[I_BG + i, I_BG + i] += qbg * dt
    out[I_BAZ, I_BAZ] += qba * dt
    for i in range(2):
        out[I_R + i, I_R + i] += s2 * dt * dt * dt / 3.0
        out[I_R + i, I_VT + i] += s2 * dt * dt / 2.0
        out[I_VT + i, I_R + i] += s2 * dt * dt / 2.0
        out[I_VT + i, I_VT + i] += s2 * dt
    return out


def _dcm(qw, qx, qy, qz):
    """geometry.quat_to_dcm of a unit quaternion: R's nine entries, row-major (body -> NED)."""
    return (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy),
            2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx),
            2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy))


def _euler(qw, qx, qy, qz):
    """geometry.dcm_to_euler(geometry.quat_to_dcm(q)): (roll, pitch, yaw)."""
    r00, _r01, _r02, r10, _r11, _r12, r20, r21, r22 = _dcm(qw, qx, qy, qz)
    return math.atan2(r21, r22), math.asin(_max(-1.0, _min(1.0, -r20))), math.atan2(r10, r00)


def fuse_scalar(P, x, h, r_var, y, g2):
    n = P.shape[0]
    pht = np.zeros(n)
    for j in range(n):
        hj = h[j]
        if hj != 0.0:
            for i in range(n):
                pht[i] += P[i, j] * hj
    s = r_var
    for j in range(n):
        s += h[j] * pht[j]
    ratio = y * y / (g2 * s)
    if not ratio <= 1.0:
        return ratio, s
    gain = y / s
    inv_s = 1.0 / s
    for i in range(n):
        x[i] += pht[i] * gain
    for i in range(n):
        for j in range(i, n):
            a = 0.5 * ((P[i, j] - pht[i] * pht[j] * inv_s) + (P[j, i] - pht[j] * pht[i] * inv_s))
            P[i, j] = a
            P[j, i] = a
    return ratio, s


def stats(P):
    n = P.shape[0]
    d = np.empty(n)
    finite = True
    asym = 0.0
    for i in range(n):
        d[i] = P[i, i]
        for j in range(n):
            v = P[i, j]
            if not math.isfinite(v):
                finite = False
            a = abs(v - P[j, i])
            if a > asym:
                asym = a
    return d, finite, asym


def _rotvec_quat(rx, ry, rz):
    """geometry.quat_from_rotvec, statement for statement (the exponential map of a rotation
    vector): the magnetometer's attitude-error fold and the strapdown both use it."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-9:
        return 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    sa = math.sin(0.5 * angle) / angle
    return math.cos(0.5 * angle), rx * sa, ry * sa, rz * sa


def _min(a, b):           # builtins.min(a, b)
    return b if b < a else a


def _max(a, b):           # builtins.max(a, b)
    return b if b > a else a


def _wrap_pi(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def mag(P, x, h, qw, qx, qy, qz, mx, my, mz, declination, noise2, g2):
    """Ekf.update_mag from the Euler angles on. Returns (code, ratio, S, innovation, R, the
    measured heading, the estimated yaw, the quaternion's 4 values): code 0 rejected by the
    gate, 1 accepted, 2 accepted but the folded quaternion has no direction (the caller
    raises, as geometry.quat_normalize does)."""
    roll, pitch, yaw = _euler(qw, qx, qy, qz)
    # ekf_model.mag_heading
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    my1 = cr * my - sr * mz
    mz1 = sr * my + cr * mz
    mx2 = cp * mx + sp * mz1
    meas = _wrap_pi(math.atan2(-my1, mx2) + declination)
    # the tilt-inflated noise of update_mag
    b_h2 = mx * mx + my * my + mz * mz
    b_down = -sp * mx + cp * (sr * my + cr * mz)
    b_h2 = _max(b_h2 - b_down * b_down, 1e-12)
    tilt_var = P[I_TH, I_TH] + P[I_TH + 1, I_TH + 1]
    r_var = noise2 + tilt_var * b_down * b_down / b_h2
    y = _wrap_pi(meas - yaw)
    ratio, s = fuse_scalar(P, x, h, r_var, y, g2)
    if not ratio <= 1.0:
        return 0, ratio, s, y, r_var, meas, yaw, qw, qx, qy, qz
    # Ekf._fused: fold the attitude error into the quaternion (left-multiplied) and zero it
    code, qw, qx, qy, qz = fold(x, qw, qx, qy, qz)
    return (2 if code == 2 else 1), ratio, s, y, r_var, meas, yaw, qw, qx, qy, qz


def range_update(P, x, h, qw, qx, qy, qz, distance, r_var, g2):
    """Ekf.update_range after its checks (AP8): R(q)'s third column (geometry.quat_to_dcm),
    ekf_model.range_model (h, a 1 x N row, filled), the innovation of Ekf._fuse and
    fuse_scalar, statement for statement, then (accepted) Ekf._fused's fold (``fold``: APCAM9);
    the bookkeeping stays in Ekf._fused_folded. Returns (in front, ratio, S, innovation, fold
    code, the quaternion's 4 values): in front False (the body z axis does not meet the floor)
    leaves everything untouched; the fold code as ``fold``'s (0 also: rejected, not folded)."""
    r02 = 2 * (qx * qz + qw * qy)
    r12 = 2 * (qy * qz - qw * qx)
    c = 1 - 2 * (qx * qx + qy * qy)
    if c < 0.1:
        return False, 0.0, 0.0, 0.0, 0, qw, qx, qy, qz
    hh = -x[I_P + 2]
    d = hh / c
    for i in range(h.shape[0]):
        h[i] = 0.0
    h[I_P + 2] = -1.0 / c
    h[I_TH + 0] = -hh * r12 / (c * c)
    h[I_TH + 1] = hh * r02 / (c * c)
    y = distance - d
    ratio, s = fuse_scalar(P, x, h, r_var, y, g2)
    if not ratio <= 1.0:
        return True, ratio, s, y, 0, qw, qx, qy, qz
    code, qw, qx, qy, qz = fold(x, qw, qx, qy, qz)
    return True, ratio, s, y, code, qw, qx, qy, qz


def flow_update(P, x, H, R, y, qw, qx, qy, qz, vbx, vby, var, g2):
    """Ekf.update_flow after its checks (AP8): R(q) (geometry.quat_to_dcm),
    ekf_model.body_velocity_model (H, 2 x N, filled), R, the innovation y (filled) of
    Ekf._fuse and fuse_kernel.fuse_vector, statement for statement, then (accepted) Ekf._fused's
    fold (``fold``: APCAM9); the bookkeeping stays in Ekf._fused_folded. Returns (ratio, S, fold
    code, the quaternion's 4 values), the code as range_update's."""
    r00, r01, _r02, r10, r11, _r12, r20, r21, _r22 = _dcm(qw, qx, qy, qz)
    vn, ve, vd = x[I_V], x[I_V + 1], x[I_V + 2]
    b0 = r00 * vn + r10 * ve + r20 * vd          # geometry.rotate_t's first two rows
    b1 = r01 * vn + r11 * ve + r21 * vd
    for i in range(H.shape[0]):
        for j in range(H.shape[1]):
            H[i, j] = 0.0
    # row 0: R^T's first row (R's first column) and ekf_model._rt_cross_row
    H[0, I_V + 0] = r00
    H[0, I_V + 1] = r10
    H[0, I_V + 2] = r20
    H[0, I_TH + 0] = r10 * vd - r20 * ve
    H[0, I_TH + 1] = -r00 * vd + r20 * vn
    H[0, I_TH + 2] = r00 * ve - r10 * vn
    H[1, I_V + 0] = r01
    H[1, I_V + 1] = r11
    H[1, I_V + 2] = r21
    H[1, I_TH + 0] = r11 * vd - r21 * ve
    H[1, I_TH + 1] = -r01 * vd + r21 * vn
    H[1, I_TH + 2] = r01 * ve - r11 * vn
    for i in range(R.shape[0]):
        for j in range(R.shape[1]):
            R[i, j] = 0.0
    R[0, 0] = var
    R[1, 1] = var
    y[0] = vbx - b0
    y[1] = vby - b1
    ratio, S = fuse_vector(P, x, H, R, y, g2)
    if not ratio <= 1.0:
        return ratio, S, 0, qw, qx, qy, qz
    code, qw, qx, qy, qz = fold(x, qw, qx, qy, qz)
    return ratio, S, code, qw, qx, qy, qz


def fold(x, qw, qx, qy, qz):
    """Ekf._fused's fold (AP8): the attitude error x[0:3] folded into q (left-multiplied:
    geometry.quat_from_rotvec, quat_mul, quat_normalize) and zeroed, statement for statement.
    Returns (code, the quaternion's 4 values): 0 nothing to fold, 1 folded, 2 the product has
    no direction (x untouched; the caller raises, as quat_normalize does)."""
    ex, ey, ez = x[I_TH], x[I_TH + 1], x[I_TH + 2]
    if ex != 0.0 or ey != 0.0 or ez != 0.0:
        aw, ax, ay, az = _rotvec_quat(ex, ey, ez)
        w = aw * qw - ax * qx - ay * qy - az * qz
        wx = aw * qx + ax * qw + ay * qz - az * qy
        wy = aw * qy - ax * qz + ay * qw + az * qx
        wz = aw * qz + ax * qy - ay * qx + az * qw
        n = math.sqrt(w * w + wx * wx + wy * wy + wz * wz)
        if not n > 0.0 or not math.isfinite(n):
            return 2, w, wx, wy, wz
        if w < 0.0:
            n = -n
        x[I_TH] = x[I_TH + 1] = x[I_TH + 2] = 0.0
        return 1, w / n, wx / n, wy / n, wz / n
    return 0, qw, qx, qy, qz


def course(P, x, h, cw, cx, cy, cz, qw, qx, qy, qz, rel_heading, r_var, g2):
    """Ekf._fuse_target_course after its speed check (AP8): ekf_model.yaw_of_quat of the
    capture's attitude c, ekf_model.target_course_model (h, a 1 x N row, filled), the wrapped
    innovation of Ekf._fuse, fuse_scalar and Ekf._fused's fold of the attitude error into the
    filter's attitude q, statement for statement. Returns (code, ratio, S, innovation, the
    quaternion's 4 values): code as mag's."""
    vtn, vte = x[I_VT], x[I_VT + 1]
    yaw = math.atan2(2 * (cx * cy + cw * cz), 1 - 2 * (cy * cy + cz * cz))
    s2 = vtn * vtn + vte * vte
    for i in range(h.shape[0]):
        h[i] = 0.0
    h[I_VT + 0] = -vte / s2
    h[I_VT + 1] = vtn / s2
    h[I_TH + 2] = -1.0
    pred = _wrap_pi(math.atan2(vte, vtn) - yaw)
    y = _wrap_pi(rel_heading - pred)
    ratio, s = fuse_scalar(P, x, h, r_var, y, g2)
    if not ratio <= 1.0:
        return 0, ratio, s, y, qw, qx, qy, qz
    code, qw, qx, qy, qz = fold(x, qw, qx, qy, qz)
    return (2 if code == 2 else 1), ratio, s, y, qw, qx, qy, qz


def nominal(x, qw, qx, qy, qz, gx, gy, gz, ax, ay, az, dt, gravity):
    """Ekf.predict_state's strapdown (ekf_model.integrate_nominal), statement for statement.
    Returns (ok, q 4, gyro_c 3, acc_ned 3, R 9 row-major); ok False: the new quaternion has
    no direction (x is then untouched and the caller raises, as geometry.quat_normalize)."""
    bgx, bgy, bgz = x[I_BG], x[I_BG + 1], x[I_BG + 2]
    gxc, gyc, gzc = gx - bgx, gy - bgy, gz - bgz
    azc = az - x[I_BAZ]
    # geometry.quat_to_dcm
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _dcm(qw, qx, qy, qz)
    an = r00 * ax + r01 * ay + r02 * azc
    ae = r10 * ax + r11 * ay + r12 * azc
    ad = r20 * ax + r21 * ay + r22 * azc
    ad += gravity
    # geometry.quat_from_rotvec(gyro_c dt), quat_mul(q, dq), quat_normalize
    rx, ry, rz = gxc * dt, gyc * dt, gzc * dt
    bw, bx, by, bz = _rotvec_quat(rx, ry, rz)
    w = qw * bw - qx * bx - qy * by - qz * bz
    wx = qw * bx + qx * bw + qy * bz - qz * by
    wy = qw * by - qx * bz + qy * bw + qz * bx
    wz = qw * bz + qx * by - qy * bx + qz * bw
    n = math.sqrt(w * w + wx * wx + wy * wy + wz * wz)
    if not n > 0.0 or not math.isfinite(n):
        return (False, w, wx, wy, wz, gxc, gyc, gzc, an, ae, ad, r00, r01, r02, r10, r11, r12, r20, r21, r22)
    if w < 0.0:
        n = -n
    vn, ve, vd = x[I_V], x[I_V + 1], x[I_V + 2]
    half_dt2 = 0.5 * dt * dt
    pn = x[I_P] + vn * dt + an * half_dt2
    pe = x[I_P + 1] + ve * dt + ae * half_dt2
    pd = x[I_P + 2] + vd * dt + ad * half_dt2
    vn_mid, ve_mid = vn + 0.5 * an * dt, ve + 0.5 * ae * dt
    reln = x[I_R] + (x[I_VT] - vn_mid) * dt
    rele = x[I_R + 1] + (x[I_VT + 1] - ve_mid) * dt
    x[I_V], x[I_V + 1], x[I_V + 2] = vn + an * dt, ve + ae * dt, vd + ad * dt
    x[I_P], x[I_P + 1], x[I_P + 2] = pn, pe, pd
    x[I_R], x[I_R + 1] = reln, rele
    return (True, w / n, wx / n, wy / n, wz / n, gxc, gyc, gzc, an, ae, ad,
            r00, r01, r02, r10, r11, r12, r20, r21, r22)


def health(P, qw, qx, qy, qz, aligned, tilt_max, vel_max, height_max):
    """Ekf._health's Python form, statement for statement: (roll, pitch, yaw, std_tilt,
    std_yaw, std_vel, std_height, std_target, std_gyro_bias, healthy)."""
    roll, pitch, yaw = _euler(qw, qx, qy, qz)
    d, finite, asym = stats(P)
    std_tilt = math.sqrt(_max(d[0] + d[1], 0.0))
    std_yaw = math.sqrt(_max(d[2], 0.0))
    std_vel = math.sqrt(_max(d[3] + d[4] + d[5], 0.0))
    std_h = math.sqrt(_max(d[8], 0.0))
    std_t = math.sqrt(_max(d[I_R] + d[I_R + 1], 0.0))
    std_bg = math.sqrt(_max(_max(_max(d[I_BG], d[I_BG + 1]), d[I_BG + 2]), 0.0))
    d_min = d[0]
    d_max = d[0]
    for i in range(1, d.shape[0]):          # builtins min / max, left to right
        d_min = _min(d_min, d[i])
        d_max = _max(d_max, d[i])
    healthy = (aligned and finite and d_min > 0.0 and asym <= 1e-9 * d_max
               and std_tilt < tilt_max and std_vel < vel_max and std_h < height_max)
    return roll, pitch, yaw, std_tilt, std_yaw, std_vel, std_h, std_t, std_bg, healthy


def _los_row(H, m, cy, cz, b0, b1, b2, c0, c1, c2, thb0, thb1, thb2, thc0, thc1, thc2):
    """ekf_model._set_los_row of line_of_sight_model's row: cy d/d(b column) + cz d/d(c column),
    the cz term skipped when cz == 0 as the Python form skips it (the same values bit for bit)."""
    if cz != 0.0:
        H[m, I_R + 0] = 0.0 + cy * b0 + cz * c0
        H[m, I_R + 1] = 0.0 + cy * b1 + cz * c1
        H[m, I_P + 2] = 0.0 + cy * -b2 + cz * -c2
        H[m, I_TH + 0] = 0.0 + cy * thb0 + cz * thc0
        H[m, I_TH + 1] = 0.0 + cy * thb1 + cz * thc1
        H[m, I_TH + 2] = 0.0 + cy * thb2 + cz * thc2
    else:
        H[m, I_R + 0] = 0.0 + cy * b0
        H[m, I_R + 1] = 0.0 + cy * b1
        H[m, I_P + 2] = 0.0 + cy * -b2
        H[m, I_TH + 0] = 0.0 + cy * thb0
        H[m, I_TH + 1] = 0.0 + cy * thb1
        H[m, I_TH + 2] = 0.0 + cy * thb2


def los(P, x, H, R, y, qw, qx, qy, qz, tau, u1, u2, depth, ang_var, depth_var, g2):
    """Ekf.update_target's line-of-sight (and depth) update after its checks, in one call:
    R(q) of the attitude at the capture, the relative position and height moved back by tau
    (Ekf._line_of_sight_at) when tau != 0, ekf_model.line_of_sight_model's H and prediction
    written out statement for statement, H's velocity columns, the innovation, the noise and
    fuse_vector (gated; applied in place if accepted). H is 2 x N (line of sight) or 3 x N
    (and the depth), R and y its n x n and n buffers. Returns (in front, ratio, S): not in front
    (t_z < 0.05) leaves P and x untouched (ratio 0, S = R)."""
    n = H.shape[0]
    # geometry.quat_to_dcm
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _dcm(qw, qx, qy, qz)
    rel_n, rel_e, pos_d = x[I_R], x[I_R + 1], x[I_P + 2]
    if tau != 0.0:
        rel_n = x[I_R] - (x[I_VT] - x[I_V]) * tau
        rel_e = x[I_R + 1] - (x[I_VT + 1] - x[I_V + 1]) * tau
        pos_d = x[I_P + 2] - x[I_V + 2] * tau
    # ekf_model.line_of_sight_model
    rn, re, rd = rel_n, rel_e, -pos_d
    tx = r00 * rn + r10 * re + r20 * rd
    ty = r01 * rn + r11 * re + r21 * rd
    tz = r02 * rn + r12 * re + r22 * rd
    if tz < 0.05:
        return False, 0.0, R.copy()
    H[:, :] = 0.0
    inv_z = 1.0 / tz
    a0, a1, a2 = r00, r10, r20
    b0, b1, b2 = r01, r11, r21
    c0, c1, c2 = r02, r12, r22
    tha0, tha1, tha2 = a1 * rd - a2 * re, -a0 * rd + a2 * rn, a0 * re - a1 * rn
    thb0, thb1, thb2 = b1 * rd - b2 * re, -b0 * rd + b2 * rn, b0 * re - b1 * rn
    thc0, thc1, thc2 = c1 * rd - c2 * re, -c0 * rd + c2 * rn, c0 * re - c1 * rn
    _los_row(H, 0, inv_z, -ty * inv_z * inv_z, b0, b1, b2, c0, c1, c2, thb0, thb1, thb2, thc0, thc1, thc2)
    _los_row(H, 1, -inv_z, tx * inv_z * inv_z, a0, a1, a2, c0, c1, c2, tha0, tha1, tha2, thc0, thc1, thc2)
    y[0] = u1 - ty * inv_z
    y[1] = u2 - -tx * inv_z
    R[:, :] = 0.0
    R[0, 0] = ang_var
    R[1, 1] = ang_var
    if n == 3:
        H[2, I_R + 0] = 0.0 + 1.0 * c0
        H[2, I_R + 1] = 0.0 + 1.0 * c1
        H[2, I_P + 2] = 0.0 + 1.0 * -c2
        H[2, I_TH + 0] = 0.0 + 1.0 * thc0
        H[2, I_TH + 1] = 0.0 + 1.0 * thc1
        H[2, I_TH + 2] = 0.0 + 1.0 * thc2
        y[2] = depth - tz
        R[2, 2] = depth_var
    if tau != 0.0:
        for m in range(n):                  # Ekf._line_of_sight_at's chain rule
            H[m, I_VT] = H[m, I_R] * -tau
            H[m, I_VT + 1] = H[m, I_R + 1] * -tau
            H[m, I_V] = H[m, I_R] * tau
            H[m, I_V + 1] = H[m, I_R + 1] * tau
            H[m, I_V + 2] = H[m, I_P + 2] * -tau
    ratio, S = fuse_vector(P, x, H, R, y, g2)
    return True, ratio, S


def target_update(P, x, H, R, y, h, cw, cx, cy, cz, qw, qx, qy, qz, tau, u1, u2, depth, ang_var, depth_var, g2,
                  with_course, rel_heading, min_speed, head_var):
    """Ekf.update_target's numerics after its checks, in one call (APCAM9): ``los`` at the
    capture's attitude c, then (accepted) Ekf._fused's fold of the attitude error into the
    filter's attitude q, then (``with_course``: an arrow heading seen) Ekf._fuse_target_course:
    its speed check on the updated target velocity and ``course`` (model, row h, fusion, fold),
    the same statements as those calls in that order. Returns (in front, ratio, S, fold code,
    q after the fold (4), course code, course ratio, course S, course innovation, q after the
    course (4)); the fold code as ``fold``'s (2: no direction, nothing after it runs); the course
    code as ``course``'s, or -1 not tried (rejected line of sight, no heading, too slow), -2 the
    speed within 1e-9 of ``min_speed`` (the caller decides it with Python's ``math.hypot``, whose
    rounding this one is not promised to share, and runs the course itself)."""
    front, ratio, S = los(P, x, H, R, y, cw, cx, cy, cz, tau, u1, u2, depth, ang_var, depth_var, g2)
    if not front or not ratio <= 1.0:
        return front, ratio, S, 0, qw, qx, qy, qz, -1, 0.0, 0.0, 0.0, qw, qx, qy, qz
    code, qw, qx, qy, qz = fold(x, qw, qx, qy, qz)
    if code == 2 or not with_course:
        return front, ratio, S, code, qw, qx, qy, qz, -1, 0.0, 0.0, 0.0, qw, qx, qy, qz
    speed = math.hypot(x[I_VT], x[I_VT + 1])
    if abs(speed - min_speed) <= 1e-9 * min_speed:
        return front, ratio, S, code, qw, qx, qy, qz, -2, 0.0, 0.0, 0.0, qw, qx, qy, qz
    if speed < min_speed:
        return front, ratio, S, code, qw, qx, qy, qz, -1, 0.0, 0.0, 0.0, qw, qx, qy, qz
    c_code, c_ratio, c_s, c_y, rw, rx, ry, rz = course(P, x, h, cw, cx, cy, cz, qw, qx, qy, qz, rel_heading,
                                                       head_var, g2)
    return front, ratio, S, code, qw, qx, qy, qz, c_code, c_ratio, c_s, c_y, rw, rx, ry, rz


def _warm_up(kernels) -> None:
    # each kernel once with small arguments of the flight's types (warm(): the cache loaded at start-up)
    P = np.eye(N_STATES)
    x = np.zeros(N_STATES)
    kernels["propagate"](P, ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), 0.0, 0.0, -9.8, 0.004, 0.0, 0.0, 0.0, 0.0, 0.0)
    h = np.zeros(N_STATES)
    h[2] = 1.0
    kernels["fuse_scalar"](P, x, h, 1.0, 0.0, 1.0)
    kernels["stats"](P)
    kernels["mag"](P, x, h, 1.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 0.0, 0.0025, 25.0)
    kernels["health"](P, 1.0, 0.0, 0.0, 0.0, True, 0.1, 1.0, 1.0)
    kernels["nominal"](x, 1.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0, -9.8, 0.004, 9.80665)
    if kernels.get("range_update") is not None:
        xr = x.copy()
        xr[I_P + 2] = -1.0
        kernels["range_update"](P.copy(), xr, np.zeros(N_STATES), 1.0, 0.0, 0.0, 0.0, 1.0, 0.0025, 25.0)
        kernels["flow_update"](P.copy(), xr, np.zeros((2, N_STATES)), np.zeros((2, 2)), np.zeros(2), 1.0, 0.0, 0.0,
                               0.0, 0.1, 0.0, 0.01, 25.0)
    if kernels.get("fold") is not None:
        kernels["fold"](x.copy(), 1.0, 0.0, 0.0, 0.0)
    if kernels.get("course") is not None:
        xc = x.copy()
        xc[I_VT] = 0.5
        kernels["course"](P.copy(), xc, np.zeros(N_STATES), 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.04, 25.0)
    x[I_P + 2] = -1.0
    for n in (2, 3) if kernels.get("los") is not None else ():
        kernels["los"](P.copy(), x.copy(), np.zeros((n, N_STATES)), np.zeros((n, n)), np.zeros(n), 1.0, 0.0, 0.0,
                       0.0, 0.01, 0.0, 0.0, 1.0, 1.6e-5, 1.6e-3, 25.0)
    for n in (2, 3) if kernels.get("target_update") is not None else ():
        xt = x.copy()
        xt[I_VT] = 0.5
        kernels["target_update"](P.copy(), xt, np.zeros((n, N_STATES)), np.zeros((n, n)), np.zeros(n),
                                 np.zeros(N_STATES), 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 1.0,
                                 1.6e-5, 1.6e-3, 25.0, True, 0.1, 0.2, 0.04)


# the helpers first: mag(), course() and health() call them through these module globals
_KERNEL_SET = KernelSet(globals(), helpers=("_min", "_max", "_dcm", "_euler", "fuse_scalar", "_wrap_pi", "_rotvec_quat", "stats",
                                            "fuse_vector", "_los_row", "fold", "los", "course"),
                        entries=("propagate", "fuse_scalar", "stats", "mag", "nominal", "health", "los", "course", "fold",
                                 "range_update", "flow_update", "target_update"),
                        sample=_warm_up, entry_points=True, cache=True)
# enable(): KERNELS holds the entry points (the filter passes its own buffers, one signature each; a
# flight's calls compile no other: APCAM9); tests that call kernels with other types hold _compile()'s
_compile = _KERNEL_SET.compile      # a fresh compiled set (tests hold their own handle)
KERNELS = None
enable = _KERNEL_SET.enable         # the compiled kernels from now on; False without numba
warm = _KERNEL_SET.warm             # load the enabled kernels now (at start-up, not at the first sample)
