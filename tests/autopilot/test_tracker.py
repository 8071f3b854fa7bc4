"""The extractor's tracking window (``TargetTracker``) against the full search.

Frames come from the SITL's renderer along a moving, tilting flight over a moving target;
the reference is ``extract_target`` on the same frame (the stateless full search). The
window must give the very same features whenever it finds the target, and fall back to a
full search when the target jumps, leaves the view or comes back.
"""
import math

import numpy as np
import pytest

from autopilot.vision.extractor import TargetTracker, extract_target
from autopilot.vision.pinhole import down_in_body
from sitl.camera import CameraConfig, CameraRenderer

from tests.helpers import quat_from_euler


@pytest.fixture(scope="module")
def renderer():
    cfg = CameraConfig()
    return CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(5))


def _frames(renderer, n, jump_at=()):
    """A 30 Hz flight: the vehicle circles at 1 m with 15 degrees of wobble, the target
    moves on a line; at the frames in ``jump_at`` the target is elsewhere (or away)."""
    for k in range(n):
        t = k / 30.0
        q = quat_from_euler(math.radians(15) * math.sin(2.1 * t), math.radians(12) * math.cos(1.7 * t), 0.4 * t)
        vehicle = (0.3 * math.cos(t), 0.3 * math.sin(t), -1.0 - 0.1 * math.sin(0.5 * t))
        target = (0.2 * math.sin(0.8 * t), 0.5 * t - 0.3 * t * t, 0.0)
        if k in jump_at:
            target = jump_at[k]
        yield renderer.render(vehicle, q, target, 0.9 * t), q


def test_window_gives_the_full_search_features(renderer):
    tracker = TargetTracker()
    found = 0
    for img, q in _frames(renderer, 60):
        down = down_in_body(q)
        ref = extract_target(img, intr=renderer.intr, down_body=down)
        got = tracker.extract(img, intr=renderer.intr, down_body=down)
        assert got == ref
        found += ref is not None
    assert found >= 50                          # the flight keeps the target in view
    assert tracker.window_searches >= 45        # ... and the window did the work
    assert tracker.full_searches <= 15


def test_jumps_and_losses_fall_back_to_a_full_search(renderer):
    # frame 20: the target jumps to the other side of the view; 30-33: out of view; 34: back
    away = (5.0, 5.0, 0.0)
    jumps = {20: (0.3, -0.55, 0.0), 30: away, 31: away, 32: away, 33: away}
    tracker = TargetTracker()
    for k, (img, q) in enumerate(_frames(renderer, 40, jumps)):
        down = down_in_body(q)
        ref = extract_target(img, intr=renderer.intr, down_body=down)
        got = tracker.extract(img, intr=renderer.intr, down_body=down)
        assert got == ref, f"frame {k}"
        if k in (20, 34):
            assert got is not None, f"frame {k}: the target is in view and must be found"
        if k in (30, 31, 32, 33):
            assert got is None and tracker.window is None


def test_window_render_gives_the_full_frames_features(renderer):
    """The SITL renders only the tracking window (CameraRenderer.render(roi=...)): the window
    search on that partial frame finds what the full search finds on the whole frame."""
    import copy

    tracker = TargetTracker()
    compared = 0
    for k in range(40):
        t = k / 30.0
        q = quat_from_euler(math.radians(15) * math.sin(2.1 * t), math.radians(12) * math.cos(1.7 * t), 0.4 * t)
        vehicle = (0.3 * math.cos(t), 0.3 * math.sin(t), -1.0 - 0.1 * math.sin(0.5 * t))
        target = (0.2 * math.sin(0.8 * t), 0.5 * t - 0.3 * t * t, 0.0)
        down = down_in_body(q)
        state = copy.deepcopy(renderer._rng.bit_generator.state)   # the same noise draw for both
        full = renderer.render(vehicle, q, target, 0.9 * t)
        ref = extract_target(full, intr=renderer.intr, down_body=down)
        if tracker.window is not None and ref is not None:
            renderer._rng.bit_generator.state = state
            roi = tracker.window
            part = renderer.render(vehicle, q, target, 0.9 * t, roi=roi)
            got = tracker.search_window(part, intr=renderer.intr, down_body=down)
            assert got is not None, f"frame {k}: the window holds the target"
            assert abs(got.u - ref.u) < 1e-3 and abs(got.v - ref.v) < 1e-3
            assert abs(got.length_px - ref.length_px) < 1e-3 and abs(got.heading - ref.heading) < 1e-4
            assert part[: roi[1]].max(initial=0) == 0 and part[roi[3]:].max(initial=0) == 0   # not drawn
            compared += 1
        else:
            tracker.full_search(full, intr=renderer.intr, down_body=down)
    assert compared >= 30
