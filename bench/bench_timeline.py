"""Where a lockstep tick's wall time goes, across both programs (issue 6): figures, never
assertions.

    python bench/bench_timeline.py [--duration 20] [--runs 1] [--base-tree DIR]
        [--base-env NAME=VALUE ...] [--now-env NAME=VALUE ...]

Each program's own figures (quad-sitl's critical path, the autopilot's receive-to-send) miss
the time one program is still busy with its post-send work (ground-station copies,
telemetry, the filter's deferred half) when the other's message arrives. This flies the
demo's ``quad-gcs run`` (``bench_stack.flight``) with the timeline tracer
(``bench/timeline/sitecustomize.py``: both programs' waits and lockstep sends on the
monotonic clock they share, and named calls) and splits every tick (quad-sitl's HIL_SENSOR
sent -> its next one) into: the autopilot still busy after the sample was sent, the hand-off
to it, its receive-to-send, quad-sitl still busy after the command was sent, the hand-off
back, quad-sitl's echo-to-sample. Then each program's post-send window (send -> next wait) by
call, and each hand-off over 10 us by cause (the pair on one CPU; a quad-gcs reader on a CPU
meanwhile; the receiver blocked: its spin missed, was contended or backed off; its CPU taken by
another task during a yield; none of these). With ``--base-tree`` (or ``--base-env`` alone: this
tree with another setting) the flights alternate with the base's, the order swapped every round.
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


def decompose(sitl: np.ndarray, ap: np.ndarray, stall_us: float = 5000.0, events: bool = False):
    """Rows of (tick, then PARTS) in us, one per tick whose six events were all found (``events``:
    also each such tick's (sample sent, autopilot's wait entered, sample read, command sent,
    quad-sitl's wait entered, command read) on the shared clock, ns)."""
    def col(a, kind):
        return a[a[:, 0] == kind][:, 1]
    s_send, s_enter, s_ready = col(sitl, 4), col(sitl, 1), col(sitl, 2)
    a_send, a_enter, a_ready = col(ap, 4), col(ap, 1), col(ap, 2)
    rows, marks = [], []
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
        marks.append((s0, a_wait, a_rx, a_tx, s_wait, s_rx))
    out = np.array(rows, dtype=float).reshape(-1, 7) / 1000.0
    keep = out[:, 0] < stall_us
    if events:
        return out[keep], np.array(marks, dtype=np.int64).reshape(-1, 6)[keep]
    return out[keep]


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


CAUSES = ("the pair on one CPU (the sender's last wait returned on the receiver's CPU)",
          "a quad-gcs reader on a CPU meanwhile",
          "blocked (the receiver's spin missed, was contended or backed off: a select wake-up)",
          "the receiver's CPU taken by another task (a yield > 10 us)", "none of these")


def _outcomes(events: np.ndarray) -> dict:
    """Wait return time -> (outcome code, longest yield [ns], CPU) from the tracer's kinds 5, 6."""
    codes = {int(t): int(d) for k, t, d in events[events[:, 0] == 5]}
    cpus = {int(t): int(d) for k, t, d in events[events[:, 0] == 6]}
    return {t: (d >> 32, d & 0xFFFFFFFF, cpus.get(t, -1)) for t, d in codes.items()}


def _readers(gcs: np.ndarray | None):
    """quad-gcs's readers' times on a CPU: sorted starts, ends, CPUs (a drain's runs between its
    yields each on their own: the yields, kind 9, are gaps)."""
    if gcs is None or not len(gcs):
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
    busy = gcs[gcs[:, 0] == 7]
    gaps = gcs[gcs[:, 0] == 9]
    if len(gaps):
        cuts = []
        gaps = gaps[np.argsort(gaps[:, 1])]
        for _, t, d in busy:
            lo, hi = np.searchsorted(gaps[:, 1], [t, t + d])
            edge = t
            for _, g, gd in gaps[lo:hi]:
                cuts.append((7, edge, g - edge, t))
                edge = g + gd
            cuts.append((7, edge, t + d - edge, t))
        where = gcs[gcs[:, 0] == 8]
        cpu = dict(zip(where[:, 1].tolist(), (where[:, 2] % 1024).tolist()))
        cuts = np.array(cuts, dtype=np.int64).reshape(-1, 4)
        cuts = cuts[np.argsort(cuts[:, 1])]
        return cuts[:, 1], cuts[:, 1] + cuts[:, 2], np.array([cpu.get(int(t), -1) for t in cuts[:, 3]])
    where = gcs[gcs[:, 0] == 8]
    order = np.argsort(busy[:, 1])
    busy = busy[order]
    cpu = dict(zip(where[:, 1].tolist(), (where[:, 2] % 1024).tolist()))
    return busy[:, 1], busy[:, 1] + busy[:, 2], np.array([cpu.get(int(t), -1) for t in busy[:, 1]])


def _overlap(starts, ends, cpus, a: int, b: int) -> tuple[int, int]:
    """ns of [a, b] during which a reader was on a CPU, and its CPU (the longest overlap's)."""
    i = bisect.bisect_left(starts, b)
    best, where, j = 0, -1, i - 1
    while j >= 0 and starts[j] > a - 50_000_000:
        o = min(b, ends[j]) - max(a, starts[j])
        if o > best:
            best, where = o, int(cpus[j])
        j -= 1
    return best, where


def attribute(sitl: np.ndarray, ap: np.ndarray, gcs: np.ndarray | None, tail_us: float = 10.0) -> dict:
    """The two hand-offs of each tick of ``decompose`` (the same ticks, the same figures) with the
    receiver's wait outcome, longest yield and CPU, the sender's CPU (its previous wait's), and
    quad-gcs's readers on a CPU meanwhile; per direction rows of (hand-off us, cause: the first of
    CAUSES that applies to one over ``tail_us``, else -1, outcome code, longest yield us, receiver's
    CPU, sender's CPU, a reader's us on a CPU during it, that reader's CPU)."""
    s_out, a_out = _outcomes(sitl), _outcomes(ap)
    starts, ends, rcpus = _readers(gcs)
    _, marks = decompose(sitl, ap, events=True)
    out = {}
    for name, (t_send, t_in, t_rx), rcv_out, snd_out, snd_prev in (
            ("quad-sitl -> autopilot", (0, 1, 2), a_out, s_out, 5), ("autopilot -> quad-sitl", (3, 4, 5), s_out, a_out, 2)):
        rows = []
        for i, mk in enumerate(marks):
            start = max(int(mk[t_send]), int(mk[t_in]))
            rx = int(mk[t_rx])
            h = (rx - start) / 1000.0
            code, longest, rcpu = rcv_out.get(rx, (6, 0, -1))
            prev = int(marks[i - 1][snd_prev]) if snd_prev == 5 and i > 0 else int(mk[snd_prev])
            scpu = snd_out.get(prev, (6, 0, -1))[2] if (snd_prev == 2 or i > 0) else -1
            busy, gcpu = _overlap(starts, ends, rcpus, start, rx)
            if h <= tail_us:
                cause = -1
            elif rcpu >= 0 and rcpu == scpu:
                cause = 0
            elif busy > 1000:
                cause = 1
            elif code in (1, 2, 3, 5):
                cause = 2
            elif longest > 10_000:
                cause = 3
            else:
                cause = 4
            rows.append((h, cause, code, longest / 1000.0, rcpu, scpu, busy / 1000.0, gcpu))
        out[name] = np.array(rows, dtype=float).reshape(-1, 8)
    return out


def report_tails(att: dict, tail_us: float = 10.0) -> dict:
    figures = {}
    for name, rows in att.items():
        if not len(rows):
            continue
        h = rows[:, 0]
        tail = h > tail_us
        same = np.mean(rows[:, 4] == rows[:, 5]) * 100.0
        print(f"    hand-off {name}: {len(h)}, mean {h.mean():.1f}, p50 {np.median(h):.1f}, p90 "
              f"{np.percentile(h, 90):.1f} us; over {tail_us:g} us: {tail.mean() * 100:.1f} % of them, "
              f"{h[tail].sum() / len(h):.1f} us a tick; sender and receiver on one CPU {same:.0f} %")
        for c, cause in enumerate(CAUSES):
            sel = rows[:, 1] == c
            if sel.any():
                print(f"      {cause:82s} {sel.mean() * 100:5.1f} % of hand-offs, {h[sel].sum() / len(h):5.1f} us a tick"
                      f" (mean {h[sel].mean():6.1f} us)")
            figures[(name, c)] = h[sel].sum() / len(h)
        codes = rows[:, 2].astype(int)
        print("      the receiver's waits: " + ", ".join(
            f"{k} {np.mean(codes == i) * 100:.1f} % (mean {h[codes == i].mean():.1f} us)"
            for i, k in enumerate(("hit", "miss", "block", "contended", "work", "timeout")) if np.any(codes == i)))
        gcs_busy = rows[:, 6] > 1.0
        print(f"      a reader on a CPU during the hand-off: {gcs_busy.mean() * 100:.1f} % of them (mean "
              f"{h[gcs_busy].mean() if gcs_busy.any() else 0:.1f} us), of the tails {np.mean(gcs_busy[tail]) * 100 if tail.any() else 0:.0f} %;"
              f" on the receiver's CPU {np.mean((rows[:, 7] == rows[:, 4]) & gcs_busy) * 100:.1f} %")
    return figures


def traced_flight(duration: float, tree: str | None, extra_env: dict | None = None) -> dict:
    trace = tempfile.mkdtemp(prefix="timeline-")
    path = [str(HERE / "timeline")] + ([tree] if tree else [])
    env = dict(extra_env or {}, QUADTRACK_TIMELINE=trace, PYTHONPATH=os.pathsep.join(path))
    res = bench_stack.flight(duration, tempfile.mkdtemp(prefix="timeline-run-"), env=env)
    sitl, sitl_names = _load(trace, "quad-sitl")
    ap, ap_names = _load(trace, "quad-autopilot")
    gcs, _ = _load(trace, "quad-gcs")
    res["trace"] = (sitl, sitl_names, ap, ap_names)
    res["gcs_trace"] = gcs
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
    gcs = res.get("gcs_trace")
    if gcs is not None and len(gcs):
        n = np.sum(gcs[:, 0] == 7)
        busy = (gcs[gcs[:, 0] == 7][:, 2].sum() - gcs[gcs[:, 0] == 9][:, 2].sum()) / 1e3
        print(f"    quad-gcs readers: {n} wake-ups with data, {busy / max(n, 1):.1f} us each from its wake-up to its next "
              f"wait, yields left out (wall; {busy / max(len(rows), 1):.1f} us a tick)")
    means.update(report_tails(attribute(sitl, ap, gcs)))
    return means


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="tracking seconds of each flight")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--base-tree", metavar="DIR", help="alternate with this tree's flights (A/B)")
    ap.add_argument("--base-env", metavar="NAME=VALUE", action="append", default=[],
                    help="the base flights' environment (with no --base-tree: this tree's, an A/B of a setting)")
    ap.add_argument("--now-env", metavar="NAME=VALUE", action="append", default=[])
    args = ap.parse_args()
    envs = {k: dict(x.split("=", 1) for x in v) for k, v in (("base", args.base_env), ("now", args.now_env))}
    ab = bool(args.base_tree or args.base_env)
    print(f"[timeline] the demo flight, {args.duration:g} s of tracking, {args.runs} run(s)"
          + (f", alternated with {args.base_tree or 'this tree'} {args.base_env or ''}" if ab else "")
          + (f", now with {args.now_env}" if args.now_env else ""))
    results = collections.defaultdict(list)
    for i in range(args.runs):
        arms = [("base", args.base_tree)] if ab else []
        if i % 2:
            arms = [("now", None)] + arms       # the order alternates round by round
        else:
            arms = arms + [("now", None)]
        for label, tree in arms:
            print(f"\n  ({label} {i + 1}: load {open('/proc/loadavg').read().split()[0]})")
            results[label].append(report(f"{label} {i + 1}", traced_flight(args.duration, tree, envs[label])))
    now = [r for r in results["now"] if r]
    if now:
        def avg(key):
            return float(np.mean([r[key] for r in now]))
        print(f"\ntimeline: tick mean {avg('tick'):.1f} us; busy after the send {avg(PARTS[0]) + avg(PARTS[3]):.1f} us "
              f"(autopilot {avg(PARTS[0]):.1f}, quad-sitl {avg(PARTS[3]):.1f}); hand-offs {avg(PARTS[1]) + avg(PARTS[4]):.1f} us")
    if ab:
        print("\n  mean over the runs, base -> now [us]:")
        for key in ("tick",) + PARTS:
            b = [r[key] for r in results["base"] if r]
            n = [r[key] for r in results["now"] if r]
            if b and n:
                print(f"    {key:38s} {np.mean(b):6.1f} -> {np.mean(n):6.1f}")
        print("  the hand-offs' tails by cause, us a tick, base -> now:")
        for direction in ("quad-sitl -> autopilot", "autopilot -> quad-sitl"):
            for c, cause in enumerate(CAUSES):
                b = [r.get((direction, c), 0.0) for r in results["base"] if r]
                n = [r.get((direction, c), 0.0) for r in results["now"] if r]
                if b and n:
                    print(f"    {direction:24s} {cause[:60]:60s} {np.mean(b):5.1f} -> {np.mean(n):5.1f}")


if __name__ == "__main__":
    main()
