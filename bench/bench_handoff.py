"""The lockstep hand-off itself: how long a datagram takes from one process's ``sendto`` to
the other process having it, by how the receiver waits, and what the sender's ``sendto``
costs meanwhile. Figures only (nothing asserted).

    python bench/bench_handoff.py [--rounds 4000] [--work-us 0 100] [--cpus unpinned split same]
                                  [--modes block spin busy]

Two processes ping-pong a 60-byte datagram over UDP loopback, as quad-sitl and
quad-autopilot do each IMU tick. The echo process waits for the ping, "computes" for
``--work-us`` (a busy loop: a peer's turn), and answers; the timing process sends, waits
the same way and measures the round trip (perf_counter). A round trip is two hand-offs plus
the work, so one hand-off = (round trip - work) / 2. Waits:

* ``block``: ``select`` then ``recv`` (the VM's sleep and wake-up each way; the baseline,
  run first in the same invocation for the ratios);
* ``spin``: ``mavio.spin.SpinWait`` as both programs use it (poll(0) and ``sched_yield``
  for a learnt budget capped at 500 us, then ``select``), with its hit / miss counts;
* ``busy``: ``poll(0)`` in a loop without yielding (the floor a spin can reach).

CPU placement: ``unpinned`` (the scheduler's choice, as the programs run by default),
``split`` (one process per CPU: what spinning needs), ``same`` (both on CPU 0: no cross-CPU
wake-up, but a spin only yields to its peer). On a shared machine read the ratios.
"""
from __future__ import annotations

import argparse
import os
import select
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mavio.spin import SpinWait  # noqa: E402

PAYLOAD = bytes(60)


def _busy(us: float) -> None:
    if us <= 0.0:
        return
    end = time.perf_counter() + us * 1e-6
    while time.perf_counter() < end:
        pass


class _Waiter:
    def __init__(self, sock: socket.socket, mode: str):
        self.sock, self.mode = sock, mode
        self.spin = SpinWait([sock.fileno()], max_spin_s=0.0005) if mode == "spin" else None
        self._poll = select.poll()
        self._poll.register(sock.fileno(), select.POLLIN)

    def wait(self, timeout: float = 1.0) -> bool:
        if self.mode == "block":
            return bool(select.select([self.sock], [], [], timeout)[0])
        if self.mode == "spin":
            return self.spin.wait(timeout)
        end = time.perf_counter() + timeout
        poll = self._poll.poll
        while not poll(0):
            if time.perf_counter() > end:
                return False
        return True


def _pin(cpu: int | None) -> None:
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})


def child(port_in: int, port_out: int, mode: str, work_us: float, rounds: int, cpu: int | None) -> None:
    _pin(cpu)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port_in))
    rx.setblocking(False)
    tx_addr = ("127.0.0.1", port_out)
    waiter = _Waiter(rx, mode)
    print("ready", flush=True)
    done = 0
    while done < rounds + 50:
        if not waiter.wait(2.0):
            break
        try:
            data = rx.recv(2048)
        except BlockingIOError:
            continue
        _busy(work_us)
        rx.sendto(data, tx_addr)
        done += 1
    if waiter.spin is not None:
        print("child spin " + ", ".join(f"{k} {v}" for k, v in waiter.spin.stats.items()), file=sys.stderr)


from mavio.ports import free_udp_ports as _free_ports  # noqa: E402  # loopback UDP ports free now


