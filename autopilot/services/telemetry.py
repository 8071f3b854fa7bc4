"""Telemetry to the ground stations: a stream scheduler and the message builders.

Clock: streams are scheduled on the flight clock (so a lockstep run at 30x real time sends
ATTITUDE at 50 Hz of simulated time), with a wall-clock fallback: when the flight clock has
not moved for ``stall_s`` of wall time (no simulator), the telemetry clock advances with the
wall clock, so HEARTBEAT keeps its 1 Hz to a ground station (docs/mavlink.md Clocks).

Rates come from the SR_* parameters and SET_MESSAGE_INTERVAL; REQUEST_MESSAGE sends one.
The builders read a ``VehicleView`` (the app), never the estimator's internals.
"""
from __future__ import annotations

import math
from typing import Protocol

from mavio.fastpack import FramePacker
from mavio.link import mavlink

__all__ = ["TelemetryClock", "StreamScheduler", "Telemetry", "STREAM_PARAMS", "MSG", "FAST", "statustext_chunks",
           "VehicleView"]

MSG = {
    "HEARTBEAT": 0, "SYS_STATUS": 1, "ATTITUDE": 30, "LOCAL_POSITION_NED": 32, "GLOBAL_POSITION_INT": 33,
    "GPS_GLOBAL_ORIGIN": 49, "AUTOPILOT_VERSION": 148, "LANDING_TARGET": 149, "ESTIMATOR_STATUS": 230,
    "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245,
}
# stream -> the parameter with its default rate [Hz]
STREAM_PARAMS = {
    MSG["SYS_STATUS"]: "SR_SYS_STATUS", MSG["ATTITUDE"]: "SR_ATTITUDE", MSG["LOCAL_POSITION_NED"]: "SR_LOCAL_POS",
    MSG["GLOBAL_POSITION_INT"]: "SR_GLOBAL_POS", MSG["GPS_GLOBAL_ORIGIN"]: "SR_HOME",
    MSG["HOME_POSITION"]: "SR_HOME", MSG["EXTENDED_SYS_STATE"]: "SR_EXT_STATE",
    MSG["ESTIMATOR_STATUS"]: "SR_EST_STATUS", MSG["LANDING_TARGET"]: "SR_LAND_TARGET",
}
# the streams packed from their values (Telemetry.values), without a message object
FAST = {
    MSG["ATTITUDE"]: mavlink.MAVLink_attitude_message,
    MSG["LOCAL_POSITION_NED"]: mavlink.MAVLink_local_position_ned_message,
    MSG["GLOBAL_POSITION_INT"]: mavlink.MAVLink_global_position_int_message,
    MSG["ESTIMATOR_STATUS"]: mavlink.MAVLink_estimator_status_message,
    MSG["LANDING_TARGET"]: mavlink.MAVLink_landing_target_message,
}
EARTH_RADIUS = 6378137.0

_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
            | mavlink.MAV_SYS_STATUS_SENSOR_LASER_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
            | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)


class TelemetryClock:
    """The flight clock when it moves, the wall clock when it stalls; never goes backward."""

    def __init__(self, stall_s: float = 0.25):
        self.stall_s = stall_s
        self.now = 0.0
        self._last_flight: float | None = None
        self._last_wall: float | None = None
        self._flight_moved_wall = 0.0

    def tick(self, flight_s: float, wall_s: float) -> float:
        if self._last_wall is None:
            self._last_flight, self._last_wall, self._flight_moved_wall = flight_s, wall_s, wall_s
            self.now = flight_s
            return self.now
        if flight_s > self._last_flight:
            self.now += flight_s - self._last_flight
            self._flight_moved_wall = wall_s
        elif wall_s - self._flight_moved_wall > self.stall_s:
            self.now += max(0.0, wall_s - self._last_wall)
        self._last_flight = max(self._last_flight, flight_s)
        self._last_wall = wall_s
        return self.now


