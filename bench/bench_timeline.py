"""Where a lockstep tick's wall time goes, across both programs (issue 6): figures, never
assertions.

    python bench/bench_timeline.py [--duration 20] [--runs 1] [--base-tree DIR]

Each program's own figures (quad-sitl's critical path, the autopilot's receive-to-send) miss
the time one program is still busy with its post-send work (ground-station copies,
telemetry, the filter's deferred half) when the other's message arrives. This flies the
demo's ``quad-gcs run`` (``bench_stack.flight``) with the timeline tracer
(``bench/timeline/sitecustomize.py``: both programs' waits and lockstep sends on the
monotonic clock they share, and named calls) and splits every tick (quad-sitl's HIL_SENSOR
sent -> its next one) into: the autopilot still busy after the sample was sent, the hand-off
to it, its receive-to-send, quad-sitl still busy after the command was sent, the hand-off
back, quad-sitl's echo-to-sample. Then each program's post-send window (send -> next wait) by
call. With ``--base-tree`` the flights alternate with that tree's (A/B in the same minutes).
The tracer's wrappers cost ~0.3 us a call: compare the parts, not the RTF, with bench_stack.
"""
from __future__ import annotations

import argparse
import bisect
import collections
import glob
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_stack  # noqa: E402

PARTS = ("autopilot busy when the sample came", "hand-off quad-sitl -> autopilot", "autopilot receive -> send",
         "quad-sitl busy when the command came", "hand-off autopilot -> quad-sitl", "quad-sitl echo -> sample")


def _load(directory: str, program: str):
    files = glob.glob(os.path.join(directory, f"{program}-*.txt"))
    if not files:
        return None, {}
    names, rows = {}, []
    with open(files[0]) as fh:
        for line in fh:
            if line.startswith("#"):
                _, kind, name = line.split()
                names[int(kind)] = name
            else:
                rows.append(tuple(int(x) for x in line.split()))
    return np.array(rows, dtype=np.int64).reshape(-1, 3), names


def decompose(sitl: np.ndarray, ap: np.ndarray, stall_us: float = 5000.0) -> np.ndarray:
    """Rows of (tick, then PARTS) in us, one per tick whose six events were all found."""
    def col(a, kind):
        return a[a[:, 0] == kind][:, 1]
    s_send, s_enter, s_ready = col(sitl, 4), col(sitl, 1), col(sitl, 2)
    a_send, a_enter, a_ready = col(ap, 4), col(ap, 1), col(ap, 2)
    rows = []
    for s0, s1 in zip(s_send[:-1], s_send[1:]):
        j = bisect.bisect_right(a_ready, s0)
        if j >= len(a_ready):
            break
        a_rx = a_ready[j]
        k = bisect.bisect_right(a_send, a_rx)
        if k >= len(a_send):
            break
        a_tx = a_send[k]
        m = bisect.bisect_right(s_ready, a_tx)
        if a_tx > s1 or m >= len(s_ready) or s_ready[m] > s1:
            continue
        s_rx = s_ready[m]
        a_wait = a_enter[bisect.bisect_right(a_enter, a_rx) - 1]
        s_wait = s_enter[bisect.bisect_right(s_enter, s_rx) - 1]
        rows.append((s1 - s0, max(0, a_wait - s0), a_rx - max(s0, a_wait), a_tx - a_rx,
                     max(0, s_wait - a_tx), s_rx - max(a_tx, s_wait), s1 - s_rx))
    out = np.array(rows, dtype=float).reshape(-1, 7) / 1000.0
    return out[out[:, 0] < stall_us]


def post_send(events: np.ndarray, names: dict) -> tuple[np.ndarray, dict]:
    """Each send's window to the next wait [us] and, by call, the mean time per send [us]."""
    send = events[events[:, 0] == 4][:, 1]
    enter = events[events[:, 0] == 1][:, 1]
    calls = events[events[:, 0] >= 10]
    starts = calls[:, 1]
    windows, per_call = [], collections.Counter()
    order = np.argsort(starts)
    starts, calls = starts[order], calls[order]
    for s in send:
        j = bisect.bisect_right(enter, s)
        if j >= len(enter):
            break
        e = enter[j]
        windows.append((e - s) / 1000.0)
        lo, hi = bisect.bisect_left(starts, s), bisect.bisect_left(starts, e)
        for kind, _, dur in calls[lo:hi]:
            per_call[names.get(int(kind), str(kind))] += dur
    n = max(len(windows), 1)
    return np.array(windows), {k: v / n / 1000.0 for k, v in per_call.items()}


