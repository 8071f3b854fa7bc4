"""The MAVLink mission protocol server of the ground target (system 201).

The target's trajectory is a mission with the BRIEF's layout:

    seq 0        MAV_CMD_DO_CHANGE_SPEED  param1 = 1 (ground speed), param2 = speed [m/s]
    seq 1..N     MAV_CMD_NAV_WAYPOINT     frame MAV_FRAME_LOCAL_NED, x = north, y = east [m x 1e4]
    seq N+1      MAV_CMD_DO_JUMP          param1 = 1 (back to waypoint 1), param2 = -1 (forever)

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) for each item (re-sent every
``retry_interval`` s of wall time, at most ``max_retries`` times, then the upload is
cancelled) -> MISSION_ITEM_INT -> MISSION_ACK. Each item is checked when it arrives; the
first bad one ends the upload with a MISSION_ACK of the matching MAV_MISSION_RESULT and a
STATUSTEXT saying why, and the previous path stays. A complete, valid mission replaces the
path (``on_accept(plan)``) and is announced with ``target: N waypoints, L m loop, V m/s``.

Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_ITEM_INT per MISSION_REQUEST_INT
(or MISSION_REQUEST) -> the client's MISSION_ACK. MISSION_CLEAR_ALL (and an upload of count
0) clears the path: the target stops where it is; answered with MISSION_ACK ACCEPTED.

Only mission type MAV_MISSION_TYPE_MISSION exists here; fence and rally are refused with
MAV_MISSION_UNSUPPORTED. The server is transport-free: it writes through a pymavlink encoder
(``mav``, srcSystem 201) and reads the wall clock it is given, so it is testable alone.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

from mavio.link import mavlink

from sitl.target import polyline_loop_length

__all__ = ["MissionPlan", "MissionItem", "MissionServer", "check_item", "plan_from_items",
           "items_from_plan", "MAX_WAYPOINTS", "MAX_TARGET_SPEED", "MAX_COORD_M"]

MAX_WAYPOINTS = 10000          # gcs samples shapes at <= 5 cm: a 10 m radius circle is ~1300
MAX_TARGET_SPEED = 5.0         # m/s, the SIM_TGT_SPEED range
MAX_COORD_M = 1000.0           # |north|, |east| of a waypoint [m]
XY_SCALE = 1e4                 # MISSION_ITEM_INT x/y in MAV_FRAME_LOCAL_NED: metres x 1e4


@dataclass(frozen=True, slots=True)
class MissionItem:
    """What we keep of one MISSION_ITEM_INT (enough to send it back on download)."""
    seq: int
    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float


@dataclass(frozen=True, slots=True)
class MissionPlan:
    speed: float                              # m/s
    waypoints: tuple[tuple[float, float], ...]  # (north, east) m

    @property
    def loop_length(self) -> float:
        return polyline_loop_length(self.waypoints)

    def summary(self) -> str:
        return f"target: {len(self.waypoints)} waypoints, {self.loop_length:.2f} m loop, {self.speed:g} m/s"


def check_item(item: MissionItem, count: int) -> tuple[int, str] | None:
    """``None`` if item ``item.seq`` of a mission of ``count`` items fits the layout, else
    ``(MAV_MISSION_RESULT, reason)``."""
    seq = item.seq
    last = count - 1
    if seq == 0:
        if item.command != mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return mavlink.MAV_MISSION_UNSUPPORTED, f"item 0 must be DO_CHANGE_SPEED (178), got command {item.command}"
        if item.param1 != 1.0:
            return mavlink.MAV_MISSION_INVALID_PARAM1, f"item 0 DO_CHANGE_SPEED param1 must be 1 (ground speed), got {item.param1:g}"
        if not (math.isfinite(item.param2) and 0.0 <= item.param2 <= MAX_TARGET_SPEED):
            return mavlink.MAV_MISSION_INVALID_PARAM2, f"item 0 speed must be 0..{MAX_TARGET_SPEED:g} m/s, got {item.param2:g}"
        return None
    if seq == last:
        if item.command != mavlink.MAV_CMD_DO_JUMP:
            return mavlink.MAV_MISSION_UNSUPPORTED, f"item {seq} (last) must be DO_JUMP (177), got command {item.command}"
        if item.param1 != 1.0:
            return mavlink.MAV_MISSION_INVALID_PARAM1, f"item {seq} DO_JUMP param1 must be 1 (waypoint 1), got {item.param1:g}"
        if item.param2 != -1.0:
            return mavlink.MAV_MISSION_INVALID_PARAM2, f"item {seq} DO_JUMP param2 must be -1 (forever), got {item.param2:g}"
        return None
    if item.command != mavlink.MAV_CMD_NAV_WAYPOINT:
        return mavlink.MAV_MISSION_UNSUPPORTED, f"item {seq} must be NAV_WAYPOINT (16), got command {item.command}"
    if item.frame != mavlink.MAV_FRAME_LOCAL_NED:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"item {seq} frame must be MAV_FRAME_LOCAL_NED (1), got {item.frame}"
    if abs(item.x) > MAX_COORD_M * XY_SCALE:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X, f"item {seq} x = {item.x / XY_SCALE:g} m beyond +-{MAX_COORD_M:g} m"
    if abs(item.y) > MAX_COORD_M * XY_SCALE:
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"item {seq} y = {item.y / XY_SCALE:g} m beyond +-{MAX_COORD_M:g} m"
    return None


def plan_from_items(items: list[MissionItem]) -> MissionPlan:
    """The plan of a complete, checked item list."""
    return MissionPlan(float(items[0].param2),
                       tuple((it.x / XY_SCALE, it.y / XY_SCALE) for it in items[1:-1]))


def items_from_plan(plan: MissionPlan) -> list[MissionItem]:
    """The mission items that describe ``plan`` (for a download of a path set otherwise)."""
    items = [MissionItem(0, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, plan.speed, -1.0, 0.0, 0, 0, 0.0)]
    for i, (n, e) in enumerate(plan.waypoints):
        items.append(MissionItem(i + 1, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0,
                                 0.0, int(round(n * XY_SCALE)), int(round(e * XY_SCALE)), 0.0))
    items.append(MissionItem(len(items), mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, 1.0, -1.0, 0.0, 0.0, 0, 0, 0.0))
    return items


def _item_from_msg(msg) -> MissionItem:
    return MissionItem(int(msg.seq), int(msg.frame), int(msg.command), float(msg.param1), float(msg.param2),
                       float(msg.param3), float(msg.param4), int(msg.x), int(msg.y), float(msg.z))


class MissionServer:
    """Mission protocol for one vehicle-like system (the target, 201).

    ``mav``: a pymavlink encoder whose srcSystem is ``system_id``; ``on_accept(plan)`` is
    called with each accepted plan (``None`` on clear); ``statustext(severity, text)``
    reports; ``clock()`` is the wall clock of the retries.
    """

    def __init__(self, mav, on_accept: Callable[[MissionPlan | None], None],
                 statustext: Callable[[int, str], None], *, system_id: int = 201,
                 clock: Callable[[], float] = time.monotonic, retry_interval: float = 0.5,
                 max_retries: int = 5):
        self.mav = mav
        self.on_accept = on_accept
        self.statustext = statustext
        self.system_id = system_id
        self.clock = clock
        self.retry_interval = retry_interval
        self.max_retries = max_retries
        self.items: list[MissionItem] = []     # the accepted mission, for downloads
        # Upload in progress:
        self._rx_count = 0
        self._rx_items: list[MissionItem] = []
        self._rx_partner: tuple[int, int] | None = None
        self._rx_last_request = 0.0
        self._rx_retries = 0

    @property
    def uploading(self) -> bool:
        return self._rx_partner is not None

    def set_plan(self, plan: MissionPlan | None) -> None:
        """Record a plan set other than by upload (world file), so a download returns it."""
        self.items = items_from_plan(plan) if plan is not None else []

    # --- incoming ------------------------------------------------------------------------
    def handle(self, msg) -> bool:
        """Process one message; True if it was a mission message for us."""
        kind = msg.get_type()
        if not kind.startswith("MISSION_"):
            return False
        if getattr(msg, "target_system", None) not in (self.system_id, 0):
            return False
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", 0)
        if kind in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL") and \
                mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            self._say(mavlink.MAV_SEVERITY_WARNING, f"mission refused: mission type {mission_type} not supported")
            return True
        if kind == "MISSION_COUNT":
            self._start_upload(partner, int(msg.count))
        elif kind == "MISSION_ITEM_INT":
            self._on_item(partner, msg)
        elif kind == "MISSION_ITEM":
            # Float items are deprecated; ask for the INT form of what we still need.
            if self.uploading and partner == self._rx_partner:
                self._request(len(self._rx_items))
        elif kind == "MISSION_REQUEST_LIST":
            self.mav.mission_count_send(partner[0], partner[1], len(self.items), mavlink.MAV_MISSION_TYPE_MISSION)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(partner, int(msg.seq))
        elif kind == "MISSION_CLEAR_ALL":
            self._cancel_upload()
            self.items = []
            self.on_accept(None)
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED)
            self._say(mavlink.MAV_SEVERITY_INFO, "target: path cleared, holding still")
        elif kind == "MISSION_ACK":
            pass  # the end of a download: nothing to do
        else:
            return False
        return True

    def poll(self) -> None:
        """Re-send a pending MISSION_REQUEST_INT; cancel an upload that went silent."""
        if not self.uploading:
            return
        now = self.clock()
        if now - self._rx_last_request < self.retry_interval:
            return
        if self._rx_retries >= self.max_retries:
            partner = self._rx_partner
            seq = len(self._rx_items)
            self._cancel_upload()
            self._ack(partner, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            self._say(mavlink.MAV_SEVERITY_WARNING, f"mission upload timed out waiting for item {seq}; path unchanged")
            return
        self._rx_retries += 1
        self._request(len(self._rx_items))

    # --- upload ----------------------------------------------------------------------------
    def _start_upload(self, partner, count: int) -> None:
        self._cancel_upload()
        if count == 0:
            self.items = []
            self.on_accept(None)
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED)
            self._say(mavlink.MAV_SEVERITY_INFO, "target: path cleared, holding still")
            return
        if count < 3:
            self._refuse(partner, mavlink.MAV_MISSION_INVALID,
                         f"a target mission needs DO_CHANGE_SPEED, >= 1 waypoint and DO_JUMP (>= 3 items), got {count}")
            return
        if count - 2 > MAX_WAYPOINTS:
            self._refuse(partner, mavlink.MAV_MISSION_NO_SPACE, f"{count - 2} waypoints, at most {MAX_WAYPOINTS}")
            return
        self._rx_partner = partner
        self._rx_count = count
        self._rx_items = []
        self._request(0)

    def _on_item(self, partner, msg) -> None:
        if not self.uploading or partner != self._rx_partner:
            return  # not part of an upload we run: ignore (a late duplicate)
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return
        expected = len(self._rx_items)
        if msg.seq != expected:
            # A duplicate of an earlier item or one sent ahead: ask again for the one we need.
            if msg.seq > expected:
                self._request(expected)
            return
        item = _item_from_msg(msg)
        problem = check_item(item, self._rx_count)
        if problem is not None:
            self._cancel_upload()
            self._refuse(partner, *problem)
            return
        self._rx_items.append(item)
        if len(self._rx_items) < self._rx_count:
            self._rx_retries = 0
            self._request(len(self._rx_items))
            return
        items = self._rx_items
        self._cancel_upload()
        plan = plan_from_items(items)
        self.items = items
        self.on_accept(plan)
        self._ack(partner, mavlink.MAV_MISSION_ACCEPTED)
        self._say(mavlink.MAV_SEVERITY_INFO, plan.summary())

    def _request(self, seq: int) -> None:
        partner = self._rx_partner
        self._rx_last_request = self.clock()
        self.mav.mission_request_int_send(partner[0], partner[1], seq, mavlink.MAV_MISSION_TYPE_MISSION)

    def _cancel_upload(self) -> None:
        self._rx_partner = None
        self._rx_items = []
        self._rx_count = 0
        self._rx_retries = 0

    def _refuse(self, partner, result: int, reason: str) -> None:
        self._ack(partner, result)
        self._say(mavlink.MAV_SEVERITY_WARNING, f"mission refused: {reason}; path unchanged")

    # --- download --------------------------------------------------------------------------
    def _send_item(self, partner, seq: int) -> None:
        if not 0 <= seq < len(self.items):
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = self.items[seq]
        self.mav.mission_item_int_send(partner[0], partner[1], it.seq, it.frame, it.command, 0, 1,
                                       it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z,
                                       mavlink.MAV_MISSION_TYPE_MISSION)

    # --- output ----------------------------------------------------------------------------
    def _ack(self, partner, result: int, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> None:
        self.mav.mission_ack_send(partner[0], partner[1], result, mission_type)

    def _say(self, severity: int, text: str) -> None:
        self.statustext(severity, text)
