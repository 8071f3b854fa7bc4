"""quad-gcs's reader thread: its CPU per datagram of quad-sitl's truth copies, lazy against eager.

A signed stream like quad-sitl's control link (per tick with copies: HIL_STATE_QUATERNION and
LOCAL_POSITION_NED of 200, LOCAL_POSITION_NED and ATTITUDE of 201, on one tick in two a
CAMERA_IMAGE_CAPTURED, on one in four a LANDING_TARGET; ``--batch N`` ticks a datagram, as
``quad-sitl --copies-batch N``) goes over loopback to a ``MavClient`` recording a tlog, paced
at ``--rate`` datagrams a wall second (a 20x flight sends ~800-1000 a second). Each round
measures the reader thread's own CPU (its /proc schedstat run time) and wake-ups (its
timeslices) per datagram, with the high-rate types checked and unpacked on demand (``lazy``,
the default now) and with every frame decoded by pymavlink (``eager``, as before), the two
alternated in the same process. Prints both and the ratio. ``--drain-ms D``: instead, woken per
datagram (``lazy``) against a reader draining on a wall period of D ms (``drained``, quad-gcs
run's background readers since WAKE9), both lazy.

    python bench/bench_gcs_reader.py --datagrams 3000 --rounds 3 [--batch 1] [--unsigned] [--drain-ms 10]
"""
from __future__ import annotations

import argparse
import os
import random
import socket
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from groundstation.client import MavClient  # noqa: E402
from mavio import signing as msigning  # noqa: E402
from mavio.link import Link, mavlink  # noqa: E402
from mavio.tlog import TlogWriter  # noqa: E402


