"""The control cascade's numerics for one sample in one compiled call (numba; cost only).

``Cascade.update`` runs about a dozen small Python calls a sample (six PIDs, the attitude
quaternion algebra, the mixer's table): ~20-25 us of the lockstep critical path, nearly all
call overhead. :func:`cascade_step` is the same arithmetic, statement for statement, as
``altitude.py``, ``position.py``, ``thrust.py``, ``attitude.py``, ``rate.py``, ``pid.py``
and ``mixer.py`` (those stay the reference, and what every other caller uses), over flat
arrays: the loops' state ``S``, the gains and limits ``G`` / ``C`` (packed from the Python
loop objects by ``Cascade``, so validation and parameter handling stay there), the mixer's
table, the sample's inputs ``IN``; it writes the motors and the status values to ``OUT``.

Not bit-for-bit: numba's ``hypot`` is the C library's, CPython's ``math.hypot`` its own
(they can differ in the last bit); every other operation is the same IEEE arithmetic in the
same order. ``tests/autopilot/test_control_kernels.py`` holds the two forms together over
random and flight-like sequences.

Off until ``enable()``: quad-autopilot enables it for its ``sitl`` profile only, as it does
the EKF's kernels (the ``hardware`` profile never imports numba). ``QUADTRACK_NO_NUMBA=1``
or numba missing keeps the Python form. Cached on disk (``make venv`` warms it).
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import KernelSet

__all__ = ["KERNELS", "enable", "warm", "N_STATE", "N_GAINS", "N_CONST", "N_IN", "N_OUT"]

# --- state S ----------------------------------------------------------------------------------
# six PIDs of 5 values: integral, prev_error, d_filtered, has_prev, output
PID_RATE = 0            # roll, pitch, yaw rate: PIDs 0, 1, 2
PID_VEL_N, PID_VEL_E, PID_ALT = 3, 4, 5
S_RATE_PREV = 30        # prev p, q, r
S_RATE_HAS_PREV = 33
S_RATE_OUT = 34         # 3
S_POS_INT = 37          # north, east
S_PREV_VEL = 39         # 2
S_HOR_HAS_PREV = 41
S_VEL_SP = 42           # 2
S_HOR_LIMITED = 44
S_ALT_SP = 45
S_ALT_SP_VALID = 46
S_ALT_SP_RATE = 47
S_ALT_VISION = 48       # NaN: None
S_MIX_SATURATED = 49
S_TILT_LIMITED = 50
S_SP_Q = 51             # 4: the attitude setpoint the outer step holds for the inner step
S_SP_THRUST = 55        # the collective it holds
N_STATE = 56

# --- gains G: per PID kp, ki, kd, i_limit, out_min, out_max, d_cutoff_hz, d_tau -----------------
N_GAINS = 48

# --- constants C ------------------------------------------------------------------------------
C_RATE_FF = 0           # 3
C_ATT_GAIN = 3          # 3
C_YAW_WEIGHT = 6
C_RATE_LIMIT = 7        # 3
C_POS_P, C_POS_I, C_I_ZONE, C_POS_I_LIM, C_VEL_MAX, C_ACC_MAX = 10, 11, 12, 13, 14, 15
C_VEL_UP, C_VEL_DN, C_ERR_MAX, C_SP_ACC, C_VIS_W, C_FOCAL, C_LENGTH = 16, 17, 18, 19, 20, 21, 22
C_GRAVITY, C_THR_HOVER, C_TILT_MAX, C_THR_MIN, C_THR_MAX = 23, 24, 25, 26, 27
N_CONST = 28

# --- inputs IN --------------------------------------------------------------------------------
I_DT = 0
I_Q = 1                 # 4
I_ROLL, I_PITCH = 5, 6
I_RATES = 7             # 3
I_VEL = 10              # n, e (d is not used)
I_HEIGHT, I_CLIMB, I_SIZE = 12, 13, 14          # size NaN: None
I_LEVEL = 15            # 1.0: horizontal "level"
I_POS_ERR, I_VEL_FF, I_ACC_FF = 16, 18, 20      # 2 each
I_HEIGHT_SP, I_DESCEND = 22, 23                 # NaN: None
I_YAW_SP = 24
I_HAS_ATT_FF, I_ATT_FF = 25, 26                 # flag, roll, pitch
I_GROUNDED = 28
N_IN = 29

# --- outputs OUT ------------------------------------------------------------------------------
O_VEL_SP = 0            # 2
O_ACC_USED = 2          # 2
O_UZ, O_ALT_SP = 4, 5
O_ROLL, O_PITCH, O_YAW = 6, 7, 8
O_Q = 9                 # 4
O_THRUST = 13
O_RATES_SP = 14         # 3
O_TORQUE = 17           # 3
O_SATURATED = 20
O_VISION = 21           # NaN: None
O_MOTORS = 22           # n
N_OUT = 22              # + the number of motors


def pid_update(S, b, G, g, error, dt, derivative, ff, freeze):
    """pid.Pid.update with a derivative given (every loop of the cascade passes one)."""
    if not (dt > 0.0 and dt - dt == 0.0 and error - error == 0.0 and ff - ff == 0.0):
        return S[b + 4]
    if not derivative - derivative == 0.0:
        return S[b + 4]
    d_raw = derivative
    S[b + 1] = error
    if G[g + 6] > 0.0 and S[b + 3] != 0.0:
        alpha = dt / (dt + G[g + 7])
        S[b + 2] += alpha * (d_raw - S[b + 2])
    else:
        S[b + 2] = d_raw
    S[b + 3] = 1.0
    p_term = G[g + 0] * error
    d_term = G[g + 2] * S[b + 2]
    unsat = p_term + S[b + 0] + d_term + ff
    out_min, out_max = G[g + 4], G[g + 5]
    out = unsat if unsat > out_min else out_min
    if not out < out_max:
        out = out_max
    ki = G[g + 1]
    if ki != 0.0 and not freeze:
        step = ki * error * dt
        if not ((unsat >= out_max and step > 0.0) or (unsat <= out_min and step < 0.0)):
            integral = S[b + 0] + step
            lim = G[g + 3]
            if integral > lim:
                integral = lim
            elif integral < -lim:
                integral = -lim
            S[b + 0] = integral
    S[b + 4] = out
    return out


def _min(a, b):           # builtins.min(a, b): b only if b < a
    return b if b < a else a


def _max(a, b):           # builtins.max(a, b): b only if b > a
    return b if b > a else a


def _quat_mul(aw, ax, ay, az, bw, bx, by, bz):
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def altitude_update(S, G, C, height, climb_rate, dt, height_sp, descend_rate, target_size_px, roll, pitch):
    """altitude.AltitudeControl.update (freeze_integral False, as the cascade calls it)."""
    ga = PID_ALT * 8
    sa = PID_ALT * 5
    if not (dt > 0.0 and math.isfinite(height) and math.isfinite(climb_rate)):
        return S[sa + 4]
    if S[S_ALT_SP_VALID] == 0.0:
        S[S_ALT_SP] = height
        S[S_ALT_SP_VALID] = 1.0
    sp_acc = C[C_SP_ACC]
    if math.isfinite(height_sp):
        remaining = height_sp - S[S_ALT_SP]
        v_brake = math.sqrt(2.0 * sp_acc * abs(remaining))
        if remaining >= 0.0:
            rate_wanted = _min(C[C_VEL_UP], v_brake)
        else:
            rate_wanted = -_min(C[C_VEL_DN], v_brake)
    else:
        rate = descend_rate if math.isfinite(descend_rate) else 0.0
        rate_wanted = -_max(0.0, rate)
        remaining = math.inf
    dv = sp_acc * dt
    rate = S[S_ALT_SP_RATE]
    rate = _min(rate_wanted, rate + dv) if rate_wanted > rate else _max(rate_wanted, rate - dv)
    step = rate * dt
    if abs(step) >= abs(remaining):
        step = remaining
        rate = 0.0
    S[S_ALT_SP] += step
    sp_accel = (rate - S[S_ALT_SP_RATE]) / dt
    S[S_ALT_SP_RATE] = rate
    err_max = C[C_ERR_MAX]
    if S[S_ALT_SP] < height - err_max:
        S[S_ALT_SP] = height - err_max
    elif S[S_ALT_SP] > height + err_max:
        S[S_ALT_SP] = height + err_max
    err_range = S[S_ALT_SP] - height
    err = err_range
    S[S_ALT_VISION] = math.nan
    vis_w = C[C_VIS_W]
    if math.isfinite(target_size_px) and target_size_px > 0.0 and vis_w > 0.0:
        tilt = math.cos(roll) * math.cos(pitch)
        fl = C[C_FOCAL] * C[C_LENGTH]
        size_sp = fl * tilt / _max(S[S_ALT_SP], 0.05)
        err_vision = -(fl / (target_size_px * target_size_px)) * tilt * (size_sp - target_size_px)  # eq. 16
        S[S_ALT_VISION] = fl * tilt / target_size_px                                              # eq. 14
        err = vis_w * err_vision + (1.0 - vis_w) * err_range
    if err > err_max:
        err = err_max
    elif err < -err_max:
        err = -err_max
    return pid_update(S, sa, G, ga, -err, dt, -(S[S_ALT_SP_RATE] - climb_rate), -sp_accel, False)


def horizontal_update(S, G, C, en, ee, vn, ve, ffn, ffe, afn, afe, dt, freeze_integral):
    """position.HorizontalControl.update."""
    pos_i = C[C_POS_I]
    zone = C[C_I_ZONE]
    if (pos_i > 0.0 and dt > 0.0 and not freeze_integral and S[S_HOR_LIMITED] == 0.0
            and (zone == 0.0 or math.hypot(en, ee) < zone)):
        lim = C[C_POS_I_LIM]
        S[S_POS_INT] = _max(-lim, _min(lim, S[S_POS_INT] + pos_i * en * dt))
        S[S_POS_INT + 1] = _max(-lim, _min(lim, S[S_POS_INT + 1] + pos_i * ee * dt))
    pos_p = C[C_POS_P]
    x = pos_p * en + S[S_POS_INT]
    y = pos_p * ee + S[S_POS_INT + 1]
    n = math.hypot(x, y)
    vel_max = C[C_VEL_MAX]
    if n > vel_max:
        s = vel_max / n
        x, y = x * s, y * s
    vsp_n = x + ffn
    vsp_e = y + ffe
    S[S_VEL_SP] = vsp_n
    S[S_VEL_SP + 1] = vsp_e
    if S[S_HOR_HAS_PREV] != 0.0 and dt > 0.0:
        dn = -(vn - S[S_PREV_VEL]) / dt
        de = -(ve - S[S_PREV_VEL + 1]) / dt
    else:
        dn = de = 0.0
    if dt > 0.0:
        S[S_PREV_VEL] = vn
        S[S_PREV_VEL + 1] = ve
        S[S_HOR_HAS_PREV] = 1.0
    freeze = freeze_integral or S[S_HOR_LIMITED] != 0.0
    a_n = pid_update(S, PID_VEL_N * 5, G, PID_VEL_N * 8, vsp_n - vn, dt, dn, afn, freeze)
    a_e = pid_update(S, PID_VEL_E * 5, G, PID_VEL_E * 8, vsp_e - ve, dt, de, afe, freeze)
    acc_max = C[C_ACC_MAX]
    S[S_HOR_LIMITED] = 1.0 if math.hypot(a_n, a_e) > acc_max else 0.0
    n = math.hypot(a_n, a_e)
    if n > acc_max:
        s = acc_max / n
        return a_n * s, a_e * s
    return a_n, a_e


def horizontal_reset(S):
    for k in (PID_VEL_N, PID_VEL_E):
        b = k * 5
        S[b] = S[b + 1] = S[b + 2] = S[b + 3] = S[b + 4] = 0.0
    S[S_POS_INT] = S[S_POS_INT + 1] = 0.0
    S[S_HOR_HAS_PREV] = 0.0
    S[S_VEL_SP] = S[S_VEL_SP + 1] = 0.0
    S[S_HOR_LIMITED] = 0.0


def outer_step(S, G, C, IN, OUT):
    """The outer loops of cascade.Cascade.update after its checks (finite input, thrust cut,
    mode): altitude, horizontal, the thrust direction and collective (eqs. 13, 17, 18). The
    attitude setpoint and collective are held in S (S_SP_Q, S_SP_THRUST) for inner_step; their
    status values to OUT[:O_RATES_SP] and OUT[O_VISION]."""
    dt = IN[I_DT]
    grounded = IN[I_GROUNDED] != 0.0
    g = C[C_GRAVITY]
    # -- vertical: u_z (eqs. 14-16)
    u_z = altitude_update(S, G, C, IN[I_HEIGHT], IN[I_CLIMB], dt, IN[I_HEIGHT_SP], IN[I_DESCEND], IN[I_SIZE],
                          IN[I_ROLL], IN[I_PITCH])
    # -- horizontal
    level = IN[I_LEVEL] != 0.0
    if level:
        horizontal_reset(S)
        acc_n = acc_e = 0.0
    else:
        acc_n, acc_e = horizontal_update(S, G, C, IN[I_POS_ERR], IN[I_POS_ERR + 1], IN[I_VEL], IN[I_VEL + 1],
                                         IN[I_VEL_FF], IN[I_VEL_FF + 1], IN[I_ACC_FF], IN[I_ACC_FF + 1], dt,
                                         grounded or S[S_TILT_LIMITED] != 0.0)
    yaw_sp = IN[I_YAW_SP]
    if IN[I_HAS_ATT_FF] != 0.0:
        roll_ff, pitch_ff = IN[I_ATT_FF], IN[I_ATT_FF + 1]
        g_uz = g - u_z
        fwd = -g_uz * math.tan(pitch_ff)
        right = g_uz * math.tan(roll_ff) / math.cos(pitch_ff)
        cy, sy = math.cos(yaw_sp), math.sin(yaw_sp)
        acc_n += cy * fwd - sy * right
        acc_e += sy * fwd + cy * right
    # -- attitude setpoint and collective (thrust.attitude_from_acceleration, eqs. 13, 17, 18)
    an, ae = acc_n, acc_e
    g_minus_uz = g - u_z
    if g_minus_uz < 0.2 * g:
        g_minus_uz = 0.2 * g
    acc_h = math.hypot(an, ae)
    acc_h_max = g_minus_uz * math.tan(C[C_TILT_MAX])
    if acc_h > acc_h_max:
        scale = acc_h_max / acc_h
        an *= scale
        ae *= scale
    cy, sy = math.cos(yaw_sp), math.sin(yaw_sp)
    u_x = cy * an + sy * ae
    u_y = -sy * an + cy * ae
    pitch_sp = math.atan(-u_x / g_minus_uz)                          # eq. 18
    roll_sp = math.atan(u_y * math.cos(pitch_sp) / g_minus_uz)       # eq. 18
    specific_thrust = g_minus_uz / (math.cos(roll_sp) * math.cos(pitch_sp))   # eq. 17
    thrust = C[C_THR_HOVER] * specific_thrust / g
    if thrust > C[C_THR_MAX]:
        thrust = C[C_THR_MAX]
    elif thrust < C[C_THR_MIN]:
        thrust = C[C_THR_MIN]
    # attitude.quat_from_euler
    cr, sr = math.cos(0.5 * roll_sp), math.sin(0.5 * roll_sp)
    cp, sp = math.cos(0.5 * pitch_sp), math.sin(0.5 * pitch_sp)
    cyh, syh = math.cos(0.5 * yaw_sp), math.sin(0.5 * yaw_sp)
    spw = cr * cp * cyh + sr * sp * syh
    spx = sr * cp * cyh - cr * sp * syh
    spy = cr * sp * cyh + sr * cp * syh
    spz = cr * cp * syh - sr * sp * cyh
    S[S_SP_Q], S[S_SP_Q + 1], S[S_SP_Q + 2], S[S_SP_Q + 3] = spw, spx, spy, spz
    S[S_SP_THRUST] = thrust
    S[S_TILT_LIMITED] = 1.0 if (an != acc_n or ae != acc_e) else 0.0
    # -- status
    if level:
        OUT[O_VEL_SP] = OUT[O_VEL_SP + 1] = 0.0
    else:
        OUT[O_VEL_SP], OUT[O_VEL_SP + 1] = S[S_VEL_SP], S[S_VEL_SP + 1]
    OUT[O_ACC_USED], OUT[O_ACC_USED + 1] = an, ae
    OUT[O_UZ] = u_z
    OUT[O_ALT_SP] = S[S_ALT_SP]
    OUT[O_ROLL], OUT[O_PITCH], OUT[O_YAW] = roll_sp, pitch_sp, yaw_sp
    OUT[O_Q], OUT[O_Q + 1], OUT[O_Q + 2], OUT[O_Q + 3] = spw, spx, spy, spz
    OUT[O_THRUST] = thrust
    OUT[O_VISION] = S[S_ALT_VISION]


def inner_step(S, G, C, rf, pf, yf, pairs, IN, OUT):
    """The inner loops of cascade.Cascade.update on the setpoint outer_step holds: attitude,
    rate, mixer (the sample's dt, q and rates from IN). The motors to OUT[O_MOTORS:], the
    status values to OUT[O_RATES_SP:O_VISION]."""
    dt = IN[I_DT]
    spw, spx, spy, spz = S[S_SP_Q], S[S_SP_Q + 1], S[S_SP_Q + 2], S[S_SP_Q + 3]
    thrust = S[S_SP_THRUST]
    # -- attitude loop (attitude.AttitudeControl.update, no yaw-rate feed-forward)
    qw, qx, qy, qz = IN[I_Q], IN[I_Q + 1], IN[I_Q + 2], IN[I_Q + 3]
    ez0, ez1, ez2 = 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
    ed0, ed1, ed2 = 2.0 * (spx * spz + spw * spy), 2.0 * (spy * spz - spw * spx), 1.0 - 2.0 * (spx * spx + spy * spy)
    cx = ez1 * ed2 - ez2 * ed1
    cyv = ez2 * ed0 - ez0 * ed2
    cz = ez0 * ed1 - ez1 * ed0
    w = 1.0 + ez0 * ed0 + ez1 * ed1 + ez2 * ed2
    nrm = math.sqrt(w * w + cx * cx + cyv * cyv + cz * cz)
    rw, rx, ry, rz = w / nrm, cx / nrm, cyv / nrm, cz / nrm
    if abs(rx) > 1.0 - 1e-5 or abs(ry) > 1.0 - 1e-5:
        rw, rx, ry, rz = spw, spx, spy, spz
    else:
        rw, rx, ry, rz = _quat_mul(rw, rx, ry, rz, qw, qx, qy, qz)
    mw, mx, my, mz = _quat_mul(rw, -rx, -ry, -rz, spw, spx, spy, spz)
    if mw < 0.0:
        mw, mx, my, mz = -mw, -mx, -my, -mz
    mw = _min(1.0, _max(-1.0, mw))
    mz = _min(1.0, _max(-1.0, mz))
    yw = C[C_YAW_WEIGHT]
    dw, dx, dy, dz = _quat_mul(rw, rx, ry, rz, math.cos(yw * math.acos(mw)), 0.0, 0.0, math.sin(yw * math.asin(mz)))
    ew, ex, ey, ez = _quat_mul(qw, -qx, -qy, -qz, dw, dx, dy, dz)
    sign = 2.0 if ew >= 0.0 else -2.0
    kr, kp, ky = C[C_ATT_GAIN], C[C_ATT_GAIN + 1], C[C_ATT_GAIN + 2]
    ky_eff = ky / yw if yw > 1e-6 else 0.0
    r0, r1, r2 = sign * ex * kr, sign * ey * kp, sign * ez * ky_eff
    lr, lp, ly = C[C_RATE_LIMIT], C[C_RATE_LIMIT + 1], C[C_RATE_LIMIT + 2]
    rs0 = _min(lr, _max(-lr, r0))
    rs1 = _min(lp, _max(-lp, r1))
    rs2 = _min(ly, _max(-ly, r2))
    # -- rate loop (rate.RateControl.update)
    freeze_rate = S[S_MIX_SATURATED] != 0.0 or thrust <= C[C_THR_MIN] + 1e-9
    p, q, r = IN[I_RATES], IN[I_RATES + 1], IN[I_RATES + 2]
    if not (dt > 0.0) or not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r)):
        t0, t1, t2 = S[S_RATE_OUT], S[S_RATE_OUT + 1], S[S_RATE_OUT + 2]
    else:
        if S[S_RATE_HAS_PREV] != 0.0:
            d0 = -(p - S[S_RATE_PREV]) / dt
            d1 = -(q - S[S_RATE_PREV + 1]) / dt
            d2 = -(r - S[S_RATE_PREV + 2]) / dt
        else:
            d0 = d1 = d2 = 0.0
        S[S_RATE_PREV], S[S_RATE_PREV + 1], S[S_RATE_PREV + 2] = p, q, r
        S[S_RATE_HAS_PREV] = 1.0
        t0 = pid_update(S, 0, G, 0, rs0 - p, dt, d0, C[C_RATE_FF] * rs0, freeze_rate)
        t1 = pid_update(S, 5, G, 8, rs1 - q, dt, d1, C[C_RATE_FF + 1] * rs1, freeze_rate)
        t2 = pid_update(S, 10, G, 16, rs2 - r, dt, d2, C[C_RATE_FF + 2] * rs2, freeze_rate)
        S[S_RATE_OUT], S[S_RATE_OUT + 1], S[S_RATE_OUT + 2] = t0, t1, t2
    # -- mixer (mixer.Mixer.mix)
    roll_t, pitch_t, yaw_t, thr = t0, t1, t2, thrust
    if not (math.isfinite(roll_t) and math.isfinite(pitch_t) and math.isfinite(yaw_t) and math.isfinite(thr)):
        roll_t = pitch_t = yaw_t = 0.0
        thr = thr if math.isfinite(thr) else 0.0
    thr = _min(1.0, _max(0.0, thr))
    n = rf.shape[0]
    rp = np.empty(n)
    ywv = np.empty(n)
    for i in range(n):
        rp[i] = roll_t * rf[i] + pitch_t * pf[i]
        ywv[i] = yaw_t * yf[i]
    rp_max = rp[0]
    rp_min = rp[0]
    for i in range(1, n):
        rp_max = _max(rp_max, rp[i])
        rp_min = _min(rp_min, rp[i])
    spread = rp_max - rp_min
    rp_scale = 1.0
    yaw_scale = 1.0
    if spread > 1.0:
        rp_scale = 1.0 / spread
        for i in range(n):
            rp[i] = rp[i] * rp_scale
        yaw_scale = 0.0
        for i in range(n):
            ywv[i] = 0.0
    else:
        k = 1.0
        for e in range(pairs.shape[0]):
            i, j = pairs[e, 0], pairs[e, 1]
            dyaw = ywv[i] - ywv[j]
            if dyaw > 1e-12:
                limit = (1.0 - (rp[i] - rp[j])) / dyaw
                if limit < k:
                    k = limit
        if k < 1.0:
            yaw_scale = _max(0.0, k)
            for i in range(n):
                ywv[i] = ywv[i] * yaw_scale
    u_max = rp[0] + ywv[0]
    u_min = u_max
    for i in range(1, n):
        u = rp[i] + ywv[i]
        u_max = _max(u_max, u)
        u_min = _min(u_min, u)
    shifted = thr
    if thr + u_max > 1.0:
        shifted = 1.0 - u_max
    if shifted + u_min < 0.0:
        shifted = -u_min
    for i in range(n):
        OUT[O_MOTORS + i] = _min(1.0, _max(0.0, shifted + (rp[i] + ywv[i])))
    saturated = rp_scale < 1.0 or yaw_scale < 1.0 or shifted != thr
    S[S_MIX_SATURATED] = 1.0 if (rp_scale < 1.0 or yaw_scale < 1.0) else 0.0
    # -- status
    OUT[O_RATES_SP], OUT[O_RATES_SP + 1], OUT[O_RATES_SP + 2] = rs0, rs1, rs2
    OUT[O_TORQUE], OUT[O_TORQUE + 1], OUT[O_TORQUE + 2] = t0, t1, t2
    OUT[O_SATURATED] = 1.0 if saturated else 0.0


def cascade_step(S, G, C, rf, pf, yf, pairs, IN, OUT):
    """cascade.Cascade.update after its checks (finite input, thrust cut, mode): the outer
    step, then the inner step on the setpoint it just made (the single-rate law); the motors
    to OUT[O_MOTORS:], the status values to OUT[:O_MOTORS]."""
    outer_step(S, G, C, IN, OUT)
    inner_step(S, G, C, rf, pf, yf, pairs, IN, OUT)


def _warm_up(kernels) -> None:
    # one step with small arguments of the flight's types (warm(): the cache loaded at start-up)
    S = np.zeros(N_STATE)
    G = np.zeros(N_GAINS)
    G[5::8] = 1.0
    C = np.zeros(N_CONST)
    C[C_GRAVITY] = 9.80665
    C[C_THR_MAX] = 1.0
    C[C_YAW_WEIGHT] = 0.4
    C[C_TILT_MAX] = 0.5
    C[C_VEL_MAX] = C[C_ACC_MAX] = C[C_ERR_MAX] = C[C_VEL_UP] = C[C_VEL_DN] = C[C_SP_ACC] = 1.0
    IN = np.zeros(N_IN)
    IN[I_DT] = 0.004
    IN[I_Q] = 1.0
    IN[I_SIZE] = IN[I_HEIGHT_SP] = IN[I_DESCEND] = math.nan
    f = np.array((1.0, -1.0, 1.0, -1.0))
    pairs = np.array(((0, 1), (1, 0)), dtype=np.int64)
    OUT = np.zeros(N_OUT + 4)
    kernels["cascade_step"](S, G, C, f, f, f, pairs, IN, OUT)
    kernels["outer_step"](S, G, C, IN, OUT)
    kernels["inner_step"](S, G, C, f, f, f, pairs, IN, OUT)


# the helpers first: the entries call them through these module globals (cascade_step calls the
# other two: they are helpers of it as well as entries)
_KERNEL_SET = KernelSet(globals(), helpers=("pid_update", "_min", "_max", "_quat_mul", "altitude_update",
                                            "horizontal_update", "horizontal_reset", "outer_step", "inner_step"),
                        entries=("outer_step", "inner_step", "cascade_step"), sample=_warm_up, entry_points=True,
                        cache=True)      # enable(): the entry points (the cascade's own buffers, one signature)
_compile = _KERNEL_SET.compile      # a fresh compiled set (tests hold their own handle)
KERNELS = None
enable = _KERNEL_SET.enable         # the compiled cascade from now on; False without numba
warm = _KERNEL_SET.warm             # load the enabled kernel now (at start-up, not at the first sample)
