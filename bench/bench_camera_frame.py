"""Where quad-sitl's camera frame goes: its stages in a flight, and its parts hot, by resolution.

1. In the one-process flight (``stack_inprocess.InProcessStack``: the demo's figure-8, the real
   Simulation and Autopilot over loopback UDP), every stage of every frame is timed
   (``Simulation._camera_frame_stages`` wrapped: the time of each ``next()``), with ``--evict-mb``
   of memory written between ticks (the flight's cold caches: another process and the other
   ticks' work run in between). A tracked frame (the extractor's window) has six stages:
     0 the pose (checks, the homography, the border mode), 1 the window's warp, 2 the horizon
     and the arrow, 3 the noise and the greenness, 4 the threshold and contours, 5 the blob's
     weights and moments, the features, the LANDING_TARGET fields;
   a full frame (a miss, the climb) eleven. With the compiled window frame (sitl.frame_kernel,
   FRAME9) a tracked frame has three: 0 the pose and the arrow's mask, 1 the window pass (warp,
   arrow, noise, greenness and mask) and the contours, 2 the blob's weights and moments, the
   features, the LANDING_TARGET fields.
2. The parts hot (best of repeats, the caches warm): the window's render and search, the
   whole frame's, on a tracked pose.

Figures only. To compare trees, run it with each tree first on PYTHONPATH, alternated:
``PYTHONPATH=/tmp/base8 python bench/bench_camera_frame.py`` (the tree's own bench/ is used).
"""
from __future__ import annotations

import argparse
import collections
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_sensors_camera import best_us  # noqa: E402  (the same best-of-repeats timer)

STAGES = ("pose", "warp", "horizon+arrow", "noise+green", "contours", "blob+moments+LT")
STAGES_COMPILED = ("pose+arrow mask", "pass+contours", "blob+moments+LT")


def flight_stages(width: int, height: int, seconds: float, evict_mb: float, interleave: bool = False):
    """{stage count of the frame: [per-stage lists of us]} over a flight, thread CPU time. With
    ``interleave`` the compiled window frame (sitl.frame_kernel) is on for every other frame and
    off (the OpenCV path) for the others, and the keys are (mode, stage count): an A/B in one
    flight, alternated frame by frame, which the machine's load cannot tilt."""
    from stack_inprocess import InProcessStack

    stack = InProcessStack(seed=1, camera=(width, height))
    sim = stack.sim
    evict = np.zeros(max(1, int(evict_mb * (1 << 20) / 8))) if evict_mb > 0 else None
    original = sim._camera_frame_stages
    frames: dict = collections.defaultdict(list)
    clock = time.thread_time_ns
    cam = sim.camera
    kernel = [None]
    count = [0]

    def timed(cap):
        key = None
        if interleave:
            if kernel[0] is None:
                kernel[0] = getattr(cam, "_frame_kernel", None)
            on = kernel[0] is not None and count[0] % 2 == 0
            count[0] += 1
            cam._frame_kernel = kernel[0] if on else None
            key = "compiled" if on else "opencv"
        stages = original(cap)
        spent = []
        while True:
            t0 = clock()
            try:
                next(stages)
            except StopIteration as done:
                spent.append((clock() - t0) / 1e3)
                frames[len(spent) if key is None else (key, len(spent))].append(spent)
                return done.value
            spent.append((clock() - t0) / 1e3)
            yield

    sim._camera_frame_stages = timed
    tick = stack.tick

    def evicting_tick():
        if evict is not None:
            evict[::8] += 1.0
        tick()

    stack.tick = evicting_tick
    try:
        stack.fly(seconds)
    finally:
        stack.close()
    return frames


