"""MAVLink 2 frames of chosen message types decoded directly (the lockstep frames).

pymavlink's ``MAVLink.decode`` is generic: a header object built through ``struct``, the CRC
through its ``x25crc`` object, the payload copied three times, field order maps walked for
every frame. :class:`FrameDecoder` does the same steps for one message class, with what can
be worked out once (its id, CRC extra, ``struct``, field layout) worked out at construction:
HIL_SENSOR in about half the time (``bench/bench_control.py`` prints both). :func:`install` puts
them in front of a link's ``mav.decode`` (an instance attribute: ``mavio.link`` looks
``mav.decode`` up for every datagram, so it needs no change); other frames still go to
pymavlink's ``decode``. It does what ``MAVLink.decode`` does, in the same order:

* framing: a frame that is not MAVLink 2, not this message, or whose length disagrees with
  its header is refused (:class:`FrameRejected`);
* the CRC with the message's CRC extra (fastcrc, as pymavlink and ``mavio.fastpack`` use);
* signing exactly as ``MAVLink.decode`` does it, statement for statement: ``sig_count``,
  ``mav.check_signature`` (``mavio.signing`` replaces it with its own, with timestamps and
  rejection counters), ``goodsig_count`` / ``badsig_count``, the ``allow_unsigned_callback``
  with ``unsigned_count`` / ``reject_count``; a refused frame raises :class:`FrameRejected`;
* the payload zero-padded (MAVLink 2 truncates trailing zeros), arrays and strings as
  pymavlink returns them, and the same message object (``_header``, ``_crc``, ``_msgbuf``,
  ``_payload``, ``_signed``, ``_link_id``).
"""
from __future__ import annotations

from collections import namedtuple

from mavio.link import mavlink

__all__ = ["FrameDecoder", "FrameRejected", "Pending", "ImuFrame", "ActuatorFrame", "TargetFrame", "install",
           "decoder_of"]

try:  # pymavlink's own fast CRC when fastcrc is installed (a dependency of this project)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc is in pyproject's dependencies
    _mcrf4xx = None

_V2 = mavlink.PROTOCOL_MARKER_V2
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIG_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
_HEADER_LEN = mavlink.HEADER_LEN_V2
_ACTUATORS = mavlink.MAVLink_hil_actuator_controls_message
_ACTUATORS_ID = int(_ACTUATORS.id)
_TARGET = mavlink.MAVLink_landing_target_message
_TARGET_ID = int(_TARGET.id)


class FrameRejected(mavlink.MAVError):
    """A frame this decoder refuses (framing, CRC, signature): the caller drops and counts it."""


def _crc(buf, extra: bytes) -> int:
    """X.25 over ``buf`` and then the message's CRC extra (``extra``, its one byte): one call."""
    if _mcrf4xx is not None:
        return _mcrf4xx(buf + extra, 0xFFFF)
    return mavlink.x25crc(bytes(buf) + extra).crc