def _tick_frames(rng, mav200, mav201, k):
    f = lambda: rng.uniform(-5.0, 5.0)  # noqa: E731
    t_us = 4000 * k
    out = [mavlink.MAVLink_hil_state_quaternion_message(
        t_us, [1.0, 0.0, 0.0, 0.0], f(), f(), f(), 0, 0, -1000, 10, 20, -30, 100, 200, 0, 0, 9810).pack(mav200)]
    out.append(mavlink.MAVLink_local_position_ned_message(t_us // 1000, *(f() for _ in range(6))).pack(mav200))
    out.append(mavlink.MAVLink_local_position_ned_message(t_us // 1000, *(f() for _ in range(6))).pack(mav201))
    out.append(mavlink.MAVLink_attitude_message(t_us // 1000, *(f() for _ in range(6))).pack(mav201))
    if k % 2 == 0:
        out.append(mavlink.MAVLink_camera_image_captured_message(
            t_us // 1000, t_us, 0, 0, 0, 0, 0, [1.0, 0.0, 0.0, 0.0], k, 1, b"").pack(mav200))
    if k % 4 == 0:
        out.append(mavlink.MAVLink_landing_target_message(
            t_us, 0, mavlink.MAV_FRAME_BODY_FRD, f(), f(), f(), f(), f(), f(), f(), f(),
            [1.0, 0.0, 0.0, 0.0], 3, 1).pack(mav200))
    return out


def _schedstat(tid: int) -> tuple[float, int]:
    with open(f"/proc/self/task/{tid}/schedstat") as fh:
        run_ns, _wait, slices = fh.read().split()
    return int(run_ns) / 1e3, int(slices)


def one_round(lazy: bool, datagrams: int, batch: int, rate: float, signed: bool, seed: int,
              drain_s: float = 0.0) -> dict:
    rng = random.Random(seed)
    key = msigning.new_key() if signed else None
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(3.0)
    tmp = tempfile.mkdtemp(prefix="gcsreader")
    tlog = TlogWriter(os.path.join(tmp, "sim.tlog"))
    client = MavClient(f"udpout:127.0.0.1:{server.getsockname()[1]}", tlog=tlog, name="sim", signing_key=key,
                       drain_period=drain_s)
    if not lazy:
        del client.link.mav.decode            # pymavlink's decode for every frame, as before
    try:
        _, addr = server.recvfrom(4096)       # its HEARTBEAT: where to send
        sender = Link(f"udpout:127.0.0.1:{addr[1]}", system=200, component=1)
        mav201 = mavlink.MAVLink(sender, srcSystem=201, srcComponent=1)
        if signed:
            msigning.enable_signing(sender, key, 3)
            mav201.signing = sender.mav.signing
        grams, k = [], 0
        for _ in range(datagrams):
            buf = b""
            for _ in range(batch):
                buf += b"".join(bytes(x) for x in _tick_frames(rng, sender.mav, mav201, k))
                k += 1
            grams.append(buf)
        tid = client._thread.native_id
        time.sleep(0.1)
        run0, sl0 = _schedstat(tid)
        frames0 = client.received_frames
        period = 1.0 / rate
        t_next = time.monotonic()
        send_ns = 0
        cpu = time.thread_time_ns
        for g in grams:
            c0 = cpu()
            server.sendto(g, addr)
            send_ns += cpu() - c0
            t_next += period
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        deadline = time.monotonic() + 5.0
        want = frames0 + sum(len(_split(g)) for g in grams)
        while client.received_frames < want and time.monotonic() < deadline:
            time.sleep(0.01)
        run1, sl1 = _schedstat(tid)
        got = client.received_frames - frames0
    finally:
        client.close()
        tlog.close()
        server.close()
    return {"us_per_datagram": (run1 - run0) / datagrams, "wakeups_per_datagram": (sl1 - sl0) / datagrams,
            "frames": got, "lost": client.lost_frames, "send_us": send_ns / 1e3 / datagrams}


def _split(gram: bytes) -> list:
    out, i = [], 0
    while i < len(gram):
        n = 10 + gram[i + 1] + 2 + (13 if gram[i + 2] & 1 else 0)
        out.append(gram[i:i + n])
        i += n
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datagrams", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--batch", type=int, default=1, help="ticks of copies a datagram (quad-sitl --copies-batch)")
    ap.add_argument("--rate", type=float, default=1000.0, help="datagrams a wall second")
    ap.add_argument("--unsigned", action="store_true")
    ap.add_argument("--drain-ms", type=float, default=None,
                    help="compare per-datagram wake-ups with a reader draining on this wall period")
    a = ap.parse_args()
    print(f"quad-gcs reader, {a.datagrams} datagrams of {a.batch} tick(s) of copies at {a.rate:g}/s, "
          f"{'unsigned' if a.unsigned else 'signed'}; load {open('/proc/loadavg').read().split()[0]}")
    base = "eager" if a.drain_ms is None else "drained"
    res = {base: [], "lazy": []}
    for r in range(a.rounds):
        order = (base, "lazy") if r % 2 == 0 else ("lazy", base)
        for name in order:
            x = one_round(name != "eager", a.datagrams, a.batch, a.rate, not a.unsigned, seed=r,
                          drain_s=(a.drain_ms or 0.0) / 1000.0 if name == "drained" else 0.0)
            res[name].append(x)
            print(f"  round {r} {name:7s}: {x['us_per_datagram']:6.1f} us CPU a datagram, "
                  f"{x['wakeups_per_datagram']:.2f} wake-ups a datagram, {x['frames']} frames, {x['lost']} lost; "
                  f"the sender's sendto {x['send_us']:.1f} us CPU")
    med = {n: statistics.median(x["us_per_datagram"] for x in v) for n, v in res.items()}
    if base == "drained":
        snd = {n: statistics.median(x["send_us"] for x in v) for n, v in res.items()}
        print(f"median: woken per datagram {med['lazy']:.1f} us, drained every {a.drain_ms:g} ms "
              f"{med['drained']:.1f} us a datagram; ratio drained / per datagram {med['drained'] / med['lazy']:.2f}; "
              f"the sender's sendto {snd['lazy']:.1f} -> {snd['drained']:.1f} us CPU "
              f"({snd['drained'] / snd['lazy']:.2f}: no reader to wake)")
        return
    print(f"median: eager {med['eager']:.1f} us, lazy {med['lazy']:.1f} us a datagram "
          f"({med['lazy'] / a.batch:.1f} us a tick); ratio lazy / eager {med['lazy'] / med['eager']:.2f}")


if __name__ == "__main__":
    main()
