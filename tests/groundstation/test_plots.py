"""Plots and the camera footprint."""
import math
import os

import pytest

from groundstation import plots
from groundstation.runner import load_run, redraw

from .synthetic import quat_from_euler, write_run


def test_level_footprint_at_1m_is_2_by_1p5_m_with_the_image_top_forward():
    cam = plots.CameraModel()
    fp = plots.camera_footprint(cam, (0.0, 0.0, -1.0), quat_from_euler(0, 0, 0))
    (n0, e0), (n1, e1), (n2, e2), (n3, e3) = fp  # image corners TL, TR, BR, BL
    assert (n0, e0) == pytest.approx((0.75, -1.0))
    assert (n1, e1) == pytest.approx((0.75, 1.0))
    assert (n2, e2) == pytest.approx((-0.75, 1.0))
    assert (n3, e3) == pytest.approx((-0.75, -1.0))


def test_footprint_follows_yaw_and_pitch():
    cam = plots.CameraModel()
    fp = plots.camera_footprint(cam, (0.0, 0.0, -1.0), quat_from_euler(0, 0, math.pi / 2))
    # nose to the east: the image top (0.75 m forward) is now east
    assert fp[0] == pytest.approx((1.0, 0.75))
    # nose up 20 degrees (positive pitch): body z tilts forward, the footprint moves north
    # by about tan(20 deg) = 0.36 m at its centre line (and stretches: further for the far edge)
    fp = plots.camera_footprint(cam, (0.0, 0.0, -1.0), quat_from_euler(0, math.radians(20), 0))
    centre_n = sum(p[0] for p in fp) / 4
    assert centre_n > 0.36
    # a corner ray above the horizon: no footprint
    assert plots.camera_footprint(cam, (0, 0, -1.0), quat_from_euler(0, math.radians(60), 0)) is None
    assert plots.camera_footprint(cam, (0, 0, 0.0), quat_from_euler(0, 0, 0)) is None


def test_plots_are_written_from_the_tlogs(tmp_path):
    write_run(str(tmp_path))
    files = plots.make_plots(str(tmp_path), load_run(str(tmp_path)), {"altitude_m": 1.0, "trajectory": "circle"})
    names = sorted(os.path.basename(f) for f in files)
    assert names == ["top_view.png", "tracking_error.png", "wind_response.png"]
    for f in files:
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
        assert os.path.getsize(f) > 10_000


def test_video_from_saved_frames(tmp_path):
    import cv2
    import numpy as np

    info = write_run(str(tmp_path), t_end=2.0)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(info["frames"]):
        img = np.full((240, 320, 3), 128, np.uint8)
        cv2.circle(img, (160, 120), 10 + i % 20, (0, 255, 0), -1)
        cv2.imwrite(str(frames / f"frame_{i:06d}.png"), img)
    res = redraw(str(tmp_path), video=True)
    video = tmp_path / "video.mp4"
    assert str(video) in res.data["files"]
    cap = cv2.VideoCapture(str(video))
    count = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        assert frame.shape[1] == 720
        count += 1
    assert count == info["frames"]
