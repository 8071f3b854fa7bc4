"""Per-call costs of the sensor models, the camera renderer and the extractor.

Prints microseconds per call (best of several repeats) next to in-process baselines
(a bare numpy.random normal draw, a bare cv2 warp of the same frame size, a bare colour
mask), and the ratios.  Figures only, no assertions.
"""
import math
import time

import cv2
import numpy as np

from autopilot.vision import extractor
from autopilot.vision.extractor import TargetTracker, extract_target
from autopilot.vision.pinhole import down_in_body
from sitl import camera
from sitl.camera import CameraConfig, CameraRenderer
from sitl.sensors import FlowConfig, Imu, ImuConfig, MagConfig, Magnetometer, OpticalFlow, Rangefinder, RangefinderConfig


def best_us(fn, n, repeats=5):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def main():
    rng = np.random.default_rng(0)
    q = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)
    imu = Imu(ImuConfig(), np.random.default_rng(1))
    mag = Magnetometer(MagConfig(), np.random.default_rng(2))
    rf = Rangefinder(RangefinderConfig(), np.random.default_rng(3))
    flow = OpticalFlow(FlowConfig(), np.random.default_rng(4))
    base_normal = best_us(lambda: rng.normal(0.0, 1.0, 6), 20000)
    base_scalar = best_us(lambda: rng.normal(), 20000)
    rows = [
        ("IMU sample (6 axes)", best_us(lambda: imu.sample(0.004, (0.0, 0.0, -9.80665), (0.01, 0.02, 0.03)), 20000)),
        ("magnetometer sample", best_us(lambda: mag.sample(q), 20000)),
        ("rangefinder sample", best_us(lambda: rf.sample(1.0, q), 20000)),
        ("optical-flow sample", best_us(lambda: flow.sample(0.01, (0.5, 0.1, 0.0), (0.1, 0.0, 0.0), q, 1.0), 20000)),
    ]
    print(f"baseline: rng.normal(size=6)            {base_normal:8.2f} us")
    print(f"baseline: rng.normal() scalar           {base_scalar:8.2f} us")
    for name, us in rows:
        print(f"{name:40s}{us:8.2f} us   x{us / base_normal:5.2f} of rng.normal(size=6)")

    cfg = CameraConfig()
    cam = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(5))
    W, H = cfg.width, cfg.height
    tex = cam.texture
    M = np.array([[1.0, 0.05, 3.0], [-0.05, 1.0, 4.0]])
    P = np.array([[1.0, 0.05, 3.0], [-0.05, 1.0, 4.0], [1e-4, 2e-4, 1.0]])
    base_affine = best_us(lambda: cv2.warpAffine(tex, M, (W, H), flags=cv2.INTER_NEAREST), 2000)
    base_persp = best_us(lambda: cv2.warpPerspective(tex, P, (W, H), flags=cv2.INTER_LINEAR,
                                                     borderMode=cv2.BORDER_WRAP), 2000)
    frame_q = (math.cos(0.15), math.sin(0.15), math.sin(0.05), 0.0)
    n = math.sqrt(sum(c * c for c in frame_q))
    frame_q = tuple(c / n for c in frame_q)
    render_empty = best_us(lambda: cam.render((0.3, 0.2, -1.0), frame_q, None), 1000)
    render = best_us(lambda: cam.render((0.3, 0.2, -1.0), frame_q, (0.35, 0.1, 0.0), 0.7), 1000)
    img = cam.render((0.3, 0.2, -1.0), frame_q, (0.35, 0.1, 0.0), 0.7)
    base_mask = best_us(lambda: cv2.inRange(img, (0, 120, 0), (120, 255, 120)), 2000)
    extract_plain = best_us(lambda: extract_target(img), 2000)
    down = down_in_body(frame_q)
    extract_plane = best_us(lambda: extract_target(img, intr=cam.intr, down_body=down), 2000)
    print(f"\nbaseline: cv2.warpAffine NEAREST {W}x{H}  {base_affine:8.1f} us")
    print(f"baseline: cv2.warpPerspective LINEAR WRAP {base_persp:8.1f} us")
    print(f"baseline: cv2.inRange BGR mask          {base_mask:8.1f} us")
    print(f"render, floor only                      {render_empty:8.1f} us   x{render_empty / base_persp:5.2f} of warpPerspective")
    print(f"render, floor + arrow + noise           {render:8.1f} us   x{render / base_persp:5.2f} of warpPerspective, "
          f"x{render / base_affine:5.2f} of warpAffine")
    print(f"extract_target (attitude-blind)         {extract_plain:8.1f} us   x{extract_plain / base_mask:5.2f} of inRange")
    print(f"extract_target (floor-plane moments)    {extract_plane:8.1f} us   x{extract_plane / base_mask:5.2f} of inRange")
    print(f"camera frame total (render + extract)   {render + extract_plane:8.1f} us, "
          f"{(render + extract_plane) * 30 / 1e4:.2f} % of a core at 30 Hz real time")

    # The SITL's frame in TRACK: the tracking window rendered and searched, the arrow's
    # coverage and blend in numpy / OpenCV against the compiled kernel (sitl.arrow_kernel,
    # opt-in), the extractor's moments compiled as quad-sitl has them.
    extractor.use_compiled_moments()
    tracker = TargetTracker()
    tracker.full_search(img, intr=cam.intr, down_body=down)
    win = tracker.window
    pose = ((0.3, 0.2, -1.0), frame_q, (0.35, 0.1, 0.0), 0.7)
    window_img = cam.render(*pose, roi=win)
    # the soft weights: OpenCV / numpy with np.median (the former form), with the median by
    # a sort (extractor._median_u8; a camera node's form now), compiled (weights_kernel)
    # and the weights, moments and measurement in one compiled call (blob_kernel, quad-sitl's form)
    median_u8, weights_kernel = extractor._median_u8, extractor._WEIGHTS_KERNEL
    blob_kernel = getattr(extractor, "_BLOB_KERNEL", None)
    searches = {}
    for form in ("np.median", "sort", "compiled", "one call") * 2:
        extractor._median_u8 = (lambda v: float(np.median(v))) if form == "np.median" else median_u8
        extractor._WEIGHTS_KERNEL = weights_kernel if form in ("compiled", "one call") else None
        extractor._BLOB_KERNEL = blob_kernel if form == "one call" else None
        us = best_us(lambda: tracker.search_window(window_img, intr=cam.intr, down_body=down), 2000, 7)
        searches[form] = min(us, searches.get(form, float("inf")))
    extractor._median_u8, extractor._WEIGHTS_KERNEL, extractor._BLOB_KERNEL = median_u8, weights_kernel, blob_kernel
    search = searches["one call"] if blob_kernel is not None else \
        searches["compiled"] if weights_kernel is not None else searches["sort"]
    floor_win = best_us(lambda: cam.render(pose[0], frame_q, None, roi=win), 2000, 7)
    wins = {}
    for compiled in (False, True, False, True):     # interleaved: a load change hits both
        camera.use_compiled_arrow(compiled)
        us = best_us(lambda: cam.render(*pose, roi=win), 2000, 7)
        wins[compiled] = min(us, wins.get(compiled, float("inf")))
    camera.use_compiled_arrow(False)
    print(f"\nTRACK frame, window {win[2] - win[0]}x{win[3] - win[1]} px (best of 2 x 7 repeats of 2000):")
    print(f"window render, floor + noise only       {floor_win:8.1f} us")
    for compiled, label in ((False, "numpy"), (True, "compiled")):
        print(f"window render, arrow {label:19s}{wins[compiled]:8.1f} us   arrow "
              f"{wins[compiled] - floor_win:6.1f} us")
    old_search = searches["np.median"]
    print(f"window search, weights numpy, np.median {old_search:8.1f} us")
    print(f"window search, weights numpy, sort      {searches['sort']:8.1f} us   x{old_search / searches['sort']:.2f}")
    print(f"window search, weights compiled         {searches['compiled']:8.1f} us   "
          f"x{old_search / searches['compiled']:.2f}")
    print(f"window search, blob in one call         {searches['one call']:8.1f} us   "
          f"x{old_search / searches['one call']:.2f}")
    before, after = wins[False] + old_search, wins[True] + search
    print(f"window frame (render + search): before {before:.1f} us, now {after:.1f} us, x{before / after:.2f} "
          f"(render x{wins[False] / wins[True]:.2f}, search x{old_search / search:.2f})")


if __name__ == "__main__":
    main()