def traced_flight(duration: float, tree: str | None) -> dict:
    trace = tempfile.mkdtemp(prefix="timeline-")
    path = [str(HERE / "timeline")] + ([tree] if tree else [])
    env = {"QUADTRACK_TIMELINE": trace, "PYTHONPATH": os.pathsep.join(path)}
    res = bench_stack.flight(duration, tempfile.mkdtemp(prefix="timeline-run-"), env=env)
    sitl, sitl_names = _load(trace, "quad-sitl")
    ap, ap_names = _load(trace, "quad-autopilot")
    res["trace"] = (sitl, sitl_names, ap, ap_names)
    return res


def report(label: str, res: dict) -> dict:
    sitl, sitl_names, ap, ap_names = res["trace"]
    print(f"\n  {label}: RTF {res.get('rtf')}x, RMS {res.get('rms_m')} m, in view {res.get('in_view_pct')} %")
    if sitl is None or ap is None:
        print("    no timeline (a program did not write one)")
        return {}
    rows = decompose(sitl, ap)
    tick = rows[:, 0]
    print(f"    {len(rows)} ticks: mean {tick.mean():.1f} us (RTF {4000.0 / tick.mean():.2f}x while streaming), "
          f"p50 {np.median(tick):.1f}, p90 {np.percentile(tick, 90):.1f} us")
    means = {}
    for name, c in zip(PARTS, rows[:, 1:].T):
        means[name] = c.mean()
        print(f"    {name:38s} mean {c.mean():6.1f}  p50 {np.median(c):6.1f}  p90 {np.percentile(c, 90):6.1f} us"
              f"  (> 0.5 us in {np.mean(c > 0.5) * 100:5.1f} % of ticks)")
    for program, events, names in (("quad-sitl", sitl, sitl_names), ("quad-autopilot", ap, ap_names)):
        windows, per_call = post_send(events, names)
        print(f"    {program} post-send window (send -> next wait): mean {windows.mean():.1f}, "
              f"p50 {np.median(windows):.1f}, p90 {np.percentile(windows, 90):.1f} us; by call, per send:")
        for name in sorted(per_call, key=lambda k: -per_call[k])[:8]:
            print(f"      {name:34s} {per_call[name]:6.1f} us")
    means["tick"] = tick.mean()
    return means


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="tracking seconds of each flight")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--base-tree", metavar="DIR", help="alternate with this tree's flights (A/B)")
    args = ap.parse_args()
    print(f"[timeline] the demo flight, {args.duration:g} s of tracking, {args.runs} run(s)"
          + (f", alternated with {args.base_tree}" if args.base_tree else ""))
    results = collections.defaultdict(list)
    for i in range(args.runs):
        arms = [("base", args.base_tree)] if args.base_tree else []
        for label, tree in arms + [("now", None)]:
            results[label].append(report(f"{label} {i + 1}", traced_flight(args.duration, tree)))
    now = [r for r in results["now"] if r]
    if now:
        def avg(key):
            return float(np.mean([r[key] for r in now]))
        print(f"\ntimeline: tick mean {avg('tick'):.1f} us; busy after the send {avg(PARTS[0]) + avg(PARTS[3]):.1f} us "
              f"(autopilot {avg(PARTS[0]):.1f}, quad-sitl {avg(PARTS[3]):.1f}); hand-offs {avg(PARTS[1]) + avg(PARTS[4]):.1f} us")
    if args.base_tree:
        print("\n  mean over the runs, base -> now [us]:")
        for key in ("tick",) + PARTS:
            b = [r[key] for r in results["base"] if r]
            n = [r[key] for r in results["now"] if r]
            if b and n:
                print(f"    {key:38s} {np.mean(b):6.1f} -> {np.mean(n):6.1f}")


if __name__ == "__main__":
    main()
