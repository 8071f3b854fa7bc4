"""A MAVLink client for the ground station over a mavio endpoint.

One :class:`MavClient` per link (the autopilot's GCS link, the SITL's control link). A
background thread receives every frame (recording it to the tlog if one is given), keeps the
latest message of each (system, type), and sends our HEARTBEAT (MAV_TYPE_GCS) at 1 Hz: the
first one goes out before anything else, so a ``udpin`` server starts serving us at once.

Request/response helpers (commands with COMMAND_ACK, the parameter protocol, the mission
upload) block the caller with timeouts and retries and raise :class:`GcsError` with a
message an operator can act on.
"""

from __future__ import annotations

import collections
import math
import os
import queue
import struct
import threading
import time
from dataclasses import dataclass

from mavio import fastparse
from mavio.link import LinkError, mavlink, open_link
from mavio.signing import enable_signing

__all__ = [
    "GcsError", "NoVehicleError", "CommandDenied", "MavClient", "mode_name", "mode_custom",
    "MODES", "GCS_SYSTEM", "GCS_COMPONENT", "AUTOPILOT_SYSTEM", "SIM_SYSTEM", "TARGET_SYSTEM",
    "ParamValue", "PREARM_BIT",
]

GCS_SYSTEM, GCS_COMPONENT = 255, 190
# MAVLink 2 signing: the key every MavClient signs with unless given one (quad-gcs --signing-key)
DEFAULT_SIGNING_KEY = None
AUTOPILOT_SYSTEM, SIM_SYSTEM, TARGET_SYSTEM = 1, 200, 201

# PX4 custom_mode numbering (BRIEF): custom_mode = main << 16 | sub << 24, main 4 = AUTO.
PX4_MAIN_AUTO = 4
MODES = {"STANDBY": 1, "TAKEOFF": 2, "HOLD": 3, "LAND": 6, "TRACK": 8}  # name -> AUTO sub mode
_SUB_TO_NAME = {sub: name for name, sub in MODES.items()}
PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def mode_custom(name: str) -> int:
    return PX4_MAIN_AUTO << 16 | MODES[name] << 24


def mode_name(custom_mode: int) -> str:
    """Our mode name for a PX4 custom_mode; anything else is ``UNKNOWN(n)``."""
    custom_mode = int(custom_mode)
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main == PX4_MAIN_AUTO and custom_mode & 0xFFFF == 0 and sub in _SUB_TO_NAME:
        return _SUB_TO_NAME[sub]
    return f"UNKNOWN({custom_mode})"


class GcsError(Exception):
    """A ground-station operation failed; the message says why."""


class NoVehicleError(GcsError):
    pass


class CommandDenied(GcsError):
    pass


@dataclass(frozen=True, slots=True)
class ParamValue:
    name: str
    value: float
    index: int
    count: int


_RESULT_NAMES = {v.name: k for k, v in mavlink.enums["MAV_RESULT"].items()}
_RESULT_BY_VALUE = {k: v.name for k, v in mavlink.enums["MAV_RESULT"].items()}
_MISSION_RESULT = {k: v.name for k, v in mavlink.enums["MAV_MISSION_RESULT"].items()}
_CMD_NAMES = {k: v.name for k, v in mavlink.enums["MAV_CMD"].items()}


def result_name(result: int) -> str:
    return _RESULT_BY_VALUE.get(result, str(result)).replace("MAV_RESULT_", "")


def mission_result_name(result: int) -> str:
    return _MISSION_RESULT.get(result, str(result)).replace("MAV_MISSION_", "")


def command_name(cmd: int) -> str:
    return _CMD_NAMES.get(cmd, str(cmd)).replace("MAV_CMD_", "")


_LINK_IDS = iter(range(1, 1 << 30))


def _link_id() -> int:
    """1..255, different for each client of this process and (mostly) from other processes."""
    return (os.getpid() * 7 + next(_LINK_IDS)) % 255 + 1


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


# The high-rate streams a ground station records but reads only now and then (the autopilot's
# telemetry, quad-sitl's per-tick truth copies): their frames are checked on arrival (framing,
# CRC, signature: mavio.fastparse, in the link's order and with its counters) and recorded, and
# unpacked into a message only when something asks (get(), a listener): ~70 % of quad-gcs run's
# frames, whose report is computed from the tlogs afterwards (docs/groundstation.md).
LAZY_TYPES = (mavlink.MAVLink_hil_state_quaternion_message, mavlink.MAVLink_local_position_ned_message,
              mavlink.MAVLink_attitude_message, mavlink.MAVLink_global_position_int_message,
              mavlink.MAVLink_estimator_status_message, mavlink.MAVLink_landing_target_message,
              mavlink.MAVLink_camera_image_captured_message)


