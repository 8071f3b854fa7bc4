"""The frames quad-sitl does not draw (``CameraRenderer.shows_no_target`` / ``skip_frame``):
a pose it skips must be one in which the drawn frame holds nothing the extractor could
detect, and a simulation that skips must give the very features, LANDING_TARGET fields,
noise stream and frozen frames of one that draws every frame."""
import math

import numpy as np
import pytest

from autopilot.vision.extractor import DEFAULT_EXTRACTOR, TargetTracker, extract_target, greenness
from autopilot.vision.pinhole import down_in_body
from sitl import camera as camera_module
from sitl.camera import CameraConfig, CameraRenderer
from sitl.sensors.failure import Failure
from sitl.simulation import Simulation
from sitl.vehicle import load_vehicle
from sitl.world import load_world

from tests.helpers import quat_from_euler

THRESHOLD = DEFAULT_EXTRACTOR.min_greenness


@pytest.fixture(scope="module", autouse=True)
def compiled_arrow():
    was = camera_module._ARROW_KERNEL is not None
    if not camera_module.use_compiled_arrow():
        pytest.skip("the skip test needs the compiled arrow outline (numba)")
    yield
    camera_module.use_compiled_arrow(was)


def _random_pose(rng):
    """Poses around the target: in view, at the border, out of view, on the ground, tilted."""
    height = rng.choice([0.0, 0.01, rng.uniform(0.05, 0.4), rng.uniform(0.4, 2.5)])
    vehicle = (rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), -height)
    q = quat_from_euler(math.radians(rng.uniform(-35, 35)), math.radians(rng.uniform(-35, 35)),
                        rng.uniform(-math.pi, math.pi))
    target = (rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0)
    return vehicle, q, target, rng.uniform(-math.pi, math.pi)


@pytest.mark.parametrize("noise_scale", [1.0, 0.5])
def test_a_skipped_pose_holds_no_detectable_pixel(noise_scale):
    cfg = CameraConfig()
    cam = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(3))
    cam.noise_scale = noise_scale
    rng = np.random.default_rng(11)
    skipped = drawn = 0
    for _ in range(400):
        pose = _random_pose(rng)
        if not cam.shows_no_target(*pose, THRESHOLD):
            drawn += 1
            continue
        skipped += 1
        img = cam.render(*pose)
        assert int(greenness(img).max()) <= THRESHOLD
        assert extract_target(img, intr=cam.intr, down_body=down_in_body(pose[1])) is None
        window = cam.render(*pose, roi=(40, 30, 200, 170))
        assert int(greenness(window).max()) <= THRESHOLD
    assert skipped > 50 and drawn > 50          # both kinds were tried


