"""The simulator's two MAVLink services: the autopilot link and the simulation-control link.

* :class:`AutopilotLink` (``udpin:127.0.0.1:4560`` by default, system 200, one client: the
  latest sender) carries the lockstep stream: per IMU tick the due HIL_OPTICAL_FLOW,
  DISTANCE_SENSOR, LANDING_TARGET and BATTERY_STATUS, then HIL_SENSOR last; it receives
  HEARTBEAT and HIL_ACTUATOR_CONTROLS.
* :class:`ControlLink` (``udpin:127.0.0.1:14560``, any number of clients) serves the ground
  station: HEARTBEATs of the simulator (200) and of the ground target (201), vehicle truth
  (HIL_STATE_QUATERNION, LOCAL_POSITION_NED from 200), target truth (LOCAL_POSITION_NED,
  ATTITUDE from 201, through a second encoder with srcSystem 201 writing into the same
  socket), CAMERA_IMAGE_CAPTURED per frame, a copy of each LANDING_TARGET, STATUSTEXT, the
  ``SIM_*`` parameters and the target's mission.

The per-tick frames of both links (the lockstep stream; the truth, CAMERA_IMAGE_CAPTURED and
LANDING_TARGET copies) are packed directly by ``mavio.fastpack`` (byte for byte pymavlink's
``*_send``); the rest goes through the encoders' ``*_send`` methods. Nothing is packed for
the control link while it has no client. The lockstep defers the control link's copies
into its wait for the echo (``ControlLink.defer_tick``; docs/sitl.md).
"""
from __future__ import annotations

import math
import sys
import time
from typing import Callable

from mavio import fastparse
from mavio.fastpack import FramePacker
from mavio.link import BATCH_BYTES, Link, mavlink, open_link

from sitl.mission import MissionPlan, MissionServer
from sitl.params import ParamServer, SimParams
from sitl.simulation import FrameOut, TickOutput, TruthOut, ned_to_geodetic, python_tick_wanted

__all__ = ["AutopilotLink", "ControlLink", "SIM_SYSTEM", "TARGET_SYSTEM", "chunk_statustext"]

SIM_SYSTEM = 200
TARGET_SYSTEM = 201
NAMED_VALUE_INT_ID = 252   # REQUEST_MESSAGE of it on the control link: the rejected-input counters
TAKEOVER_S = 1.0      # the autopilot link's current peer must be silent this long before another replaces it
_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_G = 9.80665
_STATUSTEXT_LEN = 50


def chunk_statustext(text: str) -> list[bytes]:
    """A text cut into STATUSTEXT chunks of 50 bytes (MAVLink 2 ``id``/``chunk_seq``)."""
    raw = text.encode("utf-8", "replace")
    if len(raw) <= _STATUSTEXT_LEN:
        return [raw]
    return [raw[i:i + _STATUSTEXT_LEN] for i in range(0, len(raw), _STATUSTEXT_LEN)]


class _FrameBatch:
    """Collects the frames of one tick so they leave in one datagram: one send (and one wake-up
    of the receiver) instead of one per message. MAVLink over UDP allows several frames in a
    datagram; every receiver here parses whole buffers (``mavio.link``)."""

    __slots__ = ("buf",)

    def __init__(self):
        self.buf = bytearray()

    def write(self, frame) -> None:
        self.buf += frame


def _flush_first(ctl: "ControlLink", encoder_send):
    """An encoder's ``send`` that sends a deferred tick (ControlLink.defer_tick) first, before
    the message takes its sequence number: a parameter, a mission item, a STATUSTEXT, a
    HEARTBEAT go out after it, as they would have had it been sent at once."""

    def send(mavmsg, force_mavlink1=False):
        if ctl._pending is not None or ctl._held:
            ctl._send_deferred()
        encoder_send(mavmsg, force_mavlink1=force_mavlink1)
    return send


def landing_target_frame(packer: FramePacker, time_usec: int, lt: dict) -> bytes:
    """The LANDING_TARGET frame of ``landing_target_send(time_usec, **lt)``, packed by ``packer``."""
    q = lt["q"]
    return packer.pack(time_usec, lt["angle_x"], lt["angle_y"], lt["distance"], lt["size_x"], lt["size_y"],
                       lt["target_num"], lt["frame"], lt["x"], lt["y"], lt["z"], q[0], q[1], q[2], q[3],
                       lt["type"], lt["position_valid"])


