"""Onboard vision: pinhole model, extractor on images drawn here, LANDING_TARGET fields."""
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from autopilot.vision import (CameraIntrinsics, TargetFeatures, extract_target, ground_point,
                              ground_to_image_homography, landing_target_fields, line_of_sight, pixel_to_body_ray)
from autopilot.vision.features import ARROW_AREA, ARROW_K2, ARROW_K3, ARROW_POLYGON, ARROW_TAIL
from autopilot.vision.pinhole import body_to_pixel, down_in_body, ned_to_body

from tests.helpers import dcm_from_euler as dcm
from tests.helpers import quat_from_euler

INTR = CameraIntrinsics(320, 240, math.pi / 2)


# ----------------------------------------------------------------------------- pinhole

def test_intrinsics():
    assert INTR.f == pytest.approx(160.0) and (INTR.cx, INTR.cy) == (160.0, 120.0)
    assert math.degrees(INTR.vfov) == pytest.approx(2 * math.degrees(math.atan(120 / 160)))
    for bad in [(0, 240, 1.0), (320, 240, 0.0), (320, 240, float("nan")), (320.5, 240, 1.0)]:
        with pytest.raises(ValueError):
            CameraIntrinsics(*bad)


def test_mounting_and_round_trip():
    assert body_to_pixel(INTR, 0.0, 0.0, 1.0) == (160.0, 120.0)
    u, v = body_to_pixel(INTR, 0.5, 0.0, 1.0)       # ahead of the nose: toward the image top
    assert u == 160.0 and v == pytest.approx(120.0 - 80.0)
    u, v = body_to_pixel(INTR, 0.0, 0.5, 1.0)       # body +y: image right
    assert u == pytest.approx(240.0) and v == 120.0
    assert body_to_pixel(INTR, 0.0, 0.0, -1.0) is None
    for u, v in [(0.0, 0.0), (12.3, 200.7), (319.9, 1.5)]:
        ray = pixel_to_body_ray(INTR, u, v)
        assert ray[2] == 1.0 and body_to_pixel(INTR, *ray) == pytest.approx((u, v))


@pytest.mark.parametrize("euler", [(0, 0, 0), (0.35, 0, 0.3), (0, -0.35, 2.0), (0.35, 0.35, -1.2)])
def test_ground_point_exact(euler):
    R = dcm(*euler)
    q = quat_from_euler(*euler)
    h = 1.3
    for target_ne in [(0.0, 0.0), (0.4, -0.3), (-0.2, 0.5)]:
        rel = np.array([target_ne[0], target_ne[1], h])
        ray = R.T @ rel
        ray = ray / ray[2]
        dn, de = ground_point(tuple(ray), q, h)
        assert (dn, de) == pytest.approx(target_ne, abs=1e-12)
    assert ground_point((0.0, 0.0, 1.0), quat_from_euler(math.pi / 2 + 0.1, 0, 0), 1.0) is None


def test_homography_agrees_with_projection():
    q = quat_from_euler(0.2, -0.25, 0.8)
    pos = (1.5, -0.7, -1.1)
    Hm = np.array(ground_to_image_homography(INTR, q, pos))
    for n, e in [(1.6, -0.6), (1.2, -1.0), (1.5, -0.7)]:
        u, v, w = Hm @ (n, e, 1.0)
        ref = body_to_pixel(INTR, *ned_to_body(q, (n - pos[0], e - pos[1], -pos[2])))
        assert (u / w, v / w) == pytest.approx(ref, abs=1e-9)


# ----------------------------------------------------------------------------- extractor

def draw_arrow(u, v, length_px, heading, size=(240, 320), colour=(40, 200, 40), floor=(135, 150, 150), ss=16):
    """An arrow drawn here, independently of sitl.camera: supersampled fillPoly + area resize.
    Centroid (u, v) continuous px, heading 0 = image up, +pi/2 = right."""
    h, w = size
    big = np.zeros((h * ss, w * ss), np.uint8)
    ch, sh = math.cos(heading), math.sin(heading)
    pts = []
    for x, y in ARROW_POLYGON:      # x along the arrow, y to its right
        du = length_px * (x * sh + y * ch)
        dv = -length_px * (x * ch - y * sh)
        pts.append(((u + du) * ss - 0.5, (v + dv) * ss - 0.5))
    cv2.fillPoly(big, [np.round(np.array(pts) * 16).astype(np.int32)], 255, shift=4)
    alpha = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)[:, :, None] / 255.0
    img = np.array(floor, np.float32) * (1 - alpha) + np.array(colour, np.float32) * alpha
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("heading_deg", range(-180, 180, 30))
def test_extractor_heading_length_and_centroid(heading_deg):
    h = math.radians(heading_deg)
    img = draw_arrow(150.3, 110.7, 36.0, h)
    f = extract_target(img)
    assert f is not None
    assert (f.u, f.v) == pytest.approx((150.3, 110.7), abs=0.1)
    assert f.length_px == pytest.approx(36.0, rel=0.02)
    assert abs((f.heading - h + math.pi) % (2 * math.pi) - math.pi) < math.radians(1.0)
    assert f.area_px == pytest.approx(ARROW_AREA * 36.0 ** 2, rel=0.03)