def test_no_skip_when_the_noise_could_make_green_or_the_camera_fails():
    cfg = CameraConfig()
    cam = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(3))
    out_of_view = ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0), (2.5, 2.5, 0.0), 0.0)
    assert cam.shows_no_target(*out_of_view, THRESHOLD)
    cam.noise_scale = 3.0                        # noise up to ~+-33 a channel: G - R may pass 40
    assert not cam.shows_no_target(*out_of_view, THRESHOLD)
    cam.noise_scale = 1.0
    for mode in (Failure.STOP, Failure.FREEZE):
        cam.failure = mode
        assert not cam.shows_no_target(*out_of_view, THRESHOLD)
    cam.failure = Failure.NONE
    in_view = ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
    assert not cam.shows_no_target(*in_view, THRESHOLD)
    with pytest.raises(ValueError):
        cam.shows_no_target((math.nan, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, THRESHOLD)


def _flight(sim, ticks, drawn_every_frame):
    """The vehicle carried (set_state) along a path that takes the target in and out of view,
    on the ground first, jumping away now and then (a tracked target gone at once: that frame
    is drawn, the later ones skipped); a FREEZE starting right after out-of-view frames, then
    cleared."""
    if drawn_every_frame:
        sim.camera.shows_no_target = lambda *a, **k: False
    sim.params.set("SIM_TGT_SPEED", 0.8)
    sim.target.set_path([(0.0, 0.0), (1.2, 0.0), (1.2, 1.2), (0.0, 1.2)])
    outs = []
    for k in range(ticks):
        t = k * 0.004
        if t > 0.6:
            height = min(1.0, 0.05 + (t - 0.6))
            # sweep back and forth across the target's square at a tilt
            north = 2.0 * math.sin(0.5 * t)
            east = 1.5 * math.cos(0.3 * t)
            if (k // 150) % 4 == 3:
                north += 4.0                     # jumps out of view (a tracked target lost at once)
            q = quat_from_euler(0.25 * math.sin(1.3 * t), 0.2 * math.cos(0.9 * t), 0.4 * t)
            sim.dynamics.set_state(position=(north, east, -height), quaternion=q)
        if k == 2600:
            sim.params.set("SIM_CAM_FAIL", int(Failure.FREEZE))
        if k == 2900:
            sim.params.set("SIM_CAM_FAIL", int(Failure.NONE))
        out = sim.sample()
        outs.append(out)
        sim.advance([0.0] * 4, False)
    return outs


def test_a_skipping_simulation_gives_the_drawing_one_features():
    vehicle, world = load_vehicle(), load_world()
    a, b = Simulation(vehicle, world, 4), Simulation(vehicle, world, 4)
    a.warm(), b.warm()
    oa, ob = _flight(a, 5000, False), _flight(b, 5000, True)
    frames = skipped = detected = 0
    for x, y in zip(oa, ob):
        assert x.hil_sensor == y.hil_sensor
        assert (x.frame is None) == (y.frame is None)
        if x.frame is None:
            continue
        frames += 1
        assert x.frame.index == y.frame.index
        assert x.frame.features == y.frame.features
        assert x.frame.landing_target == y.frame.landing_target
        assert y.frame.image is not None
        skipped += x.frame.image is None
        detected += x.frame.features is not None
    assert frames > 500 and skipped > 50 and detected > 50     # the flight had all three kinds
    # the frozen frames (a FREEZE right after skipped frames repeats the last one, as drawn)
    frozen = [(x.frame, y.frame) for x, y in zip(oa[2600:2900], ob[2600:2900]) if y.frame is not None]
    assert frozen
    for fx, fy in frozen:
        assert np.array_equal(fx.image, fy.image)


def test_the_tracker_window_goes_with_a_skipped_frame():
    vehicle, world = load_vehicle(), load_world()
    sim = Simulation(vehicle, world, 2)
    sim.warm()
    sim.dynamics.set_state(position=(0.0, 0.0, -1.0))
    sim.sample()
    assert sim._tracker.window is not None            # the target below: found, a window
    sim.advance([0.0] * 4, False)
    sim.dynamics.set_state(position=(3.0, 3.0, -1.0))  # gone from the view
    frames = []
    while len(frames) < 2:
        out = sim.sample()
        sim.advance([0.0] * 4, False)
        if out.frame is not None:
            frames.append(out.frame)
    # the first frame after it is drawn (the window's miss, then the full search: the window
    # goes); only then, without a window, are frames skipped
    assert frames[0].image is not None and frames[0].features is None
    assert frames[1].image is None and frames[1].features is None
    assert sim._tracker.window is None and sim.frames_skipped == 1
    assert isinstance(sim._tracker, TargetTracker)


def test_warming_the_camera_up_changes_no_frame():
    vehicle, world = load_vehicle(), load_world()
    a, b = Simulation(vehicle, world, 8), Simulation(vehicle, world, 8)
    a.warm(), b.warm()
    for _ in range(3):
        b.camera.warm_up()                       # again and again: no noise draw, no buffer, no state
    seen = 0
    for k in range(600):
        for sim in (a, b):
            sim.dynamics.set_state(position=(0.1 * math.sin(k * 0.01), 0.05, -1.0))
        x, y = a.sample(), b.sample()
        if x.frame is not None:
            assert np.array_equal(x.frame.image, y.frame.image) and x.frame.features == y.frame.features
            seen += x.frame.features is not None
        for sim in (a, b):
            sim.advance([0.0] * 4, False)
    assert seen > 50
