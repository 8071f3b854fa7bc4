"""quad-sitl's tracking-window frame in two compiled calls (numba): the pose, then one pass
over the window's pixels that draws and measures it.

The OpenCV / numpy form of a tracked frame (``CameraRenderer.render_stages`` with a ``roi``,
then the extractor's greenness and threshold) is some forty small calls: ~87 us with hot
caches but ~260 us in the flight, where the other process runs between ticks and each call
pays cold code and data (docs/performance.md, FRAME8). Here:

* ``pose``: scalar code for the rotation matrix, the ground-to-image homography, the texel
  map (``h_idx`` of the renderer and the window's shift), its inverse as OpenCV's
  ``invert`` takes it (the 3x3 adjugate over the determinant), the border choice (the image
  corners' footprint inside the texture: clamp; else wrap), the horizon test (a frame with
  wall in it goes the OpenCV way: the fill of the wall is not reproduced here) and the arrow's
  outline (``sitl.arrow_kernel``'s; the caller fills its 4x mask with ``cv2.fillPoly``);
* ``window``: per pixel of the window, the nearest texel through the inverse map (clamped or
  wrapped), the arrow's coverage from its 4x supersampled mask (the word-wise block count and
  the float32 blend of ``sitl.arrow_kernel``, the same pixels), the noise added and
  subtracted with saturation (``cv2.add`` / ``cv2.subtract``; one signed int8 pattern), the
  texels read as palette indices (``palette_texture``), the greenness
  G - max(R, B) and its threshold: the window is read once, and the extractor gets the
  greenness and the binary mask it would have computed from these very pixels
  (``extractor._extract_stages(green=...)``).

The texel of a pixel follows OpenCV 5.1's ``warpPerspective`` INTER_NEAREST arithmetic as far
as it could be read: with BORDER_REPLICATE its SIMD kernel (float32: the row terms
``float(y M1 + M2)``, then ``M0 x + row`` fused, a float32 division and round half to even),
with BORDER_WRAP its older path (doubles, 64 x 16 pixel blocks, ``(X0 + M0 x1) / W``
rounded). The two agree with OpenCV's warp on all but about 1 pixel in 20000 (the
rounding of a coordinate within a float ulp of a half: the neighbouring texel); the floor
has no green, so the features hardly move (docs/sensors-and-camera.md, "The window frame
compiled"). ``tests/sitl/test_frame_kernel.py`` holds the compiled calls to their Python
forms here (bit for bit) and the frames and features to the OpenCV path's.

Opt-in per renderer (``CameraRenderer.use_frame_kernel()``): quad-sitl's Simulation turns it
on beside the compiled arrow; ``KERNELS`` is None until ``enable()`` and without numba (or with
``QUADTRACK_NO_NUMBA=1``).
"""
from __future__ import annotations

import math

import numpy as np

from mavio.jit import KernelSet
from sitl import arrow_kernel
from sitl.dynamics_kernel import quat_dcm as _dcm     # R(q), compiled here as a helper

__all__ = ["KERNELS", "enable", "warm", "pose", "window", "palette_texture", "P_R", "P_M", "P_WRAP", "N_POSE",
           "POSE_OK", "POSE_HORIZON", "POSE_SINGULAR"]

# pose's output: the rotation matrix (row major), the window's inverse map, the border choice
P_R, P_M, P_WRAP = 0, 9, 18
N_POSE = 19
POSE_OK = 0
POSE_HORIZON = 1        # some of the image sees above the horizon: the OpenCV path draws it
POSE_SINGULAR = 2       # the texel map has no inverse: the OpenCV path

# the py_funcs of the arrow's blend and outline (their statements, compiled here as helpers of
# this set)
_blend = getattr(arrow_kernel._blend, "py_func", arrow_kernel._blend)
_outline = arrow_kernel._outline
_coverage = getattr(arrow_kernel._coverage4, "py_func", arrow_kernel._coverage4)   # a block's coverage, 0..255


