"""The EKF's update of 2-3 rows (flow's body velocity, the camera's line of sight and depth),
compiled with numba (cost only).

``Ekf._fuse``'s numpy form of it is a dozen small numpy calls on 17x17 arrays (``P @ H.T``
with a transposed operand, ``np.linalg.inv`` of a 2x2 / 3x3 ``S``, two more products, the
symmetrisation), ~50-130 us a call in the flight's cold caches (docs/performance.md); the
scalar updates went through ``ekf_kernels.fuse_scalar`` already. ``fuse_vector`` does the same
operations in place, its sums in loop order where numpy's BLAS blocks them: the same to ~1e-12
(``tests/autopilot/test_fuse_kernel.py`` holds the two together). Used when the EKF's kernels
are on (``ekf_kernels.KERNELS``, the sitl profile); its own module, so that its cache and the
other kernels' are independent.
"""
from __future__ import annotations

import numpy as np

from mavio.jit import njit

__all__ = ["fuse_vector", "compiled", "warm"]


def fuse_vector(P, x, H, R, y, g2):
    """Ekf._fuse for n = len(y) rows: S = H P H^T + R, gated by max_i y_i^2 / (g2 S_ii) <= 1
    (NaN refuses); if accepted K = P H^T S^-1, x += K y, P <- P - K (P H^T)^T, then
    P <- (P + P^T) / 2, in place. Returns (ratio, S)."""
    N = P.shape[0]
    n = H.shape[0]
    PHT = np.empty((N, n))
    for i in range(N):
        for j in range(n):
            s = 0.0
            for k in range(N):
                s += P[i, k] * H[j, k]
            PHT[i, j] = s
    S = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            s = 0.0
            for k in range(N):
                s += H[i, k] * PHT[k, j]
            S[i, j] = s + R[i, j]
    ratio = 0.0
    for i in range(n):
        r = y[i] ** 2 / (g2 * S[i, i])
        if r > ratio:                       # builtins max(ratio, r): r only if r > ratio
            ratio = r
    if not ratio <= 1.0:                    # also catches NaN
        return ratio, S
    Si = np.linalg.inv(S)
    K = np.empty((N, n))
    for i in range(N):
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += PHT[i, k] * Si[k, j]
            K[i, j] = s
    for i in range(N):
        s = 0.0
        for k in range(n):
            s += K[i, k] * y[k]
        x[i] += s
    for i in range(N):
        for j in range(N):
            s = 0.0
            for k in range(n):
                s += K[i, k] * PHT[j, k]
            P[i, j] -= s
    for i in range(N):                      # P += P.T; P *= 0.5 (each pair from the same two values)
        for j in range(i, N):
            v = (P[i, j] + P[j, i]) * 0.5
            P[i, j] = v
            P[j, i] = v
    return ratio, S


_COMPILED = None


def compiled():
    """The compiled ``fuse_vector`` (loaded from numba's cache or compiled now), or None
    without numba (or with QUADTRACK_NO_NUMBA set)."""
    global _COMPILED
    if _COMPILED is None:
        jit = njit(cache=True)
        if jit is None:
            return None
        _COMPILED = jit(fuse_vector)
    return _COMPILED


def warm() -> bool:
    """Load (or compile) it now, for both row counts: at start-up, not at the first flow sample."""
    f = compiled()
    if f is None:
        return False
    P = np.eye(17)
    x = np.zeros(17)
    for n in (2, 3):
        H = np.zeros((n, 17))
        H[0, 3] = 1.0
        f(P.copy(), x.copy(), H, np.eye(n), np.zeros(n), 25.0)
    return True
