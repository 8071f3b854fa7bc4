"""What MAVLink 2 signing costs: per frame (pack + sign, verify + decode, against the same
unsigned) and on the whole lockstep loop (quad-sitl + quad-autopilot real-time factor with
--signing-key against without, alternating, in the same invocation).

    python bench/bench_signing.py [--frames 20000] [--seconds 8] [--rounds 2]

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
from tests.integration.conftest import free_udp_ports  # noqa: E402
from tests.integration.flight_helpers import SIM  # noqa: E402
from tests.reliability.stack import Stack  # noqa: E402


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, buf):
        self.frames.append(bytes(buf))


def per_frame(n: int) -> None:
    key = new_key()
    rows = []
    for signed in (False, True):
        port, = free_udp_ports(1)
        tx = open_link(f"udpin:127.0.0.1:{port}", system=200, component=1)
        rx_port, = free_udp_ports(1)
        rx = open_link(f"udpin:127.0.0.1:{rx_port}", system=1, component=1)
        if signed:
            enable_signing(tx, key, 1)
            enable_signing(rx, key, 2)
        sink = _Sink()
        tx.mav.file = sink
        t0 = time.perf_counter()
        for i in range(n):
            tx.mav.hil_sensor_send(4000 * (i + 1), 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 0, 0, 0, 25.0, 0x1FF)
        pack_us = (time.perf_counter() - t0) / n * 1e6
        t0 = time.perf_counter()
        got = 0
        for f in sink.frames:
            got += len(rx._parse_datagram(f))
        parse_us = (time.perf_counter() - t0) / n * 1e6
        assert got == n, (got, n)
        rows.append((signed, pack_us, parse_us))
        tx.close()
        rx.close()
    (_, p0, d0), (_, p1, d1) = rows
    print(f"per HIL_SENSOR frame ({n}): pack {p0:.2f} us unsigned, {p1:.2f} us signed ({p1 / p0:.2f}x); "
          f"receive {d0:.2f} us unsigned, {d1:.2f} us verified ({d1 / d0:.2f}x)")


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
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds of lockstep measured per run")
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    per_frame(args.frames)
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
