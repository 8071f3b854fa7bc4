"""Small helpers shared by the unit tests, written out independently of the code under test:
reference rotations (the paper's eq. 1, Z-Y-X) and a byte wire for a real pymavlink encoder."""
from __future__ import annotations

import math

import numpy as np

from mavio.link import mavlink

__all__ = ["Wire", "arrived", "dcm_from_euler", "quat_from_euler", "pymavlink_copies", "control_link_and_reference"]


def quat_from_euler(roll, pitch, yaw):
    """Z-Y-X Euler angles -> (w, x, y, z) body-to-NED, written out independently of the code."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def dcm_from_euler(roll, pitch, yaw):
    """Eq. 1: R = Rz(yaw) Ry(pitch) Rx(roll), body to NED."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - sr * cy],
                     [-sp, cp * sr, cp * cr]])


class Wire:
    """The byte side of a real pymavlink encoder: collects frames, decodes them back."""

    def __init__(self):
        self.frames: list[bytes] = []
        self._parser = mavlink.MAVLink(None)

    def write(self, buf):
        self.frames.append(bytes(buf))

    def messages(self):
        out = []
        for f in self.frames:
            out.extend(self._parser.parse_buffer(f) or [])
        self.frames.clear()
        return out


def arrived(msg, encoder):
    """``msg`` as it arrives: packed by ``encoder`` (its ids) and parsed back."""
    return mavlink.MAVLink(None).parse_buffer(msg.pack(encoder))[0]


class SendSpy:
    """Wraps an Autopilot's ``sim.send_actuators``: ``read(ap)`` is recorded, with the sample's
    time_usec, each time a command goes out (the real send still runs)."""

    def __init__(self, ap, read):
        self.ap = ap
        self.read = read
        self.at_send = []
        self._send = ap.sim.send_actuators
        ap.sim.send_actuators = self

    def __call__(self, time_usec, motors, armed):
        self.at_send.append((time_usec, *self.read(self.ap)))
        self._send(time_usec, motors, armed)


_G = 9.80665


def _i16(v):
    return max(-32768, min(32767, int(round(v))))


def _u16(v):
    return max(0, min(65535, int(round(v))))


def pymavlink_copies(mav, mav201, origin, out, file_url: str = "") -> None:
    """One tick's ground-station copies through pymavlink's ``*_send`` on encoders ``mav``
    (system 200) and ``mav201`` (201): quad-sitl's ControlLink encoding before mavio.fastpack,
    the reference its frames are held to (tests/sitl/test_control_frames.py,
    bench/bench_control_copies.py)."""
    from sitl.simulation import ned_to_geodetic

    tr, fr = out.truth, out.frame
    if tr is not None:
        t_ms = tr.time_usec // 1000
        pn, pe, pd = tr.position
        vn, ve, vd = tr.velocity
        lat, lon, alt = ned_to_geodetic(origin.lat_deg, origin.lon_deg, origin.alt_m, pn, pe, pd)
        wn, we, wd = tr.wind
        airspeed = math.sqrt((vn - wn) ** 2 + (ve - we) ** 2 + (vd - wd) ** 2)
        fx, fy, fz = tr.specific_force
        p, q, r = tr.rates
        mav.hil_state_quaternion_send(
            tr.time_usec, tr.quaternion, p, q, r, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000.0)), _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0),
            _u16(airspeed * 100.0), _u16(airspeed * 100.0),
            _i16(fx / _G * 1000.0), _i16(fy / _G * 1000.0), _i16(fz / _G * 1000.0))
        mav.local_position_ned_send(t_ms, pn, pe, pd, vn, ve, vd)
        tn, te, td = tr.target_position
        tvn, tve, tvd = tr.target_velocity
        mav201.local_position_ned_send(t_ms, tn, te, td, tvn, tve, tvd)
        yaw = math.atan2(math.sin(tr.target_heading), math.cos(tr.target_heading))
        mav201.attitude_send(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
    if fr is not None:
        la, lo, al = ned_to_geodetic(origin.lat_deg, origin.lon_deg, origin.alt_m, *fr.position)
        mav.camera_image_captured_send(fr.time_usec // 1000, 0, 0, int(round(la * 1e7)), int(round(lo * 1e7)),
                                       int(round(al * 1000.0)), int(round(-fr.position[2] * 1000.0)),
                                       fr.quaternion, fr.index, 1, file_url.encode("utf-8")[:205])
        if fr.landing_target is not None:
            mav.landing_target_send(fr.time_usec, **fr.landing_target)


class _Sink:
    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


def control_link_and_reference(origin, signed: bool):
    """A quad-sitl ControlLink with one (fake) client whose datagrams land in a sink, and the
    pymavlink reference encoders of 200 and 201 writing to another (with the same signing
    state when ``signed``: one key, link id 2, a fixed clock, so the same timestamps both
    ways). Returns (ctl, sink, ref, ref201, ref_sink); sinks keep ``frames``."""
    import time
    import types

    from mavio.signing import enable_signing
    from sitl.link import ControlLink
    from sitl.params import SimParams

    ctl = ControlLink("udpin:127.0.0.1:0", SimParams(), lambda plan: None, origin, log=lambda text: None)
    sink = _Sink()
    ctl.link.write = sink.write
    ctl.link.clients[("127.0.0.1", 9)] = time.monotonic()
    ref_sink = _Sink()
    ref = mavlink.MAVLink(ref_sink, srcSystem=200, srcComponent=1)
    ref201 = mavlink.MAVLink(ref_sink, srcSystem=201, srcComponent=1)
    if signed:
        key, clock = bytes(range(32)), (lambda: 1.8e9)
        enable_signing(ctl.link, key, 2, clock=clock, extra_encoders=(ctl.mav201,))
        enable_signing(types.SimpleNamespace(mav=ref), key, 2, clock=clock, extra_encoders=(ref201,))
    return ctl, sink, ref, ref201, ref_sink
