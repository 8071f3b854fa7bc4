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

Off until ``enable()``: the numpy forms in ``ekf.py`` are the default, and quad-autopilot
enables the kernels for its ``sitl`` profile only. On a desktop beside the simulator the
~17 us a sample they save count; on a companion computer (``--profile hardware``) numba's
LLVM would cost about 140 MB of its memory for them (docs/performance.md).
``QUADTRACK_NO_NUMBA=1`` (or numba missing) keeps them off. ``tests/autopilot/test_ekf_kernels.py``
holds the two forms together. Cached on disk like ``sitl.dynamics_kernel`` (``make venv`` warms both).
"""
from __future__ import annotations

import math
import os

import numpy as np

from .ekf_model import I_BAZ, I_BG, I_P, I_R, I_TH, I_V, I_VT, N_STATES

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


def _compile():
    if os.environ.get("QUADTRACK_NO_NUMBA"):
        return None
    try:
        import numba
    except ImportError:
        return None
    jit = numba.njit(cache=True)
    return {"propagate": jit(propagate), "fuse_scalar": jit(fuse_scalar), "stats": jit(stats)}


KERNELS = None


def enable() -> bool:
    """Use the compiled kernels from now on (compiled, or loaded from the cache, now).
    False when numba is not there (or QUADTRACK_NO_NUMBA is set): the numpy forms stay."""
    global KERNELS
    if KERNELS is None:
        KERNELS = _compile()
    return warm()


def warm() -> bool:
    """Load the enabled kernels now (at start-up, not at the first sample)."""
    if KERNELS is None:
        return False
    P = np.eye(N_STATES)
    x = np.zeros(N_STATES)
    KERNELS["propagate"](P, ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), 0.0, 0.0, -9.8, 0.004, 0.0, 0.0, 0.0, 0.0, 0.0)
    h = np.zeros(N_STATES)
    h[2] = 1.0
    KERNELS["fuse_scalar"](P, x, h, 1.0, 0.0, 1.0)
    KERNELS["stats"](P)
    return True
