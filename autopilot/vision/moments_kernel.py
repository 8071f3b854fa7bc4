"""The extractor's floor-plane moments (step 5 of ``extractor``) compiled with numba.

The numpy form in ``extractor._plane_moments`` makes ~30 array operations on the few hundred
pixels of a blob: about 50 us a frame, half of the extractor. This is the same arithmetic
pixel by pixel in one compiled loop (~3 us). Only the sums' order differs (numpy sums
pairwise, this sequentially), so features agree to ~1e-12 px, not bit for bit
(tests/autopilot/test_vision.py holds the two together).

It is opt-in (``extractor.use_compiled_moments()``): quad-sitl turns it on, beside its compiled
physics; a camera node or the autopilot's hardware profile does not load numba for it.
``KERNEL`` is None without numba (or with ``QUADTRACK_NO_NUMBA=1``).
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import njit

__all__ = ["KERNEL", "warm"]


def _plane_moments(weights, x0, y0, f, cx, cy, nx, ny, nz, e10, e11, e12, e20, e21, e22):
    """(status, m00, ca, cb, area, a, b, c, m3) of the blob ``weights`` (status 1: a ray
    misses the plane, 2: no weight); a, b, c the plane covariance with the pixel-square term,
    m3 the third moment along the principal axis (its sign tells the head from the tail)."""
    h, w = weights.shape
    n = 0
    for r in range(h):
        for c in range(w):
            if weights[r, c] != 0.0:
                n += 1
    pa = np.empty(n)
    pb = np.empty(n)
    wa = np.empty(n)
    area = 0.0
    k = 0
    for r in range(h):
        for c in range(w):
            wt = weights[r, c]
            if wt == 0.0:
                continue
            wt64 = np.float64(wt)
            # body ray (z = 1) through the pixel centre (continuous convention: index + 0.5)
            rx = -((r + (y0 + 0.5)) - cy) / f
            ry = ((c + (x0 + 0.5)) - cx) / f
            s = nx * rx + ny * ry + nz
            if s <= 1e-6:
                return 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            inv_s = 1.0 / s
            pa[k] = (e10 * rx + e11 * ry + e12) * inv_s
            pb[k] = (e20 * rx + e21 * ry + e22) * inv_s
            wa[k] = wt64 * (inv_s * inv_s * inv_s)   # plane area of the pixel: 1 / (n . r)^3
            area += wt64
            k += 1
    m00 = 0.0
    sa = 0.0
    sb = 0.0
    for i in range(n):
        m00 += wa[i]
        sa += wa[i] * pa[i]
        sb += wa[i] * pb[i]
    if m00 <= 0.0:
        return 2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ca = sa / m00
    cb = sb / m00
    saa = 0.0
    sab = 0.0
    sbb = 0.0
    for i in range(n):
        da = pa[i] - ca
        db = pb[i] - cb
        saa += wa[i] * da * da
        sab += wa[i] * da * db
        sbb += wa[i] * db * db
    pix2 = (1.0 / f) ** 2 / 12.0 * ((m00 / area) ** (2.0 / 3.0))
    a = saa / m00 + pix2
    b = sab / m00
    c = sbb / m00 + pix2
    theta = 0.5 * math.atan2(2.0 * b, a - c)
    ct = math.cos(theta)
    st = math.sin(theta)
    m3 = 0.0
    for i in range(n):
        along = (pa[i] - ca) * ct + (pb[i] - cb) * st
        m3 += wa[i] * along * along * along
    return 0, m00, ca, cb, area, a, b, c, m3


def _compile():
    jit = njit(cache=True, fastmath=False)
    return None if jit is None else jit(_plane_moments)


KERNEL = _compile()


def warm() -> bool:
    """Compile (or load from numba's cache) now; True when the kernel is there."""
    if KERNEL is None:
        return False
    w = np.zeros((3, 3), np.float32)
    w[1, 1] = 1.0
    KERNEL(w, 0.0, 0.0, 100.0, 1.5, 1.5, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
    return True
