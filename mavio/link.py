"""MAVLink endpoints from pymavlink-style connection strings, with parsing at the edge.

Why not ``mavutil.mavlink_connection``: the BRIEF measured ``recv_match`` at ~35 us a tick over
parsing a raw socket's bytes, its ``udpin`` keeps every address that ever sent a datagram as a
client forever, and it binds with SO_REUSEADDR so a second process silently shares the port.
This module keeps the part of pymavlink that is good (the generated MAVLink encoder/decoder)
and owns the sockets:

* ``udpin:HOST:PORT``  bind and serve clients. A client is an address that sent a *valid*
  MAVLink frame; it is dropped after ``client_timeout`` seconds (wall clock) of silence, and
  with ``max_clients=1`` the latest sender replaces the previous one (a restarted peer) --
  or, with ``takeover_after=S``, only once the current one has been silent for S seconds:
  until then datagrams from any other address are dropped unread (``stats["rx_foreign"]``),
  so a stray or hostile sender cannot take a live peer's stream.
  The port is bound without SO_REUSEADDR, so a port another process holds is refused with
  :class:`PortInUseError` instead of being shared.
* ``udpout:HOST:PORT`` send to a fixed address from an ephemeral port; replies are read
  from that address only: the socket is connected to it, so the kernel drops anyone else's
  datagrams before they take room in the receive buffer (what would still get through is
  dropped unread and counted in ``stats["rx_foreign"]``).
* ``tcp:HOST:PORT`` (client), ``tcpin:HOST:PORT`` (server) and serial devices
  (``/dev/ttyUSB0[,BAUD]`` or ``serial:/dev/x:BAUD``) go through pymavlink's port classes,
  but frames are still parsed here.  A serial device that fails a read or a write (USB
  unplugged: the device stays "readable" and returns nothing) is closed and reported, and
  reopened by path on a later send or receive, with a back-off from 0.5 s doubling to 5 s,
  as MAVProxy does; meanwhile ``fileno()`` is -1, ``has_peer`` False and frames sent are
  dropped and counted (``stats["lost"]``, ``stats["reopened"]`` count the events).

Every frame sent or received can be appended to a :class:`mavio.tlog.TlogWriter`.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import sys
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402  (needs MAVLINK20 first)

__all__ = ["mavlink", "Link", "LinkError", "PortInUseError", "open_link", "parse_url", "Endpoint"]

_MAX_DATAGRAM = 65535
_V2, _V1 = mavlink.PROTOCOL_MARKER_V2, mavlink.PROTOCOL_MARKER_V1
_V2_HEADER, _V1_HEADER = mavlink.HEADER_LEN_V2, mavlink.HEADER_LEN_V1   # including the start marker
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_SERIAL_RETRY_S, _SERIAL_RETRY_MAX_S = 0.5, 5.0     # reopen back-off of a lost serial device


def _report_to_stderr(text: str) -> None:
    print(f"mavio: {text}", file=sys.stderr, flush=True)


BATCH_BYTES = 1400   # Link.write_frames: the largest datagram of several frames
YIELD_FRAMES = 8     # Link.between_frames: called after this many frames of one datagram


class LinkError(Exception):
    """A connection string or an endpoint that cannot be used."""


class PortInUseError(LinkError):
    """Another process already holds the UDP/TCP port we were asked to bind."""


@dataclass(frozen=True, slots=True)
class Endpoint:
    kind: str  # "udpin" | "udpout" | "tcp" | "tcpin" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200


def parse_url(url: str) -> Endpoint:
    """Parse a pymavlink connection string (``udpin:127.0.0.1:14580`` ...)."""
    if not isinstance(url, str) or not url:
        raise LinkError(f"empty connection string {url!r}")
    text = url.replace("://", ":")
    head, _, rest = text.partition(":")
    head = head.lower()
    if head in ("udpin", "udpout", "udp", "tcp", "tcpin"):
        host, sep, port_text = rest.rpartition(":")
        if not sep or not port_text.isdigit():
            raise LinkError(f"connection string {url!r}: expected {head}:HOST:PORT")
        port = int(port_text)
        if not 0 <= port <= 65535:
            raise LinkError(f"connection string {url!r}: port {port} out of range")
        kind = "udpin" if head == "udp" else head
        return Endpoint(kind, host or "127.0.0.1", port)
    if head == "serial":
        device, _, baud = rest.rpartition(":")
        if not device:
            device, baud = rest, "115200"
        if not baud.isdigit():
            raise LinkError(f"connection string {url!r}: bad baud rate {baud!r}")
        return Endpoint("serial", device=device, baud=int(baud))
    if text.startswith("/dev/") or text.startswith("COM"):
        device, _, baud = text.partition(",")
        return Endpoint("serial", device=device, baud=int(baud) if baud.isdigit() else 115200)
    raise LinkError(f"unsupported connection string {url!r} (use udpin:, udpout:, tcp:, tcpin: or a serial device)")


class Link:
    """One MAVLink endpoint. ``link.mav`` is the pymavlink encoder: ``link.mav.heartbeat_send(...)``.

    ``recv()`` returns the messages parsed from everything that has arrived; it never raises on
    bad bytes (they are counted in ``stats["rx_bad"]``).
    """

    def __init__(self, url: str, *, system: int, component: int, tlog=None,
                 client_timeout: float | None = 5.0, max_clients: int | None = None,
                 takeover_after: float | None = None, report=_report_to_stderr):
        self.url = url
        self.report = report     # report(text): a serial device lost or reopened
        self.endpoint = parse_url(url)
        self.tlog = tlog
        self.client_timeout = client_timeout
        self.max_clients = max_clients
        self.takeover_after = takeover_after if max_clients == 1 else None
        self.clients: dict[tuple[str, int], float] = {}
        self.stats = {"rx_frames": 0, "rx_bad": 0, "tx_frames": 0, "rx_bytes": 0, "tx_errors": 0,
                      "rx_foreign": 0}
        self._sock: socket.socket | None = None
        self._port = None  # pymavlink port object for tcp / serial
        self._serial_fd: int | None = None   # serial: written here, without blocking
        self._dest: tuple[str, int] | None = None
        self._last_sender: tuple[str, int] | None = None
        self._serial_retry_at: float | None = None    # serial device lost: when to try reopening
        self._serial_backoff = _SERIAL_RETRY_S
        if self.endpoint.kind == "serial":
            self.stats.update(lost=0, reopened=0)
        # lone_decoder(mav, datagram): the message of a datagram that is one frame of the type it
        # decodes, None for any other datagram (framed as usual); mavio.fastparse.FrameDecoder.lone
        self.lone_decoder = None
        # between_frames(): called after every YIELD_FRAMES frames decoded from one datagram (a
        # background reader sets os.sched_yield: a big datagram's parse then hands the CPU back
        # to a spinning lockstep program that yielded it, every ~40 us; groundstation.client)
        self.between_frames = None
        self.mav = mavlink.MAVLink(self, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self._open()

    # --- opening --------------------------------------------------------------------------
    def _open(self) -> None:
        ep = self.endpoint
        if ep.kind == "udpin":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                # Deliberately no SO_REUSEADDR: a port someone else holds is an error, not shared.
                sock.bind((ep.host, ep.port))
            except OSError as exc:
                sock.close()
                if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                    raise PortInUseError(f"UDP port {ep.host}:{ep.port} is already in use by another process") from exc
                raise LinkError(f"cannot bind {self.url}: {exc}") from exc
            sock.setblocking(False)
            self._sock = sock
            self._watch(sock)
        elif ep.kind == "udpout":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
            try:
                self._dest = (socket.gethostbyname(ep.host), ep.port)
            except OSError as exc:
                sock.close()
                raise LinkError(f"cannot resolve {self.url}: {exc}") from exc
            # A loopback peer gets a loopback source address: nothing leaves the machine.
            sock.bind(("127.0.0.1" if self._dest[0].startswith("127.") else "", 0))
            try:
                # connected: the kernel drops datagrams from anyone but the peer before they take
                # room in the receive buffer (a flood of strangers cannot starve the peer's stream)
                sock.connect(self._dest)
            except OSError as exc:
                sock.close()
                raise LinkError(f"cannot use {self.url}: {exc}") from exc
            self._sock = sock
            self._watch(sock)
        else:
            self._open_port()

    def _watch(self, sock: socket.socket) -> None:
        """``self._pending(0)``: non-empty while a datagram (or an error to report) is queued."""
        poller = select.poll()
        poller.register(sock.fileno(), select.POLLIN)
        self._pending = poller.poll

    def _open_port(self) -> None:
        """tcp / tcpin / serial through pymavlink's port classes (again after a serial loss)."""
        ep = self.endpoint
        from pymavlink import mavutil  # only for tcp / serial ports

        try:
            if ep.kind == "serial":
                conn = mavutil.mavserial(ep.device, baud=ep.baud, autoreconnect=True)
            elif ep.kind == "tcp":
                conn = mavutil.mavtcp(f"{ep.host}:{ep.port}", autoreconnect=True, retries=3)
            else:
                conn = mavutil.mavtcpin(f"{ep.host}:{ep.port}")
        except Exception as exc:  # pymavlink raises many kinds here
            raise LinkError(f"cannot open {self.url}: {exc}") from exc
        self._port = conn
        if ep.kind == "serial" and getattr(conn, "fd", None) is not None:
            # pyserial's write waits until the bytes are out: a peer that stops reading a
            # pseudo-terminal (or a stalled USB adapter) would freeze our loop, SIGTERM
            # included.  Non-blocking instead: what does not fit is dropped and counted,
            # as a UART drops it (the receiver resynchronises on the next frame).
            self._serial_fd = conn.fd
            os.set_blocking(conn.fd, False)

    # --- file protocol used by pymavlink's MAVLink.send ------------------------------------
    def write(self, buf: bytes) -> None:
        self.stats["tx_frames"] += 1
        if self.tlog is not None:
            self.tlog.write(buf)
        if self._sock is not None:
            if self._dest is not None:
                self._send_connected(buf)
            else:
                for addr in self.live_clients():
                    self._sendto(buf, addr)
        elif self._serial_fd is not None:
            try:
                if os.write(self._serial_fd, buf) < len(buf):
                    self.stats["tx_errors"] += 1
            except BlockingIOError:   # buffer full: dropped, as a UART drops it
                self.stats["tx_errors"] += 1
            except OSError as exc:    # EIO, ENXIO: the device is gone
                self.stats["tx_errors"] += 1
                self._serial_lost(exc)
        elif self._serial_retry_at is not None:
            self.stats["tx_errors"] += 1      # lost: dropped until the device is back
            self._serial_reopen_due()
        elif self._port is not None:
            try:
                self._port.write(buf)
            except Exception:
                self.stats["tx_errors"] += 1

    def write_frames(self, frames: list) -> None:
        """Several frames out together: on UDP one datagram (to each client) instead of one a
        frame, so one send and one wake-up of each reader (PX4 fills its datagrams the same way;
        every MAVLink parser reads a datagram's frames in order); the tlog still gets each frame,
        with its own timestamp. Other links write them one after the other (a byte stream)."""
        if self._sock is None or len(frames) < 2:
            for buf in frames:
                self.write(buf)
            return
        self.stats["tx_frames"] += len(frames)
        if self.tlog is not None:
            for buf in frames:
                self.tlog.write(buf)
        clients = None if self._dest is not None else self.live_clients()
        i, n = 0, len(frames)
        while i < n:     # datagrams of at most BATCH_BYTES (under an Ethernet MTU: no IP fragments)
            j, size = i + 1, len(frames[i])
            while j < n and size + len(frames[j]) <= BATCH_BYTES:
                size += len(frames[j])
                j += 1
            buf = b"".join(frames[i:j])
            i = j
            if clients is None:
                self._send_connected(buf)
            else:
                for addr in clients:
                    self._sendto(buf, addr)

    def _send_connected(self, buf: bytes) -> None:
        """``_sendto(buf, self._dest)`` on the connected udpout socket: ``send``, without the
        address to convert every frame (the lockstep's command, 0.2 us); the same errors."""
        try:
            self._sock.send(buf)
        except ConnectionRefusedError:
            # the peer's last "port unreachable" reported on this send, which then did not go out
            try:
                self._sock.send(buf)
            except OSError:
                self.stats["tx_errors"] += 1
        except OSError:
            self.stats["tx_errors"] += 1

    def _sendto(self, buf: bytes, addr) -> None:
        try:
            self._sock.sendto(buf, addr)
        except ConnectionRefusedError:
            # a connected udpout reports the peer's last "port unreachable" on this send, which
            # then did not go out: once more (a peer that has just come up gets it)
            try:
                self._sock.sendto(buf, addr)
            except OSError:
                self.stats["tx_errors"] += 1
        except OSError:
            # Nobody listening, buffer full: a real link just loses the frame.
            self.stats["tx_errors"] += 1

    def send(self, msg) -> None:
        """Pack and send a pymavlink message object."""
        self.mav.send(msg)

    def send_to(self, msg, addr) -> None:
        """Send to one udpin client only (a reply that concerns nobody else)."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats["tx_frames"] += 1
        if self.tlog is not None:
            self.tlog.write(buf)
        self._sendto(buf, addr)

    # --- clients ---------------------------------------------------------------------------
    def live_clients(self) -> list[tuple[str, int]]:
        if self.client_timeout is None:
            return list(self.clients)
        now = time.monotonic()
        stale = [a for a, t in self.clients.items() if now - t > self.client_timeout]
        for a in stale:
            del self.clients[a]
        return list(self.clients)

    @property
    def has_peer(self) -> bool:
        return self._dest is not None or self._port is not None or bool(self.live_clients())

    @property
    def last_sender(self):
        return self._last_sender

    def _peer_live(self) -> bool:
        """Single-client mode: the current client was heard within ``takeover_after``."""
        if not self.clients:
            return False
        return time.monotonic() - max(self.clients.values()) < self.takeover_after

    def _register(self, addr) -> None:
        if self.max_clients == 1 and addr not in self.clients:
            self.clients.clear()
        elif self.max_clients and len(self.clients) >= self.max_clients and addr not in self.clients:
            oldest = min(self.clients, key=self.clients.get)
            del self.clients[oldest]
        self.clients[addr] = time.monotonic()

    # --- receiving -------------------------------------------------------------------------
    def set_rcvbuf(self, size: int) -> int:
        """Ask for a UDP receive buffer of ``size`` bytes (the kernel caps it at
        net.core.rmem_max and doubles it for its bookkeeping); the size it gave, 0 off UDP."""
        if self._sock is None:
            return 0
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(size))
        except OSError:
            pass
        return self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    def rx_drops(self) -> int | None:
        """Datagrams the kernel dropped for this UDP socket (its receive buffer full): the
        ``drops`` column of /proc/net/udp for the socket's inode; None where it cannot be read."""
        if self._sock is None:
            return None
        try:
            inode = str(os.fstat(self._sock.fileno()).st_ino)
            with open("/proc/net/udp") as fh:
                next(fh)
                for line in fh:
                    cols = line.split()
                    if len(cols) > 12 and cols[9] == inode:
                        return int(cols[-1])
        except (OSError, ValueError, StopIteration):
            return None
        return None

    def fileno(self) -> int:
        if self._sock is not None:
            return self._sock.fileno()
        return self._port.fd if self._port is not None else -1

    def wait(self, timeout: float) -> bool:
        """Block up to ``timeout`` s until data is readable."""
        fd = self.fileno()
        if fd < 0:
            time.sleep(timeout)
            return False
        try:
            readable, _, _ = select.select([fd], [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return False
        return bool(readable)

    def recv(self, timeout: float = 0.0, drain: bool = True) -> list:
        """All messages that have arrived (waiting up to ``timeout`` s for the first datagram).
        ``drain=False`` (UDP): those of the first datagram that has any, without asking the
        socket for more (the lockstep's sample is answered first); the rest stays readable."""
        if self._serial_retry_at is not None:
            self._serial_reopen_due()
        if timeout > 0 and not self.wait(timeout):
            return []
        out: list = []
        if self._sock is not None:
            recvfrom = self._sock.recvfrom
            pending = self._pending
            dest = self._dest
            while True:
                try:
                    data, addr = recvfrom(_MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # e.g. ICMP port unreachable reported on a later call
                if dest is not None:
                    foreign = addr != dest
                else:
                    foreign = self.takeover_after is not None and addr not in self.clients and self._peer_live()
                if foreign:
                    self.stats["rx_foreign"] += 1
                else:
                    # A UDP datagram carries whole frames: each is framed here on its own (nothing a
                    # previous truncated or hostile datagram left can swallow the frames of this one)
                    msgs = self._parse_lone(data) if self.lone_decoder is not None else None
                    if msgs is None:
                        msgs = self._parse_datagram(data)
                    if msgs:
                        self._last_sender = addr
                        if dest is None:
                            self._register(addr)
                        for m in msgs:
                            m._link_addr = addr  # which client sent it (for replies)
                        out.extend(msgs)
                        if not drain:
                            break                # the rest for the next call (the fd stays readable)
                # Drained when nothing more is queued: a poll(0), not a second recvfrom that
                # fails with BlockingIOError (the lockstep's one datagram a tick; bench/bench_rx.py)
                if not pending(0):
                    break
        elif self._port is not None:
            try:
                data = self._port.recv(4096)
            except Exception as exc:
                data = b""
                if self.endpoint.kind == "serial":
                    # pyserial: "readiness to read but returned no data" (unplugged) or EIO;
                    # the fd would stay readable and a select loop spin on it forever
                    self._serial_lost(exc)
            if data:
                out.extend(self._parse(data))
        return out

    # --- a lost serial device ----------------------------------------------------------------
    def _serial_lost(self, exc: BaseException) -> None:
        """Close the device and report it; it is reopened by path after the back-off."""
        self.stats["lost"] += 1
        self._close_port()
        self._reset_parser()        # a frame cut by the loss is not glued to the next bytes
        self._serial_backoff = _SERIAL_RETRY_S
        self._serial_retry_at = time.monotonic() + self._serial_backoff
        self.report(f"serial {self.endpoint.device}: lost ({exc}); closed, reopening every "
                    f"{_SERIAL_RETRY_S:g}..{_SERIAL_RETRY_MAX_S:g} s")

    def _serial_reopen_due(self) -> None:
        if time.monotonic() < self._serial_retry_at:
            return
        try:
            self._open_port()
        except LinkError:
            self._serial_backoff = min(2.0 * self._serial_backoff, _SERIAL_RETRY_MAX_S)
            self._serial_retry_at = time.monotonic() + self._serial_backoff
            return
        self._serial_retry_at = None
        self.stats["reopened"] += 1
        self.report(f"serial {self.endpoint.device}: reopened")

    def _reset_parser(self) -> None:
        mav = self.mav
        if mav.buf_len():
            self.stats["rx_bad"] += 1
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def _parse_datagram(self, data: bytes) -> list:
        """The frames of one datagram, decoded by pymavlink's ``MAVLink.decode`` (CRC, signature
        and unsigned-frame policy, payload), framed here: pymavlink's byte-stream parser
        (``parse_buffer``) costs as much again as the decoding, and a datagram needs no stream
        state.  Same outcomes as ``parse_buffer`` with robust parsing: a bad prefix is skipped to
        the next start marker, a frame failing its CRC or signature is dropped, a truncated tail
        is dropped; each counts once in ``stats["rx_bad"]``."""
        mav = self.mav
        stats = self.stats
        n = len(data)
        stats["rx_bytes"] += n
        mav.total_bytes_received += n
        decode = mav.decode
        tlog = self.tlog
        between = self.between_frames
        out = []
        i = 0
        while i < n:
            marker = data[i]
            if marker == _V2:
                if i + _V2_HEADER > n:
                    stats["rx_bad"] += 1
                    break
                flags = data[i + 2]
                end = i + _V2_HEADER + 2 + data[i + 1] + (_SIGNATURE_LEN if flags & _SIGNED else 0)
            elif marker == _V1:
                if i + _V1_HEADER > n:
                    stats["rx_bad"] += 1
                    break
                flags = 0
                end = i + _V1_HEADER + 2 + data[i + 1]
            else:
                i += 1
                while i < n and data[i] != _V2 and data[i] != _V1:
                    i += 1
                stats["rx_bad"] += 1
                mav.total_receive_errors += 1
                continue
            if end > n:
                stats["rx_bad"] += 1
                break
            frame = bytearray(data[i:end])   # decode() appends to a slice of it: a bytearray
            i = end
            if flags & ~_SIGNED:
                stats["rx_bad"] += 1         # an incompatibility flag we do not know
                continue
            try:
                m = decode(frame)
            except Exception:                # MAVError: CRC, signature, payload
                stats["rx_bad"] += 1
                mav.total_receive_errors += 1
                continue
            if tlog is not None:
                tlog.write(frame)
            out.append(m)
            if between is not None and not len(out) % YIELD_FRAMES and i < n:
                between()
        if out:   # the decoded frames counted once a datagram (each is in ``out``)
            mav.total_packets_received += len(out)
            stats["rx_frames"] += len(out)
        return out

    def _parse_lone(self, data: bytes) -> list | None:
        """``_parse_datagram(data)`` for a datagram of one frame that ``lone_decoder`` takes (the
        lockstep's lone HIL_SENSOR: no framing loop, no copy), with its counts; None otherwise."""
        if self.tlog is not None:
            return None                      # a tlog records each frame: the framing loop does it
        mav = self.mav
        try:
            m = self.lone_decoder(mav, data)
        except Exception:                    # MAVError: CRC, signature, payload
            m = False
        if m is None:
            return None
        stats = self.stats
        n = len(data)
        stats["rx_bytes"] += n
        mav.total_bytes_received += n
        if m is False:
            stats["rx_bad"] += 1
            mav.total_receive_errors += 1
            return []
        mav.total_packets_received += 1
        stats["rx_frames"] += 1
        return [m]

    def _parse(self, data: bytes) -> list:
        self.stats["rx_bytes"] += len(data)
        try:
            msgs = self.mav.parse_buffer(data)
        except Exception:
            # robust_parsing should prevent this; a hostile frame must never kill the caller
            self.stats["rx_bad"] += 1
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            return []
        if not msgs:
            return []
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.stats["rx_bad"] += 1
                continue
            self.stats["rx_frames"] += 1
            if self.tlog is not None:
                self.tlog.write(m.get_msgbuf())
            good.append(m)
        return good

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._close_port()
        self._serial_retry_at = None

    def _close_port(self) -> None:
        if self._port is not None:
            self._serial_fd = None
            try:
                self._port.close()
            except Exception:
                pass
            self._port = None


def open_link(url: str, *, system: int, component: int, **kwargs) -> Link:
    """Open an endpoint; raises :class:`LinkError` / :class:`PortInUseError` with a clear message."""
    return Link(url, system=system, component=component, **kwargs)
