"""What MAVLink 2 signing costs: per frame (pack + sign, verify + decode, against the same
unsigned) and on the whole lockstep loop (quad-sitl + quad-autopilot real-time factor with
--signing-key against without, alternating, in the same invocation).

    python bench/bench_signing.py [--frames 5000] [--seconds 8] [--rounds 2]   (--rounds 0: per frame only)

Figures only.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MAVLINK20", "1")

from mavio.link import open_link  # noqa: E402
from mavio.signing import enable_signing, new_key, write_key  # noqa: E402

from bench.bench_fuzz import Starter  # noqa: E402
from mavio.ports import free_udp_ports  # noqa: E402  # loopback UDP ports free now
from tests.reliability.stack import Stack  # noqa: E402


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, buf):
        self.frames.append(bytes(buf))


def per_frame(n: int, repeats: int = 9) -> None:
    """Best of ``repeats`` interleaved blocks of ``n`` frames each (a busy machine only adds)."""
    key = new_key()
    links = {}
    for signed in (False, True):
        port, rx_port = free_udp_ports(2)
        tx = open_link(f"udpin:127.0.0.1:{port}", system=200, component=1)
        rx = open_link(f"udpin:127.0.0.1:{rx_port}", system=1, component=1)
        if signed:
            enable_signing(tx, key, 1)
            enable_signing(rx, key, 2)
        links[signed] = (tx, rx)
    best = {(signed, what): float("inf") for signed in (False, True) for what in ("pack", "parse")}
    t_usec = 0
    for _ in range(repeats):
        for signed in (False, True):
            tx, rx = links[signed]
            sink = _Sink()
            tx.mav.file = sink
            t0 = time.perf_counter()
            for _ in range(n):
                t_usec += 4000
                tx.mav.hil_sensor_send(t_usec, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 0, 0, 0, 25.0, 0x1FF)
            best[signed, "pack"] = min(best[signed, "pack"], (time.perf_counter() - t0) / n * 1e6)
            t0 = time.perf_counter()
            got = 0
            for f in sink.frames:
                got += len(rx._parse_datagram(f))
            best[signed, "parse"] = min(best[signed, "parse"], (time.perf_counter() - t0) / n * 1e6)
            assert got == n, (got, n)
    for tx, rx in links.values():
        tx.close()
        rx.close()
    p0, p1, d0, d1 = best[False, "pack"], best[True, "pack"], best[False, "parse"], best[True, "parse"]
    print(f"per HIL_SENSOR frame, best of {repeats} x {n}: pack {p0:.2f} us unsigned, {p1:.2f} us signed "
          f"(+{p1 - p0:.2f} us, {p1 / p0:.2f}x); receive {d0:.2f} us unsigned, {d1:.2f} us verified "
          f"(+{d1 - d0:.2f} us, {d1 / d0:.2f}x)")


def lockstep_rtf(key_path, seconds: float) -> float:
    log_dir = Path(tempfile.mkdtemp(prefix="bench-signing-"))
    start = Starter(log_dir)
    s = Stack(start, log_dir, key_path=key_path)
    try:
        s.wait(lambda: s.sim_time() > 1.0, 30.0, "the lockstep running")
        t0, w0 = s.sim_time(), time.monotonic()
        s.pump(seconds)
        return (s.sim_time() - t0) / (time.monotonic() - w0)
    finally:
        s.close()
        start.stop_all()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=5000, help="frames per timed block")
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds of lockstep measured per run")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    per_frame(args.frames)
    if args.rounds == 0:
        return 0
    key_path = Path(tempfile.mkdtemp(prefix="bench-key-")) / "signing.key"
    write_key(str(key_path), new_key())
    plain, signed = [], []
    for _ in range(args.rounds):
        plain.append(lockstep_rtf(None, args.seconds))
        signed.append(lockstep_rtf(key_path, args.seconds))
    mp, ms = sum(plain) / len(plain), sum(signed) / len(signed)
    print(f"lockstep real-time factor (SITL + autopilot idle on the ground, {args.seconds:g} s wall each, "
          f"alternating): unsigned {', '.join(f'{v:.2f}' for v in plain)} (mean {mp:.2f}); "
          f"signed {', '.join(f'{v:.2f}' for v in signed)} (mean {ms:.2f}); signed / unsigned {ms / mp:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
