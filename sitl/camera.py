"""The downward camera: renders what a pinhole camera under the body sees.

Mounting and pixel convention are those of `autopilot.vision.pinhole` (optical axis body
+z, image x = body +y, image y = body -x; pixel centres at i + 0.5).  A frame is

1. the floor: a fixed, seeded, periodic tile texture laid in world (north, east)
   coordinates, warped into the image through the exact ground-to-image homography of
   the current full attitude and position (`cv2.warpPerspective`, nearest texel,
   BORDER_WRAP so the texture repeats forever when the view leaves the 2 x 2 periods);
2. above the horizon (only at tilts beyond half the field of view), a plain wall colour;
3. the target: a green arrow of known length, its area centroid at the target position
   and pointing along the target heading; its outline is projected vertex by vertex
   through the pinhole model with the full attitude and filled 4x supersampled, then
   area-averaged, so edge pixels carry their true coverage (sub-pixel accurate moments);
4. white noise per pixel and channel (pre-drawn, seeded).

Colours: the floor is a warm grey with G == R > B (no green at all); the arrow is
(B, G, R) = (40, 200, 40).  So "G - max(R, B)" is 0 on the floor and 160 on the arrow,
which the extractor thresholds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from autopilot.vision.extractor import run_stages
from autopilot.vision.features import ARROW_POLYGON
from autopilot.vision.pinhole import CameraIntrinsics, ground_to_image_homography, rotation_matrix
from sitl.sensors.failure import Failure, FailureMixin, FailureInjector, check_finite, check_quaternion, validate_ranges

TARGET_BGR = (40.0, 200.0, 40.0)
WALL_BGR = (95, 105, 105)
DEFAULT_TARGET_LENGTH = 0.20
_SUPERSAMPLE = 4
_TARGET_BGR32 = np.array(TARGET_BGR, np.float32)


def _f(default, lo, hi, doc):
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """`[camera]` section of a vehicle file."""

    width: int = _f(320, 16, 4096, "image width [px]")
    height: int = _f(240, 16, 4096, "image height [px]")
    hfov_deg: float = _f(90.0, 10.0, 170.0, "horizontal field of view [deg]")
    rate_hz: float = _f(30.0, 1.0, 240.0, "frame rate [Hz]")
    noise_std: float = _f(2.0, 0.0, 50.0, "pixel white noise per channel [grey levels of 255]")
    floor_tile_m: float = _f(0.30, 0.02, 5.0, "side of a floor tile [m]")
    floor_period_m: float = _f(3.0, 0.5, 50.0, "the floor texture repeats every this many metres")
    texture_px_per_m: float = _f(200.0, 20.0, 1000.0, "floor texture resolution [texels/m]")
    seed: int = _f(7, 0, 2**31 - 1, "seed of the floor texture")
    latency_ms: float = _f(0.0, 0.0, 200.0, "capture to detection: a frame's LANDING_TARGET (stamped with the "
                                            "capture time) is published this much later [ms]; SIM_CAM_LAT_MS")

    def __post_init__(self):
        validate_ranges(self)

    def intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics(int(self.width), int(self.height), math.radians(self.hfov_deg))


def make_floor_texture(cfg: CameraConfig, textured: bool = True) -> np.ndarray:
    """The periodic floor texture (rows = north, columns = east), seeded by cfg.seed: two
    periods by two, so that a view around a vehicle placed in the middle stays inside it
    (OpenCV's wrapped-border path is about 1.5x slower than the in-range one).

    Tiles of random grey level with darker grout lines and a fine speckle; every texel has
    G == R and B 15 levels lower (a beige-grey with no green).  A texture-less floor is
    one uniform grey.
    """
    n = int(round(cfg.floor_period_m * cfg.texture_px_per_m))
    if not textured:
        grey = np.full((n, n), 150.0, np.float32)
    else:
        rng = np.random.default_rng(cfg.seed)
        tiles = max(1, int(round(cfg.floor_period_m / cfg.floor_tile_m)))
        levels = rng.uniform(110.0, 190.0, size=(tiles, tiles)).astype(np.float32)
        idx = (np.arange(n) * tiles) // n
        grey = levels[idx[:, None], idx[None, :]]
        grout = max(1, int(round(0.01 * cfg.texture_px_per_m)))
        edge = (np.arange(n) * tiles) % n < grout * tiles
        grey = np.where(edge[:, None] | edge[None, :], 80.0, grey).astype(np.float32)
        grey += rng.normal(0.0, 10.0, size=(n, n)).astype(np.float32)
    g = np.clip(grey, 15.0, 240.0)
    one = np.dstack([g - 15.0, g, g]).round().astype(np.uint8)
    return np.ascontiguousarray(np.tile(one, (2, 2, 1)))


def _translate(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def _clip_halfplane(poly, a: float, b: float, c: float):
    """Sutherland-Hodgman: the part of a convex polygon where a u + b v + c <= 0."""
    out = []
    for i in range(len(poly)):
        p0, p1 = poly[i], poly[(i + 1) % len(poly)]
        s0 = a * p0[0] + b * p0[1] + c
        s1 = a * p1[0] + b * p1[1] + c
        if s0 <= 0.0:
            out.append(p0)
        if (s0 <= 0.0) != (s1 <= 0.0):
            t = s0 / (s0 - s1)
            out.append((p0[0] + t * (p1[0] - p0[0]), p0[1] + t * (p1[1] - p0[1])))
    return out


def _offset_polygon(poly, delta: float):
    """Move every edge of a simple polygon inward by delta (mitred corners; delta small
    against the edges)."""
    n = len(poly)
    area2 = sum(poly[i][0] * poly[(i + 1) % n][1] - poly[(i + 1) % n][0] * poly[i][1] for i in range(n))
    sign = 1.0 if area2 > 0.0 else -1.0
    normals = []
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        ln = math.hypot(x1 - x0, y1 - y0) or 1.0
        # inward normal of edge i: left of the direction for a positive (counter-clockwise) area
        normals.append((-sign * (y1 - y0) / ln, sign * (x1 - x0) / ln))
    out = []
    for i in range(n):
        na, nb = normals[i - 1], normals[i]
        k = 1.0 + na[0] * nb[0] + na[1] * nb[1]
        if k < 1e-6:
            k = 1e-6
        out.append((poly[i][0] + delta * (na[0] + nb[0]) / k, poly[i][1] + delta * (na[1] + nb[1]) / k))
    return out


class CameraRenderer(FailureMixin):
    """Renders BGR frames.  `failure` = STOP (render returns None) or FREEZE (the last frame
    again); BIAS means nothing for a camera and is refused.

    `world` supplies `target_length` [m] (default 0.20) and `floor_textured` (default True)
    when it has them (the world file's dataclass); `cfg` the `[camera]` section.
    """

    def __init__(self, intr: CameraIntrinsics, world=None, cfg: CameraConfig | None = None,
                 rng: np.random.Generator | None = None):
        self.intr = intr
        self.cfg = cfg if cfg is not None else CameraConfig(width=intr.width, height=intr.height,
                                                            hfov_deg=math.degrees(intr.hfov))
        self.target_length = float(getattr(world, "target_length", DEFAULT_TARGET_LENGTH))
        check_finite("CameraRenderer target_length", self.target_length)
        if not 0.01 <= self.target_length <= 10.0:
            raise ValueError(f"CameraRenderer target_length must be in [0.01, 10] m, got {self.target_length!r}")
        self.floor_textured = bool(getattr(world, "floor_textured", True))
        self.texture = make_floor_texture(self.cfg, self.floor_textured)
        self._ppm = int(round(self.cfg.floor_period_m * self.cfg.texture_px_per_m)) / self.cfg.floor_period_m
        self._period = self.cfg.floor_period_m
        # texture continuous (col=east, row=north) -> world (n, e, 1), then OpenCV index shifts
        a = np.array([[0.0, 1.0 / self._ppm, 0.0], [1.0 / self._ppm, 0.0, 0.0], [0.0, 0.0, 1.0]])
        self._tex_idx_to_ground = a @ _translate(0.5, 0.5)
        self._img_cont_to_idx = _translate(-0.5, -0.5)
        self.noise_scale = 1.0
        self._rng = rng if rng is not None else np.random.default_rng(self.cfg.seed + 1)
        self._pick: tuple | None = None       # (rng, its next_uint32, its state): _noise_pick
        self._noise = self._make_noise(8)
        self._inject = FailureInjector(lambda img, b: img, None)
        self._buffer: np.ndarray | None = None     # the window frames' buffer (_window_frame)
        self._dirty: tuple[int, int, int, int] | None = None   # what the last window frame drew there
        self._arrow_pts = np.empty((len(ARROW_POLYGON), 2), np.int32)   # the compiled outline's output
        # skip_frame(): the pose and noise pick of frames not drawn (nothing could be detected in
        # them), so that a FREEZE that begins right after one repeats that frame as drawn
        self._skipped: tuple | None = None
        self._hg = np.zeros((3, 3))                    # render's homography, filled in place
        self._shift = _translate(0.0, 0.0)            # render's window shift, filled in place
        self._green_bound_cache: tuple | None = None   # (texture, noise scale, bound)
        # the window frame in two compiled calls (sitl.frame_kernel; use_frame_kernel()), and
        # what its pass measured: (greenness, binary mask) of the last window frame drawn so
        self._frame_kernel = None
        self._pose_out: np.ndarray | None = None
        self._palette: tuple | None = None    # (texture, frame_kernel.palette_texture(texture))
        self._tex_g = np.ascontiguousarray(self._tex_idx_to_ground.ravel())
        self.window_green: tuple[np.ndarray, np.ndarray] | None = None

    def _noise_pick(self) -> int:
        """A frame's noise pattern: ``int(self._rng.integers(len(self._noise)))``, the same draw from
        the same stream: numpy's bounded integer (Lemire's multiply and reject on its bit
        generator's next_uint32; tests/sitl/test_frame_kernel.py holds the two together), with
        the 32-bit draw taken through the bit generator's ctypes interface. ``integers`` costs
        ~15 us a frame on the flight's cold caches (its argument and dtype handling), this a few."""
        rng = self._rng
        pick = self._pick
        if pick is None or pick[0] is not rng:
            bits = rng.bit_generator.ctypes
            pick = self._pick = (rng, bits.next_uint32, bits.state)
        n = len(self._noise)
        if n == 1:
            return 0          # integers(1) draws nothing
        _, next_uint32, state = pick
        m = next_uint32(state) * n
        low = m & 0xFFFFFFFF
        if low < n:
            threshold = (0xFFFFFFFF - (n - 1)) % n
            while low < threshold:
                m = next_uint32(state) * n
                low = m & 0xFFFFFFFF
        return m >> 32

    def _make_noise(self, count: int):
        std = self.cfg.noise_std
        if std <= 0.0:
            return []
        shape = (self.intr.height, self.intr.width, 3)
        pairs = []
        for _ in range(count):
            n = self._rng.normal(0.0, std, size=shape)
            pairs.append((np.clip(n, 0, 255).round().astype(np.uint8), np.clip(-n, 0, 255).round().astype(np.uint8)))
        return pairs

    def use_frame_kernel(self, enable: bool = True) -> bool:
        """Draw window frames (``render_stages`` with a ``roi``) with the compiled pose and window
        pass (``sitl.frame_kernel``; numba) from now on; True when in use. It needs the compiled
        arrow outline (``use_compiled_arrow``). Per renderer, opt-in: quad-sitl's Simulation turns
        it on; a renderer made elsewhere draws with OpenCV, the reference."""
        self._frame_kernel = None
        if enable and _ARROW_KERNEL is not None:
            from sitl import frame_kernel    # here: importing it loads numba

            # each noise pattern as one signed int8 array, pos - neg (at every sample one of the
            # two is 0), so the pass reads one pattern, not two: half the memory, which on the
            # flight's cold caches is most of the noise's cost. A noise too large for int8
            # (a std of tens of levels) keeps the OpenCV path.
            signed = [np.subtract(pos, neg, dtype=np.int16) for pos, neg in self._noise]
            if all(int(np.abs(n).max(initial=0)) <= 127 for n in signed) and frame_kernel.enable():
                self._noise_signed = [n.astype(np.int8) for n in signed]
                # numba's entry points of the one signature the warm-up compiled: a call then skips
                # the dispatcher's typing of its 19 and 23 arguments (~10-20 us a frame cold)
                from mavio.jit import entry_point

                kernels = frame_kernel.KERNELS
                self._frame_kernel = {"pose": entry_point(kernels["pose"]), "window": entry_point(kernels["window"])}
                self._pose_out = np.zeros(frame_kernel.N_POSE)
                self._palette = (self.texture, frame_kernel.palette_texture(self.texture))
                self._cols = np.zeros(self.intr.width, np.int32)    # the pass's scratch
                self._rows = np.zeros(self.intr.width, np.int32)
                self._box = np.zeros(5, np.int64)                   # the pose's arrow box
        return self._frame_kernel is not None

    @property
    def failure(self) -> Failure:
        return self._inject.failure

    @failure.setter
    def failure(self, value) -> None:
        self._inject.failure = value
        if self._inject.failure is Failure.BIAS:
            self._inject.failure = Failure.NONE
            raise ValueError("the camera supports failure modes NONE, STOP and FREEZE, not BIAS")

    def arrow_outline_ned(self, target_pos_ned, target_heading: float) -> list[tuple[float, float, float]]:
        """World (NED) vertices of the arrow: area centroid at the target, pointing along
        target_heading (rad from north toward east)."""
        tn, te, td = target_pos_ned
        ch, sh = math.cos(target_heading), math.sin(target_heading)
        L = self.target_length
        return [(tn + L * (x * ch - y * sh), te + L * (x * sh + y * ch), td) for x, y in ARROW_POLYGON]

    def render(self, vehicle_pos_ned, vehicle_q, target_pos_ned=None, target_heading: float = 0.0, *,
               roi: tuple[int, int, int, int] | None = None, _noise_index: int | None = None,
               green_threshold: int | None = None) -> np.ndarray | None:
        """One frame (H, W, 3) uint8 BGR; None while the camera is stopped: ``render_stages``
        run through at once."""
        return run_stages(self.render_stages(vehicle_pos_ned, vehicle_q, target_pos_ned, target_heading,
                                             roi=roi, _noise_index=_noise_index, green_threshold=green_threshold))

    def render_stages(self, vehicle_pos_ned, vehicle_q, target_pos_ned=None, target_heading: float = 0.0, *,
                      roi: tuple[int, int, int, int] | None = None, _noise_index: int | None = None,
                      green_threshold: int | None = None):
        """``render`` in stages: a generator that yields (nothing) between the frame's parts (the
        homography, the warp, the horizon and the arrow, the noise; each a few tens of
        microseconds) and returns the frame (``StopIteration.value``; ``run_stages``). quad-sitl
        runs one stage at a time while it waits for the autopilot's echo (docs/sitl.md "The
        camera's latency"); the stages touch the renderer's state (its noise stream, its window
        buffer) in the order ``render`` does, so a frame rendered in stages is the same frame,
        provided nothing else renders in between.

        One frame (H, W, 3) uint8 BGR; None while the camera is stopped.

        ``roi`` = (x0, y0, x1, y1): render only that rectangle of the frame (floor, horizon,
        arrow, noise), the rest black. The pixels are the full frame's, except that the
        warp's rounding of the translated homography can pick the neighbouring floor texel on
        a few pixels (about 1 in 20000); the floor has no green, so the extractor's features
        are the same (398 of 399 random views identical, the other within 3e-4 px). The SITL
        renders the extractor's tracking window this way (docs/performance.md): the pixels
        nobody reads cost nothing.

        With ``use_frame_kernel()`` a window frame is two compiled calls (the pose; one pass
        that warps, blends the arrow, adds the noise and measures the greenness: docs/sitl.md);
        its floor texels follow OpenCV's arithmetic but for about 1 pixel in 20000, the rest
        is the same. ``green_threshold`` given, the pass leaves in ``window_green`` the window's
        greenness and its binary mask at that threshold (what the extractor would compute from
        these pixels: ``TargetTracker.search_window_stages(green=)``); None otherwise.
        """
        self.window_green = None
        pn, pe, pd = vehicle_pos_ned
        check_finite("CameraRenderer.render vehicle_pos_ned", pn, pe, pd)
        q = check_quaternion(vehicle_q)
        if self._inject.failure is Failure.STOP:
            return None
        if self._inject.failure is Failure.FREEZE:
            if self._skipped is not None:
                # the last frame was skipped (skip_frame): draw it now, as it would have been
                *pose, index = self._skipped
                self._skipped = None
                self._inject.failure = Failure.NONE
                try:
                    self.render(*pose, _noise_index=index)
                finally:
                    self._inject.failure = Failure.FREEZE
            last = self._inject.apply(None)
            return None if last is None else last.copy()
        self._skipped = None
        if roi is not None and self._frame_kernel is not None:
            frame = yield from self._window_stages(pn, pe, pd, q, target_pos_ned, target_heading, roi, _noise_index,
                                                   green_threshold)
            if frame is not None:
                return self._inject.apply(frame)
            # the horizon in view (or a degenerate map): the OpenCV path below draws the frame
        intr = self.intr
        W, H = intr.width, intr.height
        # Floor: the texture repeats, so the vehicle can be moved by whole periods, into the
        # middle of the 2 x 2-period texture (BORDER_WRAP still covers larger views).
        per = self._period
        pn_w, pe_w = pn - per * math.floor(pn / per), pe - per * math.floor(pe / per)
        pn_w += per if pn_w < 0.5 * per else 0.0
        pe_w += per if pe_w < 0.5 * per else 0.0
        # the 3x3 arrays filled in place: a fresh np.array from nested tuples costs ~10 us a frame
        # in the flight (cold); the same values, so the same products
        hg = self._hg
        r = rotation_matrix(q)      # once a frame: the homography, the horizon and the arrow use it
        (hg[0, 0], hg[0, 1], hg[0, 2]), (hg[1, 0], hg[1, 1], hg[1, 2]), (hg[2, 0], hg[2, 1], hg[2, 2]) = \
            ground_to_image_homography(intr, q, (pn_w, pe_w, pd), 0.0, rotation=r)
        h_idx = self._img_cont_to_idx @ hg @ self._tex_idx_to_ground
        # nearest texel: the floor is 1-2 texels per pixel at flight height and carries no
        # green, so bilinear filtering bought looks only, at twice the cost of the whole frame
        border = self._border_mode(h_idx)
        yield
        if roi is None:
            frame = cv2.warpPerspective(self.texture, h_idx, (W, H), flags=cv2.INTER_NEAREST, borderMode=border)
        else:
            x0, y0, x1, y1 = roi
            frame = self._window_frame(H, W)
            shift = self._shift                  # _translate(-x0, -y0), reused
            shift[0, 2] = -x0
            shift[1, 2] = -y0
            # straight into the buffer's window (OpenCV writes through the strided view): no
            # window-sized temporary and no copy of it
            cv2.warpPerspective(self.texture, shift @ h_idx, (x1 - x0, y1 - y0), dst=frame[y0:y1, x0:x1],
                                flags=cv2.INTER_NEAREST, borderMode=border)
            dirty = roi
        yield
        if self._paint_above_horizon(frame, q, pd, r) and roi is not None:
            dirty = (0, 0, W, H)
        if target_pos_ned is not None:
            check_finite("CameraRenderer.render target_pos_ned", *target_pos_ned)
            check_finite("CameraRenderer.render target_heading", target_heading)
            box = self._draw_arrow(frame, (pn, pe, pd), q, target_pos_ned, target_heading, r)
            if box is not None and roi is not None:
                dirty = (min(dirty[0], box[0]), min(dirty[1], box[1]), max(dirty[2], box[2]), max(dirty[3], box[3]))
        if roi is not None:
            self._dirty = dirty
        yield
        if self._noise and self.noise_scale > 0.0:
            index = self._noise_pick() if _noise_index is None else _noise_index
            pos, neg = self._noise[index]
            if roi is not None:
                x0, y0, x1, y1 = roi
                pos, neg = pos[y0:y1, x0:x1], neg[y0:y1, x0:x1]
            if self.noise_scale != 1.0:
                pos = cv2.convertScaleAbs(pos, alpha=self.noise_scale)
                neg = cv2.convertScaleAbs(neg, alpha=self.noise_scale)
            if roi is None:
                cv2.add(frame, pos, dst=frame)
                cv2.subtract(frame, neg, dst=frame)
            else:
                view = frame[y0:y1, x0:x1]
                view[...] = cv2.subtract(cv2.add(view, pos), neg)
        return self._inject.apply(frame)

    def _window_stages(self, pn, pe, pd, q, target_pos_ned, target_heading, roi, noise_index, green_threshold):
        """``render_stages``' window frame with ``sitl.frame_kernel``: the pose and the arrow's
        mask, then the pass; the frame, or None (nothing drawn, nothing drawn from the noise
        stream) when the pose kernel leaves the frame to the OpenCV path."""
        noisy = bool(self._noise) and self.noise_scale > 0.0
        if noisy and self.noise_scale != 1.0:
            return None     # a scaled noise (SIM_NOISE_SCALE): the OpenCV path
        palette = self._palette
        if palette is None or palette[0] is not self.texture:
            from sitl import frame_kernel

            # the texture as palette indices (once per texture: SIM_FLOOR_TEX swaps it)
            palette = self._palette = (self.texture, frame_kernel.palette_texture(self.texture))
        if palette[1] is None:
            return None     # a texture of more than 256 colours: the OpenCV path
        codes, colours = palette[1]
        kernels = self._frame_kernel
        intr = self.intr
        W, H = intr.width, intr.height
        x0, y0, x1, y1 = roi
        out = self._pose_out
        n_rows, n_cols = self.texture.shape[:2]
        box = self._box
        if target_pos_ned is not None:
            check_finite("CameraRenderer.render target_pos_ned", *target_pos_ned)
            check_finite("CameraRenderer.render target_heading", target_heading)
            tn, te, td = target_pos_ned
            target = True
        else:
            tn = te = td = 0.0
            target = False
        status = kernels["pose"](q[0], q[1], q[2], q[3], float(pn), float(pe), float(pd), self._period, intr.f,
                                 intr.cx, intr.cy, W, H, self._tex_g, n_rows, n_cols, x0, y0, out, _ARROW_POLYGON,
                                 target, float(tn), float(te), float(td), float(target_heading), self.target_length,
                                 _SUPERSAMPLE, self._arrow_pts, box)
        if status != _POSE_OK:
            return None
        words, ax0, ay0 = _NO_WORDS, 0, 0
        dirty = roi
        if box[0]:
            _, ax0, ay0, ax1, ay1 = box.tolist()
            mask = np.zeros(((ay1 - ay0) * _SUPERSAMPLE, (ax1 - ax0) * _SUPERSAMPLE), np.uint8)
            cv2.fillPoly(mask, [self._arrow_pts], 255, lineType=cv2.LINE_8, shift=8)
            words = mask.view(np.uint32)
            dirty = (min(x0, ax0), min(y0, ay0), max(x1, ax1), max(y1, ay1))
        yield
        # the frame buffer; what the last window frame drew there the pass clears (_window_frame)
        buf = self._buffer
        if buf is None or buf.shape[0] != H or buf.shape[1] != W:
            buf = self._buffer = np.zeros((H, W, 3), np.uint8)
            self._dirty = None
        clear = self._dirty if self._dirty is not None else (0, 0, 0, 0)
        self._dirty = None
        noise = _NO_NOISE
        if noisy:
            index = self._noise_pick() if noise_index is None else noise_index
            noise = self._noise_signed[index]
        green = np.empty((y1 - y0, x1 - x0), np.uint8)
        binary = np.empty((y1 - y0, x1 - x0), np.uint8)
        kernels["window"](codes, colours, out[_P_M:_P_M + 9], bool(out[_P_WRAP]),
                          buf, x0, y0, x1, y1, words, ax0, ay0, *TARGET_BGR, noise, noisy,
                          255 if green_threshold is None else int(green_threshold), green, binary,
                          self._cols, self._rows, *clear)
        self._dirty = dirty
        if green_threshold is not None:
            self.window_green = (green, binary)
        return buf

    def warm_up(self) -> None:
        """Run once each OpenCV and numpy path a frame takes (the warp in both border modes, the
        fills, the saturating noise arithmetic) on scratch arrays: their first call in a
        process costs milliseconds (lazy initialisation), which would otherwise fall on the
        first frame drawn, on the lockstep's critical path (Simulation.warm). No state of
        the renderer is touched: no noise draw, no buffer, no failure state."""
        W, H = self.intr.width, self.intr.height
        h = _translate(1.0, 1.0)
        for border in (cv2.BORDER_REPLICATE, cv2.BORDER_WRAP):
            frame = cv2.warpPerspective(self.texture, h, (W, H), flags=cv2.INTER_NEAREST, borderMode=border)
        pts = np.array([[16, 16], [160, 16], [160, 160]], np.int32)
        cv2.fillPoly(frame, [pts], WALL_BGR, lineType=cv2.LINE_8, shift=4)
        mask = np.zeros((32, 32), np.uint8)
        cv2.fillPoly(mask, [pts // 8], 255, lineType=cv2.LINE_8, shift=8)
        view = frame[8:40, 8:40]
        if self._noise:
            pos, neg = self._noise[0]
            view[...] = cv2.subtract(cv2.add(view, pos[8:40, 8:40]), neg[8:40, 8:40])
            cv2.add(frame, pos, dst=frame)
            cv2.subtract(frame, neg, dst=frame)
            cv2.convertScaleAbs(pos[:8, :8], alpha=0.5)

    def shows_no_target(self, vehicle_pos_ned, vehicle_q, target_pos_ned, target_heading: float,
                        min_greenness: int) -> bool:
        """True if the frame of this pose, drawn, could hold no pixel whose greenness
        (G - max(R, B), the extractor's) exceeds ``min_greenness``: the arrow's outline falls
        wholly outside the image (or behind the lens), and the floor, the wall and the black
        of a window frame have G == R (make_floor_texture, WALL_BGR), so a pixel's greenness
        is at most the noise's G-plus part plus its R-minus part, bounded over the noise
        patterns at the current noise scale. The extractor then finds no blob in it, window
        or whole frame. Only with the compiled outline (it is the test) and no camera failure;
        False whenever in doubt. The inputs are checked as ``render`` checks them."""
        pn, pe, pd = vehicle_pos_ned
        check_finite("CameraRenderer.render vehicle_pos_ned", pn, pe, pd)
        q = check_quaternion(vehicle_q)
        if self._inject.failure is not Failure.NONE or _ARROW_KERNEL is None or target_pos_ned is None:
            return False
        check_finite("CameraRenderer.render target_pos_ned", *target_pos_ned)
        check_finite("CameraRenderer.render target_heading", target_heading)
        if self._green_bound() > min_greenness:
            return False
        return not self._outline((pn, pe, pd), rotation_matrix(q), target_pos_ned, target_heading)[0]

    def _outline(self, vpos, r, target_pos_ned, target_heading: float):
        """The compiled arrow outline (sitl.arrow_kernel) of this pose into ``self._arrow_pts``:
        (drawn, x0, y0, x1, y1) of its supersampled bounding box."""
        intr = self.intr
        tn, te, td = target_pos_ned
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
        return _ARROW_KERNEL[0](
            _ARROW_POLYGON, float(tn), float(te), float(td), math.cos(target_heading), math.sin(target_heading),
            self.target_length, float(vpos[0]), float(vpos[1]), float(vpos[2]), r00, r01, r02, r10, r11, r12,
            r20, r21, r22, intr.f, intr.cx, intr.cy, intr.width, intr.height, _SUPERSAMPLE, self._arrow_pts)

    def skip_frame(self, vehicle_pos_ned, vehicle_q, target_pos_ned, target_heading: float) -> None:
        """Account for a ``render`` of a pose that ``shows_no_target`` without drawing it: the
        same noise draw (the camera's stream stays the one of the drawn frames) and, for a FREEZE
        that follows, the frame it would have left."""
        index = self._noise_pick() if self._noise and self.noise_scale > 0.0 else None
        self._skipped = (vehicle_pos_ned, vehicle_q, target_pos_ned, target_heading, index)

    def _green_bound(self) -> int:
        """An upper bound of the greenness noise can give a pixel whose G equals its R: the
        largest G-plus part plus the largest R-minus part of the noise patterns at the current
        scale (plus one level for convertScaleAbs's rounding); 255 if G == R does not hold."""
        scale = self.noise_scale
        key = self._green_bound_cache
        if key is not None and key[0] is self.texture and key[1] == scale:
            return key[2]
        tex = self.texture
        floor_ok = bool(np.array_equal(tex[:, :, 1], tex[:, :, 2])) and WALL_BGR[1] == WALL_BGR[2]
        if not floor_ok:
            bound = 255
        elif not self._noise or scale <= 0.0:
            bound = 0
        else:
            g_plus = max(int(pos[:, :, 1].max()) for pos, _ in self._noise)
            r_minus = max(int(neg[:, :, 2].max()) for _, neg in self._noise)
            if scale == 1.0:
                bound = g_plus + r_minus
            else:
                bound = min(255, int(math.ceil(g_plus * scale)) + 1) + min(255, int(math.ceil(r_minus * scale)) + 1)
        self._green_bound_cache = (tex, scale, bound)
        return bound

    def _window_frame(self, H: int, W: int) -> np.ndarray:
        """The frame a window is drawn into: one buffer, reused, black but for the window
        (what the previous window frame drew is cleared). A fresh 230 kB black frame per
        frame cost a memset of it, and with it much of the cache the lockstep loop runs in."""
        buf = self._buffer
        if buf is None or buf.shape[0] != H or buf.shape[1] != W:
            buf = self._buffer = np.zeros((H, W, 3), np.uint8)
        elif self._dirty is not None:
            x0, y0, x1, y1 = self._dirty
            buf[y0:y1, x0:x1] = 0
        self._dirty = None
        return buf

    def _border_mode(self, h_idx: np.ndarray) -> int:
        """BORDER_WRAP only when the view needs it: OpenCV's wrapped path costs about twice
        the plain one.  When every image corner sees the floor inside the texture (two texels
        of margin for the bilinear neighbours), no sample falls outside it, and
        BORDER_REPLICATE gives the very same pixels (the footprint of the image rectangle is
        the convex hull of its corners' footprints)."""
        W, H = self.intr.width, self.intr.height
        n_rows, n_cols = self.texture.shape[:2]
        # the inverse by its adjugate, in floats (numpy's inv of a 3x3 costs more than the
        # rest of this test); a corner within round-off of the margin may go either way:
        # two texels inside, both borders give the same pixels
        (a, b, c), (d, e, f), (g, h, i) = h_idx.tolist()
        co_a, co_b, co_c = e * i - f * h, f * g - d * i, d * h - e * g
        det = a * co_a + b * co_b + c * co_c
        if det == 0.0 or not math.isfinite(det):
            return cv2.BORDER_WRAP
        k = 1.0 / det
        inv = ((co_a * k, (c * h - b * i) * k, (b * f - c * e) * k),
               (co_b * k, (a * i - c * g) * k, (c * d - a * f) * k),
               (co_c * k, (b * g - a * h) * k, (a * e - b * d) * k))
        for u, v in ((-0.5, -0.5), (W - 0.5, -0.5), (W - 0.5, H - 0.5), (-0.5, H - 0.5)):
            w = inv[2][0] * u + inv[2][1] * v + inv[2][2]
            if not w > 1e-9:
                return cv2.BORDER_WRAP   # a corner above the horizon: the footprint is unbounded
            x = (inv[0][0] * u + inv[0][1] * v + inv[0][2]) / w
            y = (inv[1][0] * u + inv[1][1] * v + inv[1][2]) / w
            if not (2.0 <= x <= n_cols - 3.0 and 2.0 <= y <= n_rows - 3.0):
                return cv2.BORDER_WRAP
        return cv2.BORDER_REPLICATE

    def _paint_above_horizon(self, frame: np.ndarray, q, pd: float, r=None) -> bool:
        """Where a pixel's ray does not go down to the floor, the warp means nothing: wall.
        True if something was painted."""
        intr = self.intr
        r2 = (rotation_matrix(q) if r is None else r)[2]
        f, cx, cy = intr.f, intr.cx, intr.cy
        # NED-down component of the ray through (u, v): r2 . (-(v-cy)/f, (u-cx)/f, 1) = a u + b v + c
        a, b = r2[1] / f, -r2[0] / f
        c = r2[2] - a * cx - b * cy
        margin = 1e-3   # rays this close to horizontal hit the floor beyond any sensible range
        corners = [(0.0, 0.0), (float(intr.width), 0.0), (float(intr.width), float(intr.height)), (0.0, float(intr.height))]
        if min(a * u + b * v + c for u, v in corners) > margin:
            return False
        region = _clip_halfplane(corners, a, b, c - margin)
        if len(region) >= 3:
            pts = np.array([[(u - 0.5) * 16.0, (v - 0.5) * 16.0] for u, v in region], np.int32)
            cv2.fillPoly(frame, [pts], WALL_BGR, lineType=cv2.LINE_8, shift=4)
            return True
        return False

    def _draw_arrow(self, frame: np.ndarray, vpos, q, target_pos_ned, target_heading: float, r=None):
        """The arrow blended into ``frame``; returns the (x0, y0, x1, y1) it drew in, or None.
        ``r``: rotation_matrix(q), when the caller has it."""
        intr = self.intr
        if r is None:
            r = rotation_matrix(q)
        pn, pe, pd = vpos
        f, cx, cy = intr.f, intr.cx, intr.cy
        if _ARROW_KERNEL is not None:
            return self._draw_arrow_compiled(frame, vpos, r, target_pos_ned, target_heading)
        pix = []
        for n, e, d in self.arrow_outline_ned(target_pos_ned, target_heading):
            dn, de, dd = n - pn, e - pe, d - pd
            xb = r[0][0] * dn + r[1][0] * de + r[2][0] * dd
            yb = r[0][1] * dn + r[1][1] * de + r[2][1] * dd
            zb = r[0][2] * dn + r[1][2] * de + r[2][2] * dd
            if zb < 0.02:      # behind or grazing the lens: nothing sensible to draw
                return None
            pix.append((cx + f * yb / zb, cy - f * xb / zb))
        us = [p[0] for p in pix]
        vs = [p[1] for p in pix]
        x0, x1 = max(0, int(math.floor(min(us)))), min(intr.width, int(math.ceil(max(us))))
        y0, y1 = max(0, int(math.floor(min(vs)))), min(intr.height, int(math.ceil(max(vs))))
        if x1 <= x0 or y1 <= y0:
            return None
        ss = _SUPERSAMPLE
        # OpenCV fills every pixel whose centre lies within half a pixel of the outline (the
        # outline grown by half a pixel): shrink it by half a supersampled pixel first.
        pix = _offset_polygon(pix, 0.5 / ss)
        mask = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.uint8)
        # supersampled index coordinates: (u - x0) * ss - 0.5, in 8-bit fixed point
        pts = np.array([[((u - x0) * ss - 0.5) * 256.0, ((v - y0) * ss - 0.5) * 256.0] for u, v in pix])
        cv2.fillPoly(mask, [pts.round().astype(np.int32)], 255, lineType=cv2.LINE_8, shift=8)
        cover = cv2.resize(mask, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA).astype(np.float32) * (1.0 / 255.0)
        roi = frame[y0:y1, x0:x1].astype(np.float32)
        # roi + alpha (target - roi), rounded: the same float32 operations as written out,
        # done in place (no temporaries); the assignment truncates as astype(uint8) does
        blend = np.subtract(_TARGET_BGR32, roi)
        blend *= cover[:, :, None]
        roi += blend
        roi += 0.5
        np.clip(roi, 0, 255, out=roi)
        frame[y0:y1, x0:x1] = roi
        return x0, y0, x1, y1

    def _draw_arrow_compiled(self, frame: np.ndarray, vpos, r, target_pos_ned, target_heading: float):
        """``_draw_arrow`` with its outline and its coverage and blend compiled
        (``sitl.arrow_kernel``): the same float64 outline, the same OpenCV fill, the same
        float32 blend, so the same pixels; ~25 us less Python and numpy a frame."""
        ss = _SUPERSAMPLE
        pts = self._arrow_pts
        drawn, x0, y0, x1, y1 = self._outline(vpos, r, target_pos_ned, target_heading)
        if not drawn:
            return None
        mask = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.uint8)
        cv2.fillPoly(mask, [pts], 255, lineType=cv2.LINE_8, shift=8)
        if ss == 4:
            # a block's row of four samples is one uint32 word: four reads a block, not sixteen
            _ARROW_KERNEL[2](frame, mask.view(np.uint32), x0, y0, *TARGET_BGR)
        else:
            _ARROW_KERNEL[1](frame, mask, x0, y0, ss, *TARGET_BGR)
        return x0, y0, x1, y1


_ARROW_POLYGON = np.array(ARROW_POLYGON, np.float64)
_NO_WORDS = np.zeros((0, 0), np.uint32)      # the window pass's "no arrow"
_NO_NOISE = np.zeros((1, 1, 3), np.int8)     # and its "no noise"
_POSE_OK, _P_M, _P_WRAP = 0, 9, 18            # sitl.frame_kernel's POSE_OK, P_M, P_WRAP (it loads numba)
_ARROW_KERNEL = None    # (arrow_kernel.OUTLINE, arrow_kernel.KERNEL, arrow_kernel.KERNEL4) once use_compiled_arrow() is called


def use_compiled_arrow(enable: bool = True) -> bool:
    """Blend the arrow with the compiled kernel (``sitl.arrow_kernel``; numba) from now on, in
    this process; True when it is in use. Opt-in, as the extractor's compiled moments are:
    quad-sitl turns it on beside its compiled physics; without numba the numpy form stays."""
    global _ARROW_KERNEL
    if not enable:
        _ARROW_KERNEL = None
        return False
    from sitl import arrow_kernel

    if arrow_kernel.warm():
        _ARROW_KERNEL = (arrow_kernel.OUTLINE, arrow_kernel.KERNEL, arrow_kernel.KERNEL4)
    return _ARROW_KERNEL is not None
