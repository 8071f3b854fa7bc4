"""A bounded MAVLink fuzzer for loopback ports (used by tests/reliability/test_fuzz.py and
bench/bench_fuzz.py; also a program: ``python -m tests.reliability.fuzzer --help``).

Every datagram is one of these kinds, in a seeded random mix:

* ``random``     random bytes (0-300), half of them starting with a MAVLink start marker;
* ``truncated``  a valid frame cut short;
* ``oversized``  a valid frame followed by junk, a frame whose length byte claims more than
                 the datagram holds, or a datagram of up to 8 KiB of junk and frame pieces;
* ``mutated``    a valid frame with payload bytes changed and its CRC recomputed, so that it
                 passes the checksum and reaches the decoder with impossible values;
* ``message``    the next message of the common dialect (cycling through all 210) with random
                 fields: floats from NaN, +-inf, +-3.4e38, denormals, zeros, small integers
                 and ordinary values; integers anywhere in their type's range or at its ends;
                 strings of random bytes; from system 255 or a random foreign system id;
* ``mavlink1``   the same as a MAVLink 1 frame (unsignable: a signing receiver refuses it);
* ``burst``      2-8 of the above frames in one datagram.

What it does not send: operator commands that change the flight (arm/disarm, take-off,
land, hold, follow, set mode) addressed to the vehicle (target system 0 or 1). Such a
command, well formed, is not hostile input but an order; refusing orders from strangers is
the job of signing (tests/reliability/test_signing.py), and the fuzzer measures parsing and
validation. Those commands are still sent, to foreign target systems, with random values.

Bounded: a frame count and a wall-clock limit; loopback addresses only.
"""
from __future__ import annotations

import argparse
import math
import os
import random
import socket
import struct
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["Fuzzer", "fuzz", "udp_ports_of", "FLIGHT_COMMANDS", "KINDS"]

FLIGHT_COMMANDS = frozenset({mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF,
                             mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_DO_FOLLOW,
                             mavlink.MAV_CMD_DO_SET_MODE})
VEHICLE_SYSTEMS = (0, 1)
KINDS = ("random", "truncated", "oversized", "mutated", "message", "mavlink1", "burst")
_WEIGHTS = (10, 8, 6, 18, 40, 8, 10)
_MSG_IDS = sorted(mavlink.mavlink_map)
_MSG_IDS_V1 = [i for i in _MSG_IDS if i < 256]      # MAVLink 1 has 8-bit message ids
_MAV_CMDS = sorted(mavlink.enums["MAV_CMD"])
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
               "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1)}
_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 0.0, 1.0, -1.0)


class _Sink:
    """A file for pymavlink's encoder: keeps the last frame."""
    def __init__(self):
        self.frame = b""

    def write(self, buf):
        self.frame = bytes(buf)