class StreamScheduler:
    """Per-message intervals on the telemetry clock.  Interval 0 = off."""

    def __init__(self, rates_hz: dict[int, float]):
        self.default_hz = dict(rates_hz)
        self.interval: dict[int, float] = {}
        self.next_due: dict[int, float] = {}
        self._now = 0.0
        # the earliest time any stream is due: most calls (one a lockstep sample, 250 Hz) end there
        self._earliest = -math.inf
        for msgid, hz in rates_hz.items():
            self._set_hz(msgid, hz)

    def _set_hz(self, msgid: int, hz: float) -> None:
        self._set(msgid, 1.0 / hz if hz > 0.0 else 0.0)

    def _set(self, msgid: int, interval: float) -> None:
        self.interval[msgid] = interval
        self._earliest = -math.inf       # recomputed by the next due()
        # a faster rate takes effect now, not after the old (longer) interval
        due = self.next_due.get(msgid, 0.0)
        self.next_due[msgid] = min(due, self._now + interval) if interval > 0.0 else due

    def set_default(self, msgid: int, hz: float) -> None:
        self.default_hz[msgid] = hz
        self._set_hz(msgid, hz)

    def set_interval_us(self, msgid: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 off, 0 default, > 0 microseconds.  False: not a stream we have."""
        if msgid not in self.default_hz:
            return False
        if interval_us < 0:
            self.interval[msgid] = 0.0
            self._earliest = -math.inf
        elif interval_us == 0:
            self._set_hz(msgid, self.default_hz[msgid])
        else:
            self._set(msgid, interval_us * 1e-6)
        return True

    def due(self, now: float) -> list[int]:
        self._now = now
        if now < self._earliest:
            return []
        out = []
        earliest = math.inf
        next_due = self.next_due
        for msgid, interval in self.interval.items():
            if interval > 0.0:
                due = next_due[msgid]
                if now >= due:
                    out.append(msgid)
                    # keep the phase, but do not burst to catch up after a stall
                    due += interval
                    if due <= now:
                        due = now + interval
                    next_due[msgid] = due
                if due < earliest:
                    earliest = due
        self._earliest = earliest
        return out


class VehicleView(Protocol):
    """What the builders read (the app implements it)."""
    time_boot_ms: int
    time_usec: int
    armed: bool
    custom_mode: int
    landed_state: int
    prearm_ok: bool
    battery_v: float
    battery_pct: float
    origin: tuple[float, float, float]
    estimate: object   # NavEstimate or None
    sensors_ok: int    # health bits of _SENSORS


def statustext_chunks(mav, severity: int, text: str, msg_id: int) -> list:
    """STATUSTEXT, split into 50-character chunks with an id (MAVLink 2) when longer."""
    data = text.encode("ascii", "replace")
    if len(data) <= 50:
        return [mav.statustext_encode(severity, data)]
    chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
    return [mav.statustext_encode(severity, c, msg_id, seq) for seq, c in enumerate(chunks)]


class Telemetry:
    """Builds telemetry messages with one encoder (``mav``) from a ``VehicleView``."""

    def __init__(self, mav, view: VehicleView):
        self.mav = mav
        self.view = view

    def build(self, msgid: int):
        """The message for ``msgid``, or None when there is nothing to say (no estimate yet)."""
        fn = self._builders.get(msgid)
        return fn(self) if fn is not None else None

    def supports(self, msgid: int) -> bool:
        return msgid in self._builders

    def values(self, msgid: int):
        """A high-rate stream's field values in its wire order (None: nothing to say); KeyError
        for a message without a packer (``FAST``): build it instead."""
        return self._values[msgid](self)

    @staticmethod
    def packers(mav) -> dict:
        """msgid -> a FramePacker of encoder ``mav`` (one link's: its own sequence and signing)."""
        return {msgid: FramePacker(mav, cls) for msgid, cls in FAST.items()}

    # --- builders
    def heartbeat(self):
        v = self.view
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                         v.custom_mode, state)

    def sys_status(self):
        v = self.view
        health = v.sensors_ok & _SENSORS
        if v.prearm_ok:
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        else:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        mv = int(v.battery_v * 1000.0) if math.isfinite(v.battery_v) else 65535
        pct = int(v.battery_pct) if math.isfinite(v.battery_pct) else -1
        return self.mav.sys_status_encode(_SENSORS, _SENSORS, health, 0, min(mv, 65535), -1, pct, 0, 0, 0, 0, 0, 0)

    def attitude(self):
        a = self.attitude_values()
        return None if a is None else self.mav.attitude_encode(*a)

    def attitude_values(self):
        """ATTITUDE's fields (in its wire order, as all ``*_values``), or None."""
        e = self.view.estimate
        if e is None:
            return None
        r = e.rates
        return self.view.time_boot_ms, e.roll, e.pitch, e.yaw, r[0], r[1], r[2]

    def local_position(self):
        a = self.local_position_values()
        return None if a is None else self.mav.local_position_ned_encode(*a)

    def local_position_values(self):
        e = self.view.estimate
        if e is None:
            return None
        p, vel = e.pos_ned, e.vel_ned
        return self.view.time_boot_ms, p[0], p[1], p[2], vel[0], vel[1], vel[2]

    def _latlon(self, dn: float, de: float) -> tuple[int, int]:
        lat0, lon0, _ = self.view.origin
        lat = lat0 + math.degrees(dn / EARTH_RADIUS)
        lon = lon0 + math.degrees(de / (EARTH_RADIUS * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def global_position(self):
        a = self.global_position_values()
        return None if a is None else self.mav.global_position_int_encode(*a)

    def global_position_values(self):
        e = self.view.estimate
        if e is None:
            return None
        p, vel = e.pos_ned, e.vel_ned
        lat, lon = self._latlon(p[0], p[1])
        alt0 = self.view.origin[2]
        hdg = int(round(math.degrees(e.yaw) * 100.0)) % 36000
        return (self.view.time_boot_ms, lat, lon, int(round((alt0 - p[2]) * 1000)), int(round(-p[2] * 1000)),
                int(round(vel[0] * 100)), int(round(vel[1] * 100)), int(round(vel[2] * 100)), hdg)

    def gps_global_origin(self):
        lat0, lon0, alt0 = self.view.origin
        return self.mav.gps_global_origin_encode(int(round(lat0 * 1e7)), int(round(lon0 * 1e7)),
                                                 int(round(alt0 * 1000)), self.view.time_usec)

    def home_position(self):
        lat0, lon0, alt0 = self.view.origin
        return self.mav.home_position_encode(int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), int(round(alt0 * 1000)),
                                             0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, self.view.time_usec)

    def extended_sys_state(self):
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, int(self.view.landed_state))

    def estimator_status(self):
        a = self.estimator_status_values()
        # the encoder's argument order: flags second (the wire order puts it last: 16 bits)
        return None if a is None else self.mav.estimator_status_encode(a[0], a[9], *a[1:9])

    def estimator_status_values(self):
        e = self.view.estimate
        if e is None:
            return None
        flags = 0
        if e.aligned:
            flags |= mavlink.ESTIMATOR_ATTITUDE
        if e.healthy:
            flags |= (mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT
                      | mavlink.ESTIMATOR_POS_HORIZ_REL | mavlink.ESTIMATOR_POS_VERT_AGL
                      | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL)
        tr = e.test_ratios
        return (self.view.time_usec, tr.vel_ratio, tr.pos_horiz_ratio, tr.pos_vert_ratio, tr.mag_ratio,
                tr.hagl_ratio, tr.tas_ratio, e.std_target if e.target_valid else 0.0, e.std_height, flags)

    def landing_target(self):
        """The estimated target relative to the vehicle, MAV_FRAME_LOCAL_OFFSET_NED."""
        a = self.landing_target_values()
        if a is None:
            return None
        # the encoder's argument order (the wire order puts the two 8-bit fields after the floats)
        return self.mav.landing_target_encode(a[0], a[6], a[7], a[1], a[2], a[3], a[4], a[5], a[8], a[9], a[10],
                                              a[11:15], a[15], a[16])

    def landing_target_values(self):
        e = self.view.estimate
        if e is None or not e.target_valid:
            return None
        x, y, z = e.target_rel_ne[0], e.target_rel_ne[1], e.height
        dist = math.sqrt(x * x + y * y + z * z)
        return (self.view.time_usec, math.atan2(y, z) if z > 0 else 0.0, math.atan2(-x, z) if z > 0 else 0.0,
                dist, 0.0, 0.0, 0, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, x, y, z, 1.0, 0.0, 0.0, 0.0,
                mavlink.LANDING_TARGET_TYPE_VISION_OTHER, 1)

    def autopilot_version(self):
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)
        version = (0 << 24) | (1 << 16) | (0 << 8) | 0xFF   # 0.1.0 release, PX4's packing
        return self.mav.autopilot_version_encode(caps, version, 0, 0, 0, b"quadtrk\x00", bytes(8), bytes(8),
                                                 0, 0, 0x5155414454524B31)

    _builders = {
        MSG["HEARTBEAT"]: heartbeat, MSG["SYS_STATUS"]: sys_status, MSG["ATTITUDE"]: attitude,
        MSG["LOCAL_POSITION_NED"]: local_position, MSG["GLOBAL_POSITION_INT"]: global_position,
        MSG["GPS_GLOBAL_ORIGIN"]: gps_global_origin, MSG["HOME_POSITION"]: home_position,
        MSG["EXTENDED_SYS_STATE"]: extended_sys_state, MSG["ESTIMATOR_STATUS"]: estimator_status,
        MSG["LANDING_TARGET"]: landing_target, MSG["AUTOPILOT_VERSION"]: autopilot_version,
    }
    # the high-rate streams: their field values in the message's wire order, packed for each link
    # by a mavio.fastpack.FramePacker (no message object: ~5x cheaper than pymavlink's path),
    # byte for byte the frame the builder above gives (tests/autopilot/test_telemetry_fastpack.py)
    _values = {
        MSG["ATTITUDE"]: attitude_values, MSG["LOCAL_POSITION_NED"]: local_position_values,
        MSG["GLOBAL_POSITION_INT"]: global_position_values, MSG["ESTIMATOR_STATUS"]: estimator_status_values,
        MSG["LANDING_TARGET"]: landing_target_values,
    }
