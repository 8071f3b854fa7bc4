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

import numpy as np

from mavio.jit import njit

__all__ = ["KERNEL", "warm"]


def _cover_and_blend(frame, mask, x0, y0, ss, tb, tg, tr):
    """Blend (tb, tg, tr) into ``frame[y0:, x0:]`` (uint8 BGR, in place) with the coverage of
    each ss x ss block of ``mask`` (uint8, 255 = inside)."""
    mh, mw = mask.shape
    h = mh // ss
    w = mw // ss
    area = ss * ss
    half = area // 2
    inv255 = np.float32(1.0 / 255.0)
    half32 = np.float32(0.5)
    lo = np.float32(0.0)
    hi = np.float32(255.0)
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
            cover = np.float32(q) * inv255
            for k in range(3):
                p = np.float32(frame[y0 + r, x0 + c, k])
                blend = np.float32(target[k] - p) * cover
                p = np.float32(p + blend)
                p = np.float32(p + half32)
                if p < lo:
                    p = lo
                elif p > hi:
                    p = hi
                frame[y0 + r, x0 + c, k] = np.uint8(int(p))   # truncates, as numpy's cast does


def _compile():
    jit = njit(cache=True, fastmath=False)
    return None if jit is None else jit(_cover_and_blend)


KERNEL = _compile()


def warm() -> bool:
    """Compile (or load from numba's cache) now; True when the kernel is there."""
    if KERNEL is None:
        return False
    frame = np.zeros((2, 2, 3), np.uint8)
    KERNEL(frame, np.full((4, 4), 255, np.uint8), 0, 0, 4, 40.0, 200.0, 40.0)
    return True