class Fuzzer:
    def __init__(self, seed: int = 0, *, vehicle_systems=VEHICLE_SYSTEMS):
        self.rng = random.Random(seed)
        self.vehicle_systems = frozenset(vehicle_systems)
        self._sink = _Sink()
        self._mavs = {}
        self._next_msg = 0
        self.counts = {k: 0 for k in KINDS}
        self.protected = 0           # flight commands re-addressed to a foreign system

    def _mav(self, system: int, component: int):
        key = (system, component)
        mav = self._mavs.get(key)
        if mav is None:
            mav = mavlink.MAVLink(self._sink, srcSystem=system, srcComponent=component)
            self._mavs[key] = mav
        mav.seq = self.rng.randrange(256)
        return mav

    # --- field values ----------------------------------------------------------------------
    def _float(self) -> float:
        r = self.rng
        c = r.random()
        if c < 0.3:
            return r.choice(_SPECIAL_FLOATS)
        if c < 0.5:
            return float(r.randint(-10, 300))
        if c < 0.8:
            return r.uniform(-2.0, 2.0)
        return r.uniform(-1.0, 1.0) * 10.0 ** r.randint(0, 38)

    def _int(self, kind: str) -> int:
        lo, hi = _INT_RANGES[kind]
        r = self.rng
        c = r.random()
        if c < 0.25:
            return r.choice((lo, hi, 0, 1, min(hi, 255)))
        if c < 0.5:
            return min(hi, max(lo, r.randint(-5, 300)))
        return r.randint(lo, hi)

    def _value(self, ftype: str, length: int, name: str, enum: str | None):
        r = self.rng
        if ftype == "char":
            n = r.randint(0, length)
            return r.randbytes(n)
        if length > 4 and ftype in ("uint8_t", "int8_t"):          # byte arrays: fast, and all values
            raw = r.randbytes(length)
            return list(raw) if ftype == "uint8_t" else [v - 128 for v in raw]
        one = (lambda: self._float()) if ftype in ("float", "double") else (lambda: self._int(ftype))
        if enum == "MAV_CMD" and r.random() < 0.7:
            one = lambda: r.choice(_MAV_CMDS)  # noqa: E731  (reach the handlers of real commands)
        if length:
            return [one() for _ in range(length)]
        return one()

    def message_frame(self, mavlink1: bool = False) -> bytes:
        """The next message of the dialect with random fields, packed."""
        ids = _MSG_IDS_V1 if mavlink1 else _MSG_IDS
        cls = mavlink.mavlink_map[ids[self._next_msg % len(ids)]]
        self._next_msg += 1
        r = self.rng
        enums = getattr(cls, "fieldenums_by_name", {}) or {}
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))   # array_lengths is in wire order
        values = [self._value(t, lengths[name], name, enums.get(name))
                  for name, t in zip(cls.fieldnames, cls.fieldtypes)]
        fields = dict(zip(cls.fieldnames, values))
        if "target_system" in fields and r.random() < 0.5:
            fields["target_system"] = r.choice((0, 1, 200, 201))
        if cls.msgname in ("COMMAND_LONG", "COMMAND_INT") and fields["command"] in FLIGHT_COMMANDS \
                and fields["target_system"] in self.vehicle_systems:
            fields["target_system"] = r.randint(2, 199)      # see the module doc
            self.protected += 1
        msg = cls(*[fields[n] for n in cls.fieldnames])
        system = 255 if r.random() < 0.5 else r.randint(2, 254)
        mav = self._mav(system, r.choice((190, 1, 0, 100, r.randrange(256))))
        try:
            return msg.pack(mav, force_mavlink1=mavlink1)
        except (struct.error, OverflowError, ValueError):
            # a float beyond float32 (struct refuses it): the same frame with infinities
            for i, t in enumerate(cls.fieldtypes):
                if t == "float":
                    v = fields[cls.fieldnames[i]]
                    if isinstance(v, list):
                        fields[cls.fieldnames[i]] = [math.copysign(math.inf, x) if abs(x) > 3.4e38 else x for x in v]
                    elif abs(v) > 3.4e38:
                        fields[cls.fieldnames[i]] = math.copysign(math.inf, v)
            return cls(*[fields[n] for n in cls.fieldnames]).pack(mav, force_mavlink1=mavlink1)

    # --- the other kinds -----------------------------------------------------------------------
    def _mutated(self) -> bytes:
        frame = bytearray(self.message_frame())
        r = self.rng
        n_payload = frame[1]
        if n_payload:
            for _ in range(r.randint(1, 4)):
                frame[10 + r.randrange(n_payload)] = r.getrandbits(8)
        if r.random() < 0.3:
            frame[7:10] = r.randbytes(3)   # another message id
        cls = mavlink.mavlink_map.get(frame[7] | frame[8] << 8 | frame[9] << 16)
        crc_extra = cls.crc_extra if cls is not None else r.getrandbits(8)
        crc = mavlink.x25crc(bytes(frame[1:10 + n_payload]))
        crc.accumulate(bytes([crc_extra]))
        frame[10 + n_payload:12 + n_payload] = struct.pack("<H", crc.crc)
        return bytes(frame)

    def _random(self) -> bytes:
        r = self.rng
        data = r.randbytes(r.randint(0, 300))
        if data and r.random() < 0.5:
            data = bytes([r.choice((0xFD, 0xFE))]) + data[1:]
        return data

    def _oversized(self) -> bytes:
        r = self.rng
        c = r.random()
        frame = self.message_frame()
        if c < 0.4:
            return frame + r.randbytes(r.randint(1, 400))
        if c < 0.7:
            b = bytearray(frame)
            b[1] = min(255, b[1] + r.randint(1, 200))        # claims more payload than there is
            return bytes(b)
        parts = [frame]
        while sum(map(len, parts)) < r.randint(1000, 8000):
            parts.append(self._random() if r.random() < 0.5 else self.message_frame()[: r.randint(1, 40)])
        return b"".join(parts)

    def datagram(self) -> tuple[str, bytes, int]:
        """(kind, datagram, frames in it)."""
        r = self.rng
        kind = r.choices(KINDS, _WEIGHTS)[0]
        self.counts[kind] += 1
        if kind == "random":
            return kind, self._random(), 1
        if kind == "truncated":
            f = self.message_frame()
            return kind, f[: r.randint(1, max(1, len(f) - 1))], 1
        if kind == "oversized":
            return kind, self._oversized(), 1
        if kind == "mutated":
            return kind, self._mutated(), 1
        if kind == "message":
            return kind, self.message_frame(), 1
        if kind == "mavlink1":
            return kind, self.message_frame(mavlink1=True), 1
        n = r.randint(2, 8)
        pieces = [self.message_frame() if r.random() < 0.6 else self._mutated() for _ in range(n)]
        return kind, b"".join(pieces), n


