"""Acceptance tests of the camera renderer together with the onboard extractor.

The reference values are computed here from the mounting and pinhole math of the BRIEF
(image x = body +y, image y = body -x, f = (W/2)/tan(hfov/2), principal point at the image
centre in the continuous pixel convention), with numpy and the paper's eq. 1, not with the
code under test.
"""
import math

import numpy as np
import pytest

from autopilot.vision.extractor import extract_target, greenness
from autopilot.vision.features import ARROW_TAIL, ARROW_TIP
from autopilot.vision.landing_target import landing_target_fields
from autopilot.vision.pinhole import down_in_body, ground_point, pixel_to_body_ray
from sitl.camera import CameraConfig, CameraRenderer
from sitl.sensors.failure import Failure

from tests.helpers import dcm_from_euler as dcm
from tests.helpers import quat_from_euler

W, H, F = 320, 240, 160.0
L = 0.20


def project(point_ned, vehicle_ned, euler):
    x, y, z = dcm(*euler).T @ (np.asarray(point_ned, float) - np.asarray(vehicle_ned, float))
    return np.array([W / 2 + F * y / z, H / 2 - F * x / z])


@pytest.fixture(scope="module")
def renderer():
    cfg = CameraConfig()
    return CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(1))


POSES = [  # roll, pitch, yaw [deg], target north, east [m], target heading [deg]
    (0, 0, 0, 0.0, 0.0, 0),
    (0, 0, 0, 0.21, -0.33, 135),
    (20, 0, 0, 0.0, 0.2, 30),
    (-20, 0, 40, 0.1, -0.3, -100),
    (0, 20, 0, 0.25, 0.0, 200),
    (0, -20, -70, -0.2, 0.1, 75),
    (20, 20, 15, 0.3, 0.25, -45),
    (-20, 20, 100, -0.25, 0.15, 160),
    (20, -20, -30, -0.1, 0.3, 10),
]


@pytest.mark.parametrize("pose", POSES)
def test_target_projection_size_and_heading(renderer, pose):
    roll, pitch, yaw = (math.radians(a) for a in pose[:3])
    tn, te, th = pose[3], pose[4], math.radians(pose[5])
    vehicle = (0.0, 0.0, -1.0)
    q = quat_from_euler(roll, pitch, yaw)
    img = renderer.render(vehicle, q, (tn, te, 0.0), th)
    feat = extract_target(img, intr=renderer.intr, down_body=down_in_body(q))
    assert feat is not None
    uv = project((tn, te, 0.0), vehicle, (roll, pitch, yaw))
    assert math.hypot(feat.u - uv[0], feat.v - uv[1]) < 0.5
    tip = project((tn + L * ARROW_TIP * math.cos(th), te + L * ARROW_TIP * math.sin(th), 0.0), vehicle, (roll, pitch, yaw))
    tail = project((tn - L * ARROW_TAIL * math.cos(th), te - L * ARROW_TAIL * math.sin(th), 0.0), vehicle,
                   (roll, pitch, yaw))
    length = float(np.hypot(*(tip - tail)))
    assert feat.length_px == pytest.approx(length, rel=0.02)
    heading = math.atan2(tip[0] - tail[0], -(tip[1] - tail[1]))
    err = (feat.heading - heading + math.pi) % (2 * math.pi) - math.pi
    assert abs(math.degrees(err)) < 2.0


def test_level_view_without_attitude_is_exact(renderer):
    q = quat_from_euler(0, 0, 0.4)
    img = renderer.render((1.0, -2.0, -1.3), q, (1.2, -1.9, 0.0), 1.0)
    feat = extract_target(img)
    uv = project((1.2, -1.9, 0.0), (1.0, -2.0, -1.3), (0, 0, 0.4))
    assert math.hypot(feat.u - uv[0], feat.v - uv[1]) < 0.5


