"""Small helpers shared by the unit tests, written out independently of the code under test:
reference rotations (the paper's eq. 1, Z-Y-X) and a byte wire for a real pymavlink encoder."""
from __future__ import annotations

import math

import numpy as np

from mavio.link import mavlink

__all__ = ["Wire", "arrived", "dcm_from_euler", "quat_from_euler"]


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