def hot_parts(width: int, height: int) -> dict[str, float]:
    from autopilot.vision import extractor
    from autopilot.vision.extractor import TargetTracker
    from autopilot.vision.pinhole import down_in_body
    from sitl import camera
    from sitl.camera import CameraConfig, CameraRenderer

    extractor.use_compiled_moments()
    camera.use_compiled_arrow()
    cfg = CameraConfig(width=width, height=height)
    cam = CameraRenderer(cfg.intrinsics(), None, cfg, rng=np.random.default_rng(5))
    q = (math.cos(0.15), math.sin(0.15), math.sin(0.05), 0.0)
    n = math.sqrt(sum(c * c for c in q))
    q = tuple(c / n for c in q)
    pose = ((0.3, 0.2, -1.0), q, (0.35, 0.1, 0.0), 0.7)
    down = down_in_body(q)
    image = cam.render(*pose).copy()
    tracker = TargetTracker()
    tracker.full_search(image, intr=cam.intr, down_body=down)
    win = tracker.window
    # the flight's form: the compiled window frame where this tree has it (its pass measures the
    # greenness the search then takes)
    fused = getattr(cam, "use_frame_kernel", lambda: False)()
    threshold = {"green_threshold": tracker.cfg.min_greenness} if fused else {}
    window_image = cam.render(*pose, roi=win, **threshold).copy()
    green = getattr(cam, "window_green", None)
    kw = {"green": green} if green is not None else {}
    k = max(1, (320 * 240) // (width * height))

    def search_window():
        tracker.window = win
        return extractor.run_stages(tracker.search_window_stages(window_image, intr=cam.intr, down_body=down, **kw))

    return {
        "window": f"{win[2] - win[0]}x{win[3] - win[1]}" + (" (compiled)" if fused else ""),
        "render window": best_us(lambda: cam.render(*pose, roi=win, **threshold), 1000 * k),
        "search window": best_us(search_window, 1000 * k),
        "render full": best_us(lambda: cam.render(*pose), 100 * k),
        "search full": best_us(lambda: TargetTracker().full_search(image, intr=cam.intr, down_body=down), 100 * k),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolutions", nargs="+", default=["320x240"], help="WxH each (e.g. 160x120 320x240 640x480)")
    ap.add_argument("--seconds", type=float, default=8.0, help="simulated seconds of TRACK a flight")
    ap.add_argument("--evict-mb", type=float, default=1.0, help="memory written between ticks [MB]")
    ap.add_argument("--no-hot", action="store_true", help="skip the hot parts")
    ap.add_argument("--interleave", action="store_true",
                    help="the compiled window frame on for every other frame, off (OpenCV) for the others: an A/B in one flight")
    args = ap.parse_args()
    import sitl

    print(f"tree {os.path.dirname(os.path.dirname(os.path.abspath(sitl.__file__)))}, load {open('/proc/loadavg').read().split()[:3]}")
    for res in args.resolutions:
        width, height = (int(v) for v in res.lower().split("x"))
        frames = flight_stages(width, height, args.seconds, args.evict_mb, args.interleave)
        print(f"\n{width}x{height}: the flight's frames, thread CPU time (evict {args.evict_mb} MB a tick)"
              + (", the compiled window frame on every other frame" if args.interleave else ""))
        for key, rows in sorted(frames.items(), key=lambda kv: -len(kv[1])):
            mode, count = key if isinstance(key, tuple) else ("", key)
            arr = np.array(rows)
            total = arr.sum(axis=1)
            kind = {6: "tracked (window)", 3: "tracked (window, compiled)",
                    1: "not drawn (no target possible)"}.get(count, f"{count} stages")
            kind = f"{mode + ': ' if mode else ''}{kind}"
            print(f"  {kind:42s} {len(rows):4d} frames: mean {total.mean():7.1f} us, p50 {np.median(total):7.1f} us")
            if count in (6, 3):
                for i, name in enumerate(STAGES if count == 6 else STAGES_COMPILED):
                    print(f"    {i} {name:18s} mean {arr[:, i].mean():6.1f} p50 {np.median(arr[:, i]):6.1f} us")
        if not args.no_hot:
            parts = hot_parts(width, height)
            print(f"  hot (best of 5), window {parts.pop('window')}: "
                  + ", ".join(f"{k} {v:.1f} us" for k, v in parts.items()))


if __name__ == "__main__":
    main()