def test_image_orientation_nose_up_right_is_plus_y(renderer):
    ahead = extract_target(renderer.render((0, 0, -1.0), quat_from_euler(0, 0, 0), (0.3, 0.0, 0.0), 0.0))
    right = extract_target(renderer.render((0, 0, -1.0), quat_from_euler(0, 0, 0), (0.0, 0.3, 0.0), math.pi / 2))
    assert ahead.v < H / 2 - 40 and abs(ahead.u - W / 2) < 1 and abs(ahead.heading) < 0.03
    assert right.u > W / 2 + 40 and abs(right.v - H / 2) < 1 and abs(right.heading - math.pi / 2) < 0.03


@pytest.mark.parametrize("target", [(0.0, 0.97, 0.0), (0.73, 0.0, 0.0), (0.0, 3.0, 0.0), (-5.0, 0.0, 0.0)])
def test_partly_or_wholly_out_of_view_gives_no_detection(renderer, target):
    # at 1 m the view spans +-1.0 m east and +-0.75 m north: these straddle or miss it
    img = renderer.render((0, 0, -1.0), quat_from_euler(0, 0, 0), target, 0.0)
    assert extract_target(img) is None


def test_no_target_and_floor_has_no_green(renderer):
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = quat_from_euler(*rng.uniform(-0.5, 0.5, 2), rng.uniform(-3, 3))
        img = renderer.render((*rng.uniform(-20, 20, 2), -rng.uniform(0.3, 3.0)), q, None)
        assert extract_target(img) is None
        assert int(greenness(img).max()) < 40


def test_pixel_to_ground_recovers_the_target(renderer):
    for roll, pitch, yaw, tn, te in [(0.35, 0.0, 0.5, 0.3, -0.2), (-0.2, 0.3, 2.0, -0.1, 0.35), (0.35, 0.35, -1.0, 0.0, 0.0)]:
        q = quat_from_euler(roll, pitch, yaw)
        vehicle = (2.0, 1.0, -1.0)
        img = renderer.render(vehicle, q, (2.0 + tn, 1.0 + te, 0.0), 0.7)
        feat = extract_target(img, intr=renderer.intr, down_body=down_in_body(q))
        dn, de = ground_point(pixel_to_body_ray(renderer.intr, feat.u, feat.v), q, 1.0)
        assert math.hypot(dn - tn, de - te) < 0.01


def test_landing_target_fields_match_their_definitions(renderer):
    q = quat_from_euler(0, 0, 0)
    tn, te, heading = 0.25, -0.35, math.radians(60)
    img = renderer.render((0, 0, -1.0), q, (tn, te, 0.0), heading)
    feat = extract_target(img)
    lt = landing_target_fields(feat, renderer.intr, L)
    assert lt["angle_x"] == pytest.approx(math.atan((feat.u - W / 2) / F))
    assert lt["angle_y"] == pytest.approx(math.atan((feat.v - H / 2) / F))
    # body position of the target, level at 1 m: (north, east, 1); depth f L / eps
    assert lt["z"] == pytest.approx(1.0, rel=0.02)
    assert lt["x"] == pytest.approx(tn, abs=0.01) and lt["y"] == pytest.approx(te, abs=0.01)
    assert lt["distance"] == pytest.approx(math.sqrt(tn ** 2 + te ** 2 + 1.0), rel=0.02)
    # body line of sight (-tan angle_y, tan angle_x, 1) points at the target
    assert -math.tan(lt["angle_y"]) == pytest.approx(tn, abs=0.005)
    assert math.tan(lt["angle_x"]) == pytest.approx(te, abs=0.005)
    w, x, y, z = lt["q"]
    assert (x, y) == (0.0, 0.0) and 2 * math.atan2(z, w) == pytest.approx(heading, abs=math.radians(2))
    # the box subtends about the arrow's extent
    assert lt["size_x"] == pytest.approx(math.atan((feat.bbox_left + feat.bbox_w - W / 2) / F)
                                         - math.atan((feat.bbox_left - W / 2) / F))
    assert lt["frame"] == 12 and lt["type"] == 3 and lt["position_valid"] == 1


