"""quad-proxy's socket drains alone: FaultProxy._from_clients (client -> server) and _from_upstream
(server -> client) on k datagrams queued on loopback, this tree's mavio/proxy.py against the
same file at another commit (the baseline), loaded side by side in this one process.

    python bench/bench_proxy_drain.py [--base-rev 9d031c6] [--rounds 3000] [--repeats 3]

Per call, median over the rounds, in microseconds (the proxy's _submit included: one fault draw
and a queue push per datagram, no delivery). Figures only.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def measure(proxy_module, k: int, rounds: int) -> tuple[float, float]:
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    p = proxy_module.FaultProxy(("127.0.0.1", 0), server.getsockname())
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.bind(("127.0.0.1", 0))
    data = b"x" * 60
    c.sendto(data, p.address)
    time.sleep(0.01)
    p._from_clients()                              # the client and its upstream socket exist
    client = next(iter(p._clients.values()))
    upstream_addr = client.sock.getsockname()
    up, down = [], []
    try:
        for _ in range(rounds):
            for _ in range(k):
                c.sendto(data, p.address)
                server.sendto(data, upstream_addr)
            t0 = time.perf_counter_ns()
            p._from_clients()
            t1 = time.perf_counter_ns()
            p._from_upstream(client)
            t2 = time.perf_counter_ns()
            up.append(t1 - t0)
            down.append(t2 - t1)
            p._queue.clear()
        assert p.up.counters["received"] == rounds * k + 1 and p.down.counters["received"] == rounds * k
    finally:
        p.close()
        server.close()
        c.close()
    return statistics.median(up) / 1e3, statistics.median(down) / 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base-rev", default="9d031c6", help="the baseline's commit (before the poll(0) drain)")
    ap.add_argument("--rounds", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    text = subprocess.run(["git", "-C", str(ROOT), "show", f"{args.base_rev}:mavio/proxy.py"], check=True,
                          capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as tmp:
        base_path = Path(tmp) / "proxy_base.py"
        base_path.write_text(text)
        base = _load(base_path, "proxy_base")
        this = _load(ROOT / "mavio" / "proxy.py", "proxy_this")
        print(f"proxy drain bench: {args.rounds} calls each, base {args.base_rev}, load {os.getloadavg()[0]:.2f}")
        print(f"{'k':>3} | {'base up':>8} {'down':>6} | {'this up':>8} {'down':>6} | ratio up  down")
        for k in (1, 4):
            for _ in range(args.repeats):
                b = measure(base, k, args.rounds)
                t = measure(this, k, args.rounds)
                print(f"{k:>3} | {b[0]:8.2f} {b[1]:6.2f} | {t[0]:8.2f} {t[1]:6.2f} | {t[0] / b[0]:8.2f} {t[1] / b[1]:5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