def test_extractor_rejects_border_small_round_and_empty():
    assert extract_target(draw_arrow(12.0, 120.0, 40.0, math.pi / 2)) is None   # tail runs off the left edge
    assert extract_target(draw_arrow(160.0, 120.0, 3.0, 0.3)) is None          # a few pixels
    assert extract_target(np.full((240, 320, 3), (135, 150, 150), np.uint8)) is None
    disc = np.full((240, 320, 3), (135, 150, 150), np.uint8)
    cv2.circle(disc, (160, 120), 15, (40, 200, 40), -1)
    assert extract_target(disc) is None                                        # no axis, no heading
    with pytest.raises(ValueError):
        extract_target(np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError):
        extract_target(draw_arrow(160, 120, 30, 0), down_body=(0, 0, 1))       # needs the intrinsics


def test_extractor_picks_the_largest_green_blob():
    img = draw_arrow(100.0, 100.0, 40.0, 1.0)
    cv2.rectangle(img, (250, 200), (252, 202), (40, 200, 40), -1)            # a green speck elsewhere
    f = extract_target(img)
    assert (f.u, f.v) == pytest.approx((100.0, 100.0), abs=0.2)


def test_arrow_shape_constants():
    # centroid at the origin, tail at -ARROW_TAIL, tip at 1 - ARROW_TAIL, unit length
    xs = [p[0] for p in ARROW_POLYGON]
    assert min(xs) == pytest.approx(-ARROW_TAIL) and max(xs) - min(xs) == pytest.approx(1.0)
    # the constants by brute-force sampling of the polygon
    grid = np.linspace(-0.6, 0.6, 1201)
    X, Y = np.meshgrid(grid, grid)
    inside = cv2.pointPolygonTest
    poly = np.array(ARROW_POLYGON, np.float32).reshape(-1, 1, 2)
    mask = np.array([[inside(poly, (float(x), float(y)), False) >= 0 for x in grid[::6]] for y in grid[::6]])
    Xs, Ys = X[::6, ::6][mask], Y[::6, ::6][mask]
    assert Xs.mean() == pytest.approx(0.0, abs=0.01)
    assert ((Xs - Xs.mean()) ** 2).mean() == pytest.approx(ARROW_K2, rel=0.03)
    assert ARROW_K3 < 0 and ((Xs - Xs.mean()) ** 3).mean() == pytest.approx(ARROW_K3, rel=0.1)


def test_down_in_body():
    assert down_in_body((1.0, 0, 0, 0)) == (0.0, 0.0, 1.0)
    d = down_in_body(quat_from_euler(0.3, 0.0, 1.0))
    assert d == pytest.approx((0.0, math.sin(0.3), math.cos(0.3)))


# ----------------------------------------------------------------------------- LANDING_TARGET