def run(mode: str, work_us: float, rounds: int, placement: str) -> dict:
    """One configuration: round-trip and sendto figures in microseconds."""
    ncpu = os.cpu_count() or 1
    cpus = {"unpinned": (None, None), "split": (0, 1 % ncpu), "same": (0, 0)}[placement]
    p_child, p_me = _free_ports(2)
    me = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    me.bind(("127.0.0.1", p_me))
    me.setblocking(False)
    cmd = [sys.executable, __file__, "--child", str(p_child), str(p_me), mode, str(work_us), str(rounds),
           "-1" if cpus[1] is None else str(cpus[1])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        proc.stdout.readline()                     # "ready"
        old_aff = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
        _pin(cpus[0])
        waiter = _Waiter(me, mode)
        dest = ("127.0.0.1", p_child)
        rtts, sends = [], []
        pc = time.perf_counter
        for k in range(rounds + 50):
            t0 = pc()
            me.sendto(PAYLOAD, dest)
            t1 = pc()
            if not waiter.wait(1.0):
                break
            while True:
                try:
                    me.recv(2048)
                    break
                except BlockingIOError:
                    waiter.wait(1.0)
            t2 = pc()
            if k >= 50:                            # the first rounds: both processes warm up
                rtts.append((t2 - t0) * 1e6)
                sends.append((t1 - t0) * 1e6)
        if old_aff is not None:
            os.sched_setaffinity(0, old_aff)
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        me.close()
    rtts.sort()
    n = len(rtts)
    res = {"mode": mode, "work_us": work_us, "placement": placement, "n": n}
    if n:
        res.update(rtt_p50=rtts[n // 2], rtt_p99=rtts[min(n - 1, int(0.99 * n))], rtt_mean=statistics.fmean(rtts),
                   send_p50=sorted(sends)[n // 2])
        res["handoff_mean"] = (res["rtt_mean"] - work_us) / 2.0
        res["handoff_p50"] = (res["rtt_p50"] - work_us) / 2.0
    if waiter.spin is not None:
        res["spin"] = dict(waiter.spin.stats)
    res["child_spin"] = err.strip().replace("child spin ", "") if err else ""
    return res


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        a = sys.argv[2:]
        child(int(a[0]), int(a[1]), a[2], float(a[3]), int(a[4]), None if a[5] == "-1" else int(a[5]))
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=4000)
    ap.add_argument("--work-us", type=float, nargs="*", default=[0.0, 100.0])
    ap.add_argument("--cpus", nargs="*", default=["unpinned", "split", "same"],
                    choices=("unpinned", "split", "same"))
    ap.add_argument("--modes", nargs="*", default=["block", "spin", "busy"], choices=("block", "spin", "busy"))
    args = ap.parse_args()
    print(f"hand-off bench: {args.rounds} round trips each, load {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs")
    print(f"{'placement':>9} {'work':>5} {'mode':>6} | {'rtt p50':>8} {'mean':>7} {'p99':>7} | {'hand-off p50':>12} "
          f"{'mean':>7} | {'sendto p50':>10} | vs block (mean hand-off)")
    for placement in args.cpus:
        if placement != "unpinned" and not hasattr(os, "sched_setaffinity"):
            continue
        for work in args.work_us:
            base = None
            for mode in args.modes:
                if mode == "busy" and placement == "same":
                    continue                       # a busy loop that never yields starves its peer on one CPU
                r = run(mode, work, args.rounds, placement)
                if not r.get("n"):
                    print(f"{placement:>9} {work:5.0f} {mode:>6} | failed")
                    continue
                if mode == "block":
                    base = r["handoff_mean"]
                ratio = f"{base / r['handoff_mean']:.2f}x" if base and r["handoff_mean"] > 0 else ""
                extra = ""
                if "spin" in r:
                    s = r["spin"]
                    extra = f"  (timer's spin: hit {s['hit']}, miss {s['miss']}, block {s['block']}, " \
                            f"contended {s['contended']}; echo's: {r['child_spin']})"
                print(f"{placement:>9} {work:5.0f} {mode:>6} | {r['rtt_p50']:8.1f} {r['rtt_mean']:7.1f} {r['rtt_p99']:7.1f} | "
                      f"{r['handoff_p50']:12.1f} {r['handoff_mean']:7.1f} | {r['send_p50']:10.1f} | {ratio}{extra}",
                      flush=True)
    print(f"load after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