_sched_yield = getattr(os, "sched_yield", None) or (lambda: None)


def _yield_to_others() -> None:
    """This thread (Linux: the calling thread only; not the process, nor its children) in
    SCHED_BATCH: the kernel does not let its wake-ups preempt a running task, so a reader woken
    by a datagram waits for a free CPU or the next scheduler tick (a few ms at most) instead of
    taking the CPU of a spinning lockstep program; it keeps its fair share of CPU time, so it
    still reads everything (the socket's receive buffer holds the wait: RCVBUF_BYTES). Needs no
    privilege; where it is not available, nothing changes."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        pass


# The ground station's receive buffers: what arrives while its reader waits for a CPU (SCHED_BATCH
# above; a busy machine) must fit. 1 MB (the kernel caps it at net.core.rmem_max) holds ~1000
# datagrams, ~1 s of a flight's copies and telemetry at 20x real time (a 212 KB default ~200).
RCVBUF_BYTES = 1 << 20

# A background reader (quad-gcs run's) wakes on this wall period and drains what is queued, rather
# than once per datagram: woken by each of ~600-900 datagrams a wall second, its runs (~57 us of CPU
# each, mostly the wake-up) held the CPU a spinning lockstep program had yielded to it when that
# program's message came (the hand-offs' tails, docs/performance.md, WAKE9). On the period it
# wakes ~1/10 as often, and its senders' sendto wakes nobody. It yields between datagrams, so a
# program that yielded to it gets its CPU back within one datagram's work. While the caller waits
# for a reply (a listener registered: a command's COMMAND_ACK, the parameter and mission protocols)
# it reads per datagram as before, woken at once by listen(): a mission upload's ~200 round trips
# must not each wait for a period (they did in a first form: the target then stood still for ~20 s
# of simulated time after TRACK, and the report's RMS fell from ~0.037 to ~0.032 m). The tlog gets
# the same frames in the same order. $QUADTRACK_GCS_DRAIN_MS overrides it (0: always per datagram).
DRAIN_PERIOD_S = 0.01


def _drain_period() -> float:
    text = os.environ.get("QUADTRACK_GCS_DRAIN_MS")
    if text is None:
        return DRAIN_PERIOD_S
    try:
        value = float(text)
    except ValueError:
        raise GcsError(f"QUADTRACK_GCS_DRAIN_MS={text!r}: expected milliseconds, 0..100") from None
    if not 0.0 <= value <= 100.0:
        raise GcsError(f"QUADTRACK_GCS_DRAIN_MS={text!r}: expected milliseconds, 0..100")
    return value / 1000.0


class MavClient:
    """Ground-station side of one MAVLink link."""

    HEARTBEAT_PERIOD = 1.0

    def __init__(self, url: str, *, tlog=None, name: str = "vehicle", signing_key=None,
                 background: bool = False, drain_period: float | None = None):
        self.url = url
        self.name = name
        # the reader's wake-ups: per datagram (0), or a drain every drain_period s (DRAIN_PERIOD_S)
        if drain_period is None:
            drain_period = _drain_period() if background else 0.0
        if not 0.0 <= drain_period <= 0.1:
            raise GcsError(f"drain period {drain_period!r} s: expected 0..0.1 s")
        self.drain_period = float(drain_period)
        self.wakeups = 0            # the reader's runs that found something to read
        try:
            self.link = open_link(url, system=GCS_SYSTEM, component=GCS_COMPONENT, tlog=tlog)
        except LinkError as exc:
            raise GcsError(str(exc)) from None
        self.link.set_rcvbuf(RCVBUF_BYTES)
        key = signing_key if signing_key is not None else DEFAULT_SIGNING_KEY
        if key is not None:
            # a link id of our own: several quad-gcs processes (system 255, component 190) can
            # talk to one vehicle without their signed streams looking like replays of each other
            enable_signing(self.link, key, _link_id())
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._listeners: list[tuple[object, queue.Queue]] = []
        self.latest: dict[tuple[int, str], object] = {}
        self.heard: dict[int, float] = {}  # system -> wall time of its last heartbeat
        self.statustexts: collections.deque = collections.deque(maxlen=50)
        self._chunks: dict[int, tuple[int, dict[int, str]]] = {}
        self.rx_count = 0
        self._seq: dict[tuple[int, int], int] = {}
        self.lost_frames = 0
        self.received_frames = 0
        self._stop = threading.Event()
        self._wake = threading.Event()      # ends a drain period early: a listener, close()
        # checked on arrival, unpacked on demand (LAZY_TYPES; a MAVLink 1 frame is decoded as before)
        fastparse.install(self.link.mav, *LAZY_TYPES, deferred=LAZY_TYPES)
        if self.drain_period > 0.0:
            # a held telemetry datagram (~25 frames) is parsed in steps of Link.YIELD_FRAMES frames,
            # the CPU offered back between them, as between datagrams (_drain)
            self.link.between_frames = _sched_yield
        self.background = background
        self._thread = threading.Thread(target=self._run, name=f"mav-{name}", daemon=True)
        self._next_heartbeat = 0.0
        self._send_heartbeat()
        self._thread.start()

    # --- I/O thread --------------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        with self._send_lock:
            self.link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
        self._next_heartbeat = time.monotonic() + self.HEARTBEAT_PERIOD

    def _run(self) -> None:
        if self.background:
            _yield_to_others()
        while not self._stop.is_set():
            if self.drain_period > 0.0 and not self._listeners:
                self._wake.wait(self.drain_period)    # a timed sleep (listen(), close() end it at once)
                self._wake.clear()
                if self._stop.is_set():
                    break                             # close() reads what is left, in order
                self._drain()
            else:                                     # per datagram: nothing to drain, or a reply awaited
                try:
                    msgs = self.link.recv(timeout=0.05)
                except Exception:  # a closed socket during shutdown
                    if self._stop.is_set():
                        break
                    msgs = []
                if msgs:
                    self.wakeups += 1
                for msg in msgs:
                    self._handle(msg)
            if time.monotonic() >= self._next_heartbeat and not self._stop.is_set():
                try:
                    self._send_heartbeat()
                except Exception:
                    pass

    def _drain(self) -> None:
        """Everything queued, a datagram at a time (its frames in order), yielding the CPU
        between datagrams to whoever waits for it (a lockstep program that yielded to us)."""
        recv = self.link.recv
        first = True
        while not self._stop.is_set():
            try:
                msgs = recv(drain=False)
            except Exception:  # a closed socket during shutdown
                return
            if not msgs:
                return
            if first:
                self.wakeups += 1
                first = False
            else:
                _sched_yield()
            for msg in msgs:
                self._handle(msg)

    def _handle(self, msg) -> None:
        mtype = msg.get_type()
        if type(msg) is fastparse.Pending:
            frame = msg.get_msgbuf()       # checked MAVLink 2: seq, system, component at 4, 5, 6
            seq, system, component = frame[4], frame[5], frame[6]
        else:
            system = msg.get_srcSystem()
            component = msg.get_srcComponent()
            seq = msg.get_seq()
        key = (system, component)
        last = self._seq.get(key)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap < 128:  # a larger "gap" is a restart or reordering, not loss
                self.lost_frames += gap
        self._seq[key] = seq
        self.received_frames += 1
        with self._state_lock:
            self.latest[(system, mtype)] = msg
            if mtype == "HEARTBEAT":
                self.heard[system] = time.monotonic()
            elif mtype == "STATUSTEXT":
                text = self._reassemble(system, msg)
                if text is not None:
                    self.statustexts.append((time.monotonic(), system, text))
            listeners = list(self._listeners)
        if listeners and type(msg) is fastparse.Pending:
            msg = self._unpack(msg)        # a listener sees messages, as before
            if msg is None:
                return
        for predicate, q in listeners:
            try:
                if predicate(msg):
                    q.put(msg)
            except Exception:
                pass

    def _reassemble(self, system: int, msg) -> str | None:
        """MAVLink 2 STATUSTEXT chunks (same ``id``, ``chunk_seq`` 0, 1, ...) joined into one
        text; a chunk shorter than 50 characters (or an empty one) ends the text."""
        text = msg.text
        chunk_id = getattr(msg, "id", 0)
        if not chunk_id:
            return text
        pending = self._chunks.get(system)
        flushed = None
        if pending is not None and pending[0] != chunk_id:
            flushed = "".join(pending[1][k] for k in sorted(pending[1]))  # never terminated
            self.statustexts.append((time.monotonic(), system, flushed))
            pending = None
        if pending is None:
            pending = self._chunks[system] = (chunk_id, {})
        pending[1][int(getattr(msg, "chunk_seq", 0))] = text
        if len(text) < 50:
            del self._chunks[system]
            return "".join(pending[1][k] for k in sorted(pending[1]))
        return None

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)
        if not self._thread.is_alive():
            # what arrived before we were asked to stop is recorded too (nothing lost in the tlog)
            try:
                for msg in self.link.recv():
                    self._handle(msg)
            except Exception:
                pass
        self.link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- sending -------------------------------------------------------------------------------
    def send(self, msg) -> None:
        with self._send_lock:
            self.link.send(msg)

    def send_fn(self, name: str, *args, **kwargs) -> None:
        with self._send_lock:
            getattr(self.link.mav, name + "_send")(*args, **kwargs)

    # --- waiting -------------------------------------------------------------------------------
    def listen(self, predicate):
        """Register a listener; returns a queue that receives every message matching it."""
        q: queue.Queue = queue.Queue()
        with self._state_lock:
            self._listeners.append((predicate, q))
        self._wake.set()          # a draining reader reads per datagram from now on (the reply is prompt)
        return q

    def unlisten(self, q) -> None:
        with self._state_lock:
            self._listeners = [(p, x) for p, x in self._listeners if x is not q]

    def wait_for(self, predicate, timeout: float):
        """The first message matching ``predicate`` within ``timeout`` s, else None."""
        q = self.listen(predicate)
        try:
            return q.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None
        finally:
            self.unlisten(q)

    def wait_state(self, check, timeout: float, period: float = 0.05):
        """Poll ``check()`` (over the latest messages) until it returns a truthy value."""
        deadline = time.monotonic() + timeout
        while True:
            value = check()
            if value:
                return value
            if time.monotonic() >= deadline:
                return None
            time.sleep(period)

    def get(self, system: int, mtype: str):
        with self._state_lock:
            msg = self.latest.get((system, mtype))
            if type(msg) is fastparse.Pending:
                msg = self._unpack(msg)
                self.latest[(system, mtype)] = msg   # unpacked once, however often asked
            return msg

    @staticmethod
    def _unpack(pending):
        """The message of a checked frame (None: its payload cannot be instantiated, which an
        eager decode would have dropped and counted as bad: the same outcome, later)."""
        try:
            return pending.message()
        except fastparse.FrameRejected:
            return None

    def alive(self, system: int, within: float = 3.0) -> bool:
        t = self.heard.get(system)
        return t is not None and time.monotonic() - t <= within

    def wait_heartbeat(self, system: int, timeout: float = 3.0, what: str | None = None):
        if self.wait_state(lambda: self.alive(system, timeout + 1.0), timeout) is None:
            who = what or f"system {system}"
            raise NoVehicleError(f"no {who} on {self.url}: no HEARTBEAT from system {system} within {timeout:g} s")
        return self.get(system, "HEARTBEAT")

    def texts_since(self, t0: float, system: int | None = None) -> list[str]:
        with self._state_lock:
            return [text for t, s, text in self.statustexts if t >= t0 and (system is None or s == system)]

    # --- vehicle state helpers -----------------------------------------------------------------
    def mode(self, system: int = AUTOPILOT_SYSTEM) -> str | None:
        hb = self.get(system, "HEARTBEAT")
        return None if hb is None else mode_name(hb.custom_mode)

    def armed(self, system: int = AUTOPILOT_SYSTEM) -> bool | None:
        hb = self.get(system, "HEARTBEAT")
        return None if hb is None else bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def prearm_ok(self, system: int = AUTOPILOT_SYSTEM) -> bool | None:
        st = self.get(system, "SYS_STATUS")
        if st is None:
            return None
        return bool(st.onboard_control_sensors_health & PREARM_BIT) and bool(st.onboard_control_sensors_present & PREARM_BIT)

    # --- commands ------------------------------------------------------------------------------
    def command(self, command: int, params=(), *, system: int = AUTOPILOT_SYSTEM, component: int = 1,
                timeout: float = 1.0, retries: int = 3, in_progress_timeout: float = 10.0) -> int:
        """COMMAND_LONG with unused params NaN; waits for the COMMAND_ACK (retrying with
        ``confirmation`` counting up). Returns MAV_RESULT_ACCEPTED or raises CommandDenied /
        GcsError (timeout) with the STATUSTEXT reason when one arrived."""
        p = [float(x) for x in params] + [math.nan] * (7 - len(params))
        t0 = time.monotonic()
        q = self.listen(lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == system
                        and m.command == command)
        try:
            ack = None
            for attempt in range(retries + 1):
                self.send_fn("command_long", system, component, command, attempt, *p)
                try:
                    ack = q.get(timeout=timeout)
                except queue.Empty:
                    continue
                deadline = time.monotonic() + in_progress_timeout
                while ack.result == mavlink.MAV_RESULT_IN_PROGRESS and time.monotonic() < deadline:
                    try:
                        ack = q.get(timeout=deadline - time.monotonic())
                    except queue.Empty:
                        break
                break
        finally:
            self.unlisten(q)
        name = command_name(command)
        if ack is None:
            raise GcsError(f"{name}: no COMMAND_ACK from system {system} after {retries + 1} tries "
                           f"({timeout:g} s each)")
        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
            time.sleep(0.15)  # the reason's STATUSTEXT may follow the ACK
            reason = self._reason(t0, system)
            raise CommandDenied(f"{name} {result_name(ack.result)}" + (f": {reason}" if reason else ""))
        return ack.result

    def _reason(self, t0: float, system: int) -> str:
        texts = list(dict.fromkeys(self.texts_since(t0, system)))  # retries repeat the same refusal
        return "; ".join(texts[-2:])

    def _param_reply(self, system: int, name: str):
        """A queue of the PARAM_VALUEs of ``name`` and of STATUSTEXTs that mention it (a refusal)."""
        return self.listen(lambda m: m.get_srcSystem() == system and (
            (m.get_type() == "PARAM_VALUE" and self._param_id(m) == name)
            or (m.get_type() == "STATUSTEXT" and name in m.text)))

    @staticmethod
    def _next_param_value(q, timeout: float):
        """The next PARAM_VALUE from ``q`` within ``timeout``; None after a STATUSTEXT or timeout.
        A STATUSTEXT naming the parameter that comes with no PARAM_VALUE (unknown name)
        ends the wait early: a short grace lets a PARAM_VALUE that follows it arrive."""
        deadline = time.monotonic() + timeout
        text_seen = False
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None, text_seen
            try:
                m = q.get(timeout=remaining)
            except queue.Empty:
                return None, text_seen
            if m.get_type() == "PARAM_VALUE":
                return m, text_seen
            text_seen = True
            deadline = min(deadline, time.monotonic() + 0.2)

    # --- parameters ----------------------------------------------------------------------------
    @staticmethod
    def _param_id(msg) -> str:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return pid.rstrip("\x00")

    def param_get(self, name: str, *, system: int = AUTOPILOT_SYSTEM, component: int = 1,
                  timeout: float = 0.7, retries: int = 3) -> ParamValue:
        name = self._check_name(name)
        q = self._param_reply(system, name)
        t0 = time.monotonic()
        try:
            for _ in range(retries + 1):
                self.send_fn("param_request_read", system, component, name.encode(), -1)
                m, refused = self._next_param_value(q, timeout)
                if m is not None:
                    return ParamValue(name, float(m.param_value), m.param_index, m.param_count)
                if refused:
                    break
        finally:
            self.unlisten(q)
        self._require_peer(system)
        reason = self._reason(t0, system)
        raise GcsError(f"unknown parameter {name} (no PARAM_VALUE from system {system})"
                       + (f": {reason}" if reason else ""))

    def param_set(self, name: str, value: float, *, system: int = AUTOPILOT_SYSTEM, component: int = 1,
                  timeout: float = 0.7, retries: int = 3) -> ParamValue:
        """PARAM_SET (REAL32); returns the PARAM_VALUE that came back. Raises GcsError when the
        value did not change (refused; with the STATUSTEXT reason) or nothing answered."""
        name = self._check_name(name)
        value = float(value)
        q = self._param_reply(system, name)
        t0 = time.monotonic()
        reply = None
        try:
            for _ in range(retries + 1):
                self.send_fn("param_set", system, component, name.encode(), value,
                             mavlink.MAV_PARAM_TYPE_REAL32)
                reply, refused = self._next_param_value(q, timeout)
                if reply is not None or refused:
                    break
        finally:
            self.unlisten(q)
        if reply is None:
            self._require_peer(system)
            reason = self._reason(t0, system)
            raise GcsError(f"unknown parameter {name} (no PARAM_VALUE from system {system})"
                           + (f": {reason}" if reason else ""))
        got = float(reply.param_value)
        same = (math.isnan(got) and math.isnan(value)) or got == _f32(value) or (
            math.isfinite(got) and math.isfinite(value) and abs(got - value) <= 1e-6 * max(1.0, abs(value)))
        if not same:
            time.sleep(0.15)
            reason = self._reason(t0, system)
            raise GcsError(f"{name} refused: still {got:g}, asked {value:g}" + (f" ({reason})" if reason else ""))
        return ParamValue(name, got, reply.param_index, reply.param_count)

    def param_list(self, *, system: int = AUTOPILOT_SYSTEM, component: int = 1,
                   timeout: float = 5.0) -> dict[str, float]:
        """PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for whatever did not arrive."""
        q = self.listen(lambda m: m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == system)
        values: dict[int, tuple[str, float]] = {}
        count = None
        deadline = time.monotonic() + timeout
        try:
            self.send_fn("param_request_list", system, component)
            quiet_until = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                try:
                    m = q.get(timeout=0.1)
                    count = m.param_count
                    if 0 <= m.param_index < 65535:
                        values[m.param_index] = (self._param_id(m), float(m.param_value))
                    quiet_until = time.monotonic() + 0.3
                    if count is not None and len(values) >= count:
                        break
                except queue.Empty:
                    if time.monotonic() < quiet_until:
                        continue
                    if count is None:
                        self.send_fn("param_request_list", system, component)
                        quiet_until = time.monotonic() + 1.0
                        continue
                    for index in sorted(set(range(count)) - set(values))[:20]:
                        self.send_fn("param_request_read", system, component, b"", index)
                    quiet_until = time.monotonic() + 0.3
        finally:
            self.unlisten(q)
        if count is None:
            self._require_peer(system)
            raise GcsError(f"no PARAM_VALUE from system {system} within {timeout:g} s")
        if len(values) < count:
            raise GcsError(f"parameter list incomplete: {len(values)} of {count} after {timeout:g} s")
        return {name: value for _, (name, value) in sorted(values.items())}

    def _check_name(self, name: str) -> str:
        if not name or len(name) > 16 or not name.isascii():
            raise GcsError(f"bad parameter name {name!r} (1-16 ASCII characters)")
        return name

    def _require_peer(self, system: int) -> None:
        if not self.alive(system, 5.0):
            raise NoVehicleError(f"no system {system} on {self.url}: no HEARTBEAT")

    # --- mission upload ------------------------------------------------------------------------
    def upload_mission(self, items, *, system: int = TARGET_SYSTEM, component: int = 1,
                       timeout: float = 1.0, retries: int = 5) -> tuple[int, str]:
        """MISSION_COUNT -> MISSION_REQUEST_INT (or MISSION_REQUEST) per seq -> MISSION_ITEM_INT
        -> MISSION_ACK. Returns (MAV_MISSION_RESULT, the STATUSTEXT that came with it)."""
        count = len(items)
        q = self.listen(lambda m: m.get_srcSystem() == system and m.get_type() in
                        ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
        t0 = time.monotonic()
        mission_type = mavlink.MAV_MISSION_TYPE_MISSION
        try:
            self.send_fn("mission_count", system, component, count, mission_type)
            last_sent = None
            tries = 0
            while True:
                try:
                    m = q.get(timeout=timeout)
                except queue.Empty:
                    tries += 1
                    if tries > retries:
                        self._require_peer(system)
                        raise GcsError(f"mission upload to system {system} timed out "
                                       f"({'no request' if last_sent is None else f'after item {last_sent}'})")
                    if last_sent is None:
                        self.send_fn("mission_count", system, component, count, mission_type)
                    else:
                        self._send_item(items[last_sent], system, component, mission_type)
                    continue
                tries = 0
                if m.get_type() == "MISSION_ACK":
                    time.sleep(0.1)  # the summary STATUSTEXT follows the ACK
                    text = "; ".join(self.texts_since(t0, system)[-2:])
                    return int(m.type), text
                seq = int(m.seq)
                if not 0 <= seq < count:
                    raise GcsError(f"system {system} asked for mission item {seq} of {count}")
                self._send_item(items[seq], system, component, mission_type)
                last_sent = seq
        finally:
            self.unlisten(q)

    def _send_item(self, it, system, component, mission_type) -> None:
        self.send_fn("mission_item_int", system, component, it.seq, it.frame, it.command, it.current,
                     it.autocontinue, it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                     mission_type)
