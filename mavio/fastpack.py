"""MAVLink 2 frames of one message type, packed without building a message object.

pymavlink's ``*_send`` builds a message object, a header object and the frame through three
layers of calls: about 5 us a frame here. The lockstep messages (HIL_SENSOR from the
simulator, HIL_ACTUATOR_CONTROLS from the autopilot) go out 250 times a simulated second,
so :class:`FramePacker` packs them directly: the message's own ``struct`` format, its CRC
extra and id, MAVLink 2's trailing-zero truncation, the X.25 CRC (fastcrc, as pymavlink
uses), and signing exactly as pymavlink signs (``sign_packet``: link id and timestamp, then
the first 6 bytes of SHA-256 over key + frame; the timestamp then counts up). The frame
is byte for byte the one ``mav.<msg>_send`` would write (tests/mavio/test_fastpack.py), and
the encoder's sequence number and counters move on the same way.
"""
from __future__ import annotations

import hashlib
import struct

from mavio.link import mavlink

__all__ = ["FramePacker"]

try:  # pymavlink's own fast CRC when fastcrc is installed (a dependency of this project)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is in pyproject's dependencies
    _mcrf4xx = None

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN = struct.Struct("<BQ")


def _crc(buf: bytes, extra: int) -> int:
    if _mcrf4xx is not None:
        return _mcrf4xx(bytes((extra,)), _mcrf4xx(buf, 0xFFFF))
    return mavlink.x25crc(bytes(buf) + bytes((extra,))).crc


class FramePacker:
    """``pack(*fields)`` -> the frame of one ``msg_class`` message from encoder ``mav``.

    ``fields`` in the message's wire order (``msg_class.ordered_fieldnames``, arrays
    flattened), as its ``struct`` format takes them.
    """

    __slots__ = ("mav", "_payload", "_extra", "_id_low", "_id_high")

    def __init__(self, mav, msg_class):
        self.mav = mav
        self._payload = msg_class.unpacker
        self._extra = int(msg_class.crc_extra)
        self._id_low = msg_class.id & 0xFFFF
        self._id_high = msg_class.id >> 16

    def pack(self, *fields) -> bytes:
        mav = self.mav
        payload = self._payload.pack(*fields)
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:     # MAVLink 2: trailing zeros are not sent
            plen -= 1
        signing = mav.signing
        signed = signing.sign_outgoing
        buf = bytearray(_HEADER.pack(253, plen, 1 if signed else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                                     self._id_low, self._id_high))
        buf += payload[:plen]
        buf += _CRC.pack(_crc(bytes(buf[1:]), self._extra))
        if signed:
            # the timestamp read once: mavio.signing's is the wall clock's, max(last + 1, now), and
            # pymavlink's ``+= 1`` reads it a second time; with a clock that does not move, the same
            stamp = signing.timestamp
            buf += _SIGN.pack(signing.link_id, stamp)[:7]
            buf += hashlib.sha256(signing.secret_key + bytes(buf)).digest()[:6]
            signing.timestamp = stamp + 1
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return bytes(buf)
