"""``FrenetReference.update`` (eqs. 9-12, as the navigator runs it every TRACK sample) in one
compiled call (numba; cost only).

The Python form (``frenet.FrenetReference.update``: the ``FilteredDifferentiator``, then
``_path_reference`` and ``tilt_for_acceleration``, and the ``AttitudeReference``) is about ten
Python calls a TRACK sample; :func:`reference_step` is the same statements over a flat state
``S`` (the differentiator's last time, velocity and value, the held yaw) and constants ``C``,
writing the reference to ``OUT``. ``frenet.py`` stays the reference and what every other
caller uses; ``tests/autopilot/test_frenet_kernel.py`` holds the two together.

The same IEEE arithmetic in the same order (the planar call ``_path_reference(vn, ve, 0.0, an,
ae, 0.0, ...)`` written with its zeros, ``_cross`` / ``_norm`` written out) and the C library's
``sqrt``, ``atan2``, ``sin``, ``cos``, ``tan``, as CPython's ``math`` calls them: bit for bit,
except where ``math.hypot`` (CPython's own) is read: ``tilt_for_acceleration``'s test of the
tilt limit (its comparison only, unless a value lies within an ulp of the limit) and the speed
of a reference that is not valid (a log's value; the command does not read it).

Off until ``enable()``: quad-autopilot enables it for its ``sitl`` profile only (the ``hardware``
profile never imports numba). ``QUADTRACK_NO_NUMBA=1`` or numba missing keeps the Python form.
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import KernelSet

__all__ = ["KERNELS", "enable", "warm", "N_STATE", "N_CONST", "N_OUT", "reference_step"]

# --- state S: FilteredDifferentiator's _t (NaN: None), _v, value; FrenetReference's _yaw -----------
S_T, S_VN, S_VE, S_AN, S_AE, S_YAW = 0, 1, 2, 3, 4, 5
N_STATE = 6
# --- constants C: the differentiator's tau and max gap, v_min, cross_min, gravity, tilt_max, and
# the first row of R_c^r (frenet._C0, _C1, _C2)
C_TAU, C_GAP, C_VMIN, C_CROSS, C_GRAVITY, C_TILT, C_R0 = 0, 1, 2, 3, 4, 5, 6
N_CONST = 9
# --- OUT: status (0 not valid, 1 valid, 2 a non-finite acceleration: the Python form raises
# ValueError there), yaw, roll, pitch, acc_n, acc_e, curvature, speed
O_STATUS, O_YAW, O_ROLL, O_PITCH, O_ACC_N, O_ACC_E, O_CURVATURE, O_SPEED = 0, 1, 2, 3, 4, 5, 6, 7
N_OUT = 8


def reference_step(S, C, t_s, vn, ve, OUT):
    """FrenetReference.update(t_s, (vn, ve)) on the state S; the reference to OUT."""
    # FilteredDifferentiator.update(t_s, vn, ve)
    if math.isfinite(t_s) and math.isfinite(vn) and math.isfinite(ve):
        last = S[S_T]
        if math.isnan(last) or not 0.0 < t_s - last <= C[C_GAP]:
            S[S_T], S[S_VN], S[S_VE], S[S_AN], S[S_AE] = t_s, vn, ve, 0.0, 0.0
        else:
            dt = t_s - last
            k = dt / (dt + C[C_TAU])
            dn = (vn - S[S_VN]) / dt
            de = (ve - S[S_VE]) / dt
            an, ae = S[S_AN], S[S_AE]
            S[S_AN], S[S_AE] = an + k * (dn - an), ae + k * (de - ae)
            S[S_T], S[S_VN], S[S_VE] = t_s, vn, ve
    an, ae = S[S_AN], S[S_AE]
    OUT[O_ACC_N] = OUT[O_ACC_E] = OUT[O_ROLL] = OUT[O_PITCH] = OUT[O_CURVATURE] = 0.0
    if not (math.isfinite(vn) and math.isfinite(ve)):
        OUT[O_STATUS], OUT[O_YAW], OUT[O_SPEED] = 0.0, S[S_YAW], 0.0
        return
    # _path_reference(vn, ve, 0.0, an, ae, 0.0, v_min, cross_min)
    vx, vy, vz, ax, ay, az = vn, ve, 0.0, an, ae, 0.0
    if not (math.isfinite(ax) and math.isfinite(ay)):
        OUT[O_STATUS], OUT[O_ACC_N], OUT[O_ACC_E] = 2.0, an, ae
        return
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)                       # eq. 9
    if speed < C[C_VMIN]:
        OUT[O_STATUS], OUT[O_YAW], OUT[O_SPEED] = 0.0, S[S_YAW], math.hypot(vn, ve)
        return
    t0, t1, t2 = vx / speed, vy / speed, vz / speed                       # eq. 10: e_t
    a_t = ax * t0 + ay * t1 + az * t2
    c0, c1, c2 = vy * az - vz * ay, vz * ax - vx * az, vx * ay - vy * ax
    n_vxa = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if n_vxa / speed < C[C_CROSS]:
        yaw = math.atan2(t1, t0)
        kappa = 0.0
        cn = ce = 0.0
    else:
        b0, b1, b2 = c0 / n_vxa, c1 / n_vxa, c2 / n_vxa                   # eq. 10: e_b
        n0, n1, n2 = b1 * t2 - b2 * t1, b2 * t0 - b0 * t2, b0 * t1 - b1 * t0  # eq. 10: e_n
        kappa = n_vxa / (speed * speed * speed)
        a_c = speed * speed * kappa
        cn, ce = a_c * n0, a_c * n1
        if b2 < 0.0:                                                      # eq. 11
            r10, r11, r20, r21 = -n0, -n1, -b0, -b1
        else:
            r10, r11, r20, r21 = n0, n1, b0, b1
        r00 = C[C_R0] * t0 + C[C_R0 + 1] * r10 + C[C_R0 + 2] * r20       # eq. 12's yaw
        r01 = C[C_R0] * t1 + C[C_R0 + 1] * r11 + C[C_R0 + 2] * r21
        yaw = math.atan2(r01, r00)
    S[S_YAW] = yaw
    acc_n = cn + a_t * t0
    acc_e = ce + a_t * t1
    # tilt_for_acceleration(acc_n, acc_e, 0.0, yaw, gravity, tilt_max)
    g = C[C_GRAVITY]
    cy, sy = math.cos(yaw), math.sin(yaw)
    a_x = cy * acc_n + sy * acc_e
    a_y = -sy * acc_n + cy * acc_e
    vert = g - 0.0
    low = 0.1 * g
    if low > vert:                  # builtins.max(vert, low)
        vert = low
    h = math.hypot(a_x, a_y)
    h_max = vert * math.tan(C[C_TILT])
    if h > h_max:
        a_x, a_y = a_x * h_max / h, a_y * h_max / h
    pitch = math.atan2(-a_x, vert)
    roll = math.atan2(a_y * math.cos(pitch), vert)
    OUT[O_STATUS], OUT[O_YAW], OUT[O_ROLL], OUT[O_PITCH] = 1.0, yaw, roll, pitch
    OUT[O_ACC_N], OUT[O_ACC_E], OUT[O_CURVATURE], OUT[O_SPEED] = acc_n, acc_e, kappa, speed


def new_state(yaw: float = 0.0):
    """The state of a reset FrenetReference (no differentiator sample, the yaw held)."""
    S = np.zeros(N_STATE)
    S[S_T] = math.nan
    S[S_YAW] = yaw
    return S


def constants(ref) -> np.ndarray:
    """C from a ``frenet.FrenetReference`` (its parameters; refreshed when they change)."""
    from autopilot.estimation import frenet

    return np.array((ref.diff.tau, ref.diff.max_gap_s, ref.v_min, ref.cross_min, ref.gravity, ref.tilt_max,
                     frenet._C0, frenet._C1, frenet._C2), dtype=np.float64)


def _warm_up(kernels) -> None:
    S, OUT = new_state(), np.zeros(N_OUT)
    C = np.array((0.08, 0.5, 0.3, 0.05, 9.80665, 0.5, 1.0, 0.0, 0.0))
    kernels["reference_step"](S, C, 0.0, 1.0, 0.0, OUT)
    kernels["reference_step"](S, C, 0.004, 1.0, 0.01, OUT)


# enable(): the entry point (the navigator's own buffers and floats, one signature)
_KERNEL_SET = KernelSet(globals(), helpers=(), entries=("reference_step",), sample=_warm_up, entry_points=True,
                        cache=True)
_compile = _KERNEL_SET.compile      # a fresh compiled set (tests hold their own handle)
KERNELS = None
enable = _KERNEL_SET.enable         # the compiled reference from now on; False without numba
warm = _KERNEL_SET.warm             # load the enabled kernel now (at start-up, not at the first sample)
