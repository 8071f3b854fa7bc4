"""Tracking at real time (quad-sitl --speed 1) through quad-proxy on the simulator link, for a
list of fault settings, each against a clean link flown in the same invocation (the baseline).

    python bench/bench_lossy_link.py [--seconds 8] [--case NAME:UP:DOWN ...]

UP / DOWN are quad-proxy fault strings (``loss=0.05,jitter=0.02``); the default cases are the
clean link, the reliability test's (5 % loss both ways, 20 ms jitter on the sensor direction)
and 15 / 20 ms of jitter on each direction. For each: target in view (% of camera frames, SITL
truth), horizontal RMS distance to the target, height range, datagrams lost. Figures only.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mavio.proxy import parse_faults  # noqa: E402

from bench.bench_fuzz import Starter  # noqa: E402
from groundstation.client import mode_name  # noqa: E402
from tests.integration.flight_helpers import SIM, TRACK, circle_through_origin  # noqa: E402
from tests.reliability.stack import Stack, loss_between  # noqa: E402

DEFAULT_CASES = ["clean::", "test (5% loss, 20 ms sensor jitter):loss=0.05:loss=0.05,jitter=0.02",
                 "15 ms each way:jitter=0.015:jitter=0.015", "20 ms each way:jitter=0.02:jitter=0.02"]


def fly(up, down, seconds: float) -> dict:
    log_dir = Path(tempfile.mkdtemp(prefix="bench-lossy-"))
    start = Starter(log_dir)
    s = Stack(start, log_dir, speed=1.0, sim_faults=(up, down))
    try:
        s.arm_and_take_off(timeout=60.0)
        s.follow_target(circle_through_origin(1.0), 1.0)
        before = s.sim_proxy.stats()
        since = time.monotonic()
        s.wait_sim(seconds, seconds * 3 + 10)
        after = s.sim_proxy.stats()
        seen, frames = s.in_view(since)
        errors = s.horizontal_errors(since)
        heights = [-m.z for m in s.sim.messages("LOCAL_POSITION_NED", SIM, since)]
        lost = loss_between(before, after)
        return {"in_view": 100.0 * seen / max(1, frames), "rms_m": math.sqrt(sum(e * e for e in errors) / len(errors)),
                "h_min": min(heights), "h_max": max(heights), "lost_up": 100 * lost["up"], "lost_down": 100 * lost["down"],
                "mode": str(s.mode()) if s.mode() is None else mode_name(s.mode())}
    finally:
        s.close()
        start.stop_all()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="simulated seconds of TRACK measured")
    ap.add_argument("--case", action="append", default=None, metavar="NAME:UP:DOWN")
    args = ap.parse_args()
    print(f"{'case':40}{'in view %':>10}{'rms m':>8}{'height m':>14}{'lost up/down %':>16}  mode")
    for case in args.case or DEFAULT_CASES:
        name, up, down = case.split(":")
        r = fly(parse_faults(up), parse_faults(down), args.seconds)
        print(f"{name:40}{r['in_view']:>10.1f}{r['rms_m']:>8.3f}{r['h_min']:>7.2f}-{r['h_max']:<6.2f}"
              f"{r['lost_up']:>8.1f}/{r['lost_down']:<7.1f}  {r['mode']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
