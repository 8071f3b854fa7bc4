"""The camera's latency and the autopilot's time alignment, in deterministic one-process flights.

Each flight is ``bench/stack_inprocess.py``'s ``InProcessStack`` (the real Simulation and
Autopilot over loopback UDP, taking turns in one thread: the same flight for the same seed),
with the simulated camera's latency (``SIM_CAM_LAT_MS``: a frame captured at tick t is published,
its LANDING_TARGET stamped t, at the first tick at or after t + latency). ``--modes``:

* ``stamp``: the autopilot as it is: the measurement fused with the state at its capture time;
* ``now``: the same flight with the stamp dropped (the LANDING_TARGET fused as if captured at
  the sample it is fused at: what the autopilot did before the capture-time fusion).

Printed per flight: the tracking RMS over TRACK (the horizontal distance vehicle - target at
every tick, the ground station's definition on the simulator's truth), the share of TRACK's
camera frames with a detection (in view), and the autopilot's camera counters. Figures only.

    python bench/bench_camera_delay.py [--latency-ms 0 4 32] [--modes stamp now] [--seconds 20] [--seed 1]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if not os.environ.get("PYTHONPATH"):     # a PYTHONPATH names the tree to measure (stack_inprocess.py)
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from stack_inprocess import InProcessStack, measured_tree  # noqa: E402


class DelayedCameraStack(InProcessStack):
    """InProcessStack with a camera latency, recording the tracking error and the frames seen."""

    def __init__(self, latency_ms: float, stamped: bool = True, **kw):
        super().__init__(**kw)
        self.sim.params.set("SIM_CAM_LAT_MS", float(latency_ms))
        self.track_err: list[float] = []
        self.frames_track = 0
        self.detected_track = 0
        if not stamped:
            self._drop_stamps()

    def _drop_stamps(self) -> None:
        """The autopilot reads LANDING_TARGET's time_usec as 0 (unstamped: fused as now)."""
        ap = self.ap
        # the camera's measurement is read by _on_target (the sim link's TargetFrame, APCAM9), in
        # older trees by _on_sim_message (the message): the one the tree has is wrapped
        name = "_on_target" if hasattr(ap, "_on_target") else "_on_sim_message"
        original = getattr(ap, name)

        class _Unstamped:
            __slots__ = ("_msg",)

            def __init__(self, msg):
                self._msg = msg

            def __getattr__(self, name):
                return 0 if name == "time_usec" else getattr(self._msg, name)

        def on_sim_message(msg, *wall):
            if msg.get_type() == "LANDING_TARGET":
                msg = _Unstamped(msg)
            original(msg, *wall)

        setattr(ap, name, on_sim_message)

    def tick(self) -> None:
        sim, link = self.sim, self.link
        out = sim.sample()
        if out.frame is not None and self.phase == "track":
            self.frames_track += 1
            self.detected_track += out.frame.landing_target is not None
        link.send_tick(out)
        self.ap.step(timeout=0.05)
        for msg in link.link.recv():
            if msg.get_type() == "HIL_ACTUATOR_CONTROLS" and msg.time_usec == out.time_usec:
                link.take_actuator(msg)
        sim.advance(link.controls, link.armed)
        self.ticks += 1
        if self.phase == "track":
            p = sim.dynamics.position
            tgt = sim.target
            self.track_err.append(math.hypot(p[0] - tgt.north, p[1] - tgt.east))
        if self.ticks % 25 == 0:
            self._script()


def flight(latency_ms: float, stamped: bool, seconds: float, seed: int, servo_delay_s: float = 0.0) -> dict:
    """One deterministic flight; ``servo_delay_s``: the actuator latency (SIM_SERVO_DELAY,
    bench_servo_delay.py)."""
    stack = DelayedCameraStack(latency_ms, stamped, seed=seed)
    if servo_delay_s:
        stack.sim.params.set("SIM_SERVO_DELAY", servo_delay_s)
    try:
        t0 = time.perf_counter()
        stack.fly(seconds)
        wall = time.perf_counter() - t0
    finally:
        stack.close()
    err = stack.track_err
    c = stack.ap.ekf.counters
    return {"rms_m": math.sqrt(sum(e * e for e in err) / len(err)) if err else math.nan,
            "in_view_pct": 100.0 * stack.detected_track / max(stack.frames_track, 1),
            "accepted": c["target_accepted"], "rejected": c["target_rejected"], "late": c["target_late"],
            "future": c["target_future"], "ticks": stack.sim.servo_delay_ticks, "wall_s": wall}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--latency-ms", type=float, nargs="+", default=[0.0, 4.0, 32.0])
    ap.add_argument("--modes", nargs="+", choices=("stamp", "now"), default=["stamp", "now"])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds of TRACK")
    ap.add_argument("--seed", type=int, nargs="+", default=[1])
    args = ap.parse_args()
    print(f"measuring the tree of {measured_tree()}")
    print(f"{'delay':>9} {'mode':>5} {'seed':>4} {'RMS m':>8} {'in view %':>9} {'accepted':>8} {'rejected':>8} "
          f"{'late':>5} {'future':>6}")
    for latency in args.latency_ms:
        for mode in args.modes:
            if latency == 0 and mode == "now" and "stamp" in args.modes:
                continue            # undelayed, the two are the same flight
            for seed in args.seed:
                r = flight(latency, mode == "stamp", args.seconds, seed)
                print(f"{latency:>6g} ms {mode:>5} {seed:>4} {r['rms_m']:>8.4f} {r['in_view_pct']:>9.2f} "
                      f"{r['accepted']:>8} {r['rejected']:>8} {r['late']:>5} {r['future']:>6}", flush=True)


if __name__ == "__main__":
    main()