def test_floor_texture_is_seeded(renderer):
    cfg = CameraConfig()
    a = CameraRenderer(cfg.intrinsics(), None, cfg).texture
    b = CameraRenderer(cfg.intrinsics(), None, CameraConfig(seed=8)).texture
    assert np.array_equal(a, renderer.texture) and not np.array_equal(a, b)
    plain = CameraRenderer(cfg.intrinsics(), type("W", (), {"floor_textured": False})(), cfg).texture
    assert plain.reshape(-1, 3).std(axis=0).max() == 0.0


def test_floor_moves_with_the_vehicle(renderer):
    cfg = CameraConfig(noise_std=0.0)
    r = CameraRenderer(cfg.intrinsics(), None, cfg)
    q = quat_from_euler(0, 0, 0)
    a = r.render((0.0, 0.0, -1.0), q).astype(int)
    b = r.render((0.1, 0.0, -1.0), q).astype(int)          # 0.1 m north = 16 px down the image
    assert np.abs(a[40:200] - b[40:200]).mean() > 5
    assert np.abs(a[24:200] - b[40:216]).mean() < 3
    periodic = r.render((cfg.floor_period_m, 0.0, -1.0), q).astype(int)
    assert np.abs(a - periodic).mean() < 1.0


def test_horizon_is_painted_and_nothing_breaks(renderer):
    img = renderer.render((0, 0, -1.0), quat_from_euler(math.radians(70), 0, 0), (0.0, 0.0, 0.0), 0.0)
    assert img.shape == (H, W, 3)
    # rolled right by 70 deg, the left of the image looks up above the horizon: uniform wall
    assert img[:, :20].reshape(-1, 3).std(axis=0).max() < 3.0


def test_camera_failures(renderer):
    cfg = CameraConfig()
    r = CameraRenderer(cfg.intrinsics(), None, cfg)
    q = quat_from_euler(0, 0, 0)
    first = r.render((0, 0, -1.0), q, (0, 0, 0), 0.0)
    r.failure = Failure.FREEZE
    frozen = r.render((0.5, 0, -1.0), q, (0, 0, 0), 1.0)
    assert np.array_equal(first, frozen)
    r.failure = Failure.STOP
    assert r.render((0, 0, -1.0), q, (0, 0, 0), 0.0) is None
    with pytest.raises(ValueError):
        r.failure = Failure.BIAS
    r.failure = Failure.NONE
    assert r.render((0, 0, -1.0), q) is not None
    with pytest.raises(ValueError):
        r.render((float("nan"), 0, -1.0), q)


def test_compiled_moments_give_the_numpy_features(renderer):
    """quad-sitl takes the floor-plane moments with the compiled kernel
    (autopilot.vision.moments_kernel) and the soft weights with weights_kernel; they are the
    numpy form's to round-off, on the accuracy
    poses above and on random tilted views (detections and misses alike)."""
    from autopilot.vision import extractor, moments_kernel

    if moments_kernel.KERNEL is None:
        pytest.skip("numba not available")
    was = extractor._MOMENTS_KERNEL, extractor._WEIGHTS_KERNEL
    rng = np.random.default_rng(11)
    views = [(quat_from_euler(*(math.radians(a) for a in p[:3])), (p[3], p[4], 0.0), math.radians(p[5]))
             for p in POSES]
    for _ in range(60):
        euler = rng.uniform(-0.45, 0.45, 3) * (1.0, 1.0, 7.0)
        views.append((quat_from_euler(*euler), (*rng.uniform(-0.6, 0.6, 2), 0.0), rng.uniform(-math.pi, math.pi)))
    try:
        detections = 0
        for q, target, heading in views:
            img = renderer.render((0.0, 0.0, -float(rng.uniform(0.6, 1.5))), q, target, heading)
            extractor.use_compiled_moments(False)
            ref = extract_target(img, intr=renderer.intr, down_body=down_in_body(q))
            assert extractor.use_compiled_moments(True)
            got = extract_target(img, intr=renderer.intr, down_body=down_in_body(q))
            assert (ref is None) == (got is None)
            if ref is None:
                continue
            detections += 1
            for name in ("u", "v", "length_px", "heading", "area_px", "bbox_w", "bbox_h", "bbox_left", "bbox_top"):
                assert getattr(got, name) == pytest.approx(getattr(ref, name), rel=1e-12, abs=1e-9), name
        assert detections >= 40
    finally:
        extractor._MOMENTS_KERNEL, extractor._WEIGHTS_KERNEL = was