class _StatusTexter:
    """Sends STATUSTEXT, chunked when longer than 50 bytes."""

    def __init__(self):
        self._id = 0

    def send(self, mav, severity: int, text: str) -> None:
        chunks = chunk_statustext(text)
        if len(chunks) == 1:
            mav.statustext_send(severity, chunks[0])
            return
        self._id = self._id % 65535 + 1
        for seq, chunk in enumerate(chunks):
            mav.statustext_send(severity, chunk, self._id, seq)
        if len(chunks[-1]) == _STATUSTEXT_LEN:
            mav.statustext_send(severity, b"", self._id, len(chunks))  # a terminating empty chunk


class AutopilotLink:
    """The SITL end of the lockstep link (one autopilot: the latest sender)."""

    def __init__(self, url: str, *, tlog=None):
        self.url = url
        # one autopilot: a restarted one (a new address) takes over once the old one has been
        # silent for TAKEOVER_S; a stray or hostile sender never takes a live autopilot's stream
        self.link: Link = open_link(url, system=SIM_SYSTEM, component=1, max_clients=1, tlog=tlog,
                                    takeover_after=TAKEOVER_S)
        self.mav = self.link.mav
        # the lockstep echo decoded directly (the same checks and counters; mavio.fastparse): its
        # values straight from the frame's bytes (an ActuatorFrame: time_usec, controls, mode,
        # flags; no message object), and a datagram of the echo alone (nearly every one) without
        # the link's framing loop
        echo = mavlink.MAVLink_hil_actuator_controls_message
        if python_tick_wanted():         # the A/B switch of sitl.tick: the message, every datagram framed
            fastparse.install(self.mav, echo)
        else:
            fastparse.install(self.mav, echo, records=(echo,))
            self.link.lone_decoder = fastparse.decoder_of(self.mav, echo).lone
        self.heard = False                 # an autopilot HEARTBEAT was heard from the current peer
        self.peer = None                   # its address
        # latest command (free-running mode and the record of what was applied)
        self.controls: tuple[float, ...] = (0.0,) * 16   # controls[i] = motor i+1 (all 16 kept)
        self.armed = False
        self.last_actuator_wall = 0.0
        self._batch = _FrameBatch()
        self._hil_sensor = FramePacker(self.mav, mavlink.MAVLink_hil_sensor_message)
        # the other lockstep-stream frames at 30-50 Hz, packed directly too (byte for byte
        # pymavlink's: tests/sitl/test_link_frames.py)
        self._flow = FramePacker(self.mav, mavlink.MAVLink_hil_optical_flow_message)
        self._range = FramePacker(self.mav, mavlink.MAVLink_distance_sensor_message)
        self._landing_target = FramePacker(self.mav, mavlink.MAVLink_landing_target_message)

    def fileno(self) -> int:
        return self.link.fileno()

    @property
    def connected(self) -> bool:
        return self.heard and bool(self.link.clients)

    def send_tick(self, out: TickOutput) -> None:
        """The messages due at this tick, HIL_SENSOR last (docs/mavlink.md order), in one datagram."""
        if out.flow is None and out.distance is None and out.frame is None and out.battery is None:
            # the HIL_SENSOR alone (most ticks): its frame straight out, without the batch
            self.link.write(self._hil_frame(out.hil_sensor))
            return
        mav = self.mav
        batch = self._batch
        mav.file = batch
        try:
            self._encode_tick(out)
        finally:
            mav.file = self.link
        self.link.write(batch.buf)
        batch.buf.clear()

    def _encode_tick(self, out: TickOutput) -> None:
        mav = self.mav
        write = mav.file.write
        t = out.time_usec
        if out.flow is not None:
            f = out.flow.sample
            # wire order (the fields of hil_optical_flow_send: t, sensor_id 0, integration time,
            # the five integrals, temperature, quality, time_delta_distance_us 0, distance)
            write(self._flow.pack(t, f.integration_time_us, f.integrated_x, f.integrated_y, f.integrated_xgyro,
                                  f.integrated_ygyro, f.integrated_zgyro, 0, f.distance,
                                  int(round(out.hil_sensor.temperature * 100.0)), 0, f.quality))
        if out.distance is not None:
            r = out.distance
            if r.distance is None:
                current, quality = 0, 0
            else:
                current, quality = int(round(r.distance * 100.0)), 100
            cov = min(254, int(round((r.std * 100.0) ** 2)))
            write(self._range.pack(t // 1000, int(round(r.min_distance * 100.0)), int(round(r.max_distance * 100.0)),
                                   current, mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                   mavlink.MAV_SENSOR_ROTATION_PITCH_270, cov, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                   quality))
        # a frame published at this tick (captured at or before it: the camera's latency,
        # Simulation), stamped with its capture
        if out.frame is not None and out.frame.landing_target is not None:
            self._write_landing_target(write, out.frame)
        if out.battery is not None:
            b = out.battery.status
            mv = max(0, min(65534, b.voltage_mv))
            mav.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
                                    (mv,) + (65535,) * 9, b.current_ca, b.consumed_mah, -1, b.remaining_pct)
        self.send_hil_sensor(out)

    def _write_landing_target(self, write, frame: FrameOut) -> None:
        write(landing_target_frame(self._landing_target, frame.time_usec, frame.landing_target))

    def send_hil_sensor(self, out: TickOutput) -> None:
        self.mav.file.write(self._hil_frame(out.hil_sensor))

    def _hil_frame(self, h) -> bytes:
        # the frame hil_sensor_send would write, packed directly (mavio.fastpack: 250 a second)
        return self._hil_sensor.pack(h.time_usec, h.xacc, h.yacc, h.zacc, h.xgyro, h.ygyro, h.zgyro, h.xmag, h.ymag,
                                     h.zmag, 0.0, 0.0, 0.0, h.temperature, h.fields_updated, 0)

    def take_actuator(self, msg) -> None:
        """Record a HIL_ACTUATOR_CONTROLS (its message or its ActuatorFrame) as the latest command."""
        self.controls = tuple(msg.controls)
        self.armed = bool(msg.mode & _ARMED)