def test_landing_target_fields_definitions():
    feat = TargetFeatures(u=200.0, v=80.0, length_px=32.0, heading=math.pi / 2, bbox_w=34.0, bbox_h=10.0,
                          area_px=190.0, bbox_left=183.0, bbox_top=75.0)
    lt = landing_target_fields(feat, INTR, 0.20)
    assert lt["angle_x"] == pytest.approx(math.atan(40.0 / 160.0))
    assert lt["angle_y"] == pytest.approx(math.atan(-40.0 / 160.0))
    assert lt["size_x"] == pytest.approx(math.atan(57.0 / 160) - math.atan(23.0 / 160))
    assert lt["size_y"] == pytest.approx(math.atan(-35.0 / 160) - math.atan(-45.0 / 160))
    z = 160.0 * 0.20 / 32.0                              # eq. 14: Z = f L / eps = 1 m
    assert lt["z"] == pytest.approx(z)
    assert (lt["x"], lt["y"]) == pytest.approx((0.25 * z, 0.25 * z))
    assert lt["distance"] == pytest.approx(math.sqrt(0.25 ** 2 * 2 + 1.0))
    assert lt["q"] == pytest.approx([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    from pymavlink.dialects.v20 import common as mav
    assert lt["frame"] == mav.MAV_FRAME_BODY_FRD
    assert lt["type"] == mav.LANDING_TARGET_TYPE_VISION_OTHER and lt["position_valid"] == 1
    # every key is a LANDING_TARGET field, so it can go straight to landing_target_send
    assert set(lt) <= set(mav.MAVLink_landing_target_message.fieldnames)
    assert line_of_sight(lt["angle_x"], lt["angle_y"]) == pytest.approx((lt["x"] / z, lt["y"] / z, 1.0))
    with pytest.raises(ValueError):
        landing_target_fields(TargetFeatures(1, 1, 0.0, 0, 1, 1, 1), INTR, 0.2)


def test_vision_imports_nothing_of_sitl():
    code = "import sys, autopilot.vision; print(any(m == 'sitl' or m.startswith('sitl.') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_estimator_and_camera_meet_the_floor_alike():
    """The EKF's target initialisation and the camera's ground point are one ray geometry
    (autopilot.geometry): the same floor offset for the same ray, attitude and height; the
    estimator alone refuses a ray grazing the horizon (a target a kilometre away)."""
    from autopilot.estimation import ekf_model
    q = quat_from_euler(0.15, -0.2, 0.7)
    r = dcm(0.15, -0.2, 0.7)
    for ray in [(0.0, 0.0, 1.0), (0.3, -0.4, 1.0), (-0.7, 0.2, 1.0)]:
        expected = r @ np.array(ray)
        expected = expected[:2] * (1.2 / expected[2])
        assert ground_point(ray, q, 1.2) == pytest.approx(tuple(expected), abs=1e-12)
        assert ekf_model.ground_intersection(tuple(map(tuple, r)), ray, 1.2) == pytest.approx(tuple(expected), abs=1e-12)
    level = dcm(0.0, 0.0, 0.0)
    grazing = (1.0, 0.0, 5e-4)
    assert ground_point(grazing, (1.0, 0.0, 0.0, 0.0), 1.0) == pytest.approx((2000.0, 0.0))
    assert ekf_model.ground_intersection(tuple(map(tuple, level)), grazing, 1.0) is None


def test_blob_median_is_numpys_to_the_bit():
    """The extractor's median of the blob's interior greenness (a sort and the middle one or
    two, cheaper than np.median) is np.median's value exactly: odd and even sizes, spread
    and narrow value ranges, ties."""
    from autopilot.vision.extractor import _median_u8

    rng = np.random.default_rng(8)
    for size in list(range(1, 80)) + [255, 256, 1001]:
        for lo, hi in ((0, 256), (150, 170), (254, 256)):
            values = rng.integers(lo, hi, size).astype(np.uint8)
            assert _median_u8(values) == float(np.median(values))
    assert math.isnan(_median_u8(np.zeros(0, np.uint8)))


def test_compiled_blob_weights_are_the_opencv_ones():
    """The compiled erosion, median, dilation and weights (autopilot.vision.weights_kernel)
    give the OpenCV / numpy form's g_full and weights exactly: random blobs (holes, thin
    parts with no interior, touching the array's edges), strided and contiguous greenness."""
    from autopilot.vision import weights_kernel
    from autopilot.vision.extractor import _KERNEL3, _median_u8

    if weights_kernel.KERNEL is None:
        pytest.skip("numba not available")
    rng = np.random.default_rng(12)
    for trial in range(400):
        h, w = (int(v) for v in rng.integers(1, 30, 2))
        blob = np.where(rng.random((h, w)) < rng.uniform(0.05, 1.0), 255, 0).astype(np.uint8)
        if trial % 3 == 0:
            blob = cv2.dilate(blob, _KERNEL3)             # solid parts, with an interior
        big = rng.integers(0, 256, (h + 2, w + 4)).astype(np.uint8)
        if trial % 5 == 0:
            big[:] = rng.integers(0, 3)                   # a median of 0, 1 or 2
        g = big[1:h + 1, 2:w + 2] if trial % 2 else np.ascontiguousarray(big[1:h + 1, 2:w + 2])
        interior = cv2.erode(blob, _KERNEL3)
        inside = g[interior > 0]
        if inside.size == 0:
            inside = g[blob > 0]
        g_full = _median_u8(inside)
        got_full, got = weights_kernel.KERNEL(blob, g)
        if math.isnan(g_full):
            assert math.isnan(got_full)
            continue
        assert got_full == g_full
        if g_full <= 0.0:
            continue
        ref = np.minimum(g.astype(np.float32) * (1.0 / g_full), 1.0)
        ref[cv2.dilate(blob, _KERNEL3) == 0] = 0.0
        assert got.dtype == np.float32 and np.array_equal(got, ref)
