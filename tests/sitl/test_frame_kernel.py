"""quad-sitl's tracking-window frame in two compiled calls (sitl.frame_kernel, FRAME9).

The compiled pose and window pass are held to their Python forms bit for bit, and the frames
they draw to the OpenCV path's (the reference): the same pixels but for the floor texel picked
on a few pixels (OpenCV's coordinate rounding within a float ulp of a half), the same
features; the greenness and mask the pass leaves for the extractor are those of its pixels;
every case the pass does not draw (the horizon in view, a scaled noise, a texture of many
colours, the camera's failures) is the OpenCV frame itself.
"""
import math

import numpy as np
import pytest

from autopilot.vision import extractor
from autopilot.vision.extractor import TargetTracker, greenness, run_stages
from autopilot.vision.pinhole import down_in_body, rotation_matrix
from sitl import camera
from sitl.camera import CameraConfig, CameraRenderer
from sitl.sensors.failure import Failure

frame_kernel = pytest.importorskip("sitl.frame_kernel")


@pytest.fixture(scope="module")
def compiled():
    if not camera.use_compiled_arrow() or not frame_kernel.enable():
        pytest.skip("the compiled window frame needs numba")
    extractor.use_compiled_moments()
    return frame_kernel.KERNELS


def _pair(cfg=None, seed=5):
    cfg = cfg or CameraConfig()
    ref = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(seed))
    new = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(seed))
    assert new.use_frame_kernel()
    return ref, new