def test_window_frames_in_a_reused_buffer_are_fresh_ones():
    """Window renders draw into one reused buffer: each must be exactly what a renderer that
    never drew before gives (nothing of the previous window, horizon or arrow left over)."""
    cfg = CameraConfig(noise_std=0.0)
    reused = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(1))
    views = [  # roll, pitch [deg], target north, east, window (x0, y0, x1, y1)
        (0, 0, 0.0, 0.0, (120, 80, 200, 160)),
        (60, 0, 0.0, 0.3, (150, 100, 170, 120)),    # the wall above the horizon, beyond the window
        (5, -3, 0.1, -0.1, (140, 100, 180, 140)),   # a small window, the arrow beyond it
        (0, 0, 0.3, 0.4, (10, 10, 60, 50)),
        (10, 5, -0.2, 0.1, (100, 60, 220, 180)),
    ]
    for roll, pitch, tn, te, win in views * 2:
        q = quat_from_euler(math.radians(roll), math.radians(pitch), 0.3)
        got = reused.render((0.0, 0.0, -1.0), q, (tn, te, 0.0), 0.5, roi=win).copy()
        fresh = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(1))
        assert np.array_equal(got, fresh.render((0.0, 0.0, -1.0), q, (tn, te, 0.0), 0.5, roi=win))


def test_compiled_arrow_blend_gives_the_numpy_pixels():
    """quad-sitl draws the arrow with the compiled kernels (sitl.arrow_kernel): bit for bit
    the numpy / OpenCV form's pixels, whole frames and windows, on random tilted views with
    the arrow inside, cut by the frame's border and out of view."""
    from sitl import arrow_kernel, camera

    if arrow_kernel.KERNEL is None:
        pytest.skip("numba not available")
    was = camera._ARROW_KERNEL
    cfg = CameraConfig()
    rng = np.random.default_rng(21)
    views = []
    for _ in range(80):
        euler = rng.uniform(-0.45, 0.45, 3) * (1.0, 1.0, 7.0)
        views.append(((0.0, 0.0, -float(rng.uniform(0.4, 1.8))), quat_from_euler(*euler),
                      (*rng.uniform(-0.9, 0.9, 2), 0.0), float(rng.uniform(-math.pi, math.pi))))
    windows = [None, (100, 60, 220, 180), (0, 0, 90, 70)]

    def frames(compiled: bool):
        assert camera.use_compiled_arrow(compiled) == compiled
        cam = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(4))
        return [cam.render(*view, roi=windows[i % 3]).copy() for i, view in enumerate(views)]

    try:
        ref, got = frames(False), frames(True)
    finally:
        camera._ARROW_KERNEL = was
    greens = 0
    for a, b in zip(ref, got):
        assert np.array_equal(a, b)
        greens += bool((greenness(a) > 100).any())
    assert greens >= 30     # the arrow was drawn in most of them


