"""quad-proxy: a UDP relay that injects faults (loss, delay, jitter, duplication, reordering).

Put it in front of any ``udpin`` endpoint: clients send to the proxy's port instead of the
server's, the proxy forwards each datagram to the server from a socket of its own per client
(so the server still sees one address per client, and a restarted client as a new one), and
the server's replies go back to the client the same way. Each direction ("up": client to
server, "down": server to client) has its own :class:`Faults`::

    quad-proxy --listen 127.0.0.1:4561 --upstream 127.0.0.1:4560 --both loss=0.05,jitter=0.02
    quad-autopilot --sim udpout:127.0.0.1:4561        # the SITL keeps udpin:127.0.0.1:4560

The faults, per datagram (a datagram is the unit: a MAVLink sender may pack several frames
into one, and a real link loses them together):

* ``loss``       probability it is dropped;
* ``delay``      fixed latency [s];
* ``jitter``     extra latency, uniform in [0, jitter] s. The link stays first-in first-out
                 (as a serial radio or a TCP-less Wi-Fi hop with retransmissions is): a
                 datagram never overtakes the one before it, so jitter delays but does not
                 reorder; ``reorder`` does that explicitly;
* ``duplicate``  probability it is delivered twice (the copy right after it);
* ``reorder``    probability it is held back and delivered right after the next datagram
                 of its direction (or after ``REORDER_HOLD_S`` if none comes).

The random draws come from one seeded generator per direction (``--seed``), so a run's faults
are reproducible. Faults can be changed while running: ``FaultProxy.set_faults`` in a
program, or a line on the command's standard input (``set up loss=0.3``, ``set both
loss=0,jitter=0``, ``stats``, ``quit``). ``stats`` (and the end of the program, after
SIGINT or SIGTERM) prints one JSON object with the counters of both directions; with
``--mavlink`` the datagrams are also parsed and the frames counted per message type (with
the latest ``time_usec`` of each type) and per type and sending system ("sources":
``"HIL_ACTUATOR_CONTROLS/1"``), which lets a test count, e.g., the HIL_ACTUATOR_CONTROLS an
autopilot sent per simulated second.

Loopback only by default: ``--listen`` must be a 127.x address unless ``--any-address``.
"""
from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import random
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass, replace

__all__ = ["Faults", "FaultProxy", "main", "parse_faults", "parse_address"]

REORDER_HOLD_S = 0.05        # a held-back datagram with no successor is released after this
SOCKET_BUFFER = 1 << 20      # the proxy must not be the one that loses datagrams in a burst
CLIENT_TIMEOUT_S = 30.0      # a client silent this long loses its upstream socket
MAX_CLIENTS = 64
_MAX_DATAGRAM = 65535


@dataclass(frozen=True, slots=True)
class Faults:
    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0

    def __post_init__(self):
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")
        for name in ("delay", "jitter"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"{name} must be in [0, 10] s, got {v!r}")

    @property
    def clean(self) -> bool:
        return self == Faults()


