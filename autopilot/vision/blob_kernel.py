"""The extractor's blob measurement (steps 4-6 of ``extractor``) in one compiled call (numba).

``weights_kernel`` (the soft weights) and ``moments_kernel`` (the floor-plane moments) were two
calls with the weights handed between them through a fresh array, and ``extractor._measure``'s
scalar tail (the principal axes, the head, the centre, tip and tail carried back into the
image) some thirty lines of Python: on quad-sitl's cold caches ~45 us a tracked frame. This is
the same: the two kernels' own functions called in turn, then ``_measure``'s statements, in
the same order (no fused multiply-adds: ``fastmath=False``; ``math.atan2``, ``cos``, ``sin``
and ``sqrt`` are the C library's, as CPython's are), so the features are the same doubles
(``tests/autopilot/test_vision.py`` holds them to the separate calls and to ``_measure``).
``math.hypot`` is left to the caller: CPython computes it its own way.

Opt-in with the compiled moments (``extractor.use_compiled_moments()``); ``KERNELS`` is None
until then and without numba (or with ``QUADTRACK_NO_NUMBA=1``).
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import KernelSet

from .moments_kernel import _plane_moments
from .weights_kernel import _blob_weights

__all__ = ["KERNELS", "enable", "warm", "measure", "OK", "NO_WEIGHT", "NO_MOMENTS", "NO_AXIS", "OFF_PLANE"]

OK = 0
NO_WEIGHT = 3      # g_full <= 0: the blob has no greenness (before the caller's intrinsics check)
NO_MOMENTS = 4     # a ray misses the floor plane, or nothing weighs
NO_AXIS = 5        # not elongated enough for a heading
OFF_PLANE = 6      # the centre, tip or tail does not project back into the image


def measure(blob, g, x0, y0, f, cx, cy, nx, ny, nz, e10, e11, e12, e20, e21, e22,
            min_elongation, k2, k3, tip_k, tail_k, out):
    """The blob (0 / 255, its box's pixels at (x0, y0) of the image) with greenness ``g``
    measured on the floor plane (n, e1, e2: ``extractor._plane_basis``): status (OK or why
    not), and into ``out`` (float64, 5) the centre (u, v), the tip minus the tail (du, dv) in
    the image and the blob's area (the weights' sum)."""
    g_full, weights = _blob_weights(blob, g)
    if g_full <= 0.0:
        return NO_WEIGHT
    status, m00, ca, cb, area, a, b, c, m3 = _plane_moments(weights, np.float64(x0), np.float64(y0), f, cx, cy,
                                                            nx, ny, nz, e10, e11, e12, e20, e21, e22)
    if status != 0:
        return NO_MOMENTS
    # extractor._measure's statements from here
    half_diff = 0.5 * (a - c)
    root = math.sqrt(half_diff * half_diff + b * b)
    lam_major = 0.5 * (a + c) + root
    lam_minor = 0.5 * (a + c) - root
    if lam_minor <= 0.0 or lam_major / lam_minor < min_elongation:
        return NO_AXIS
    theta = 0.5 * math.atan2(2.0 * b, a - c)
    ct, st = math.cos(theta), math.sin(theta)
    if (m3 < 0.0) != (k3 < 0.0):
        ct, st = -ct, -st
    length = math.sqrt(lam_major / k2)
    us = np.empty(3)
    vs = np.empty(3)
    for i in range(3):
        if i == 0:
            pa_, pb_ = ca, cb
        elif i == 1:
            pa_, pb_ = ca + tip_k * length * ct, cb + tip_k * length * st
        else:
            pa_, pb_ = ca - tail_k * length * ct, cb - tail_k * length * st
        px = pa_ * e10 + pb_ * e20 + nx
        py = pa_ * e11 + pb_ * e21 + ny
        pz = pa_ * e12 + pb_ * e22 + nz
        if pz <= 1e-9:
            return OFF_PLANE
        us[i] = cx + f * py / pz
        vs[i] = cy - f * px / pz
    out[0] = us[0]
    out[1] = vs[0]
    out[2] = us[1] - us[2]
    out[3] = vs[1] - vs[2]
    out[4] = area
    return OK


def _warm_up(kernels) -> None:
    """The flight's types: a greenness window that is a strided view and one that is contiguous."""
    blob = np.zeros((5, 7), np.uint8)
    blob[2, 1:6] = 255
    g = np.full((5, 9), 100, np.uint8)
    out = np.zeros(5)
    for gr in (g[:, 1:8], np.ascontiguousarray(g[:, :7])):
        kernels["measure"](blob, gr, 10, 20, 160.0, 160.0, 120.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                           2.0, 0.1, -0.01, 0.6, 0.4, out)


_KERNEL_SET = KernelSet(globals(), helpers=("_blob_weights", "_plane_moments"), entries=("measure",),
                        sample=_warm_up, cache=True, fastmath=False)
_compile = _KERNEL_SET.compile      # a fresh compiled set (tests hold their own handle)
KERNELS = None
enable = _KERNEL_SET.enable         # compiled from now on (extractor.use_compiled_moments)
warm = _KERNEL_SET.warm
