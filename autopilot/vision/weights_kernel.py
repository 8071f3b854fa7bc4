"""The extractor's soft weights (step 4 of ``extractor``) compiled with numba.

The OpenCV / numpy form erodes the blob (its interior), takes the median greenness there,
dilates the blob and scales the greenness into weights: eight calls on a blob of a few
hundred pixels, ~12 us hot and several times that with the flight's cold caches, nearly all
of it per-call overhead. This is the same pixel by pixel in one compiled pass, exactly:
``cv2.erode`` / ``cv2.dilate`` with the 3x3 square and their default borders (outside the
array counts as set for the erosion, as unset for the dilation), the median exactly as
``np.median`` gives it (from a histogram of the uint8 values), the weights in the same
float32 operations (tests/autopilot/test_vision.py holds the two together).

Opt-in with the compiled moments (``extractor.use_compiled_moments()``): quad-sitl turns it
on; a camera node keeps the OpenCV form. ``KERNEL`` is None without numba (or with
``QUADTRACK_NO_NUMBA=1``).
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import njit

__all__ = ["KERNEL", "warm"]


def _blob_weights(blob, g):
    """(g_full, weights): the median greenness of the blob's interior (of the whole blob when
    it has none; NaN when empty) and min(g / g_full, 1) on the blob dilated by one pixel (0
    elsewhere; an empty array when g_full <= 0). ``blob`` 0 / 255, ``g`` its greenness."""
    h, w = blob.shape
    hist = np.zeros(256, np.int64)
    n = 0
    for r in range(h):
        for c in range(w):
            if blob[r, c] == 0:
                continue
            inner = True
            for dr in range(-1, 2):
                rr = r + dr
                if rr < 0 or rr >= h:
                    continue            # erode's default border: outside is set
                for dc in range(-1, 2):
                    cc = c + dc
                    if 0 <= cc < w and blob[rr, cc] == 0:
                        inner = False
            if inner:
                hist[g[r, c]] += 1
                n += 1
    if n == 0:                          # no interior: the whole blob
        for r in range(h):
            for c in range(w):
                if blob[r, c] != 0:
                    hist[g[r, c]] += 1
                    n += 1
    if n == 0:
        g_full = math.nan
    else:
        # np.median: the middle value, or the mean of the middle two
        half = n // 2
        lo_rank = half - 1 if n % 2 == 0 else half
        seen = 0
        lo_val = -1
        hi_val = -1
        for v in range(256):
            seen += hist[v]
            if lo_val < 0 and seen > lo_rank:
                lo_val = v
            if seen > half:
                hi_val = v
                break
        g_full = float(hi_val) if n % 2 == 1 else (float(lo_val) + float(hi_val)) * 0.5
    if g_full <= 0.0:
        return g_full, np.zeros((0, 0), np.float32)
    scale = np.float32(1.0 / g_full)
    one = np.float32(1.0)
    weights = np.zeros((h, w), np.float32)
    for r in range(h):
        for c in range(w):
            near = False                # dilate's default border: outside is unset
            for dr in range(-1, 2):
                rr = r + dr
                if rr < 0 or rr >= h:
                    continue
                for dc in range(-1, 2):
                    cc = c + dc
                    if 0 <= cc < w and blob[rr, cc] != 0:
                        near = True
            if near:
                x = np.float32(np.float32(g[r, c]) * scale)
                weights[r, c] = one if x > one else x    # NaN stays NaN, as np.minimum
    return g_full, weights


def _compile():
    jit = njit(cache=True, fastmath=False)
    return None if jit is None else jit(_blob_weights)


KERNEL = _compile()


def warm() -> bool:
    """Compile (or load from numba's cache) now, for a greenness window that is a strided view
    and one that is contiguous (a ROI as wide as its image); True when the kernel is there."""
    if KERNEL is None:
        return False
    blob = np.zeros((3, 3), np.uint8)
    blob[1, 1] = 255
    g = np.full((3, 5), 100, np.uint8)
    KERNEL(blob, g[:, 1:4])
    KERNEL(blob, np.ascontiguousarray(g[:, :3]))
    return True