# --copies-batch: held copies go out, with the tick that finds them this old (wall seconds), even
# when fewer than batch_ticks: a slow lockstep (a loaded machine, a debugger) does not delay a
# ground station's live view by batch_ticks ticks of its slow pace (docs/sitl.md "The control link")
HOLD_WALL_S = 0.02


class ControlLink:
    """The simulation-control service for ground stations (any number of clients)."""

    def __init__(self, url: str, params: SimParams, on_mission: Callable[[MissionPlan | None], None],
                 origin, *, tlog=None, log=None):
        self.url = url
        self.link: Link = open_link(url, system=SIM_SYSTEM, component=1, tlog=tlog)
        self.mav = self.link.mav
        self.mav201 = mavlink.MAVLink(self.link, srcSystem=TARGET_SYSTEM, srcComponent=1)
        self._texter = _StatusTexter()
        self.origin = origin
        self.log = log if log is not None else (lambda text: print(f"quad-sitl: {text}", file=sys.stderr))
        self.params = ParamServer(params, self.mav, self.statustext, SIM_SYSTEM)
        # The mission's texts (accepted / refused, why) come from its owner, 201, with its replies.
        self.mission = MissionServer(self.mav201, on_mission, self.statustext_201, system_id=TARGET_SYSTEM)
        self._next_heartbeat = 0.0
        self._batch = _FrameBatch()
        self.rejected_input: Callable[[], dict] | None = None   # set by the app: counters by kind
        # the truth and frame copies packed directly (mavio.fastpack; byte for byte pymavlink's
        # *_send: tests/sitl/test_control_frames.py), each encoder its own sequence
        self._state_q = FramePacker(self.mav, mavlink.MAVLink_hil_state_quaternion_message)
        self._position = FramePacker(self.mav, mavlink.MAVLink_local_position_ned_message)
        self._target_position = FramePacker(self.mav201, mavlink.MAVLink_local_position_ned_message)
        self._target_attitude = FramePacker(self.mav201, mavlink.MAVLink_attitude_message)
        self._captured = FramePacker(self.mav, mavlink.MAVLink_camera_image_captured_message)
        self._landing_target = FramePacker(self.mav, mavlink.MAVLink_landing_target_message)
        # A deferred tick (defer_tick: the lockstep sends it from its wait for the echo, off the
        # critical path). Every other way out of this link's encoders sends it first, so the
        # ground stations see the same frames in the same order (and sequence numbers) as if it
        # had gone at once (both encoders' send: _flush_first; Link.send_to: _send_counters).
        # With batch_ticks > 1 the same bytes, the copies of several ticks in one datagram.
        self._pending: tuple | None = None
        self.deferred = {"in_wait": 0, "late": 0}   # deferred ticks sent from a wait / by a later output
        # --copies-batch: the wait's flush holds the packed copies of up to this many ticks in one
        # datagram (fewer wake-ups of the ground stations, each a few tens to 200 us of a CPU on
        # this VM); anything else the link sends, a stall, a closing send them first. 1: one a tick
        self.batch_ticks = 1
        self._held = 0                               # ticks packed into _batch, not written yet
        self._held_since = 0.0                       # wall time the first of them was packed
        self.datagrams = 0                           # datagrams of copies written
        for mav in (self.mav, self.mav201):
            mav.send = _flush_first(self, mav.send)

    def fileno(self) -> int:
        return self.link.fileno()

    @property
    def has_clients(self) -> bool:
        return bool(self.link.clients)

    # --- output ------------------------------------------------------------------------------
    def statustext(self, severity: int, text: str) -> None:
        if self.link.clients:
            self._texter.send(self.mav, severity, text)

    def statustext_201(self, severity: int, text: str) -> None:
        if self.link.clients:
            self._texter.send(self.mav201, severity, text)

    def event(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """An event: STATUSTEXT to the ground stations and a line on stderr."""
        self.log(text)
        self.statustext(severity, text)

    def heartbeats(self, now: float) -> None:
        """HEARTBEAT of 200 and 201 at 1 Hz of wall time."""
        if now < self._next_heartbeat:
            return
        self._next_heartbeat = now + 1.0
        if not self.link.live_clients():
            return
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)
        self.mav201.heartbeat_send(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                   mavlink.MAV_STATE_ACTIVE)

    def send_tick(self, out: TickOutput, file_url: str = "") -> None:
        """Truth and frame messages due at this tick, in one datagram per client (now; a deferred
        tick first)."""
        self._send_deferred()
        if not self.link.clients or (out.truth is None and out.frame is None):
            return
        self._send(out.truth, out.frame, file_url)
        if self._held:
            self._write_held()

    def defer_tick(self, out: TickOutput, file_url: str = "") -> None:
        """``send_tick`` later: at :meth:`flush` (the lockstep's wait for the echo) or before
        anything else this link sends, whichever comes first (a deferred tick first)."""
        if self._pending is not None:
            self._send_pending(late=True)
        if not self.link.clients or (out.truth is None and out.frame is None):
            return
        self._pending = (out.truth, out.frame, file_url)

    @property
    def pending(self) -> bool:
        """A deferred tick waits to be sent."""
        return self._pending is not None

    def flush(self, hold: bool = True) -> bool:
        """Send the deferred tick, if any (False: no more work). ``hold``: into the datagram of
        held copies, written once it holds ``batch_ticks`` ticks; False: written now too."""
        if self._pending is not None:
            self._send_pending(late=False)
        if not hold and self._held:
            self._write_held()
        return False

    def _send_deferred(self) -> None:
        """What defer_tick and flush left, out now: before anything else this link sends."""
        if self._pending is not None:
            self._send_pending(late=True)
        if self._held:
            self._write_held()

    def _send_pending(self, *, late: bool) -> None:
        truth, frame, url = self._pending
        self._pending = None
        self.deferred["late" if late else "in_wait"] += 1
        self._send(truth, frame, url)

    def _send(self, truth: TruthOut | None, frame: FrameOut | None, file_url: str) -> None:
        buf = self._batch.buf
        # copies held (batch_ticks > 1): the datagram stays within BATCH_BYTES (no IP fragments
        # on a real network); one tick's copies are far less
        tick = bytearray() if self._held else buf
        if truth is not None:
            self._pack_truth(tick, truth)
        if frame is not None:
            self._pack_frame(tick, frame, file_url)
        if tick is not buf:
            if len(buf) + len(tick) > BATCH_BYTES:
                self._write_held()
            buf += tick
        self._held += 1
        if self._held >= self.batch_ticks:
            self._write_held()
        elif self._held == 1:
            self._held_since = time.monotonic()
        elif time.monotonic() - self._held_since >= HOLD_WALL_S:
            self._write_held()      # a slow pair: no tick's copies held much longer than that

    def _write_held(self) -> None:
        buf = self._batch.buf
        self.link.write(buf)
        buf.clear()
        self._held = 0
        self.datagrams += 1

    def _pack_truth(self, buf: bytearray, tr: TruthOut) -> None:
        # the fields as hil_state_quaternion_send / local_position_ned_send / attitude_send took
        # them, in wire order (the same geodetic conversion and rounding)
        t_ms = tr.time_usec // 1000
        pn, pe, pd = tr.position
        vn, ve, vd = tr.velocity
        lat, lon, alt = ned_to_geodetic(self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m, pn, pe, pd)
        wn, we, wd = tr.wind
        airspeed = math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + (vd - wd) ** 2)
        fx, fy, fz = tr.specific_force
        p, q, r = tr.rates
        qw, qx, qy, qz = tr.quaternion
        air = _u16(airspeed * 100.0)
        buf += self._state_q.pack(
            tr.time_usec, qw, qx, qy, qz, p, q, r, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000.0)), _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0), air, air,
            _i16(fx / _G * 1000.0), _i16(fy / _G * 1000.0), _i16(fz / _G * 1000.0))
        buf += self._position.pack(t_ms, pn, pe, pd, vn, ve, vd)
        tn, te, td = tr.target_position
        tvn, tve, tvd = tr.target_velocity
        buf += self._target_position.pack(t_ms, tn, te, td, tvn, tve, tvd)
        yaw = math.atan2(math.sin(tr.target_heading), math.cos(tr.target_heading))
        buf += self._target_attitude.pack(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def _pack_frame(self, buf: bytearray, fr: FrameOut, file_url: str = "") -> None:
        la, lo, al = ned_to_geodetic(self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m, *fr.position)
        qw, qx, qy, qz = fr.quaternion
        # wire order: time_utc 0, time_boot_ms, lat, lon, alt, relative_alt, q, image_index,
        # camera_id 0, capture_result 1, file_url
        buf += self._captured.pack(0, fr.time_usec // 1000, int(round(la * 1e7)), int(round(lo * 1e7)),
                                   int(round(al * 1000.0)), int(round(-fr.position[2] * 1000.0)), qw, qx, qy, qz,
                                   fr.index, 0, 1, file_url.encode("utf-8")[:205])
        if fr.landing_target is not None:
            buf += landing_target_frame(self._landing_target, fr.time_usec, fr.landing_target)

    # --- input ---------------------------------------------------------------------------------
    def handle(self, msg) -> None:
        kind = msg.get_type()
        if kind.startswith("PARAM_"):
            self.params.handle(msg)
        elif kind.startswith("MISSION_"):
            self.mission.handle(msg)
        elif kind == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE \
                and msg.param1 == NAMED_VALUE_INT_ID and msg.target_system in (0, SIM_SYSTEM) \
                and self.rejected_input is not None:
            self._send_counters(msg)

    def _send_counters(self, request) -> None:
        """REQUEST_MESSAGE of NAMED_VALUE_INT: the rejected-input counters, then the ACK."""
        addr = getattr(request, "_link_addr", None)
        self._send_deferred()    # send_to bypasses the encoders' send: the deferred copies first
        out = [self.mav.named_value_int_encode(0, name.encode(), min(int(v), 2**31 - 1))
               for name, v in self.rejected_input().items()]
        out.append(self.mav.command_ack_encode(request.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                               request.get_srcSystem(), request.get_srcComponent()))
        for m in out:
            if addr is not None:
                self.link.send_to(m, addr)
            else:
                self.link.send(m)

    def poll(self) -> None:
        """Receive and answer what the ground stations sent; mission retries."""
        for msg in self.link.recv():
            self.handle(msg)
        self.mission.poll()

    def close(self) -> None:
        self.flush(hold=False)
        self.link.close()


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _u16(v: float) -> int:
    return max(0, min(65535, int(round(v))))
