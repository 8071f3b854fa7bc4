"""What the autopilot's lockstep receive costs a sample: ``SimLink.recv()`` on one tick's
datagram as quad-sitl batches it (HIL_SENSOR every tick; DISTANCE_SENSOR, HIL_OPTICAL_FLOW
and BATTERY_STATUS on some ticks), against ``mavio/link.py`` as it was at ``--before`` (read
with ``git show`` and imported as a module of its own; it drained the socket with
``recvfrom`` until that raised ``BlockingIOError``: a second, failing system call and an
exception a datagram), in the same invocation, nothing lost in either; then the socket calls
alone, the drain variants that were measured to pick the new loop.

    python bench/bench_rx.py [--samples 4000] [--repeats 15] [--before REV|FILE]

Best of ``repeats`` interleaved blocks (a busy machine only adds). Figures only.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import select
import socket
import subprocess
import tempfile
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MAVLINK20", "1")

from autopilot.services.sim_link import SIM_STREAM, SimLink  # noqa: E402
from mavio import fastparse  # noqa: E402
from mavio.link import mavlink  # noqa: E402

BEFORE = "039e75e"   # the tree before the receive was changed (bench_rx.py's first commit's parent)


def link_module_at(rev: str):
    """``mavio/link.py`` as it was at ``rev`` (git; or a file of that name), imported as a module of its own."""
    if os.path.isfile(rev):      # a file instead (another candidate, measured against this tree)
        text = Path(rev).read_text()
    else:
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:mavio/link.py"], check=True,
                              capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="bench_rx_")) / "link_before.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("link_before", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["link_before"] = module      # dataclasses look their module up there
    spec.loader.exec_module(module)
    path.unlink()                             # loaded: the copy is not needed any more
    path.parent.rmdir()
    return module


def socket_variants(samples: int, repeats: int) -> None:
    """The drain's socket calls alone, on one 180-byte datagram a call (what picked the loop):
    each variant returns every datagram queued; "one recvfrom" is the floor (it would leave a
    second datagram for the next step, after the periodic work: not taken)."""
    import fcntl
    import termios

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    tx.connect(rx.getsockname())
    fd, recvfrom, recvfrom_into = rx.fileno(), rx.recvfrom, rx.recvfrom_into
    poller = select.poll()
    poller.register(fd, select.POLLIN)
    poll = poller.poll
    buf = bytearray(65535)
    no_bytes = b"\0\0\0\0"

    def until_eagain():                 # before: the second recvfrom raises BlockingIOError
        out = []
        while True:
            try:
                data, _addr = recvfrom(65535)
            except BlockingIOError:
                return out
            out.append(data)

    def then_poll():                    # now: a poll(0) says the socket is empty
        out = []
        while True:
            data, _addr = recvfrom(65535)
            out.append(data)
            if not poll(0):
                return out

    def into_then_poll():               # into a preallocated buffer, then poll(0)
        out = []
        while True:
            size, _addr = recvfrom_into(buf)
            out.append(buf[:size])
            if not poll(0):
                return out

    def then_fionread():                # the next datagram's size (0: empty) by ioctl
        out = []
        while True:
            data, _addr = recvfrom(65535)
            out.append(data)
            if fcntl.ioctl(fd, termios.FIONREAD, no_bytes) == no_bytes:
                return out

    def one():
        return [recvfrom(65535)[0]]

    variants = {"recvfrom until BlockingIOError (before)": until_eagain, "recvfrom, poll(0) (now)": then_poll,
                "recvfrom_into, poll(0)": into_then_poll, "recvfrom, ioctl(FIONREAD)": then_fionread,
                "one recvfrom (the floor)": one}
    payload = bytes(180)
    best = {k: float("inf") for k in variants}
    for _ in range(repeats):
        for name, fn in variants.items():
            t0 = time.perf_counter_ns()
            for _ in range(samples):
                tx.send(payload)
                fn()
            best[name] = min(best[name], (time.perf_counter_ns() - t0) / samples / 1000.0)
    base = best["recvfrom until BlockingIOError (before)"]
    print(f"socket calls alone (send + drain of one datagram), best of {repeats} x {samples}:")
    for name, us in best.items():
        print(f"  {name:50s} {us:6.2f} us   {base / us:5.2f}x")
    rx.close()
    tx.close()


def tick_datagrams(sitl_mav, n: int = 8) -> list[bytes]:
    """``n`` ticks' datagrams as quad-sitl batches them (the 30-50 Hz frames on some ticks)."""
    frames = []
    for k in range(n):
        buf = bytearray()
        if k % 2 == 0:
            buf += sitl_mav.distance_sensor_encode(k, 2, 800, 95, 10, 25, 0, 0).pack(sitl_mav)
            buf += sitl_mav.hil_optical_flow_encode(4000 * k, 0, 8000, 0.01, -0.02, 0.001, 0.002, 0.0,
                                                    0, 200, 0, 0.95).pack(sitl_mav)
        if k == 3:
            buf += sitl_mav.battery_status_encode(0, 0, 0, 2500, [4000] + [65535] * 9, -1, -1, -1,
                                                  80).pack(sitl_mav)
        buf += sitl_mav.hil_sensor_encode(4000 * k, 0.1, -0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4,
                                          1013.0, 0.0, 0.1, 25.0, 0x1FFF).pack(sitl_mav)
        frames.append(bytes(buf))
    return frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--before", default=BEFORE, help="git revision of the reference mavio/link.py (or a file)")
    args = ap.parse_args()

    sitl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)    # the SITL's end: it only sends
    sitl.bind(("127.0.0.1", 0))
    url = "udpout:127.0.0.1:%d" % sitl.getsockname()[1]
    now = SimLink(url)
    old_link = link_module_at(args.before).open_link(url, system=1, component=1)
    fastparse.install(old_link.mav, *SIM_STREAM)       # as SimLink did then
    sitl_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    datagrams = tick_datagrams(sitl_mav)
    poller = select.poll()

    def run(receive, fd, peer) -> float:
        n = args.samples // 8 * 8
        got = 0
        poll = poller.poll
        poller.register(fd, select.POLLIN)
        t0 = time.perf_counter_ns()
        for i in range(n):
            sitl.sendto(datagrams[i & 7], peer)
            poll(1000)                         # readable, as step()'s select said
            got += len(receive())
        dt = time.perf_counter_ns() - t0
        poller.unregister(fd)
        assert got == n // 8 * 17, got         # 17 frames in 8 ticks: nothing lost
        return dt / n / 1000.0

    variants = {
        f"before ({args.before})":
            (old_link.recv, old_link.fileno(), old_link._sock.getsockname()),
        "now (SimLink.recv)": (now.recv, now.fileno(), now.link._sock.getsockname()),
    }
    best = {k: float("inf") for k in variants}
    for _ in range(args.repeats):
        for name, spec in variants.items():
            best[name] = min(best[name], run(*spec))
    base = next(iter(best.values()))
    print(f"lockstep receive, send + poll + receive of one tick's datagram, best of {args.repeats} x "
          f"{args.samples} samples:")
    for name, us in best.items():
        print(f"  {name:50s} {us:6.2f} us a sample   {base / us:5.2f}x")
    print(f"  saved {base - best['now (SimLink.recv)']:.2f} us a sample")
    now.close()
    old_link.close()
    sitl.close()
    socket_variants(args.samples, args.repeats)


if __name__ == "__main__":
    main()