def test_compiled_arrow_outline_gives_the_python_arrow():
    """The compiled outline (projection, inward offset, fixed point) and blend draw the Python
    form's arrow on any pose: wild attitudes and heights, the arrow behind the lens, out of
    view, cut by the border, filling the frame; the same box, the same pixels."""
    from sitl import arrow_kernel, camera

    if arrow_kernel.KERNEL is None:
        pytest.skip("numba not available")
    was = camera._ARROW_KERNEL
    cfg = CameraConfig(noise_std=0.0)
    cam = CameraRenderer(cfg.intrinsics(), None, cfg)
    rng = np.random.default_rng(9)
    drawn = clipped = 0
    try:
        for _ in range(1500):
            q = quat_from_euler(*(rng.uniform(-1.6, 1.6, 3) * (1.0, 1.0, 2.0)))
            vpos = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), -float(rng.uniform(0.2, 3.0)))
            target, heading = (*rng.uniform(-2, 2, 2), 0.0), float(rng.uniform(-4, 4))
            under = rng.integers(0, 256, (H, W, 3)).astype(np.uint8)
            out = []
            for compiled in (False, True):
                camera.use_compiled_arrow(compiled)
                frame = under.copy()
                out.append((cam._draw_arrow(frame, vpos, q, target, heading), frame))
            assert out[0][0] == out[1][0]
            assert np.array_equal(out[0][1], out[1][1])
            box = out[0][0]
            if box is not None:
                drawn += 1
                clipped += box[0] == 0 or box[1] == 0 or box[2] == W or box[3] == H
    finally:
        camera._ARROW_KERNEL = was
    assert drawn >= 200 and clipped >= 20


def test_word_wise_arrow_blend_is_the_byte_wise_one():
    """arrow_kernel.KERNEL4 (the 4x mask read as uint32 words, the one _draw_arrow uses) blends
    the pixels KERNEL does: filled polygons, random 0 / 255 masks (every count of set samples in
    a block), empty and full ones, into random frames at an offset."""
    from sitl import arrow_kernel

    if arrow_kernel.KERNEL4 is None:
        pytest.skip("numba not available")
    import cv2

    rng = np.random.default_rng(23)
    for trial in range(300):
        h, w = (int(v) for v in rng.integers(1, 40, 2))
        mask = np.zeros((h * 4, w * 4), np.uint8)
        pts = (rng.uniform(0, 1, (int(rng.integers(3, 8)), 2)) * (w * 4 * 256, h * 4 * 256)).astype(np.int32)
        cv2.fillPoly(mask, [pts], 255, lineType=cv2.LINE_8, shift=8)
        if trial % 5 == 0:
            mask[:] = np.where(rng.random(mask.shape) < rng.random(), 255, 0)
        elif trial % 11 == 0:
            mask[:] = 255 * (trial % 2)
        frame = rng.integers(0, 256, (h + 3, w + 2, 3)).astype(np.uint8)
        ref, got = frame.copy(), frame.copy()
        target = tuple(float(v) for v in rng.uniform(0, 255, 3))
        arrow_kernel.KERNEL(ref, mask, 1, 2, 4, *target)
        arrow_kernel.KERNEL4(got, mask.view(np.uint32), 1, 2, *target)
        assert np.array_equal(got, ref)


def test_compiled_arrow_coverage_rounds_as_opencv_area_resize():
    """The kernel's block average is cv2.resize INTER_AREA's for uint8 at the 4x supersampling,
    on every count of covered subpixels and on arbitrary mask values."""
    from sitl import arrow_kernel

    if arrow_kernel.KERNEL is None:
        pytest.skip("numba not available")
    import cv2

    rng = np.random.default_rng(5)
    for mask in (np.where(rng.random((68, 68)) < rng.random((68, 1)), 255, 0).astype(np.uint8),
                 rng.integers(0, 256, (68, 68)).astype(np.uint8)):
        cover = cv2.resize(mask, (17, 17), interpolation=cv2.INTER_AREA)
        # a black frame and a white target: the blended value is the coverage itself
        frame = np.zeros((17, 17, 3), np.uint8)
        arrow_kernel.KERNEL(frame, mask, 0, 0, 4, 255.0, 255.0, 255.0)
        for k in range(3):
            assert np.array_equal(frame[:, :, k], cover)
