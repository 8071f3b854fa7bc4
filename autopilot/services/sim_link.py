"""The sensor link: to the simulator (udpout to quad-sitl) or to a flight-control board.

It sends our HEARTBEAT at 1 Hz of wall time (the SITL streams only once it has heard the
autopilot), one HIL_ACTUATOR_CONTROLS per IMU sample echoing its ``time_usec``, and watches
for sensor loss: no IMU sample for ``loss_timeout`` of wall time while we had them is
announced as lost; the next sample announces resumption.
"""
from __future__ import annotations

import hashlib
import struct

from mavio import fastparse
from mavio.fastpack import FramePacker
from mavio.link import Link, mavlink, open_link

__all__ = ["SimLink", "SIM_STREAM", "SIM_DEFERRED", "ActuatorFramer"]

_LOCKSTEP_FLAG = 1
# what the simulator streams every tick (decoded directly: the same checks and messages)
SIM_STREAM = (mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_hil_optical_flow_message,
              mavlink.MAVLink_distance_sensor_message, mavlink.MAVLink_landing_target_message,
              mavlink.MAVLink_battery_status_message)
# the aiding frames a lockstep sample reads after its send when they precede its HIL_SENSOR
# (Autopilot._on_sim_messages): checked at once, in the datagram's order, unpacked when read
# (mavio.fastparse.Pending; in lockstep only); LANDING_TARGET only when the app fuses the
# camera after the send too (Autopilot._camera_after_send), else it is read before the sample
SIM_DEFERRED = (mavlink.MAVLink_hil_optical_flow_message, mavlink.MAVLink_distance_sensor_message,
                mavlink.MAVLink_battery_status_message, mavlink.MAVLink_landing_target_message)

_ACTUATORS = mavlink.MAVLink_hil_actuator_controls_message
_HEADER = struct.Struct("<BBBBBBBHB")
_SIGN = struct.Struct("<BQ")       # link id, then the 6-byte timestamp (the Q's top 2 bytes overwritten)
_HLEN = mavlink.HEADER_LEN_V2

try:  # pymavlink's own fast CRC when fastcrc is installed (a dependency of this project)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is in pyproject's dependencies
    _mcrf4xx = None


class ActuatorFramer:
    """``pack(time_usec, flags, controls, mode)``: the HIL_ACTUATOR_CONTROLS frame that
    ``mavio.fastpack.FramePacker`` (and pymavlink's ``hil_actuator_controls_send``) writes,
    byte for byte, written into one reused buffer with ``struct.pack_into`` (header, payload,
    CRC, signature in place; no frame grown by concatenation, no key + frame copy to hash) and
    returned as ``bytes``. The encoder's sequence and counters move on as theirs do, and the
    signing timestamp to the frame's + 1 (read once: pymavlink's ``+= 1`` reads a wall-clock
    timestamp a second time; with a clock that does not move, the same). Its payload ends
    with ``mode``: with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED always set there are no trailing
    zeros to truncate; a zero ``mode`` goes to ``FramePacker``."""

    __slots__ = ("mav", "_payload", "_size", "_extra", "_id_low", "_id_high", "_buf", "_view", "_fallback")

    def __init__(self, mav):
        self.mav = mav
        self._payload = _ACTUATORS.unpacker
        self._size = _ACTUATORS.unpacker.size
        self._extra = bytes((int(_ACTUATORS.crc_extra),))
        self._id_low = _ACTUATORS.id & 0xFFFF
        self._id_high = _ACTUATORS.id >> 16
        self._buf = bytearray(_HLEN + self._size + 2 + mavlink.MAVLINK_SIGNATURE_BLOCK_LEN)
        self._view = memoryview(self._buf)
        self._fallback = FramePacker(mav, _ACTUATORS)

    def pack(self, time_usec: int, flags: int, controls, mode: int) -> bytes:
        if not mode or _mcrf4xx is None:
            return self._fallback.pack(time_usec, flags, *controls, mode)
        mav = self.mav
        buf, view, size = self._buf, self._view, self._size
        signing = mav.signing
        signed = signing.sign_outgoing
        _HEADER.pack_into(buf, 0, 253, size, 1 if signed else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                          self._id_low, self._id_high)
        self._payload.pack_into(buf, _HLEN, time_usec, flags, *controls, mode)
        end = _HLEN + size
        crc = _mcrf4xx(self._extra, _mcrf4xx(view[1:end], 0xFFFF))
        buf[end] = crc & 0xFF
        buf[end + 1] = crc >> 8
        end += 2
        if signed:
            stamp = signing.timestamp   # read once (mavio.signing's is the wall clock's): max(last + 1, now)
            _SIGN.pack_into(buf, end, signing.link_id, stamp)
            end += 7
            h = hashlib.sha256(signing.secret_key)
            h.update(view[:end])
            buf[end:end + 6] = h.digest()[:6]
            end += 6
            signing.timestamp = stamp + 1
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += end
        return bytes(view[:end])


