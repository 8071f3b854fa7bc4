"""Finds the green arrow in a BGR frame and measures it (onboard; used by the SITL's camera
and by a real camera node alike).

Algorithm (docs/sensors-and-camera.md has the reasoning and limits):

1. greenness g = G - max(R, B) (saturating uint8 arithmetic): 0 on a grey / beige floor,
   about 160 on the arrow, proportional to the coverage on edge pixels;
2. binary mask g > `min_greenness`; external contours; the largest blob is the target;
3. rejected (None) when that blob is smaller than `min_area_px`, or its bounding box comes
   within `border_margin_px` of the image border (not fully in view: its moments would lie);
4. soft weights w = min(g / g_full, 1) on the blob dilated by one pixel (g_full = the
   median greenness of the blob's interior), so partly covered edge pixels count for their
   coverage: the moments are then sub-pixel accurate;
5. moments on the floor plane: each pixel centre (index + 0.5, the continuous convention)
   is carried along its ray to the plane n . P = 1 (n = the floor normal in the body frame,
   `down_body`; (0, 0, 1) when not given) and weighted by its area there, 1 / (n . r)^3;
   from these moments: centroid, principal axis, length L = sqrt(lambda_major / ARROW_K2)
   (the arrow's axial variance is K2 L^2), and the head told from the tail by the sign of
   the third axial moment (the wide head puts the mass forward and leaves the thin shaft
   as a long tail behind);
6. the plane centroid, tip and tail are projected back into the image: (u, v), the
   tip-to-tail length in pixels (epsilon of eq. 14) and the image heading.  On the plane
   the perspective bias of image moments (up to 1.5 px at 20 degrees of roll and pitch for
   the 0.2 m arrow at 1 m) is gone; with the default normal the result is exact when level.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .features import ARROW_K2, ARROW_K3, ARROW_TAIL, ARROW_TIP, TargetFeatures
from .pinhole import CameraIntrinsics


@dataclass(frozen=True, slots=True)
class ExtractorConfig:
    min_greenness: int = 40          # G - max(R, B) of a target pixel, grey levels
    min_area_px: float = 12.0        # smaller blobs are noise or too far to measure
    border_margin_px: int = 1        # a blob this close to the border is not fully in view
    min_elongation: float = 2.0      # lambda_major / lambda_minor: below it there is no heading

    def __post_init__(self):
        if not 1 <= self.min_greenness <= 254:
            raise ValueError(f"ExtractorConfig.min_greenness must be in [1, 254], got {self.min_greenness!r}")
        if not (math.isfinite(self.min_area_px) and self.min_area_px >= 1.0):
            raise ValueError(f"ExtractorConfig.min_area_px must be >= 1, got {self.min_area_px!r}")
        if not 0 <= self.border_margin_px <= 100:
            raise ValueError(f"ExtractorConfig.border_margin_px must be in [0, 100], got {self.border_margin_px!r}")


DEFAULT_EXTRACTOR = ExtractorConfig()
_KERNEL3 = np.ones((3, 3), np.uint8)


def greenness(image_bgr: np.ndarray) -> np.ndarray:
    """G - max(R, B), saturated at 0 (uint8)."""
    # numpy's strided plane copies beat cv2.split, which on a window (a non-contiguous view)
    # first copies the whole view through a slow path
    b = np.ascontiguousarray(image_bgr[:, :, 0])
    g = np.ascontiguousarray(image_bgr[:, :, 1])
    r = np.ascontiguousarray(image_bgr[:, :, 2])
    return cv2.subtract(g, cv2.max(b, r))


def _median_u8(values: np.ndarray) -> float:
    """``float(np.median(values))`` of a non-empty uint8 array, to the bit: np.median's
    generic path (partition, mean, NaN checks) costs ~10 us on a blob's hundred pixels, a
    sort and the middle one or two ~2 us (the mean of two integers halved is exact)."""
    if values.size == 0:
        return math.nan     # np.median's answer (it warns)
    s = np.sort(values)
    half = s.size // 2
    if s.size % 2:
        return float(s[half])
    return (float(s[half - 1]) + float(s[half])) * 0.5


def extract_target(image_bgr: np.ndarray, cfg: ExtractorConfig = DEFAULT_EXTRACTOR, *,
                   intr: CameraIntrinsics | None = None, down_body=None) -> TargetFeatures | None:
    """The arrow's features, or None unless it is fully in view and large enough.

    `down_body` (optional) is the floor's downward normal in the body frame, R(q)^T (0, 0, 1)
    (`pinhole.down_in_body(q)`), with `intr` the camera's intrinsics: the moments are then
    taken on the floor plane, which removes the perspective bias of tilted views (up to
    about 1.5 px for a 0.2 m arrow at 1 m and 20 degrees of roll and pitch).  Without it
    the floor is assumed parallel to the image plane (exact when level).
    """
    _check_image(image_bgr, intr, down_body)
    return _extract(image_bgr, None, cfg, intr, down_body)[0]


def _check_image(image_bgr, intr, down_body) -> None:
    if down_body is not None and intr is None:
        raise ValueError("extract_target: down_body needs the camera intrinsics (intr=...)")
    if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim != 3 or image_bgr.shape[2] != 3 \
            or image_bgr.dtype != np.uint8:
        raise ValueError("extract_target needs an (H, W, 3) uint8 BGR image, got "
                         f"{getattr(image_bgr, 'shape', None)} {getattr(image_bgr, 'dtype', type(image_bgr).__name__)}")


def run_stages(stages):
    """Run a staged computation (a generator such as ``TargetTracker.search_window_stages``)
    to its end; its return value."""
    try:
        while True:
            next(stages)
    except StopIteration as done:
        return done.value


def _extract(image_bgr: np.ndarray, window, cfg: ExtractorConfig, intr, down_body):
    """``_extract_stages`` run through at once."""
    return run_stages(_extract_stages(image_bgr, window, cfg, intr, down_body))


def _extract_stages(image_bgr: np.ndarray, window, cfg: ExtractorConfig, intr, down_body, green=None):
    """Steps 1-6 on the image or on ``window`` = (x0, y0, x1, y1) of it, as a generator that
    yields between its parts (the greenness; the threshold and contours; the weights and
    moments) so a caller can do them one at a time in idle moments (quad-sitl, while it waits
    for the autopilot); it reads nothing but its arguments, so the result is the same
    however the parts are spread out.

    Returns (features | None, complete): ``complete`` is False when the largest blob of the
    window touches one of its inner edges (it may go on outside; only a full search can tell).
    Inside the window the computation is the full one on the same pixels, so a blob found
    complete gives exactly the features a full search of the image gives for that blob.

    ``green`` = (greenness, binary mask) of the window, when whoever drew the image measured
    them from its pixels as it drew them (quad-sitl's compiled window pass: ``greenness`` of
    the window and its threshold at ``cfg.min_greenness``, the same arrays): steps 1 and 2's
    per-pixel work is then not done again.
    """
    H, W = image_bgr.shape[:2]
    if window is None:
        wx0, wy0, wx1, wy1 = 0, 0, W, H
        view = image_bgr
    else:
        wx0, wy0, wx1, wy1 = window
        view = image_bgr[wy0:wy1, wx0:wx1]
    if green is None:
        g = greenness(view)
        yield
        _, mask = cv2.threshold(g, cfg.min_greenness, 255, cv2.THRESH_BINARY)
    else:
        g, mask = green
        if g.shape != view.shape[:2] or mask.shape != view.shape[:2]:
            raise ValueError(f"extract_target: the greenness given is {g.shape} / {mask.shape}, the window "
                             f"{view.shape[:2]}")
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None, True
    yield
    # the usual case is one blob: no area to compare (contourArea's call costs ~10 us cold)
    best = contours[0] if len(contours) == 1 else max(contours, key=cv2.contourArea)
    x, y, w, h = cv2.boundingRect(best)        # window coordinates
    if window is not None and ((x <= 1 and wx0 > 0) or (y <= 1 and wy0 > 0)
                               or (x + w >= wx1 - wx0 - 1 and wx1 < W) or (y + h >= wy1 - wy0 - 1 and wy1 < H)):
        return None, False
    m = cfg.border_margin_px
    X, Y = x + wx0, y + wy0                     # image coordinates
    if X < m or Y < m or X + w > W - m or Y + h > H - m:
        return None, True
    if w * h < cfg.min_area_px:
        return None, True
    # ROI one pixel larger than the blob on each side (the soft edge), clamped to the image.
    x0, y0 = max(0, x - 1), max(0, y - 1)
    x1, y1 = min(wx1 - wx0, x + w + 1), min(wy1 - wy0, y + h + 1)
    blob = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(blob, [best], -1, 255, thickness=cv2.FILLED, offset=(-x0, -y0))
    g_roi = g[y0:y1, x0:x1]
    if _BLOB_KERNEL is not None:
        # weights, moments and the measurement in one compiled call (blob_kernel): the same
        # doubles, the same refusals in the same order
        return _measure_compiled(blob, g_roi, x0 + wx0, y0 + wy0, W, H, intr, down_body, cfg, X, Y, w, h), True
    if _WEIGHTS_KERNEL is not None:
        # the same erosion, median, dilation and weights compiled (weights_kernel): exactly
        g_full, weights = _WEIGHTS_KERNEL(blob, g_roi)
        if g_full <= 0.0:
            return None, True
    else:
        interior = cv2.erode(blob, _KERNEL3)
        inside = g_roi[interior > 0]
        if inside.size == 0:
            inside = g_roi[blob > 0]
        g_full = _median_u8(inside)
        if g_full <= 0.0:
            return None, True
        region = cv2.dilate(blob, _KERNEL3)
        weights = np.minimum(g_roi.astype(np.float32) * (1.0 / g_full), 1.0)
        weights[region == 0] = 0.0
    if intr is not None and (intr.width, intr.height) != (W, H):
        raise ValueError(f"extract_target: image is {W}x{H} but the intrinsics say {intr.width}x{intr.height}")
    # Without a floor normal the focal length cancels out: any value gives the same result.
    fcc = (intr.f, intr.cx, intr.cy) if intr is not None else (W / 2.0, W / 2.0, H / 2.0)
    return _measure(weights, x0 + wx0, y0 + wy0, fcc, down_body, cfg, X, Y, w, h), True


class TargetTracker:
    """``extract_target`` with a search window around the last detection (a camera node's
    tracking mode): the greenness, threshold and contours of a 320x240 frame cost about
    ten times those of the window around a 40-pixel arrow.

    The blob found complete inside the window is the target; it gives exactly the features
    of a full search (the same pixels, the same computation).  No detection in the window,
    or a blob reaching the window's edge, means a full search of that frame, so a target
    that jumps or reappears is found as before.  The one difference from ``extract_target``:
    a second, larger green blob elsewhere in the image would not take over from a tracked
    target until the target is lost (the world has one target).
    """

    def __init__(self, cfg: ExtractorConfig = DEFAULT_EXTRACTOR, *, margin_px: int = 24):
        self.cfg = cfg
        self.margin_px = int(margin_px)
        self.window: tuple[int, int, int, int] | None = None
        self.full_searches = 0
        self.window_searches = 0

    def reset(self) -> None:
        self.window = None

    def extract(self, image_bgr: np.ndarray, *, intr: CameraIntrinsics | None = None,
                down_body=None) -> TargetFeatures | None:
        """The window first, then (on a miss) the whole image."""
        feat = self.search_window(image_bgr, intr=intr, down_body=down_body)
        if feat is None:
            feat = self.full_search(image_bgr, intr=intr, down_body=down_body)
        return feat

    def search_window(self, image_bgr: np.ndarray, *, intr: CameraIntrinsics | None = None,
                      down_body=None) -> TargetFeatures | None:
        """The target found complete inside the window (the window follows it), or None: no
        window, or a miss (then only ``full_search`` can tell; the window is kept for it).
        Reads nothing of the image outside the window."""
        return run_stages(self.search_window_stages(image_bgr, intr=intr, down_body=down_body))

    def search_window_stages(self, image_bgr: np.ndarray, *, intr: CameraIntrinsics | None = None,
                             down_body=None, green=None):
        """``search_window`` as a generator of stages (``_extract_stages``); returns its result.
        The tracker's state moves at the last stage, so searches must not interleave.
        ``green``: the window's (greenness, binary mask) measured as the image was drawn
        (``_extract_stages``), or None."""
        H, W = image_bgr.shape[:2]
        if self.window is None or self.window[2] > W or self.window[3] > H:
            return None
        self.window_searches += 1
        feat, complete = yield from _extract_stages(image_bgr, self.window, self.cfg, intr, down_body, green)
        if feat is None or not complete:
            return None
        self._follow(feat, W, H)
        return feat

    def full_search(self, image_bgr: np.ndarray, *, intr: CameraIntrinsics | None = None,
                    down_body=None) -> TargetFeatures | None:
        """``extract_target`` on the whole image; the window moves to what it found (or goes)."""
        return run_stages(self.full_search_stages(image_bgr, intr=intr, down_body=down_body))

    def full_search_stages(self, image_bgr: np.ndarray, *, intr: CameraIntrinsics | None = None,
                           down_body=None):
        """``full_search`` as a generator of stages; returns its result."""
        self.full_searches += 1
        _check_image(image_bgr, intr, down_body)
        feat = (yield from _extract_stages(image_bgr, None, self.cfg, intr, down_body))[0]
        if feat is None:
            self.window = None
        else:
            H, W = image_bgr.shape[:2]
            self._follow(feat, W, H)
        return feat

    def _follow(self, feat: TargetFeatures, W: int, H: int) -> None:
        m = max(self.margin_px, int(max(feat.bbox_w, feat.bbox_h)))
        x, y = int(feat.bbox_left), int(feat.bbox_top)
        self.window = (max(0, x - m), max(0, y - m), min(W, x + int(feat.bbox_w) + m),
                       min(H, y + int(feat.bbox_h) + m))


def _plane_basis(down_body):
    """(nx, ny, nz, e1, e2): the floor's unit normal in the body frame and an orthonormal basis
    of the floor plane; None when the camera looks at the horizon (no plane to measure on);
    a ValueError for a normal that is not a finite non-zero vector."""
    nx, ny, nz = (0.0, 0.0, 1.0) if down_body is None else down_body
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not norm > 0.0 or not math.isfinite(norm):
        raise ValueError(f"extract_target down_body must be a finite non-zero vector, got {down_body!r}")
    nx, ny, nz = nx / norm, ny / norm, nz / norm
    if nz <= 0.05:
        return None           # the camera looks at the horizon: no floor plane to measure on
    e1 = (1.0 - nx * nx, -nx * ny, -nx * nz)
    l1 = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e1 = (e1[0] / l1, e1[1] / l1, e1[2] / l1)
    e2 = (ny * e1[2] - nz * e1[1], nz * e1[0] - nx * e1[2], nx * e1[1] - ny * e1[0])
    return nx, ny, nz, e1, e2


def _measure_compiled(blob, g_roi, x0: int, y0: int, W: int, H: int, intr, down_body, cfg: ExtractorConfig,
                      bx: int, by: int, bw: int, bh: int) -> TargetFeatures | None:
    """Steps 4-6 with ``blob_kernel``: what the weights kernel, the intrinsics check and
    ``_measure`` give, in their order (the weights' refusal first, then the checks that raise)."""
    fcc = (intr.f, intr.cx, intr.cy) if intr is not None else (W / 2.0, W / 2.0, H / 2.0)
    try:
        basis = _plane_basis(down_body)
        bad = None
    except ValueError as e:
        basis, bad = None, e
    # a basis for the call when there is none (its result is then not used)
    nx, ny, nz, e1, e2 = basis if basis is not None else (0.0, 0.0, 1.0, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    out = _BLOB_OUT
    status = _BLOB_KERNEL(blob, g_roi, x0, y0, float(fcc[0]), float(fcc[1]), float(fcc[2]), nx, ny, nz, *e1, *e2,
                          float(cfg.min_elongation), ARROW_K2, ARROW_K3, ARROW_TIP, ARROW_TAIL, out)
    if status == _BLOB_NO_WEIGHT:
        return None
    if intr is not None and (intr.width, intr.height) != (W, H):
        raise ValueError(f"extract_target: image is {W}x{H} but the intrinsics say {intr.width}x{intr.height}")
    if bad is not None:
        raise bad
    if basis is None or status != 0:
        return None
    u, v, du, dv, area = out.tolist()
    return TargetFeatures(u=u, v=v, length_px=math.hypot(du, dv), heading=math.atan2(du, -dv), bbox_w=float(bw),
                          bbox_h=float(bh), area_px=area, bbox_left=float(bx), bbox_top=float(by))


def _measure(weights: np.ndarray, x0: int, y0: int, fcc, down_body, cfg: ExtractorConfig,
             bx: int, by: int, bw: int, bh: int) -> TargetFeatures | None:
    """Moments in the floor plane, mapped back into the image (see the module docstring)."""
    f, cx, cy = fcc
    basis = _plane_basis(down_body)
    if basis is None:
        return None
    nx, ny, nz, e1, e2 = basis
    if _MOMENTS_KERNEL is not None:
        status, m00, ca, cb, area, a, b, c, m3 = _MOMENTS_KERNEL(
            weights, float(x0), float(y0), float(f), float(cx), float(cy), nx, ny, nz, *e1, *e2)
        if status != 0:
            return None
    else:
        moments = _plane_moments(weights, x0, y0, f, cx, cy, nx, ny, nz, e1, e2)
        if moments is None:
            return None
        m00, ca, cb, area, a, b, c, m3 = moments
    half_diff = 0.5 * (a - c)
    root = math.sqrt(half_diff * half_diff + b * b)
    lam_major = 0.5 * (a + c) + root
    lam_minor = 0.5 * (a + c) - root
    if lam_minor <= 0.0 or lam_major / lam_minor < cfg.min_elongation:
        return None
    theta = 0.5 * math.atan2(2.0 * b, a - c)
    ct, st = math.cos(theta), math.sin(theta)
    if (m3 < 0.0) != (ARROW_K3 < 0.0):
        ct, st = -ct, -st
    length = math.sqrt(lam_major / ARROW_K2)

    def to_pixel(pa_: float, pb_: float) -> tuple[float, float] | None:
        px = pa_ * e1[0] + pb_ * e2[0] + nx
        py = pa_ * e1[1] + pb_ * e2[1] + ny
        pz = pa_ * e1[2] + pb_ * e2[2] + nz
        if pz <= 1e-9:
            return None
        return (cx + f * py / pz, cy - f * px / pz)

    centre = to_pixel(ca, cb)
    tip = to_pixel(ca + ARROW_TIP * length * ct, cb + ARROW_TIP * length * st)
    tail = to_pixel(ca - ARROW_TAIL * length * ct, cb - ARROW_TAIL * length * st)
    if centre is None or tip is None or tail is None:
        return None
    du, dv = tip[0] - tail[0], tip[1] - tail[1]
    # image area: the weights themselves
    return TargetFeatures(u=centre[0], v=centre[1], length_px=math.hypot(du, dv),
                          heading=math.atan2(du, -dv), bbox_w=float(bw), bbox_h=float(bh),
                          area_px=area, bbox_left=float(bx), bbox_top=float(by))


def _plane_moments(weights: np.ndarray, x0: int, y0: int, f: float, cx: float, cy: float,
                   nx: float, ny: float, nz: float, e1, e2):
    """Step 5 in numpy: (m00, ca, cb, area, a, b, c, m3) of the blob on the floor plane
    (e1, e2 its orthonormal basis), or None when a ray misses the plane or nothing weighs.
    a, b, c: the plane covariance with the pixel-square term; m3: the third moment along the
    principal axis. ``moments_kernel`` is the same arithmetic compiled."""
    rows, cols = np.nonzero(weights)
    wts = weights[rows, cols].astype(np.float64)
    # body ray (z = 1) through each pixel centre (continuous convention: index + 0.5)
    rx = -((rows + (y0 + 0.5)) - cy) / f
    ry = ((cols + (x0 + 0.5)) - cx) / f
    s = nx * rx + ny * ry + nz                       # n . r; the plane point is r / (n . r)
    if np.any(s <= 1e-6):
        return None
    inv_s = 1.0 / s
    pa = (e1[0] * rx + e1[1] * ry + e1[2]) * inv_s
    pb = (e2[0] * rx + e2[1] * ry + e2[2]) * inv_s
    # plane area of a pixel: (1/f^2) / (n . r)^3 (central projection onto a plane at unit distance)
    wa = wts * inv_s ** 3
    m00 = float(wa.sum())
    if m00 <= 0.0:
        return None
    ca, cb = float((wa * pa).sum()) / m00, float((wa * pb).sum()) / m00
    da, db = pa - ca, pb - cb
    # variances; + 1/12 px^2 (in plane units at the centroid): each pixel is a square, not a point
    pix2 = (1.0 / f) ** 2 / 12.0 * (float(wa.sum() / wts.sum()) ** (2.0 / 3.0))
    a = float((wa * da * da).sum()) / m00 + pix2
    b = float((wa * da * db).sum()) / m00
    c = float((wa * db * db).sum()) / m00 + pix2
    theta = 0.5 * math.atan2(2.0 * b, a - c)
    along = da * math.cos(theta) + db * math.sin(theta)
    return m00, ca, cb, float(wts.sum()), a, b, c, float((wa * along ** 3).sum())


_MOMENTS_KERNEL = None      # autopilot.vision.moments_kernel.KERNEL once use_compiled_moments() is called
_WEIGHTS_KERNEL = None      # autopilot.vision.weights_kernel.KERNEL, likewise
_BLOB_KERNEL = None         # autopilot.vision.blob_kernel's measure (its entry point), likewise
_BLOB_OUT = np.zeros(5)     # its output: u, v, du, dv, area
_BLOB_NO_WEIGHT = 3         # blob_kernel.NO_WEIGHT (importing it loads numba)


def use_compiled_moments(enable: bool = True) -> bool:
    """Take the floor-plane moments with the compiled kernel (``moments_kernel``; numba), and
    the blob's soft weights with ``weights_kernel``, from now on, in this process; True when
    it is in use. Opt-in: quad-sitl turns it on beside its
    compiled physics; without numba the numpy form stays."""
    global _MOMENTS_KERNEL, _WEIGHTS_KERNEL, _BLOB_KERNEL
    if not enable:
        _MOMENTS_KERNEL = _WEIGHTS_KERNEL = _BLOB_KERNEL = None
        return False
    from . import blob_kernel, moments_kernel, weights_kernel

    if moments_kernel.warm():
        _MOMENTS_KERNEL = moments_kernel.KERNEL
    if weights_kernel.warm():
        _WEIGHTS_KERNEL = weights_kernel.KERNEL
    if _MOMENTS_KERNEL is not None and _WEIGHTS_KERNEL is not None and blob_kernel.enable():
        _BLOB_KERNEL = blob_kernel.KERNELS["measure"]
    return _MOMENTS_KERNEL is not None