class FrameDecoder:
    """``decode(mav, frame)``: one ``msg_class`` message from a MAVLink 2 frame received by
    the pymavlink ``MAVLink`` object ``mav`` (its signing state and counters)."""

    __slots__ = ("msg_class", "msg_id", "_extra", "_unpacker", "_size", "_layout", "_strings", "_deferred",
                 "_record", "_fields_of")

    def __init__(self, msg_class, *, deferred: bool = False, record: bool = False):
        self.msg_class = msg_class
        self._deferred = deferred       # return a Pending frame: checked now, unpacked on .message()
        # HIL_SENSOR, HIL_ACTUATOR_CONTROLS, LANDING_TARGET: return its record (ImuFrame, ActuatorFrame,
        # TargetFrame: the values straight from the frame's bytes)
        self._record = record
        if record and msg_class not in (mavlink.MAVLink_hil_sensor_message, _ACTUATORS, _TARGET):
            raise ValueError(f"a record is HIL_SENSOR's (ImuFrame), HIL_ACTUATOR_CONTROLS' (ActuatorFrame) or "
                             f"LANDING_TARGET's (TargetFrame), not {msg_class.msgname}'s")
        self.msg_id = int(msg_class.id)
        self._extra = bytes((int(msg_class.crc_extra),))     # the CRC extra, the byte _crc appends
        self._unpacker = msg_class.unpacker
        self._size = msg_class.unpacker.size
        orders, lengths = msg_class.orders, msg_class.lengths
        if sum(lengths) == len(lengths):
            # no arrays: field i is struct value orders[i] (None: already in order)
            self._layout = None if list(orders) == list(range(len(orders))) else tuple(orders)
        else:
            # (first struct index, length) per field in declaration order, as decode() walks it
            self._layout = tuple((sum(lengths[:o]), lengths[o]) for o in orders)
        fmt = msg_class.unpacker.format
        self._strings = "s" in (fmt.decode() if isinstance(fmt, bytes) else fmt)
        self._fields_of = _fields_class(msg_class)    # Pending.fields(): the values without the message object

    def decode(self, mav, frame: bytearray):
        n = len(frame)
        if n < _HEADER_LEN + 2 or frame[0] != _V2:
            raise FrameRejected("not a MAVLink 2 frame")
        msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        if msg_id != self.msg_id:
            raise FrameRejected(f"message {msg_id} is not {self.msg_class.msgname}")
        flags = frame[2]
        sig_len = _SIG_LEN if flags & _SIGNED else 0
        mlen = frame[1]
        if mlen != n - (_HEADER_LEN + 2 + sig_len):
            raise FrameRejected(f"invalid MAVLink message length {n - (_HEADER_LEN + 2 + sig_len)}, header says {mlen}")
        end = n - 2 - sig_len
        crc = frame[end] | (frame[end + 1] << 8)
        if crc != _crc(frame[1:end], self._extra) and not mavlink.MAVLINK_IGNORE_CRC:
            raise FrameRejected(f"invalid MAVLink CRC in msgID {msg_id}")
        src_system, src_component = frame[5], frame[6]
        signing = mav.signing
        sig_ok = False
        if sig_len:
            signing.sig_count += 1
        if signing.secret_key is not None:
            # MAVLink.decode's policy, statement for statement (same counters, same callbacks)
            accept = False
            if sig_len:
                sig_ok = mav.check_signature(frame, src_system, src_component)
                accept = sig_ok
                if sig_ok:
                    signing.goodsig_count += 1
                else:
                    signing.badsig_count += 1
                if not accept and signing.allow_unsigned_callback is not None:
                    accept = signing.allow_unsigned_callback(mav, msg_id)
                    if accept:
                        signing.unsigned_count += 1
                    else:
                        signing.reject_count += 1
            elif signing.allow_unsigned_callback is not None:
                accept = signing.allow_unsigned_callback(mav, msg_id)
                if accept:
                    signing.unsigned_count += 1
                else:
                    signing.reject_count += 1
            if not accept:
                raise FrameRejected("Invalid signature")
        if self._record:
            # the payload's values without the message object (a zero-truncated payload padded first)
            t = self._unpacker.unpack_from(frame, _HEADER_LEN) if mlen >= self._size else \
                self._unpacker.unpack(bytes(frame[_HEADER_LEN:end]) + bytes(self._size - mlen))
            if self.msg_id == _ACTUATORS_ID:   # wire order: time_usec, flags, controls[16], mode
                return ActuatorFrame(t[0], t[2:18], t[18], t[1],
                                     (self, (frame, end, crc, sig_ok, flags, mlen, src_system, src_component)))
            if self.msg_id == _TARGET_ID:
                # wire order: time_usec, angle_x, angle_y, distance, size_x, size_y, target_num, frame,
                # x, y, z, q[4], type, position_valid
                return TargetFrame(t[0], t[1], t[2], t[3], t[4], t[5], t[11:15], t[16], t[7],
                                   (self, (frame, end, crc, sig_ok, flags, mlen, src_system, src_component)))
            return ImuFrame(t[0], t[1:4], t[4:7], t[7:10], t[14],
                            (self, (frame, end, crc, sig_ok, flags, mlen, src_system, src_component)))
        if self._deferred:
            return Pending(self, (frame, end, crc, sig_ok, flags, mlen, src_system, src_component))
        return self._message(frame, end, crc, sig_ok, flags, mlen, src_system, src_component)

    def lone(self, mav, data: bytes):
        """``decode(mav, data)`` when the datagram ``data`` is exactly one MAVLink 2 frame of
        this type (flags known, its length its header's): the lockstep's lone sample, without
        the datagram's framing loop, the dispatch or the frame's copy (``mavio.link``'s
        ``Link.lone_decoder``); None when it is anything else (the link frames it as before).
        The same checks, counters and refusals (:class:`FrameRejected`) as ``decode``."""
        n = len(data)
        if n < _HEADER_LEN + 2 or data[0] != _V2 or data[2] & ~_SIGNED \
                or data[1] != n - (_HEADER_LEN + 2 + (_SIG_LEN if data[2] & _SIGNED else 0)) \
                or (data[7] | (data[8] << 8) | (data[9] << 16)) != self.msg_id:
            return None
        return self.decode(mav, data)

    def _values(self, frame, end, mlen) -> list:
        """The checked frame's field values in declaration order, as ``_message`` gives them to
        the message class (arrays as lists, strings stripped of their NUL padding)."""
        size = self._size
        if mlen >= size:      # the first size bytes of the payload, as payload[:size] is
            t = self._unpacker.unpack_from(frame, _HEADER_LEN)
        else:                 # a zero-truncated payload, padded first
            t = self._unpacker.unpack(bytes(frame[_HEADER_LEN:end]) + bytes(size - mlen))
        layout = self._layout
        if layout is None:
            values = list(t)
        elif isinstance(layout[0], int):
            values = [t[o] for o in layout]
        else:
            values = []
            for tip, length in layout:
                field = t[tip]
                values.append(field if length == 1 or isinstance(field, bytes) else list(t[tip:tip + length]))
        if self._strings:
            for i, v in enumerate(values):
                if isinstance(v, bytes):
                    values[i] = v.rstrip(b"\x00")
        return values

    def _message(self, frame, end, crc, sig_ok, flags, mlen, src_system, src_component):
        """The checked frame's payload unpacked into its message object."""
        msg_id = self.msg_id
        values = self._values(frame, end, mlen)
        try:
            m = self.msg_class(*values)
        except Exception as exc:
            raise FrameRejected(f"unable to instantiate {self.msg_class.msgname}: {exc}") from None
        m._signed = sig_ok
        if sig_ok:
            m._link_id = frame[-13]
        m._msgbuf = frame
        m._payload = frame[6:end]          # as MAVLink.decode slices it
        m._crc = crc
        m._header = mavlink.MAVLink_header(msg_id, flags, frame[3], mlen, frame[4], src_system, src_component)
        return m


