"""ekf_model.line_of_sight_model written out, and ekf_model.yaw_of_quat (AP4): the same H,
prediction and yaw as the forms they replaced (the loop form kept below as the reference), bit
for bit, on random attitudes and positions and on the cases where a coefficient is an exact
zero (the target straight ahead on one image axis)."""
import random
import struct

import numpy as np

from autopilot.estimation.ekf_model import (I_P, I_R, I_TH, N_STATES, _rt_cross_row, line_of_sight_model, rotate_t,
                                            yaw_of_quat)
from autopilot.geometry import dcm_to_euler, quat_normalize, quat_to_dcm


def _loop_form(H, r, rel_n, rel_e, pos_d, with_depth):
    """line_of_sight_model before AP4 (its loops), the reference."""
    rn, re, rd = rel_n, rel_e, -pos_d
    tx, ty, tz = rotate_t(r, rn, re, rd)
    if tz < 0.05:
        return None
    H.fill(0.0)
    inv_z = 1.0 / tz
    # d t_b / d state: rel_n -> column 0 of R^T, rel_e -> column 1, pos_d -> -column 2,
    # d_theta -> R^T [t_ned x]
    dt_rows = []
    for row in range(3):
        dth = _rt_cross_row(r, row, rn, re, rd)
        dt_rows.append((r[0][row], r[1][row], -r[2][row], dth))
    # u1 = ty / tz: du1/dt = (0, 1/z, -ty/z^2); u2 = -tx / tz: du2/dt = (-1/z, 0, tx/z^2)
    coeffs = ((0.0, inv_z, -ty * inv_z * inv_z), (-inv_z, 0.0, tx * inv_z * inv_z))
    if with_depth:
        coeffs = coeffs + ((0.0, 0.0, 1.0),)
    for m, (cx, cy, cz) in enumerate(coeffs):
        acc_rn = acc_re = acc_pd = a0 = a1 = a2 = 0.0
        for c, (drn, dre, dpd, dth) in zip((cx, cy, cz), dt_rows):
            if c == 0.0:
                continue
            acc_rn += c * drn
            acc_re += c * dre
            acc_pd += c * dpd
            a0 += c * dth[0]
            a1 += c * dth[1]
            a2 += c * dth[2]
        H[m, I_R + 0] = acc_rn
        H[m, I_R + 1] = acc_re
        H[m, I_P + 2] = acc_pd
        H[m, I_TH + 0] = a0
        H[m, I_TH + 1] = a1
        H[m, I_TH + 2] = a2
    if with_depth:
        return ty * inv_z, -tx * inv_z, tz
    return ty * inv_z, -tx * inv_z


def _bits(values):
    return struct.pack(f"{len(values)}d", *values)


def test_written_out_line_of_sight_model_is_the_loop_form_bit_for_bit():
    rng = random.Random(11)
    zero_coeff = invalid = 0
    for k in range(20000):
        if k % 4 == 0:
            r = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))      # level, nose north
        else:
            q = quat_normalize((1.0, rng.gauss(0, 0.15), rng.gauss(0, 0.15), rng.gauss(0, 1.0)))
            r = quat_to_dcm(q)
        rel_n = 0.0 if k % 8 == 0 else rng.uniform(-2, 2)
        rel_e = 0.0 if k % 8 == 4 else rng.uniform(-2, 2)
        pos_d = rng.choice((-1.0, rng.uniform(-3, 0.2), -0.0))
        for with_depth in (False, True):
            n = 3 if with_depth else 2
            h_ref, h_new = np.full((n, N_STATES), 7.0), np.full((n, N_STATES), -7.0)
            a = _loop_form(h_ref, r, rel_n, rel_e, pos_d, with_depth)
            b = line_of_sight_model(h_new, r, rel_n, rel_e, pos_d, with_depth)
            if a is None:
                invalid += 1
                assert b is None
                continue
            assert _bits(a) == _bits(b), (k, a, b)
            assert h_ref.tobytes() == h_new.tobytes(), k
            tx, ty, _ = rotate_t(r, rel_n, rel_e, -pos_d)
            zero_coeff += tx == 0.0 or ty == 0.0
    assert zero_coeff > 1000 and invalid > 100


def test_yaw_of_quat_is_the_euler_yaw_bit_for_bit():
    # the camera's course fusion reads the yaw alone (ekf_model.yaw_of_quat)
    rng = random.Random(5)
    for k in range(20000):
        q = quat_normalize((rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1)))
        if k % 10 == 0:
            q = (1.0, 0.0, 0.0, 0.0) if k % 20 == 0 else quat_normalize((rng.gauss(0, 1), 0.0, 0.0, rng.gauss(0, 1)))
        assert _bits((yaw_of_quat(q),)) == _bits((dcm_to_euler(quat_to_dcm(q))[2],)), q
