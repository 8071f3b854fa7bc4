"""Helpers for the autopilot's integration tests: a pymavlink ground station and a rig that
runs ``quad-sitl`` and ``quad-autopilot`` as processes on free loopback ports.

Everything waits with a wall-clock timeout; the processes are started through the shared
``start_process`` fixture, which always ends them by PID in teardown.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from mavio.link import mavlink, open_link

from .conftest import console_command, free_udp_ports

GCS_SYSTEM, GCS_COMPONENT = 255, 190
AP, SIM, TARGET = 1, 200, 201
STANDBY, TAKEOFF, HOLD, LAND, TRACK = 17039360, 33816576, 50593792, 100925440, 134479872
FORCE = 21196


class Station:
    """A pymavlink ground station on one link; collects what arrives."""

    def __init__(self, url: str, *, heartbeat: bool = True):
        self.link = open_link(url, system=GCS_SYSTEM, component=GCS_COMPONENT)
        self.heartbeat = heartbeat
        self.latest: dict[tuple[int, str], object] = {}
        self.texts: list[tuple[float, int, str]] = []
        self.log: list[tuple[float, object]] = []     # (wall, msg) of selected types
        self.keep = {"LANDING_TARGET", "LOCAL_POSITION_NED", "CAMERA_IMAGE_CAPTURED", "HEARTBEAT",
                     "COMMAND_ACK", "PARAM_VALUE", "HIL_STATE_QUATERNION", "MISSION_REQUEST_INT",
                     "MISSION_REQUEST", "MISSION_ACK", "FILE_TRANSFER_PROTOCOL", "AUTOPILOT_VERSION",
                     "HOME_POSITION", "EXTENDED_SYS_STATE", "SYS_STATUS"}
        self._next_hb = 0.0
        self._chunks: dict[tuple[int, int], int] = {}
        self.last_heartbeat_sent = 0.0
        # one reader at a time: a test may pump a station from a thread (test_mavsdk's Watcher)
        # while its main thread waits for a reply, and a Link, like a socket's poll object, has
        # one reader (a concurrent poll() raised RuntimeError in a clean-clone run)
        self._pump_lock = threading.Lock()

    def pump(self, duration: float = 0.0) -> None:
        with self._pump_lock:
            self._pump(duration)

    def _pump(self, duration: float) -> None:
        end = time.monotonic() + duration
        while True:
            now = time.monotonic()
            if self.heartbeat and now >= self._next_hb:
                self.link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self._next_hb = now + 0.5
                self.last_heartbeat_sent = now
            for m in self.link.recv(min(0.01, max(0.0, end - now))):
                kind = m.get_type()
                self.latest[(m.get_srcSystem(), kind)] = m
                if kind == "STATUSTEXT":
                    # MAVLink 2 chunks (same id, chunk_seq 0, 1, ...) are joined into one text
                    chunk_id = getattr(m, "id", 0)
                    key = (m.get_srcSystem(), chunk_id)
                    if chunk_id and m.chunk_seq > 0 and key in self._chunks:
                        i = self._chunks[key]
                        w, sysid, text = self.texts[i]
                        self.texts[i] = (w, sysid, text + m.text)
                    else:
                        self.texts.append((now, m.get_srcSystem(), m.text))
                        if chunk_id:
                            self._chunks[key] = len(self.texts) - 1
                if kind in self.keep:
                    self.log.append((now, m))
            if time.monotonic() >= end:
                return

    def wait_for(self, predicate, timeout: float, what: str = "condition"):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.pump(0.02)
            value = predicate()
            if value:
                return value
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; last texts: "
                             f"{[t for _, _, t in self.texts[-8:]]}")

    def msg(self, system: int, kind: str):
        return self.latest.get((system, kind))

    def text_seen(self, fragment: str, system: int | None = None, since: float = 0.0) -> bool:
        return any(fragment in t and (system is None or s == system) and w >= since for w, s, t in self.texts)

    def send_heartbeats(self, on: bool) -> None:
        self.heartbeat = on

    def command(self, command: int, *params: float, target: int = AP, timeout: float = 2.0) -> tuple[int, float]:
        """COMMAND_LONG; returns (result, seconds until its COMMAND_ACK)."""
        p = list(params) + [0.0] * (7 - len(params))
        start = time.monotonic()
        mark = len(self.log)
        deadline = start + timeout
        next_send, confirmation = start, 0
        while time.monotonic() < deadline:
            # as a ground station does (MAVSDK, QGC): an un-acked command is sent again with the
            # confirmation field counted up, so one datagram lost on a busy host is no failure
            if time.monotonic() >= next_send:
                self.link.mav.command_long_send(target, 1, command, confirmation, *p)
                next_send, confirmation = time.monotonic() + 0.5, min(confirmation + 1, 255)
            self.pump(0.005)
            for w, m in self.log[mark:]:
                if m.get_type() == "COMMAND_ACK" and m.command == command and m.get_srcSystem() == target:
                    return m.result, w - start
        raise AssertionError(f"no COMMAND_ACK for command {command} within {timeout} s")

    def param_set(self, name: str, value: float, target: int = AP, timeout: float = 2.0):
        mark = len(self.log)
        self.link.mav.param_set_send(target, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
        return self._param_reply(name, mark, target, timeout)

    def param_get(self, name: str, target: int = AP, timeout: float = 2.0):
        mark = len(self.log)
        self.link.mav.param_request_read_send(target, 1, name.encode(), -1)
        return self._param_reply(name, mark, target, timeout)

    def _param_reply(self, name, mark, target, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.pump(0.005)
            for _, m in self.log[mark:]:
                if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == target and m.param_id == name:
                    return m
        raise AssertionError(f"no PARAM_VALUE {name} from system {target} within {timeout} s")

    def messages(self, kind: str, system: int | None = None, since: float = 0.0) -> list:
        return [m for w, m in self.log if w >= since and m.get_type() == kind
                and (system is None or m.get_srcSystem() == system)]

    def counters(self, system: int, until: str, *, tries: int = 1, timeout: float = 3.0) -> dict:
        """REQUEST_MESSAGE NAMED_VALUE_INT: the rejected-input counters of ``system`` (name ->
        value), once the one named ``until`` has arrived; asked up to ``tries`` times, ``timeout``
        s each (on a lossy link a request or a reply can be lost)."""
        self.keep.add("NAMED_VALUE_INT")
        out: dict = {}
        for _ in range(tries):
            mark = len(self.log)
            self.link.mav.command_long_send(system, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                            float(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT), 0, 0, 0, 0, 0, 0)
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                self.pump(0.05)
                out = {m.name: m.value for _, m in self.log[mark:]
                       if m.get_type() == "NAMED_VALUE_INT" and m.get_srcSystem() == system}
                if until in out:
                    return out
        raise AssertionError(f"no counters from system {system} (waiting for {until!r}): {out}")

    def close(self) -> None:
        self.link.close()


def upload_target_path(sim: Station, waypoints_ne: list[tuple[float, float]], speed: float,
                       timeout: float = 10.0, *, drain: tuple[Station, ...] = ()) -> None:
    """The BRIEF's target mission: DO_CHANGE_SPEED, NAV_WAYPOINT (local NED x 1e4), DO_JUMP.

    ``drain``: the other stations of the test (the autopilot's link), read while uploading:
    a long upload would otherwise fill their socket buffers with telemetry, and the kernel
    drops what comes next (a COMMAND_ACK)."""
    mav = mavlink
    items = [(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, 1.0, speed, 0, 0)]
    for n, e in waypoints_ne:
        items.append((mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_LOCAL_NED, 0.0, 0.0, int(round(n * 1e4)),
                      int(round(e * 1e4))))
    items.append((mav.MAV_CMD_DO_JUMP, mav.MAV_FRAME_MISSION, 1.0, -1.0, 0, 0))
    mark = len(sim.log)
    sim.link.mav.mission_count_send(TARGET, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
    sent = set()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sim.pump(0.01)
        for station in drain:
            station.pump(0.0)
        for _, m in sim.log[mark:]:
            kind = m.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.get_srcSystem() == TARGET:
                seq = m.seq
                if (seq, id(m)) in sent:
                    continue
                sent.add((seq, id(m)))
                cmd, frame, p1, p2, x, y = items[seq]
                sim.link.mav.mission_item_int_send(TARGET, 1, seq, frame, cmd, 0, 1, p1, p2, 0, 0, x, y, 0,
                                                   mav.MAV_MISSION_TYPE_MISSION)
            elif kind == "MISSION_ACK" and m.get_srcSystem() == TARGET:
                if m.type != mav.MAV_MISSION_ACCEPTED:
                    raise AssertionError(f"target mission refused: MISSION_ACK type {m.type}")
                return
    raise AssertionError("target mission upload timed out")


def circle_through_origin(radius: float, step: float = 0.05) -> list[tuple[float, float]]:
    """A circle of ``radius`` centred (radius, 0): it starts where the target rests."""
    n = max(8, int(math.ceil(2 * math.pi * radius / step)))
    return [(radius - radius * math.cos(2 * math.pi * i / n), radius * math.sin(2 * math.pi * i / n)) for i in range(n)]


class FlyingStack:
    """What a test reads and commands through a running stack's two ground stations: ``gcs`` on
    the autopilot's link and ``sim`` on the simulator's control link. :class:`Rig` and the
    reliability tests' ``Stack`` start the processes; this is the one place that waits, reads
    the mode and commands (one command-resend mechanism: :meth:`Station.command`)."""
    gcs: Station
    sim: Station
    # how long a command is resent (every 0.5 s) without its COMMAND_ACK, the ACK delay a
    # take-off asserts (None: not asserted, e.g. on a lossy link), and the take-off's own limit
    command_timeout = 2.0
    take_off_ack_within: float | None = 0.5
    take_off_timeout = 30.0

    def pump(self, duration: float) -> None:
        end = time.monotonic() + duration
        while time.monotonic() < end:
            self.gcs.pump(0.01)
            self.sim.pump(0.0)

    def wait(self, predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.gcs.pump(0.01)
            self.sim.pump(0.0)
            value = predicate()
            if value:
                return value
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; autopilot said: "
                             f"{[t for _, _, t in self.gcs.texts[-10:]]}; simulator said: "
                             f"{[t for _, _, t in self.sim.texts[-5:]]}")

    def mode(self):
        hb = self.gcs.msg(AP, "HEARTBEAT")
        return None if hb is None else hb.custom_mode

    def armed(self) -> bool:
        hb = self.gcs.msg(AP, "HEARTBEAT")
        return bool(hb is not None and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def prearm_ok(self) -> bool:
        st = self.gcs.msg(AP, "SYS_STATUS")
        return bool(st is not None and st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    def sim_time(self) -> float:
        m = self.sim.msg(SIM, "LOCAL_POSITION_NED")
        return -1.0 if m is None else m.time_boot_ms * 1e-3

    def wait_sim(self, seconds: float, timeout: float) -> None:
        """Let ``seconds`` of simulated time pass (SITL truth clock)."""
        self.wait(lambda: self.sim_time() >= 0, timeout, "SITL truth stream")
        t_end = self.sim_time() + seconds
        self.wait(lambda: self.sim_time() >= t_end, timeout, f"{seconds} s of simulated time")

    def vehicle_truth(self):
        return self.sim.msg(SIM, "LOCAL_POSITION_NED")

    def target_truth(self):
        return self.sim.msg(TARGET, "LOCAL_POSITION_NED")

    def upload_target_path(self, waypoints_ne: list[tuple[float, float]], speed: float, timeout: float = 10.0) -> None:
        """The target's path to the SITL, the autopilot's link read meanwhile."""
        upload_target_path(self.sim, waypoints_ne, speed, timeout, drain=(self.gcs,))

    def command(self, command: int, *params: float, timeout: float | None = None) -> int:
        """COMMAND_LONG to the autopilot, resent until acknowledged; returns the result."""
        result, _ = self.gcs.command(command, *params, timeout=timeout or self.command_timeout)
        return result

    def arm_and_take_off(self, timeout: float | None = None) -> None:
        timeout = timeout or self.take_off_timeout
        self.wait(self.prearm_ok, timeout, "pre-arm checks to pass")
        for command, params in ((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
                                (mavlink.MAV_CMD_NAV_TAKEOFF, (math.nan,) * 7)):
            result, dt = self.gcs.command(command, *params, timeout=self.command_timeout)
            assert result == mavlink.MAV_RESULT_ACCEPTED, (command, result)
            if self.take_off_ack_within is not None:
                assert dt < self.take_off_ack_within, (command, dt)
        self.wait(lambda: self.mode() == HOLD, timeout, "take-off complete (HOLD)")


@dataclass
class Rig(FlyingStack):
    """quad-sitl + quad-autopilot on free ports, a ground station on each of their links."""
    start_process: object
    tmp_path: object
    ap_params: dict = field(default_factory=dict)
    gcs_udpout: bool = False       # the autopilot sends to us (udpout) instead of serving us (udpin)

    def __post_init__(self):
        self.sim_port, self.ctl_port, self.gcs_port = free_udp_ports(3)
        self.params_file = self.tmp_path / "ap.parm"
        self.params_file.write_text("".join(f"{k} {v}\n" for k, v in self.ap_params.items()))
        self.sitl = None
        self.start_sitl()
        if self.gcs_udpout:
            gcs_arg = f"udpout:127.0.0.1:{self.gcs_port}"
            self.gcs = Station(f"udpin:127.0.0.1:{self.gcs_port}")
        else:
            gcs_arg = f"udpin:127.0.0.1:{self.gcs_port}"
        self.ap = self.start_process(console_command("quad-autopilot", "autopilot.app")
                                     + ["--sim", f"udpout:127.0.0.1:{self.sim_port}", "--gcs", gcs_arg,
                                        "--params", str(self.params_file)], name="quad-autopilot")
        if not self.gcs_udpout:
            self.gcs = Station(f"udpout:127.0.0.1:{self.gcs_port}")
        self.sim = Station(f"udpout:127.0.0.1:{self.ctl_port}")

    def start_sitl(self):
        self.sitl = self.start_process(console_command("quad-sitl", "sitl.app")
                                       + ["--autopilot", f"udpin:127.0.0.1:{self.sim_port}",
                                          "--control", f"udpin:127.0.0.1:{self.ctl_port}"], name="quad-sitl")
        return self.sitl

    def close(self):
        self.gcs.close()
        self.sim.close()