class Pending:
    """A frame of a deferred message type (``install(..., deferred=...)``) that passed every
    check (framing, CRC, signature, in the link's order, with their counters); ``message()``
    unpacks it into the message an eager decode returns (the same object contents; a payload
    that cannot be instantiated raises :class:`FrameRejected` there). Not a message: its
    reader calls ``message()`` first (``get_type()`` only names it, for error reports)."""

    __slots__ = ("decoder", "_checked", "_link_addr")

    def __init__(self, decoder: FrameDecoder, checked: tuple):
        self.decoder = decoder
        self._checked = checked
        self._link_addr = None

    def get_type(self) -> str:
        return self.decoder.msg_class.msgname

    def get_msgbuf(self) -> bytearray:
        return self._checked[0]         # the frame (a tlog records it)

    def message(self):
        m = self.decoder._message(*self._checked)
        if self._link_addr is not None:
            m._link_addr = self._link_addr
        return m

    def fields(self):
        """The message's fields (its values, ``message()``'s, by the same names, with its
        ``get_type()``) in a light record: no message object, header or payload copies. What a
        reader of the values needs (the autopilot's deferred range, flow and battery frames);
        a string field stays the NUL-stripped bytes the message class would decode."""
        frame, end, _crc, _sig_ok, _flags, mlen, _src_system, _src_component = self._checked
        return self.decoder._fields_of._make(self.decoder._values(frame, end, mlen))


def _fields_class(msg_class):
    """``Pending.fields()``'s record of ``msg_class``: a named tuple of its fields in declaration
    order (pymavlink's names) with the message's ``get_type()``."""
    name = msg_class.msgname

    def get_type(_self=None) -> str:
        return name

    base = namedtuple(f"{name}_fields", msg_class.fieldnames)
    return type(base.__name__, (base,), {"__slots__": (), "get_type": get_type})


class ImuFrame:
    """A checked HIL_SENSOR frame (``install(..., records=...)``) as the IMU sample reads it:
    ``time_usec``, ``accel`` (xacc, yacc, zacc), ``gyro`` (xgyro, ygyro, zgyro), ``mag`` (xmag,
    ymag, zmag) and ``fields_updated``, unpacked from the frame's bytes by the message's own
    ``struct`` (the same floats the message carries), without its object; ``message()`` builds
    the message an eager decode gives (the same contents). Not a message: the lockstep's lone
    sample reads it (``get_type()`` names it, for error reports)."""

    __slots__ = ("time_usec", "accel", "gyro", "mag", "fields_updated", "_checked", "_link_addr")

    def __init__(self, time_usec: int, accel: tuple, gyro: tuple, mag: tuple, fields_updated: int,
                 checked: tuple):
        self.time_usec = time_usec
        self.accel = accel
        self.gyro = gyro
        self.mag = mag
        self.fields_updated = fields_updated
        self._checked = checked         # (decoder, the checked frame's fields): message() builds from it
        self._link_addr = None

    @staticmethod
    def get_type() -> str:
        return "HIL_SENSOR"

    def get_msgbuf(self) -> bytearray:
        return self._checked[1][0]      # the frame (a tlog records it)

    def message(self):
        decoder, checked = self._checked
        if type(checked[0]) is bytes:        # a datagram decoded whole (lone): the frame as decode() keeps it
            checked = (bytearray(checked[0]), *checked[1:])
        m = decoder._message(*checked)
        if self._link_addr is not None:
            m._link_addr = self._link_addr
        return m