def parse_faults(text: str, base: Faults | None = None) -> Faults:
    """``"loss=0.05,jitter=0.02"`` (also ``20ms`` / ``5%``) -> Faults; keys not given keep ``base``."""
    base = base or Faults()
    values = {}
    for part in filter(None, (p.strip() for p in text.replace(" ", ",").split(","))):
        key, sep, raw = part.partition("=")
        key = key.strip().lower()
        if not sep or key not in Faults.__slots__:
            raise ValueError(f"expected KEY=VALUE with KEY one of {', '.join(Faults.__slots__)}, got {part!r}")
        raw = raw.strip().lower()
        scale = 1.0
        if raw.endswith("ms"):
            raw, scale = raw[:-2], 1e-3
        elif raw.endswith("%"):
            raw, scale = raw[:-1], 1e-2
        elif raw.endswith("s"):
            raw = raw[:-1]
        try:
            values[key] = float(raw) * scale
        except ValueError:
            raise ValueError(f"{key}: {raw!r} is not a number") from None
    return replace(base, **values)


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``udp:HOST:PORT`` / ``udpin:`` / ``udpout:``) -> (host, port)."""
    t = text.replace("://", ":")
    for prefix in ("udpin:", "udpout:", "udp:"):
        if t.startswith(prefix):
            t = t[len(prefix):]
    host, sep, port = t.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) <= 65535:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def _big_buffers(sock) -> None:
    for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
        try:
            sock.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER)
        except OSError:
            pass


class _Lane:
    """One direction: its faults, its random draws, its queue and its counters."""

    def __init__(self, name: str, faults: Faults, seed: int, mavlink: bool):
        self.name = name
        self.faults = faults
        self.rng = random.Random(seed)
        self.last_due = 0.0
        self.held = None                 # (data, sock, addr, held_at) waiting for a successor
        self.counters = {"received": 0, "dropped": 0, "duplicated": 0, "reordered": 0, "delivered": 0,
                         "bytes": 0, "send_errors": 0}
        self.types: dict[str, list] = {}
        self.sources: dict[str, int] = {}   # "TYPE/system": frames (a stranger's frames apart)
        self._parser = None
        if mavlink:
            os.environ.setdefault("MAVLINK20", "1")
            from pymavlink.dialects.v20 import common

            self._parser = common.MAVLink(None)
            self._parser.robust_parsing = True

    def count_frames(self, data: bytes) -> None:
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = 8
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:
            msgs = []
        for m in msgs:
            kind = m.get_type()
            entry = self.types.get(kind)
            if entry is None:
                entry = self.types[kind] = [0, None]
            entry[0] += 1
            source = f"{kind}/{m.get_srcSystem()}"
            self.sources[source] = self.sources.get(source, 0) + 1
            t = getattr(m, "time_usec", None)
            if t is not None:
                entry[1] = t

    def snapshot(self) -> dict:
        out = dict(self.counters)
        out["faults"] = asdict(self.faults)
        if self._parser is not None:
            out["types"] = {k: {"count": c, "time_usec": t} for k, (c, t) in sorted(self.types.items())}
            out["sources"] = dict(sorted(self.sources.items()))
        return out


def _pending(sock):
    """``pending(0)``: non-empty while a datagram (or an error to report) is queued on ``sock``
    (a poll registered once), so that a drain stops without a recvfrom that raises."""
    poller = select.poll()
    poller.register(sock.fileno(), select.POLLIN)
    return poller.poll


class _Client:
    __slots__ = ("addr", "sock", "last", "pending")

    def __init__(self, addr, sock):
        self.addr = addr
        self.sock = sock
        self.last = time.monotonic()
        self.pending = _pending(sock)


class FaultProxy:
    """The relay; ``run()`` blocks (``start()`` runs it in a thread), ``stop()`` ends it."""

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int], *, up: Faults | None = None,
                 down: Faults | None = None, seed: int = 0, mavlink: bool = False, any_address: bool = False,
                 on_datagram=None, clock=time.monotonic):
        host = socket.gethostbyname(listen[0])
        if not any_address and not host.startswith("127."):
            raise ValueError(f"--listen {listen[0]}: loopback only (127.x) unless any_address")
        self.upstream = (socket.gethostbyname(upstream[0]), upstream[1])
        self.clock = clock
        self.on_datagram = on_datagram       # fn(direction, data, now) for in-process users
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        _big_buffers(self._sock)
        try:
            self._sock.bind((host, listen[1]))
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot bind {host}:{listen[1]}: {exc.strerror}") from None
        self._sock.setblocking(False)
        self._pending = _pending(self._sock)
        self.address = self._sock.getsockname()
        self.up = _Lane("up", up or Faults(), seed * 2 + 1, mavlink)
        self.down = _Lane("down", down or Faults(), seed * 2 + 2, mavlink)
        self._queue: list = []             # (due, seq, lane, data, sock, addr)
        self._seq = 0
        self._clients: dict[tuple[str, int], _Client] = {}
        self._by_fd: dict[int, _Client] = {}
        self._stop = False
        self._thread: threading.Thread | None = None
        self._extra_fds: dict[int, object] = {}
        self._lock = threading.Lock()

    # --- control -------------------------------------------------------------------------------
    def set_faults(self, up: Faults | None = None, down: Faults | None = None) -> None:
        with self._lock:
            if up is not None:
                self.up.faults = up
            if down is not None:
                self.down.faults = down

    def stats(self) -> dict:
        with self._lock:
            return {"listen": f"{self.address[0]}:{self.address[1]}",
                    "upstream": f"{self.upstream[0]}:{self.upstream[1]}", "clients": len(self._clients),
                    "up": self.up.snapshot(), "down": self.down.snapshot()}

    def start(self) -> "FaultProxy":
        self._thread = threading.Thread(target=self.run, name="fault-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop = True
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(2.0)

    def close(self) -> None:
        self.stop()
        for c in list(self._clients.values()):
            c.sock.close()
        self._clients.clear()
        self._by_fd.clear()
        self._sock.close()

    def watch_fd(self, fd: int, callback) -> None:
        """Call ``callback()`` from the loop whenever ``fd`` is readable (the CLI's stdin)."""
        self._extra_fds[fd] = callback

    # --- the loop ----------------------------------------------------------------------------------
    def run(self) -> None:
        while not self._stop:
            now = self.clock()
            timeout = 0.1
            if self._queue:
                timeout = min(timeout, max(0.0, self._queue[0][0] - now))
            for lane in (self.up, self.down):
                if lane.held is not None:
                    timeout = min(timeout, max(0.0, lane.held[3] + REORDER_HOLD_S - now))
            fds = [self._sock.fileno()] + list(self._by_fd) + list(self._extra_fds)
            try:
                readable, _, _ = select.select(fds, [], [], timeout)
            except (InterruptedError, ValueError, OSError):
                readable = []
            with self._lock:
                for fd in readable:
                    if fd == self._sock.fileno():
                        self._from_clients()
                    elif fd in self._by_fd:
                        self._from_upstream(self._by_fd[fd])
                self._deliver_due(self.clock())
                self._expire()
            for fd in readable:
                cb = self._extra_fds.get(fd)
                if cb is not None:
                    cb()

    # Both drains stop on a poll(0) of the socket, not on a second recv that fails with
    # BlockingIOError (as mavio.link does): one syscall a datagram, not two, when one is queued.
    def _from_clients(self) -> None:
        recvfrom = self._sock.recvfrom
        pending = self._pending
        while True:
            try:
                data, addr = recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            client = self._clients.get(addr)
            if client is None:
                client = self._new_client(addr)
            if client is not None:
                client.last = self.clock()
                self._submit(self.up, data, client.sock, None)
            if not pending(0):
                return

    def _from_upstream(self, client: _Client) -> None:
        recv = client.sock.recv
        pending = client.pending
        while True:
            try:
                data = recv(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return           # e.g. ICMP port unreachable while the server is down
            self._submit(self.down, data, self._sock, client.addr)
            if not pending(0):
                return

    def _new_client(self, addr) -> _Client | None:
        if len(self._clients) >= MAX_CLIENTS:
            oldest = min(self._clients.values(), key=lambda c: c.last)
            self._drop_client(oldest)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        _big_buffers(sock)
        try:
            sock.bind(("127.0.0.1" if self.upstream[0].startswith("127.") else "", 0))
            sock.connect(self.upstream)    # only the server's datagrams come back on it
        except OSError:
            sock.close()
            return None
        sock.setblocking(False)
        client = _Client(addr, sock)
        self._clients[addr] = client
        self._by_fd[sock.fileno()] = client
        return client

    def _drop_client(self, client: _Client) -> None:
        self._clients.pop(client.addr, None)
        self._by_fd.pop(client.sock.fileno(), None)
        client.sock.close()

    def _expire(self) -> None:
        now = self.clock()
        for c in [c for c in self._clients.values() if now - c.last > CLIENT_TIMEOUT_S]:
            self._drop_client(c)

    # --- faults ------------------------------------------------------------------------------------
    def _submit(self, lane: _Lane, data: bytes, sock, addr) -> None:
        now = self.clock()
        lane.counters["received"] += 1
        if self.on_datagram is not None:
            self.on_datagram(lane.name, data, now)
        f = lane.faults
        rng = lane.rng
        # one draw per fault and datagram, always in this order: a change of one fault's
        # value does not change the draws of the others (reproducible runs)
        r_loss, r_jit, r_dup, r_reo = rng.random(), rng.random(), rng.random(), rng.random()
        if r_loss < f.loss:
            lane.counters["dropped"] += 1
            return
        due = now + f.delay + f.jitter * r_jit
        if due < lane.last_due:
            due = lane.last_due          # first in, first out
        lane.last_due = due
        held = lane.held
        if held is None and r_reo < f.reorder:
            lane.held = (data, sock, addr, now)
            lane.counters["reordered"] += 1
            return
        self._push(due, lane, data, sock, addr)
        if r_dup < f.duplicate:
            lane.counters["duplicated"] += 1
            self._push(due, lane, data, sock, addr)
        if held is not None:
            lane.held = None
            self._push(due, lane, held[0], held[1], held[2])

    def _push(self, due, lane, data, sock, addr) -> None:
        self._seq += 1
        heapq.heappush(self._queue, (due, self._seq, lane, data, sock, addr))

    def _deliver_due(self, now: float) -> None:
        for lane in (self.up, self.down):
            held = lane.held
            if held is not None and now - held[3] >= REORDER_HOLD_S:
                lane.held = None
                self._push(now, lane, held[0], held[1], held[2])
        q = self._queue
        while q and q[0][0] <= now:
            _, _, lane, data, sock, addr = heapq.heappop(q)
            try:
                if addr is None:
                    sock.send(data)
                else:
                    sock.sendto(data, addr)
            except OSError:
                lane.counters["send_errors"] += 1
                continue
            lane.counters["delivered"] += 1
            lane.counters["bytes"] += len(data)
            if lane._parser is not None:
                lane.count_frames(data)


# --- command line ------------------------------------------------------------------------------------
def _faults_arg(text: str) -> Faults:
    try:
        return parse_faults(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _addr_arg(text: str) -> tuple[str, int]:
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quad-proxy", description="UDP relay with loss, delay, jitter, duplication "
                                "and reordering, for testing MAVLink links (docs/reliability.md).")
    p.add_argument("--listen", type=_addr_arg, required=True, metavar="HOST:PORT",
                   help="where clients send (the port they would use for the server)")
    p.add_argument("--upstream", type=_addr_arg, required=True, metavar="HOST:PORT",
                   help="the server's udpin address")
    p.add_argument("--up", type=_faults_arg, default=None, metavar="FAULTS", help="client -> server faults")
    p.add_argument("--down", type=_faults_arg, default=None, metavar="FAULTS", help="server -> client faults")
    p.add_argument("--both", type=_faults_arg, default=None, metavar="FAULTS",
                   help="faults of both directions, e.g. loss=0.05,jitter=20ms (--up/--down override)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mavlink", action="store_true", help="count the MAVLink frames per type in the stats")
    p.add_argument("--any-address", action="store_true", help="allow a non-loopback --listen address")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    up = args.up or args.both or Faults()
    down = args.down or args.both or Faults()
    try:
        proxy = FaultProxy(args.listen, args.upstream, up=up, down=down, seed=args.seed, mavlink=args.mavlink,
                           any_address=args.any_address)
    except (OSError, ValueError) as exc:
        print(f"quad-proxy: {exc}", file=sys.stderr)
        return 2

    def emit(obj) -> None:
        print(json.dumps(obj), flush=True)

    def on_line() -> None:
        line = sys.stdin.readline()
        if not line:                       # stdin closed: keep relaying, stop watching it
            proxy._extra_fds.pop(sys.stdin.fileno(), None)
            return
        words = line.split()
        try:
            if not words:
                return
            if words[0] == "stats":
                emit(proxy.stats())
            elif words[0] == "quit":
                proxy._stop = True
            elif words[0] == "set" and len(words) >= 3 and words[1] in ("up", "down", "both"):
                text = ",".join(words[2:])
                if words[1] in ("up", "both"):
                    proxy.set_faults(up=parse_faults(text, proxy.up.faults))
                if words[1] in ("down", "both"):
                    proxy.set_faults(down=parse_faults(text, proxy.down.faults))
                emit({"ok": True, "up": asdict(proxy.up.faults), "down": asdict(proxy.down.faults)})
            else:
                emit({"ok": False, "error": f"unknown command {line.strip()!r} (set up|down|both K=V,...; stats; quit)"})
        except ValueError as exc:
            emit({"ok": False, "error": str(exc)})

    def on_signal(signum, frame):
        proxy._stop = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        if sys.stdin is not None:
            proxy.watch_fd(sys.stdin.fileno(), on_line)
    except (OSError, ValueError):   # no usable stdin: the faults stay as given
        pass
    print(f"quad-proxy: {proxy.address[0]}:{proxy.address[1]} -> {proxy.upstream[0]}:{proxy.upstream[1]}, "
          f"up {asdict(up)}, down {asdict(down)}, seed {args.seed}", file=sys.stderr, flush=True)
    try:
        proxy.run()
    finally:
        emit(proxy.stats())
        proxy.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