def _wrap(p, n):
    """OpenCV's BORDER_WRAP of index p into [0, n)."""
    if p < 0:
        p -= ((p - n + 1) // n) * n
    if p >= n:
        p = p % n
    return p


def _clamp_index(p, n):
    """BORDER_REPLICATE of index p into [0, n)."""
    if p < 0:
        return 0
    if p >= n:
        return n - 1
    return p


def _round_even(x):
    """cvRound: to the nearest integer, halves to even (np.rint), as an int64; saturated."""
    if not x == x:
        return np.int64(-2147483648)
    if x >= 2147483647.0:
        return np.int64(2147483647)
    if x <= -2147483648.0:
        return np.int64(-2147483648)
    return np.int64(np.rint(x))


def pose(qw, qx, qy, qz, pn, pe, pd, period, f, cx, cy, width, height, g, n_rows, n_cols, x0, y0, out,
         poly, target, tn, te, td, heading, length, ss, pts, box):
    """The frame's pose stage into ``out`` (float64, N_POSE): R(q) row major at P_R (the
    same doubles as ``autopilot.geometry.rotation_matrix``), at P_M the inverse of the window's
    texel map (image index (x - x0, y - y0) -> texel (col, row)), at P_WRAP 1.0 when the
    view's footprint may leave the texture (wrap) else 0.0 (clamp: the same texels). ``g``
    (float64, 9) is the renderer's texel-index-to-ground matrix. With ``target`` the arrow's
    outline too (``sitl.arrow_kernel``'s, ``poly`` the unit arrow, at (tn, te, td) pointing
    along ``heading``, ``length`` long, ``ss`` the supersampling): its fixed-point vertices into
    ``pts`` and (drawn, x0, y0, x1, y1) of its pixel box into ``box`` (int64, 5); box[0] = 0
    without. Returns POSE_OK, POSE_HORIZON or POSE_SINGULAR (nothing written then but R)."""
    # the vehicle moved by whole periods into the middle of the 2 x 2-period texture
    pn_w = pn - period * math.floor(pn / period)
    pe_w = pe - period * math.floor(pe / period)
    if pn_w < 0.5 * period:
        pn_w += period
    if pe_w < 0.5 * period:
        pe_w += period
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _dcm(qw / n, qx / n, qy / n, qz / n)
    out[P_R + 0] = r00
    out[P_R + 1] = r01
    out[P_R + 2] = r02
    out[P_R + 3] = r10
    out[P_R + 4] = r11
    out[P_R + 5] = r12
    out[P_R + 6] = r20
    out[P_R + 7] = r21
    out[P_R + 8] = r22
    # the horizon (CameraRenderer._paint_above_horizon's test): the NED-down component of
    # the ray through (u, v) is a u + b v + c
    a = r21 / f
    b = -r20 / f
    c = r22 - a * cx - b * cy
    lowest = min(min(c, a * width + c), min(a * width + b * height + c, b * height + c))
    if not lowest > 1e-3:
        return POSE_HORIZON
    # ground_to_image_homography's rows (pinhole.py), floor at NED down 0
    h = 0.0 - pd
    co0 = -pn_w * r00 - pe_w * r10 + h * r20
    co1 = -pn_w * r01 - pe_w * r11 + h * r21
    co2 = -pn_w * r02 - pe_w * r12 + h * r22
    k00 = f * r01 + cx * r02
    k01 = f * r11 + cx * r12
    k02 = f * co1 + cx * co2
    k10 = -f * r00 + cy * r02
    k11 = -f * r10 + cy * r12
    k12 = -f * co0 + cy * co2
    k20 = r02
    k21 = r12
    k22 = co2
    # h_idx = T(-0.5, -0.5) @ hg @ g: the image index of a texel index
    t00 = k00 * g[0] + k01 * g[3] + k02 * g[6]
    t01 = k00 * g[1] + k01 * g[4] + k02 * g[7]
    t02 = k00 * g[2] + k01 * g[5] + k02 * g[8]
    t10 = k10 * g[0] + k11 * g[3] + k12 * g[6]
    t11 = k10 * g[1] + k11 * g[4] + k12 * g[7]
    t12 = k10 * g[2] + k11 * g[5] + k12 * g[8]
    t20 = k20 * g[0] + k21 * g[3] + k22 * g[6]
    t21 = k20 * g[1] + k21 * g[4] + k22 * g[7]
    t22 = k20 * g[2] + k21 * g[5] + k22 * g[8]
    t00, t01, t02 = t00 - 0.5 * t20, t01 - 0.5 * t21, t02 - 0.5 * t22
    t10, t11, t12 = t10 - 0.5 * t20, t11 - 0.5 * t21, t12 - 0.5 * t22
    # the border (CameraRenderer._border_mode): the image corners' footprint, two texels in
    co_a, co_b, co_c = t11 * t22 - t12 * t21, t12 * t20 - t10 * t22, t10 * t21 - t11 * t20
    det = t00 * co_a + t01 * co_b + t02 * co_c
    if det == 0.0 or not math.isfinite(det):
        return POSE_SINGULAR
    wrap = 0.0
    kk = 1.0 / det
    i00, i01, i02 = co_a * kk, (t02 * t21 - t01 * t22) * kk, (t01 * t12 - t02 * t11) * kk
    i10, i11, i12 = co_b * kk, (t00 * t22 - t02 * t20) * kk, (t02 * t10 - t00 * t12) * kk
    i20, i21, i22 = co_c * kk, (t01 * t20 - t00 * t21) * kk, (t00 * t11 - t01 * t10) * kk
    for corner in range(4):
        u = -0.5 if corner == 0 or corner == 3 else width - 0.5
        v = -0.5 if corner < 2 else height - 0.5
        ww = i20 * u + i21 * v + i22
        if not ww > 1e-9:
            wrap = 1.0
            break
        xx = (i00 * u + i01 * v + i02) / ww
        yy = (i10 * u + i11 * v + i12) / ww
        if not (2.0 <= xx <= n_cols - 3.0 and 2.0 <= yy <= n_rows - 3.0):
            wrap = 1.0
            break
    out[P_WRAP] = wrap
    # the window's map: shift by (-x0, -y0), then its inverse as cv::invert's 3x3 case
    s00, s01, s02 = t00 - x0 * t20, t01 - x0 * t21, t02 - x0 * t22
    s10, s11, s12 = t10 - y0 * t20, t11 - y0 * t21, t12 - y0 * t22
    d = s00 * (s11 * t22 - s12 * t21) - s01 * (s10 * t22 - s12 * t20) + s02 * (s10 * t21 - s11 * t20)
    if d == 0.0 or not math.isfinite(d):
        return POSE_SINGULAR
    box[0] = 0
    if target:
        drawn, bx0, by0, bx1, by1 = _outline(poly, tn, te, td, math.cos(heading), math.sin(heading), length, pn, pe,
                                             pd, r00, r01, r02, r10, r11, r12, r20, r21, r22, f, cx, cy, width,
                                             height, ss, pts)
        box[0] = drawn
        box[1] = bx0
        box[2] = by0
        box[3] = bx1
        box[4] = by1
    d = 1.0 / d
    out[P_M + 0] = (s11 * t22 - s12 * t21) * d
    out[P_M + 1] = (s02 * t21 - s01 * t22) * d
    out[P_M + 2] = (s01 * s12 - s02 * s11) * d
    out[P_M + 3] = (s12 * t20 - s10 * t22) * d
    out[P_M + 4] = (s00 * t22 - s02 * t20) * d
    out[P_M + 5] = (s02 * s10 - s00 * s12) * d
    out[P_M + 6] = (s10 * t21 - s11 * t20) * d
    out[P_M + 7] = (s01 * t20 - s00 * t21) * d
    out[P_M + 8] = (s00 * s11 - s01 * s10) * d
    return POSE_OK


def _fma_f32(a, x, c):
    """float32 fma(a, x, c) of float32 a, c and a small whole x (as float64): the product is exact
    in float64, the sum rounded there and then to float32 (a double rounding that differs from
    a single one only on exact float32 half-way sums)."""
    return np.float32(a * x + c)


def _texel_f64(m, x, y, bx):
    """(col, row) of window pixel (x, y) in the block starting at column bx: OpenCV's older
    (BORDER_WRAP) path in doubles, saturated to short as its coordinate map is."""
    x1 = x - bx
    X0 = m[0] * bx + m[1] * y + m[2]
    Y0 = m[3] * bx + m[4] * y + m[5]
    W0 = m[6] * bx + m[7] * y + m[8]
    w = W0 + m[6] * x1
    w = 1.0 / w if w != 0.0 else 0.0
    fx = max(-2147483648.0, min(2147483647.0, (X0 + m[0] * x1) * w))
    fy = max(-2147483648.0, min(2147483647.0, (Y0 + m[3] * x1) * w))
    return min(32767, max(-32768, _round_even(fx))), min(32767, max(-32768, _round_even(fy)))


def window(texture, palette, m, wrap, frame, x0, y0, x1, y1, words, ax0, ay0, tb, tg, tr,
           noise, noisy, threshold, green, binary, cols, rows, cx0, cy0, cx1, cy1):
    """Draw the window (x0, y0, x1, y1) of ``frame`` (uint8 BGR, in place) and measure it.

    Per pixel: the texel of ``texture`` through ``m`` (pose's P_M; ``wrap`` True: BORDER_WRAP's
    arithmetic and wrap, else BORDER_REPLICATE's and clamp), ``texture`` (rows, cols) uint8
    holding each texel's index into ``palette`` (256, 3) uint8 BGR (``palette_texture``), the arrow blended with its
    coverage when the pixel is in its mask's box (``words``: the 4x mask as uint32 words,
    (rows * 4, cols) for a box at (ax0, ay0); an empty array: no arrow), then with ``noisy``
    the ``noise`` pattern (int8 BGR, the frame's size: pos - neg of the renderer's pair, one of
    which is 0 at each sample, so that clamp(p + n, 0, 255) is cv2.add(p, pos) then
    cv2.subtract(., neg), both saturating); then ``green`` = G - max(R, B) (0 at least) and ``binary`` = 255
    where green > threshold, 0 elsewhere, both (y1 - y0, x1 - x0) uint8. Arrow pixels outside
    the window are blended into the frame as it is (no floor, no noise), as the OpenCV
    path draws them. ``cols``, ``rows``: int32 scratch of at least the window's width. First
    the box (cx0, cy0, cx1, cy1) (what the previous window frame drew) is cleared to black
    where this window does not draw over it.

    A row is four simple loops (its texel coordinates, the texels, the arrow's pixels, the
    noise and greenness) rather than one: the first and the last then compile to vector code
    (the divisions eight at a time), which one loop with the gather and the blend in it does
    not."""
    target = (np.float32(tb), np.float32(tg), np.float32(tr))
    n_rows, n_cols = texture.shape[0], texture.shape[1]
    wh = y1 - y0
    ww = x1 - x0
    ah = words.shape[0] // 4
    aw = words.shape[1]
    # OpenCV's older path works in blocks of bw0 columns (BLOCK_SZ 32: 16 rows by 64)
    bh0 = min(16, wh)
    bw0 = min(1024 // bh0, ww)
    # OpenCV's BORDER_REPLICATE kernel: float32, the row terms float(y M1 + M2) once a row, then
    # fma(M0, x, row), a float32 division, round half to even
    m0 = np.float64(np.float32(m[0]))
    m3 = np.float64(np.float32(m[3]))
    m6 = np.float64(np.float32(m[6]))
    # the arrow's columns inside the window
    ac0 = max(ax0, x0)
    ac1 = min(ax0 + aw, x1)
    for y in range(cy0, cy1):
        if y0 <= y < y1:
            if cx0 < x0:
                frame[y, cx0:min(cx1, x0)] = 0
            if cx1 > x1:
                frame[y, max(cx0, x1):cx1] = 0
        else:
            frame[y, cx0:cx1] = 0
    for yy in range(wh):
        y = y0 + yy
        if wrap:
            for xx in range(ww):
                col, row = _texel_f64(m, xx, yy, (xx // bw0) * bw0)
                cols[xx] = _wrap(col, n_cols)
                rows[xx] = _wrap(row, n_rows)
        else:
            mx = np.float64(np.float32(yy * m[1] + m[2]))
            my = np.float64(np.float32(yy * m[4] + m[5]))
            mw = np.float64(np.float32(yy * m[7] + m[8]))
            for xx in range(ww):
                xf = np.float64(xx)
                sw = _fma_f32(m6, xf, mw)
                # the whole image's footprint lies inside the texture (pose's border test): the
                # quotients are finite and in range; the clamp is BORDER_REPLICATE's
                cols[xx] = np.int32(np.rint(_fma_f32(m0, xf, mx) / sw))
                rows[xx] = np.int32(np.rint(_fma_f32(m3, xf, my) / sw))
            for xx in range(ww):
                cols[xx] = min(max(cols[xx], 0), n_cols - 1)
                rows[xx] = min(max(rows[xx], 0), n_rows - 1)
        # the window's row as its own array, indexed from 0 (numba then proves the indices
        # non-negative and drops its negative-index wrap-around, which blocks vector code)
        fw = frame[y, x0:x1]
        for xx in range(ww):
            col = cols[xx]
            row = rows[xx]
            c = texture[row, col]
            fw[xx, 0] = palette[c, 0]
            fw[xx, 1] = palette[c, 1]
            fw[xx, 2] = palette[c, 2]
        ar = y - ay0
        if 0 <= ar < ah:
            for x in range(ac0, ac1):
                q = _coverage(words, ar, x - ax0)
                if q != 0:
                    _blend(frame, y, x, q, target)
        if noisy:
            # the row's samples as one run of bytes (the frame and the pattern are C-contiguous)
            fr = fw.reshape(-1)
            nr = noise[y, x0:x1].reshape(-1)
            for i in range(fr.size):
                v = np.int16(fr[i]) + np.int16(nr[i])
                v = np.int16(0) if v < 0 else v
                fr[i] = np.uint8(np.int16(255) if v > 255 else v)
        gw = green[yy]
        bw = binary[yy]
        for xx in range(ww):
            pb = np.int16(fw[xx, 0])
            pg = np.int16(fw[xx, 1])
            pr = np.int16(fw[xx, 2])
            gr = pg - (pb if pb > pr else pr)
            gr = np.int16(0) if gr < 0 else gr
            gw[xx] = np.uint8(gr)
            bw[xx] = np.uint8(255) if gr > threshold else np.uint8(0)
    # the arrow's pixels beyond the window (its box is clipped to the image, not the window)
    for ar in range(ah):
        y = ay0 + ar
        for ac in range(aw):
            x = ax0 + ac
            if y0 <= y < y1 and x0 <= x < x1:
                continue
            q = _coverage(words, ar, ac)
            if q != 0:
                _blend(frame, y, x, q, target)


def palette_texture(texture):
    """(codes, palette) of a (rows, cols, 3) uint8 texture of at most 256 colours: codes[r, c]
    (uint8) indexes palette (256, 3) uint8, so that palette[codes] is the texture; None with
    more colours. The floor (make_floor_texture: 188 colours, one for the texture-less one) in a
    third of the memory: on the flight's cold caches the pass then reads a third of the cache
    lines it would for the texels (~20 us a frame)."""
    rows, cols = texture.shape[:2]
    h, w = rows // 2, cols // 2
    # make_floor_texture stores two periods by two: the palette of one (a quarter of the sort,
    # which is most of the ~0.1 s this takes once a texture) when the four are the same
    tiled = rows == 2 * h and cols == 2 * w and h > 0 and np.array_equal(texture[:h], texture[h:]) \
        and np.array_equal(texture[:, :w], texture[:, w:])
    part = texture[:h, :w] if tiled else texture
    packed = (part[:, :, 0].astype(np.uint32) << np.uint32(16)) | (part[:, :, 1].astype(np.uint32) << np.uint32(8)) \
        | part[:, :, 2]
    colours = np.unique(packed)
    if colours.size > 256:
        return None
    codes = np.searchsorted(colours, packed).astype(np.uint8)
    if tiled:
        codes = np.tile(codes, (2, 2))
    palette = np.zeros((256, 3), np.uint8)
    palette[:colours.size, 0] = colours >> np.uint32(16)
    palette[:colours.size, 1] = (colours >> np.uint32(8)) & np.uint32(255)
    palette[:colours.size, 2] = colours & np.uint32(255)
    return np.ascontiguousarray(codes), palette


def _warm_up(kernels) -> None:
    out = np.zeros(N_POSE)
    g = np.array([0.0, 0.005, 0.0025, 0.005, 0.0, 0.0025, 0.0, 0.0, 1.0])
    square = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    kernels["pose"](1.0, 0.0, 0.0, 0.0, 0.1, 0.2, -1.0, 3.0, 160.0, 160.0, 120.0, 320, 240, g, 1200, 1200, 10, 10, out,
                    square, True, 0.1, 0.2, 0.0, 0.3, 0.2, 4, np.zeros((4, 2), np.int32), np.zeros(5, np.int64))
    texture = np.zeros((8, 8), np.uint8)
    palette = np.zeros((256, 3), np.uint8)
    frame = np.zeros((6, 6, 3), np.uint8)
    words = np.zeros((4, 1), np.uint32)
    noise = np.zeros((6, 6, 3), np.int8)
    green = np.zeros((2, 2), np.uint8)
    scratch = np.zeros(2, np.int32)
    m = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    for wrap in (False, True):
        kernels["window"](texture, palette, m, wrap, frame, 1, 1, 3, 3, words, 1, 1, 40.0, 200.0, 40.0,
                          noise, True, 40, green, green.copy(), scratch, scratch.copy(), 0, 0, 4, 4)


_KERNEL_SET = KernelSet(globals(), helpers=("_dcm", "_blend", "_outline", "_wrap", "_clamp_index", "_round_even", "_fma_f32",
                                            "_texel_f64", "_coverage"),
                        entries=("pose", "window"), sample=_warm_up, cache=True, fastmath=False,
                        # IEEE division without numba's zero test on each one: a loop of them
                        # then compiles to vector code (the same quotients; no zero can occur)
                        error_model="numpy")
_compile = _KERNEL_SET.compile      # a fresh compiled set (tests hold their own handle)
KERNELS = None
enable = _KERNEL_SET.enable         # compiled from now on (CameraRenderer.use_frame_kernel); False without numba
warm = _KERNEL_SET.warm


if __name__ == "__main__":     # python -m sitl.frame_kernel fills the cache
    print("sitl.frame_kernel:", "compiled" if enable() else "numba not available, the Python forms")