def _views(n, seed, tilt=0.2):
    """Random tracked views: (vehicle, q, target, heading)."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        ax = rng.normal(0.0, tilt, 3)
        ang = float(np.linalg.norm(ax))
        q = (math.cos(ang / 2), *(float(c) for c in np.sin(ang / 2) * ax / ang))
        pos = (rng.uniform(-5, 5), rng.uniform(-5, 5), -rng.uniform(0.5, 2.0))
        tgt = (pos[0] + rng.uniform(-0.4, 0.4), pos[1] + rng.uniform(-0.4, 0.4), 0.0)
        yield pos, q, tgt, float(rng.uniform(-3, 3))


def _window_of(ref, view):
    tracker = TargetTracker()
    tracker.full_search(ref.render(*view, _noise_index=0), intr=ref.intr, down_body=down_in_body(view[1]))
    return tracker.window


def test_the_constants_the_renderer_holds_are_the_kernels():
    assert (camera._POSE_OK, camera._P_M, camera._P_WRAP) == (frame_kernel.POSE_OK, frame_kernel.P_M,
                                                              frame_kernel.P_WRAP)


def test_compiled_pose_and_pass_are_their_python_forms(compiled):
    """Bit for bit: the pose's rotation, map and border choice, and every pixel, greenness and
    mask byte of the pass, both border arithmetics, with the arrow and the noise."""
    ref, new = _pair()
    out_py, out_c = np.zeros(frame_kernel.N_POSE), np.zeros(frame_kernel.N_POSE)
    codes, palette = frame_kernel.palette_texture(new.texture)
    intr = new.intr
    n_rows, n_cols = new.texture.shape[:2]
    checked = 0
    for view in _views(40, 11):
        pos, q, tgt, heading = view
        args = (*q, *pos, new._period, intr.f, intr.cx, intr.cy, intr.width, intr.height, new._tex_g, n_rows,
                n_cols, 130, 90)
        arrow = (camera._ARROW_POLYGON, True, *tgt, heading, new.target_length, 4)
        pts_py, pts_c = np.zeros((7, 2), np.int32), np.zeros((7, 2), np.int32)
        box_py, box_c = np.zeros(5, np.int64), np.zeros(5, np.int64)
        status = frame_kernel.pose(*args, out_py, *arrow, pts_py, box_py)
        assert compiled["pose"](*args, out_c, *arrow, pts_c, box_c) == status
        assert np.array_equal(out_py, out_c)
        if status != frame_kernel.POSE_OK:
            continue
        assert np.array_equal(box_py, box_c) and np.array_equal(pts_py, pts_c)
        r = rotation_matrix(q)
        assert out_c[:9].tolist() == [v for row in r for v in row]
        # the outline is the renderer's compiled one (sitl.arrow_kernel.OUTLINE), to the bit
        assert new._outline(pos, r, tgt, heading) == tuple(box_c.tolist())
        assert not box_c[0] or np.array_equal(new._arrow_pts, pts_c)
        if checked < 3:     # the Python pass is slow: three small windows, both arithmetics each
            words = np.zeros((0, 0), np.uint32)
            for wrap in (False, True):
                frames, greens = [], []
                for fn in (frame_kernel.window, compiled["window"]):
                    frame = np.zeros((intr.height, intr.width, 3), np.uint8)
                    g, b = np.zeros((24, 28), np.uint8), np.zeros((24, 28), np.uint8)
                    mask = np.zeros((12 * 4, 10 * 4), np.uint8)
                    mask[5:30, 3:33] = 255       # an arrow box straddling the window's corner
                    words = mask.view(np.uint32)
                    fn(codes, palette, out_c[9:18], wrap, frame, 130, 90, 158, 114, words, 150, 80,
                       40.0, 200.0, 40.0, new._noise_signed[1], True, 40, g, b, np.zeros(320, np.int32),
                       np.zeros(320, np.int32), 0, 0, 0, 0)
                    frames.append(frame)
                    greens.append((g, b))
                assert np.array_equal(frames[0], frames[1])
                assert np.array_equal(greens[0][0], greens[1][0]) and np.array_equal(greens[0][1], greens[1][1])
                assert frames[1][90:114, 130:158].any() and frames[1][80:90, 150:160].any()   # drawn, and beyond
            checked += 1
    assert checked == 3


def test_window_frames_are_the_opencv_ones_but_for_a_few_floor_texels(compiled):
    """Over random tracked views: at most ~1 pixel in 5000 differs (the measured rate is about 1
    in 20000: a coordinate within a float ulp of a half, the neighbouring texel), the
    detections and their features are the same (to 1e-6 px), the greenness and mask left for
    the extractor are those of the frame's pixels, and the search that takes them finds what
    the search of the pixels finds."""
    ref, new = _pair()
    differ = total = frames = 0
    for i, view in enumerate(_views(120, 3)):
        win = _window_of(ref, view)
        if win is None:
            continue
        a = ref.render(*view, roi=win, _noise_index=i % 8).copy()
        b = new.render(*view, roi=win, _noise_index=i % 8, green_threshold=40).copy()
        assert new._dirty is not None and ref._dirty == new._dirty
        x0, y0, x1, y1 = win
        assert np.array_equal(a[:y0], b[:y0]) and np.array_equal(a[y1:], b[y1:])    # outside: the same
        differ += int(np.any(a != b, axis=2).sum())
        total += (x1 - x0) * (y1 - y0)
        g, mask = new.window_green
        assert np.array_equal(g, greenness(b[y0:y1, x0:x1]))
        assert np.array_equal(mask, np.where(g > 40, 255, 0).astype(np.uint8))
        down = down_in_body(view[1])
        found = []
        for image, green in ((a, None), (b, None), (b, new.window_green)):
            tracker = TargetTracker()
            tracker.window = win
            found.append(run_stages(tracker.search_window_stages(image, intr=ref.intr, down_body=down, green=green)))
        assert found[1] == found[2]          # the pass's greenness is the pixels' greenness
        assert (found[0] is None) == (found[1] is None)
        if found[0] is not None:
            frames += 1
            for name in ("u", "v", "length_px", "heading", "area_px"):
                assert getattr(found[1], name) == pytest.approx(getattr(found[0], name), abs=1e-6)
    assert frames > 90 and total > 500000
    assert differ * 5000 < total, (differ, total)


@pytest.mark.parametrize("case", ["horizon", "noise scale", "many colours", "no target", "no noise"])
def test_what_the_pass_does_not_draw_is_the_opencv_frame(compiled, case):
    cfg = CameraConfig(noise_std=0.0) if case == "no noise" else None
    ref, new = _pair(cfg)
    view = ((0.2, -0.1, -1.0), (1.0, 0.0, 0.0, 0.0), (0.25, -0.05, 0.0), 0.3)
    win = (100, 60, 220, 180)
    if case == "horizon":     # 60 degrees of roll: wall above the horizon
        view = ((0.0, 0.0, -1.0), (math.cos(0.52), math.sin(0.52), 0.0, 0.0), (0.0, 0.3, 0.0), 0.5)
    elif case == "noise scale":
        ref.noise_scale = new.noise_scale = 0.5
    elif case == "many colours":
        tex = np.random.default_rng(1).integers(0, 256, ref.texture.shape, dtype=np.uint8)
        ref.texture, new.texture = tex, tex.copy()
    elif case == "no target":
        view = view[:2] + (None, 0.0)
    a = ref.render(*view, roi=win)
    b = new.render(*view, roi=win, green_threshold=40)
    drawn_by_pass = new.window_green is not None
    assert drawn_by_pass == (case in ("no target", "no noise"))
    if drawn_by_pass:
        assert np.count_nonzero(np.any(a != b, axis=2)) <= 3
    else:
        assert np.array_equal(a, b)


def test_window_frames_in_a_reused_buffer_are_fresh_ones(compiled):
    """The pass clears what the previous window frame drew (its window, its arrow beyond it, or a
    frame the OpenCV path drew for the horizon) where it does not draw over it: a frame drawn in
    the reused buffer is the frame a renderer that never drew before gives."""
    views = [  # roll [rad], target north, east, window
        (0.05, 0.0, 0.0, (120, 80, 200, 160)),
        (0.52, 0.0, 0.3, (150, 100, 170, 120)),    # the wall above the horizon: the OpenCV path
        (0.05, 0.1, -0.1, (140, 100, 180, 140)),   # a small window, the arrow beyond it
        (0.0, -0.05, 0.05, (60, 40, 260, 200)),    # a large one over all of that
        (0.1, 0.3, 0.2, (10, 10, 90, 90)),
    ]
    cfg = CameraConfig()
    reused = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(2))
    assert reused.use_frame_kernel()
    for roll, tn, te, win in views:
        q = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
        got = reused.render((0.0, 0.0, -1.0), q, (tn, te, 0.0), 0.5, roi=win, _noise_index=1).copy()
        fresh = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(2))
        assert fresh.use_frame_kernel()
        assert np.array_equal(got, fresh.render((0.0, 0.0, -1.0), q, (tn, te, 0.0), 0.5, roi=win, _noise_index=1))


def test_the_camera_failures_and_the_noise_stream_are_the_opencv_paths(compiled):
    """STOP gives None, FREEZE the last frame again; frames drawn by the pass take one noise draw
    each, as the OpenCV path's do (the streams stay together), and a texture swapped in
    (SIM_FLOOR_TEX) is the one drawn."""
    ref, new = _pair()
    views = list(_views(6, 8))
    for r in (ref, new):
        out = [r.render(*v, roi=(100, 60, 220, 180)).copy() for v in views[:3]]
        r.failure = Failure.FREEZE
        assert np.array_equal(r.render(*views[3], roi=(100, 60, 220, 180)), out[-1])
        r.failure = Failure.STOP
        assert r.render(*views[4], roi=(100, 60, 220, 180)) is None
        r.failure = Failure.NONE
    assert ref._rng.integers(1 << 30) == new._rng.integers(1 << 30)
    flat = np.full_like(ref.texture, 150)
    flat[:, :, 0] = 135
    ref.texture, new.texture = flat, flat.copy()
    a = ref.render(*views[5], roi=(100, 60, 220, 180), _noise_index=2)
    b = new.render(*views[5], roi=(100, 60, 220, 180), _noise_index=2, green_threshold=40)
    assert new.window_green is not None and np.array_equal(a, b)     # one colour: no texel to pick


def test_palette_texture_is_the_texture():
    from sitl.camera import make_floor_texture

    textured = make_floor_texture(CameraConfig(), True)
    untiled = textured.copy()
    untiled[5, 7] = (1, 2, 3)             # the four periods no longer the same
    for tex in (textured, make_floor_texture(CameraConfig(), False), untiled):
        codes, palette = frame_kernel.palette_texture(tex)
        assert codes.dtype == np.uint8 and codes.flags["C_CONTIGUOUS"] and palette.shape == (256, 3)
        assert np.array_equal(palette[codes], tex)
    assert frame_kernel.palette_texture(np.random.default_rng(0).integers(0, 256, (40, 40, 3), dtype=np.uint8)) is None


def test_the_blob_in_one_call_measures_what_the_separate_kernels_do(compiled):
    """autopilot.vision.blob_kernel (weights, moments and _measure's tail in one compiled call)
    gives the features of weights_kernel + moments_kernel + _measure to the bit, and refuses
    what they refuse (no floor plane, a bad floor normal), on random tracked views, level and
    tilted, with and without the floor normal."""
    assert extractor._BLOB_KERNEL is not None
    ref, _ = _pair()
    blob = extractor._BLOB_KERNEL
    compared = 0
    try:
        for i, view in enumerate(_views(150, 21, tilt=0.35)):
            image = ref.render(*view, _noise_index=i % 8)
            for down in (down_in_body(view[1]), None):
                got = []
                for kernel in (blob, None):
                    extractor._BLOB_KERNEL = kernel
                    got.append(TargetTracker().full_search(image, intr=ref.intr, down_body=down))
                assert got[0] == got[1]
                compared += got[0] is not None
        image = ref.render(*next(_views(1, 4)))
        for down in ((0.0, 0.0, 0.0), (math.nan, 0.0, 1.0)):
            for kernel in (blob, None):
                extractor._BLOB_KERNEL = kernel
                with pytest.raises(ValueError, match="down_body"):
                    TargetTracker().full_search(image, intr=ref.intr, down_body=down)
        for kernel in (blob, None):       # the camera at the horizon: no plane to measure on
            extractor._BLOB_KERNEL = kernel
            assert TargetTracker().full_search(image, intr=ref.intr, down_body=(1.0, 0.0, 0.01)) is None
    finally:
        extractor._BLOB_KERNEL = blob
    assert compared > 200


def test_the_noise_pick_is_the_generators_integers():
    """CameraRenderer._noise_pick draws what ``rng.integers(len(noise))`` draws, from the same
    stream (numpy's Lemire on the bit generator's next_uint32), with the normal draws and other
    bounds between: the camera's noise stream is the one it was."""
    cfg = CameraConfig()
    cam = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(3))
    twin = np.random.default_rng(3)
    twin.normal(0.0, cfg.noise_std, size=(8, cfg.height, cfg.width, 3))       # _make_noise's draws
    for i in range(20000):
        if i % 9 == 0:
            assert cam._rng.normal(size=2).tolist() == twin.normal(size=2).tolist()
        cam._noise = [None] * (8 if i % 4 else i % 11 + 1)                     # other pattern counts
        assert cam._noise_pick() == int(twin.integers(len(cam._noise)))
    cam._rng = np.random.default_rng(5)                                          # a new generator
    assert cam._noise_pick() == int(np.random.default_rng(5).integers(len(cam._noise)))
