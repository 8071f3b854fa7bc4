"""The lockstep hand-off while the waiter works in its wait (quad-sitl's camera stages between
polls, ``mavio.spin.SpinWait.wait(timeout, work)``): how much later the echo is noticed than
by a plain spin, and how much of the work the waits absorb. Figures only (nothing asserted).

    python bench/bench_idle_work.py [--rounds 3000] [--echo-us 100] [--stage-us 40] [--stages 6]
                                    [--cpus unpinned split]

Two processes ping-pong a 60-byte datagram over UDP loopback (the echo is
``bench_handoff.py``'s child: it waits with the same SpinWait, "computes" ``--echo-us`` as the
autopilot's turn, answers). The timing process plays quad-sitl: it sends, then waits, either
plainly (the baseline, run first and alternated in blocks in the same invocation) or doing
work meanwhile: every 8th round a "frame" of ``--stages`` busy-loop stages of ``--stage-us``
each is queued (a camera frame on one tick in eight), and the wait runs one stage between
polls until the echo is there (what is left waits for the next rounds). Reported: the round
trip (send -> echo noticed) p50 / mean / p99 for both, the difference (what the work costs
the hand-off: at most one stage), and the share of the queued stages done in the waits.
"""
from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mavio.ports import free_udp_ports  # noqa: E402
from mavio.spin import SpinWait  # noqa: E402

PAYLOAD = bytes(60)
HANDOFF = Path(__file__).resolve().parent / "bench_handoff.py"


def _busy(us: float) -> None:
    end = time.perf_counter() + us * 1e-6
    while time.perf_counter() < end:
        pass


def run(rounds: int, echo_us: float, stage_us: float, stages: int, placement: str) -> dict:
    """Baseline and working waits alternated in blocks of 200 rounds against one echo process."""
    ncpu = os.cpu_count() or 1
    cpus = {"unpinned": (None, None), "split": (0, 1 % ncpu)}[placement]
    p_child, p_me = free_udp_ports(2)
    me = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    me.bind(("127.0.0.1", p_me))
    me.setblocking(False)
    total = 2 * rounds
    cmd = [sys.executable, str(HANDOFF), "--child", str(p_child), str(p_me), "spin", str(echo_us), str(total),
           "-1" if cpus[1] is None else str(cpus[1])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    old_aff = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    rtt = {"plain": [], "work": []}
    queued = [0]
    done = [0]
    left = [0]

    def work() -> bool:
        _busy(stage_us)
        left[0] -= 1
        done[0] += 1
        return left[0] > 0

    try:
        proc.stdout.readline()                     # "ready"
        if cpus[0] is not None:
            os.sched_setaffinity(0, {cpus[0]})
        waiters = {"plain": SpinWait([me.fileno()], max_spin_s=0.0005),
                   "work": SpinWait([me.fileno()], max_spin_s=0.0005)}
        dest = ("127.0.0.1", p_child)
        pc = time.perf_counter
        for k in range(total + 50):
            kind = "work" if (k // 200) % 2 else "plain"
            w = waiters[kind]
            if kind == "work" and k % 8 == 0:
                left[0] += stages                  # a frame captured: its stages queued
                queued[0] += stages
            t0 = pc()
            me.sendto(PAYLOAD, dest)
            if kind == "work" and left[0] > 0:
                ok = w.wait(1.0, work)
            else:
                ok = w.wait(1.0)
            if not ok:
                break
            while True:
                try:
                    me.recv(2048)
                    break
                except BlockingIOError:
                    w.wait(1.0)
            t1 = pc()
            if k >= 50:
                rtt[kind].append((t1 - t0) * 1e6)
        proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        me.close()
        if old_aff is not None:
            os.sched_setaffinity(0, old_aff)
    res = {"placement": placement}
    for kind, xs in rtt.items():
        xs.sort()
        n = len(xs)
        if n:
            res[kind] = (xs[n // 2], statistics.fmean(xs), xs[min(n - 1, int(0.99 * n))], n)
    res["absorbed"] = done[0] / max(queued[0], 1)
    res["work_stats"] = dict(waiters["work"].stats) if "work" in res else {}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=3000, help="rounds of each kind")
    ap.add_argument("--echo-us", type=float, default=100.0, help="the echo's work (the autopilot's turn)")
    ap.add_argument("--stage-us", type=float, default=40.0)
    ap.add_argument("--stages", type=int, default=6, help="stages of a frame (one frame every 8 rounds)")
    ap.add_argument("--cpus", nargs="*", default=["unpinned", "split"], choices=("unpinned", "split"))
    a = ap.parse_args()
    print(f"idle work in the lockstep wait: echo {a.echo_us:g} us, a frame of {a.stages} x {a.stage_us:g} us "
          f"every 8 rounds, {a.rounds} rounds each, load {os.getloadavg()[0]:.2f}")
    for placement in a.cpus:
        r = run(a.rounds, a.echo_us, a.stage_us, a.stages, placement)
        if "plain" not in r or "work" not in r:
            print(f"  {placement}: incomplete run")
            continue
        p, w = r["plain"], r["work"]
        print(f"  {placement:>8}: round trip p50 / mean / p99: plain spin {p[0]:.1f} / {p[1]:.1f} / {p[2]:.1f} us, "
              f"working {w[0]:.1f} / {w[1]:.1f} / {w[2]:.1f} us (mean +{w[1] - p[1]:.1f} us, p50 x{w[0] / p[0]:.2f}); "
              f"{100.0 * r['absorbed']:.0f} % of the stages done in the waits")
        print(f"            working waiter: " + ", ".join(f"{k} {v}" for k, v in r["work_stats"].items()))
    print(f"  (load after: {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
