"""What the actuator latency (``SIM_SERVO_DELAY``) costs the tracking, in deterministic flights.

Each flight is ``bench/bench_camera_delay.py``'s ``DelayedCameraStack`` (``stack_inprocess``'s
real Simulation and Autopilot over loopback UDP, taking turns in one thread: the same flight for
the same seed) with the ESC link's delay set: the command answered to sample k drives the motors
from tick k + N on, as the pipelined quad-sitl applies it (``Simulation.advance`` queues it: the
same physics, tests/sitl/test_servo_delay.py). Printed per flight: the tracking RMS over TRACK
(the horizontal distance vehicle - target at every tick, on the simulator's truth), the share of
TRACK's camera frames with a detection (in view); then the mean per delay over the seeds and
its ratio to no delay. Figures only.

    python bench/bench_servo_delay.py [--delay-ms 0 4 8] [--seeds 1 2 3 4] [--seconds 25] [--camera-latency-ms 0]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if not os.environ.get("PYTHONPATH"):     # a PYTHONPATH names the tree to measure (stack_inprocess.py)
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import bench_camera_delay  # noqa: E402


def flight(delay_ms: float, seconds: float, seed: int, camera_latency_ms: float = 0.0) -> dict:
    """bench_camera_delay's deterministic flight (capture-stamped camera) with the actuator latency."""
    return bench_camera_delay.flight(camera_latency_ms, True, seconds, seed, servo_delay_s=delay_ms * 1e-3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--delay-ms", type=float, nargs="+", default=[0.0, 4.0, 8.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--seconds", type=float, default=25.0, help="simulated seconds of TRACK")
    ap.add_argument("--camera-latency-ms", type=float, default=0.0)
    args = ap.parse_args()
    print(f"measuring the tree of {bench_camera_delay.measured_tree()}")
    print(f"{'delay':>8} {'ticks':>5} {'seed':>4} {'RMS m':>8} {'in view %':>9}")
    means = {}
    for delay in args.delay_ms:
        rows = []
        for seed in args.seeds:
            r = flight(delay, args.seconds, seed, args.camera_latency_ms)
            rows.append(r)
            print(f"{delay:>5g} ms {r['ticks']:>5} {seed:>4} {r['rms_m']:>8.4f} {r['in_view_pct']:>9.2f}", flush=True)
        means[delay] = (statistics.mean(r["rms_m"] for r in rows), statistics.mean(r["in_view_pct"] for r in rows))
    base = means.get(args.delay_ms[0])
    for delay, (rms, view) in means.items():
        print(f"mean {delay:g} ms: RMS {rms:.4f} m ({rms / base[0]:.3f} of {args.delay_ms[0]:g} ms), "
              f"in view {view:.2f} %")


if __name__ == "__main__":
    main()