def fuzz(targets, *, frames: int, seconds: float, rate: float | None = None, seed: int = 0,
         vehicle_systems=VEHICLE_SYSTEMS, sockets: int = 4) -> dict:
    """Send about ``frames`` frames spread over ``targets`` [(host, port)], at most ``rate``
    frames a second, for at most ``seconds``. Returns counts."""
    for host, _ in targets:
        if not socket.gethostbyname(host).startswith("127."):
            raise ValueError(f"{host}: the fuzzer sends to loopback addresses only")
    fz = Fuzzer(seed, vehicle_systems=vehicle_systems)
    socks = []
    for _ in range(max(1, sockets)):          # several source addresses, like several strangers
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    sent = datagrams = errors = 0
    t0 = time.monotonic()
    deadline = t0 + seconds
    try:
        while sent < frames:
            now = time.monotonic()
            if now >= deadline:
                break
            if rate is not None:
                ahead = sent / rate - (now - t0)
                if ahead > 0.002:
                    time.sleep(ahead)
            _, data, n = fz.datagram()
            target = targets[datagrams % len(targets)]
            try:
                socks[datagrams % len(socks)].sendto(data, target)
            except (BlockingIOError, OSError):
                errors += 1
            sent += n
            datagrams += 1
    finally:
        for s in socks:
            s.close()
    wall = time.monotonic() - t0
    return {"frames": sent, "datagrams": datagrams, "send_errors": errors, "wall_s": wall,
            "kinds": dict(fz.counts), "protected": fz.protected, "targets": [f"{h}:{p}" for h, p in targets]}


def udp_ports_of(pid: int) -> set[tuple[str, int]]:
    """The UDP sockets (address, port) process ``pid`` holds open (Linux /proc)."""
    inodes = set()
    fd_dir = f"/proc/{pid}/fd"
    for fd in os.listdir(fd_dir):
        try:
            link = os.readlink(os.path.join(fd_dir, fd))
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = set()
    with open(f"/proc/{pid}/net/udp") as fh:
        next(fh)
        for line in fh:
            cols = line.split()
            if cols[9] in inodes:
                hex_ip, hex_port = cols[1].split(":")
                ip = socket.inet_ntoa(struct.pack("<I", int(hex_ip, 16)))
                out.add((ip, int(hex_port, 16)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="fuzzer", description=__doc__.split("\n\n")[0])
    p.add_argument("ports", nargs="+", type=int, help="loopback UDP ports to send to")
    p.add_argument("--frames", type=int, default=10000)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--rate", type=float, default=None, help="frames per second (default: as fast as possible)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    import json

    print(json.dumps(fuzz([("127.0.0.1", port) for port in args.ports], frames=args.frames, seconds=args.seconds,
                          rate=args.rate, seed=args.seed)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