class SimLink:
    def __init__(self, url: str, *, system: int = 1, component: int = 1, lockstep: bool = True,
                 loss_timeout: float = 0.5, link: Link | None = None):
        self.link = link or open_link(url, system=system, component=component)
        self.lockstep = lockstep
        self.loss_timeout = loss_timeout
        self.last_sample_wall: float | None = None
        self.lost = False
        self.samples = 0
        self._next_heartbeat = 0.0
        self._zero = [0.0] * 16
        self._controls = [0.0] * 16
        self._framer = ActuatorFramer(self.link.mav)
        # the simulator's stream decoded directly (the same checks and messages; mavio.fastparse);
        # its HIL_SENSOR and LANDING_TARGET as their values (fastparse.ImuFrame, TargetFrame: no
        # message object; the camera's is read before the sample's send, so unpacking it later pays nothing)
        fastparse.install(self.link.mav, *SIM_STREAM, deferred=SIM_DEFERRED if lockstep else (),
                          records=(mavlink.MAVLink_hil_sensor_message, mavlink.MAVLink_landing_target_message))
        # a datagram of the HIL_SENSOR alone (3 of 4 samples) decoded whole, without the framing loop
        self.link.lone_decoder = fastparse.decoder_of(self.link.mav, mavlink.MAVLink_hil_sensor_message).lone

    def fileno(self) -> int:
        return self.link.fileno()

    def recv(self, drain: bool = True) -> list:
        """What has arrived; ``drain=False``: the first datagram's messages only (mavio.link)."""
        return self.link.recv(drain=drain)

    def heartbeat_due(self, wall: float, custom_mode: int, armed: bool) -> float:
        """Send the HEARTBEAT if due; returns the wall time of the next one."""
        if wall >= self._next_heartbeat:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            self.link.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom_mode,
                                         mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY)
            self._next_heartbeat = wall + 1.0
        return self._next_heartbeat

    def send_actuators(self, time_usec: int, motors, armed: bool) -> None:
        """One HIL_ACTUATOR_CONTROLS: controls 0..n-1 = motors 1..n (0..1)."""
        c = self._controls
        n = len(motors)
        if n > 16:
            raise ValueError(f"HIL_ACTUATOR_CONTROLS carries 16 controls, not {n} motors")
        c[:n] = motors      # in place, one slice store (not a loop a sample); a mixer's n is fixed
        mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        # the frame hil_actuator_controls_send would write, packed directly (ActuatorFramer);
        # wire order: time_usec, flags, controls[16], mode
        self.link.write(self._framer.pack(time_usec, _LOCKSTEP_FLAG if self.lockstep else 0, c, mode))

    def note_sample(self, wall: float) -> bool:
        """An IMU sample arrived; True if this ends a loss (resumed)."""
        self.samples += 1
        self.last_sample_wall = wall
        if self.lost:
            self.lost = False
            return True
        return False

    def check_loss(self, wall: float) -> bool:
        """True exactly once when samples stop for ``loss_timeout`` of wall time."""
        if self.lost or self.last_sample_wall is None:
            return False
        if wall - self.last_sample_wall > self.loss_timeout:
            self.lost = True
            return True
        return False

    def close(self) -> None:
        self.link.close()