class ActuatorFrame:
    """A checked HIL_ACTUATOR_CONTROLS frame (``install(..., records=...)``) as the simulator
    reads the lockstep's echo: ``time_usec``, ``controls`` (a tuple of 16), ``mode``, ``flags``,
    unpacked from the frame's bytes by the message's own ``struct`` (the same values the
    message carries; ``controls`` a tuple where the message has a list), without its object;
    ``message()`` builds the message an eager decode gives. Not a message (``get_type()``
    names it)."""

    __slots__ = ("time_usec", "controls", "mode", "flags", "_checked", "_link_addr")

    def __init__(self, time_usec: int, controls: tuple, mode: int, flags: int, checked: tuple):
        self.time_usec = time_usec
        self.controls = controls
        self.mode = mode
        self.flags = flags
        self._checked = checked         # (decoder, the checked frame's fields): message() builds from it
        self._link_addr = None

    @staticmethod
    def get_type() -> str:
        return "HIL_ACTUATOR_CONTROLS"

    get_msgbuf = ImuFrame.get_msgbuf
    message = ImuFrame.message


class TargetFrame:
    """A checked LANDING_TARGET frame (``install(..., records=...)``) as the autopilot's camera
    sample reads it: ``time_usec``, ``angle_x``, ``angle_y``, ``distance``, ``size_x``, ``size_y``,
    ``q`` (a tuple of 4 where the message has a list), ``position_valid`` and ``frame``, unpacked
    from the frame's bytes by the message's own ``struct`` (the same values the message carries),
    without its object; ``message()`` builds the message an eager decode gives (the same
    contents). Not a message (``get_type()`` names it)."""

    __slots__ = ("time_usec", "angle_x", "angle_y", "distance", "size_x", "size_y", "q", "position_valid",
                 "frame", "_checked", "_link_addr")

    def __init__(self, time_usec: int, angle_x: float, angle_y: float, distance: float, size_x: float,
                 size_y: float, q: tuple, position_valid: int, frame: int, checked: tuple):
        self.time_usec = time_usec
        self.angle_x = angle_x
        self.angle_y = angle_y
        self.distance = distance
        self.size_x = size_x
        self.size_y = size_y
        self.q = q
        self.position_valid = position_valid
        self.frame = frame
        self._checked = checked         # (decoder, the checked frame's fields): message() builds from it
        self._link_addr = None

    @staticmethod
    def get_type() -> str:
        return "LANDING_TARGET"

    get_msgbuf = ImuFrame.get_msgbuf
    message = ImuFrame.message


class _Dispatch:
    """``mav.decode`` replaced: the chosen ids through their decoder, the rest as before."""

    __slots__ = ("mav", "fallback", "decoders")

    def __init__(self, mav, fallback):
        self.mav = mav
        self.fallback = fallback
        self.decoders: dict[int, FrameDecoder] = {}

    def __call__(self, frame):
        if len(frame) >= _HEADER_LEN + 2 and frame[0] == _V2:
            dec = self.decoders.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
            if dec is not None:
                return dec.decode(self.mav, frame)
        return self.fallback(frame)


def decoder_of(mav, msg_class) -> FrameDecoder | None:
    """The decoder ``install`` put in front of ``mav.decode`` for ``msg_class`` (None: none)."""
    dispatch = mav.__dict__.get("decode")
    return dispatch.decoders.get(int(msg_class.id)) if isinstance(dispatch, _Dispatch) else None


def install(mav, *msg_classes, deferred=(), records=()) -> None:
    """From now on decode the MAVLink 2 frames of ``msg_classes`` that ``mav`` (a pymavlink
    ``MAVLink``, e.g. ``link.mav``) receives with :class:`FrameDecoder`; a refused frame
    raises :class:`FrameRejected` (a ``MAVError``: the link drops and counts it as before).
    Those also in ``deferred`` come back as :class:`Pending` frames (checked, not unpacked:
    the autopilot unpacks its aiding frames after the command went out); HIL_SENSOR in
    ``records`` comes back as an :class:`ImuFrame` (checked, its sample's values unpacked),
    HIL_ACTUATOR_CONTROLS as an :class:`ActuatorFrame` (the simulator's echo), and LANDING_TARGET
    as a :class:`TargetFrame` (the autopilot's camera sample; a record before a deferral)."""
    dispatch = mav.__dict__.get("decode")
    if not isinstance(dispatch, _Dispatch):
        dispatch = _Dispatch(mav, mav.decode)
        mav.decode = dispatch
    for cls in msg_classes:
        dispatch.decoders[int(cls.id)] = FrameDecoder(cls, deferred=cls in deferred, record=cls in records)
