"""The lockstep sample path's own frames: HIL_SENSOR decoded into ``mavio.fastparse.ImuFrame``
(the sample's values straight from the frame's bytes) against pymavlink's ``MAVLink.decode``
(the same values, refusals and counters on random, zero-truncated, corrupted, unsigned, wrongly
signed and replayed frames), and ``autopilot.services.sim_link.ActuatorFramer`` against
pymavlink's ``hil_actuator_controls_send`` (the same bytes, sequence, counters and signing
timestamp)."""

import random
import time
import types

import pytest

from autopilot.services.sim_link import ActuatorFramer
from mavio.fastparse import FrameDecoder, FrameRejected, ImuFrame
from mavio.link import mavlink
from mavio.signing import enable_signing

from tests.mavio.test_fastparse import KEY, OTHER_KEY, _counters, _encoder, _outcome, _receiver, _same

_HIL = mavlink.MAVLink_hil_sensor_message


def _hil_frames(mav, sink, rng, n):
    for k in range(n):
        # zeros (the trailing ones are truncated on the wire), NaN and inf (the gate's to refuse)
        v = [rng.choice((0.0, rng.uniform(-50, 50), float("nan"), float("inf"))) if k % 5 == 0
             else rng.choice((0.0, rng.uniform(-10, 10))) for _ in range(13)]
        mav.hil_sensor_send(rng.randrange(2**63), *v, rng.choice((0, 0x1FF, 0x8000003F, rng.randrange(2**32))),
                            rng.choice((0, rng.randrange(256))))
    return sink.frames


def _same_nan(a, b):
    return a == b or (a != a and b != b)


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_imu_frame_holds_what_the_message_holds(key):
    rng = random.Random(11)
    enc, sink = _encoder(key)
    frames = _hil_frames(enc, sink, rng, 400)
    rec = FrameDecoder(_HIL, record=True)
    ref, fast = _receiver(key), _receiver(key)
    refused = 0
    for frame in frames:
        variants = [frame]
        for _ in range(3):               # one flipped byte anywhere (header, payload, CRC, signature)
            b = bytearray(frame)
            b[rng.randrange(1, len(b))] ^= 1 << rng.randrange(8)
            variants.append(bytes(b))
        for v in variants:
            if v[1] + 12 + (13 if v[2] & 1 else 0) != len(v) or v[2] & ~1 or \
                    (v[7] | v[8] << 8 | v[9] << 16) != _HIL.id:
                continue                 # framing the link does before either decoder is asked
            a = _outcome(ref, None, v)
            b = _outcome(fast, rec, v)
            assert _counters(ref) == _counters(fast)
            if a is None:
                refused += 1
                assert b is None
                continue
            assert type(b) is ImuFrame and b.get_type() == "HIL_SENSOR"
            assert b.time_usec == a.time_usec and b.fields_updated == a.fields_updated
            for got, want in ((b.accel, (a.xacc, a.yacc, a.zacc)), (b.gyro, (a.xgyro, a.ygyro, a.zgyro)),
                              (b.mag, (a.xmag, a.ymag, a.zmag))):
                assert type(got) is tuple and all(_same_nan(x, y) for x, y in zip(got, want, strict=True))
            assert bytes(b.get_msgbuf()) == bytes(a.get_msgbuf())
            b._link_addr = ("127.0.0.1", 1)          # what mavio.link sets reaches the message
            m = b.message()
            assert m._link_addr == ("127.0.0.1", 1)
            if all(_same_nan(x, x) and x == x for x in (a.xacc, a.yacc, a.zacc, a.xgyro, a.ygyro, a.zgyro,
                                                        a.xmag, a.ymag, a.zmag, a.abs_pressure, a.diff_pressure,
                                                        a.pressure_alt, a.temperature)):
                _same(a, m)               # (NaN != NaN: the message's == cannot say it)
            assert _counters(ref) == _counters(fast)
    assert refused > 100


def test_imu_frame_refusals():
    rec = FrameDecoder(_HIL, record=True)
    plain, plain_sink = _encoder(None)
    other, other_sink = _encoder(OTHER_KEY)
    good, good_sink = _encoder(KEY)
    for mav in (plain, other, good):
        mav.hil_sensor_send(4000, *[0.5] * 13, 0x1FFF, 0)
    mav = _receiver(KEY)
    for frame in (plain_sink.frames[0], other_sink.frames[0], good_sink.frames[0], good_sink.frames[0]):
        _outcome(mav, rec, frame)
    assert mav.signing.rejected == {"unsigned": 1, "bad_signature": 1, "replayed": 1}
    with pytest.raises(FrameRejected):
        rec.decode(_receiver(None), bytearray(plain_sink.frames[0][:-1]))        # short
    with pytest.raises(ValueError):
        FrameDecoder(mavlink.MAVLink_heartbeat_message, record=True)             # HIL_SENSOR's only


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, buf):
        self.frames.append(bytes(buf))


@pytest.mark.parametrize("signed", [False, True])
def test_actuator_framer_writes_pymavlinks_frames(signed):
    ref, fast = mavlink.MAVLink(_Sink(), srcSystem=1, srcComponent=1), mavlink.MAVLink(_Sink(), 1, 1)
    if signed:
        # the same wall-clock timestamp in both (mavio.signing's): one fixed clock
        now = time.time()
        for mav in (ref, fast):
            enable_signing(types.SimpleNamespace(mav=mav), KEY, 4, clock=lambda: now)
    framer = ActuatorFramer(fast)
    rng = random.Random(3)
    for k in range(300):                  # the sequence wraps; zero controls and a zero mode
        controls = [rng.choice((0.0, rng.uniform(0, 1), 1.0)) for _ in range(4)] + [0.0] * 12
        mode = rng.choice((1, 129, 0)) if k % 10 == 0 else rng.choice((1, 129))
        flags = rng.choice((0, 1))
        ref.hil_actuator_controls_send(k * 4000, controls, mode, flags)
        fast.file.write(framer.pack(k * 4000, flags, controls, mode))
    assert fast.file.frames == ref.file.frames
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent, fast.signing.timestamp) == \
        (ref.seq, ref.total_packets_sent, ref.total_bytes_sent, ref.signing.timestamp)
    rx = _receiver(KEY if signed else None)
    m = rx.decode(bytearray(fast.file.frames[-1]))
    assert m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == 299 * 4000
