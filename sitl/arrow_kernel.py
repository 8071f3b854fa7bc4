"""The arrow's coverage and blend (the end of ``CameraRenderer._draw_arrow``) compiled with numba.

The numpy / OpenCV form area-averages the 4x supersampled mask (``cv2.resize`` INTER_AREA),
scales it to [0, 1] and blends the target colour into the frame with six float32 array
operations: ~30 us of a ~35 us arrow on the tracking window, nearly all of it numpy's
per-call overhead on a few hundred pixels. This is the same arithmetic pixel by pixel in one
compiled loop, in the same float32 operations in the same order (no fused multiply-adds:
``fastmath=False``), so the pixels are the same bit for bit (tests/sitl/test_camera.py holds
the two together).

The block average rounds as OpenCV's integer-scale INTER_AREA does for uint8: the block sum
times 1 / (ss * ss), rounded half to even (``cvRound``). For ss = 4 the product is exact, so
the integer form below is that rounding.

Opt-in (``sitl.camera.use_compiled_arrow()``): quad-sitl turns it on beside its compiled
physics. ``KERNEL`` is None without numba (or with ``QUADTRACK_NO_NUMBA=1``).
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import njit

__all__ = ["KERNEL", "KERNEL4", "OUTLINE", "warm"]


def _blend(frame, row, col, q, target):
    """One pixel of ``frame`` (uint8 BGR, in place) blended towards ``target`` (three float32)
    with the coverage q / 255 (q: the block average, 1..255): p + (t - p) * cover, + 0.5,
    clipped, truncated, in float32 as the numpy form computes it."""
    cover = np.float32(q) * np.float32(1.0 / 255.0)
    for k in range(3):
        p = np.float32(frame[row, col, k])
        blend = np.float32(target[k] - p) * cover
        p = np.float32(p + blend)
        p = np.float32(p + np.float32(0.5))
        if p < np.float32(0.0):
            p = np.float32(0.0)
        elif p > np.float32(255.0):
            p = np.float32(255.0)
        frame[row, col, k] = np.uint8(int(p))   # truncates, as numpy's cast does


def _cover_and_blend(frame, mask, x0, y0, ss, tb, tg, tr):
    """Blend (tb, tg, tr) into ``frame[y0:, x0:]`` (uint8 BGR, in place) with the coverage of
    each ss x ss block of ``mask`` (uint8, 255 = inside)."""
    mh, mw = mask.shape
    h = mh // ss
    w = mw // ss
    area = ss * ss
    half = area // 2
    target = (np.float32(tb), np.float32(tg), np.float32(tr))
    for r in range(h):
        for c in range(w):
            s = 0
            for i in range(ss):
                for j in range(ss):
                    s += np.int64(mask[r * ss + i, c * ss + j])
            q = s // area
            rem = s - q * area
            if rem > half or (rem == half and (q & 1) == 1):
                q += 1                      # round half to even, as cvRound
            if q == 0:
                # no coverage: p + (t - p) * 0 + 0.5 truncates back to p, so the blend below
                # would leave the pixel as it is (most of a turned arrow's box is empty)
                continue
            _blend(frame, y0 + r, x0 + c, q, target)


def _coverage4(words, r, c):
    """The coverage of block (r, c) of a 4x mask read as little-endian uint32 words (one word
    is one block's row of four samples, each 0 or 255), 0..255: the count of set samples times
    255 over 16, rounded half to even as cvRound (0 only for an empty block). An empty or a
    full row is one test. Used by ``_cover_and_blend4`` and by sitl.frame_kernel's pass."""
    full = np.uint32(0xFFFFFFFF)
    one = np.uint32(1)
    n = 0
    for i in range(4):
        word = words[r * 4 + i, c]
        if word == full:
            n += 4
        elif word != 0:
            n += (word & one) + ((word >> np.uint32(8)) & one) + ((word >> np.uint32(16)) & one) \
                + ((word >> np.uint32(24)) & one)
    s = n * 255
    q = s // 16
    rem = s - q * 16
    if rem > 8 or (rem == 8 and (q & 1) == 1):
        q += 1                      # round half to even, as cvRound
    return q


def _cover_and_blend4(frame, words, x0, y0, tb, tg, tr):
    """``_cover_and_blend`` for ss = 4 with the mask read as little-endian uint32 words
    (``mask.view(np.uint32)``, ``_coverage4``), so a block is four word reads: the same block
    sums, the same rounding and blend, the same pixels."""
    h = words.shape[0] // 4
    w = words.shape[1]
    target = (np.float32(tb), np.float32(tg), np.float32(tr))
    for r in range(h):
        for c in range(w):
            q = _coverage4(words, r, c)
            if q == 0:
                continue                    # no coverage: the pixel stays (see _cover_and_blend)
            _blend(frame, y0 + r, x0 + c, q, target)


def _outline(poly, tn, te, td, ch, sh, length, pn, pe, pd, r00, r01, r02, r10, r11, r12, r20, r21, r22,
             f, cx, cy, width, height, ss, pts):
    """The arrow's outline in the supersampled mask's 8-bit fixed point, into ``pts`` (n, 2)
    int32, and its pixel box: (1, x0, y0, x1, y1), or (0, ...) when there is nothing to draw.
    ``CameraRenderer._draw_arrow``'s Python (``arrow_outline_ned``, the projection,
    ``_offset_polygon`` and the fixed-point rounding), statement for statement in float64."""
    n = poly.shape[0]
    us = np.empty(n)
    vs = np.empty(n)
    for i in range(n):
        x = poly[i, 0]
        y = poly[i, 1]
        dn = (tn + length * (x * ch - y * sh)) - pn
        de = (te + length * (x * sh + y * ch)) - pe
        dd = td - pd
        xb = r00 * dn + r10 * de + r20 * dd
        yb = r01 * dn + r11 * de + r21 * dd
        zb = r02 * dn + r12 * de + r22 * dd
        if zb < 0.02:      # behind or grazing the lens: nothing sensible to draw
            return 0, 0, 0, 0, 0
        us[i] = cx + f * yb / zb
        vs[i] = cy - f * xb / zb
    x0 = max(0, int(math.floor(us.min())))
    x1 = min(width, int(math.ceil(us.max())))
    y0 = max(0, int(math.floor(vs.min())))
    y1 = min(height, int(math.ceil(vs.max())))
    if x1 <= x0 or y1 <= y0:
        return 0, 0, 0, 0, 0
    # _offset_polygon(pix, 0.5 / ss): every edge inward by half a supersampled pixel
    delta = 0.5 / ss
    area2 = 0.0
    for i in range(n):
        j = (i + 1) % n
        area2 = area2 + (us[i] * vs[j] - us[j] * vs[i])
    sign = 1.0 if area2 > 0.0 else -1.0
    nu = np.empty(n)
    nv = np.empty(n)
    for i in range(n):
        j = (i + 1) % n
        ln = math.hypot(us[j] - us[i], vs[j] - vs[i])
        if ln == 0.0:
            ln = 1.0
        nu[i] = -sign * (vs[j] - vs[i]) / ln
        nv[i] = sign * (us[j] - us[i]) / ln
    for i in range(n):
        h = (i - 1) % n
        k = 1.0 + nu[h] * nu[i] + nv[h] * nv[i]
        if k < 1e-6:
            k = 1e-6
        u = us[i] + delta * (nu[h] + nu[i]) / k
        v = vs[i] + delta * (nv[h] + nv[i]) / k
        pts[i, 0] = np.int32(np.rint(((u - x0) * ss - 0.5) * 256.0))
        pts[i, 1] = np.int32(np.rint(((v - y0) * ss - 0.5) * 256.0))
    return 1, x0, y0, x1, y1


def _compile(fn):
    jit = njit(cache=True, fastmath=False)
    return None if jit is None else jit(fn)


# the pixel blend and the block coverage first: the coverage kernels call them through these
# module globals
_blend = _compile(_blend) or _blend
_coverage4 = _compile(_coverage4) or _coverage4
KERNEL = _compile(_cover_and_blend)
OUTLINE = _compile(_outline)
KERNEL4 = _compile(_cover_and_blend4)


def warm() -> bool:
    """Compile (or load from numba's cache) now; True when the kernel is there."""
    if KERNEL is None or OUTLINE is None or KERNEL4 is None:
        return False
    frame = np.zeros((2, 2, 3), np.uint8)
    KERNEL(frame, np.full((4, 4), 255, np.uint8), 0, 0, 4, 40.0, 200.0, 40.0)
    KERNEL4(frame, np.full((4, 4), 255, np.uint8).view(np.uint32), 0, 0, 40.0, 200.0, 40.0)
    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    OUTLINE(square, 0.0, 0.0, 0.0, 1.0, 0.0, 0.2, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0,
            160.0, 160.0, 120.0, 320, 240, 4, np.empty((4, 2), np.int32))
    return True
