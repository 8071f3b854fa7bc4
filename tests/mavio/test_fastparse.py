"""mavio.fastparse.FrameDecoder against pymavlink's MAVLink.decode: the same messages, the same
refusals and counters, on random, truncated-payload, corrupted, unsigned, wrongly signed and
replayed frames; and install() on a real UDP link."""

import random
import socket
import time
import types

import pytest

from mavio.fastparse import FrameDecoder, FrameRejected, Pending, install
from mavio.link import mavlink, open_link
from mavio.signing import enable_signing, rejections

from autopilot.services.sim_link import SIM_STREAM

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, b):
        self.frames.append(bytes(b))


def _encoder(key=None, system=1):
    sink = _Sink()
    mav = mavlink.MAVLink(sink, srcSystem=system, srcComponent=1)
    if key is not None:
        enable_signing(types.SimpleNamespace(mav=mav), key, 3)
    return mav, sink


def _receiver(key=None):
    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    if key is not None:
        enable_signing(types.SimpleNamespace(mav=mav), key, 1)
    return mav


def _fields(m):
    return {name: getattr(m, name) for name in m.get_fieldnames()}


def _same(a, b):
    assert type(a) is type(b)
    assert _fields(a) == _fields(b)
    assert a.get_type() == b.get_type() and a.get_srcSystem() == b.get_srcSystem()
    assert a.get_srcComponent() == b.get_srcComponent() and a.get_seq() == b.get_seq()
    assert a.get_signed() == b.get_signed() and a.get_link_id() == b.get_link_id()
    assert a.get_crc() == b.get_crc() and bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert bytes(a.get_payload()) == bytes(b.get_payload())
    assert vars(a.get_header()) == vars(b.get_header())
    assert str(a) == str(b) and a == b


def _outcome(mav, decoder, frame):
    try:
        if decoder is None:
            return mav.decode(bytearray(frame))
        return decoder.decode(mav, bytearray(frame))
    except (mavlink.MAVError, FrameRejected):
        return None


def _counters(mav):
    s = mav.signing
    return (s.sig_count, s.goodsig_count, s.badsig_count, s.unsigned_count, s.reject_count,
            dict(getattr(s, "rejected", {})))


def _same_nan(a, b):
    return a == b or (a != a and b != b)


def _decoded_variants(frame, rng, msg_id, ref, fast, decoder, flips=3):
    """``frame`` and ``flips`` copies with one flipped bit anywhere (header, payload, CRC,
    signature), each that the link's framing passes (its length, flags and message id; the
    rest the link drops before either decoder is asked) decoded by pymavlink on ``ref`` and
    by ``decoder`` on ``fast``: yields (pymavlink's message or None, the decoder's or None),
    the two receivers' signing counters checked equal after each."""
    variants = [frame]
    for _ in range(flips):
        b = bytearray(frame)
        b[rng.randrange(1, len(b))] ^= 1 << rng.randrange(8)
        variants.append(bytes(b))
    for v in variants:
        if v[1] + 12 + (13 if v[2] & 1 else 0) != len(v) or v[2] & ~1 or \
                (v[7] | v[8] << 8 | v[9] << 16) != msg_id:
            continue
        a = _outcome(ref, None, v)
        b = _outcome(fast, decoder, v)
        assert _counters(ref) == _counters(fast)
        yield a, b


def _refusals(decoder, send):
    """``send(mav)`` from an unsigned sender, one signing with another key and one with KEY,
    the last frame twice: the decoder's receiver refuses all but the first good one, and a
    frame one byte short raises FrameRejected. Returns the outcomes."""
    plain, plain_sink = _encoder(None)
    other, other_sink = _encoder(OTHER_KEY)
    good, good_sink = _encoder(KEY)
    for mav in (plain, other, good):
        send(mav)
    mav = _receiver(KEY)
    frames = (plain_sink.frames[0], other_sink.frames[0], good_sink.frames[0], good_sink.frames[0])
    outcomes = [_outcome(mav, decoder, frame) for frame in frames]
    assert mav.signing.rejected == {"unsigned": 1, "bad_signature": 1, "replayed": 1}
    with pytest.raises(FrameRejected):
        decoder.decode(_receiver(None), bytearray(plain_sink.frames[0][:-1]))        # short
    return outcomes


def _random_frames(mav, sink, rng, n):
    for _ in range(n):
        kind = rng.randrange(7)
        u = lambda: rng.choice((0.0, rng.uniform(-10, 10)))   # noqa: E731 - zeros test the truncation
        if kind == 3:
            mav.hil_optical_flow_send(rng.randrange(2**63), rng.randrange(256), rng.randrange(2**32), u(), u(), u(),
                                      u(), u(), rng.randrange(-2**15, 2**15), rng.randrange(256), rng.randrange(2**32),
                                      u())
        elif kind == 4:
            mav.distance_sensor_send(rng.randrange(2**32), rng.randrange(65536), rng.randrange(65536),
                                     rng.randrange(65536), rng.randrange(256), rng.randrange(256), 25,
                                     rng.randrange(256), u(), u(), [u() for _ in range(4)], rng.choice((0, 100)))
        elif kind == 5:
            mav.landing_target_send(rng.randrange(2**63), 0, rng.randrange(256), u(), u(), u(), u(), u(), u(), u(), u(),
                                    [u() for _ in range(4)], rng.randrange(256), rng.randrange(2))
        elif kind == 6:
            mav.battery_status_send(0, 0, 1, rng.randrange(-2**15, 2**15), [rng.choice((0, 65535, rng.randrange(65536)))
                                                                           for _ in range(10)],
                                    -1, -1, -1, rng.randrange(-1, 101), 0, 0, [0, rng.randrange(65536), 0, 0], 0, 0)
        elif kind == 0:
            controls = [rng.choice((0.0, rng.uniform(-1, 1))) for _ in range(16)]
            mav.hil_actuator_controls_send(rng.randrange(2**63), controls, rng.randrange(256),
                                           rng.choice((0, 1, rng.randrange(2**63))))
        elif kind == 1:
            mav.hil_sensor_send(rng.randrange(2**63), *[rng.choice((0.0, rng.uniform(-10, 10))) for _ in range(13)],
                                rng.randrange(2**31), rng.choice((0, rng.randrange(256))))
        else:
            mav.statustext_send(rng.randrange(8), bytes(rng.randrange(32, 127) for _ in range(rng.randrange(1, 51))),
                                rng.randrange(65536), rng.randrange(256))
    return sink.frames


def _same_nan_deep(x, y) -> bool:
    """x and y the same value (NaN the same as NaN; lists element by element, of the same type)."""
    if isinstance(x, list):
        return type(y) is list and len(x) == len(y) and all(_same_nan_deep(u, v) for u, v in zip(x, y))
    return type(x) is type(y) and (x == y or (x != x and y != y))


@pytest.mark.parametrize("deferred", [False, True], ids=["eager", "deferred"])
@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_same_messages_and_refusals_as_pymavlink(key, deferred):
    # deferred: every check (and its counters) at decode, a Pending frame unpacked by message() (and
    # its values alone by fields())
    rng = random.Random(7)
    enc, sink = _encoder(key)
    frames = _random_frames(enc, sink, rng, 500)
    decoders = {cls.id: FrameDecoder(cls, deferred=deferred)
                for cls in (mavlink.MAVLink_hil_actuator_controls_message, mavlink.MAVLink_hil_sensor_message,
                            mavlink.MAVLink_statustext_message, *SIM_STREAM)}
    ref, fast = _receiver(key), _receiver(key)
    corrupted = 0
    for frame in frames:
        variants = [frame]
        for _ in range(3):               # one flipped byte anywhere (header, payload, CRC, signature)
            b = bytearray(frame)
            i = rng.randrange(1, len(b))
            b[i] ^= 1 << rng.randrange(8)
            variants.append(bytes(b))
        for v in variants:
            msg_id = v[7] | v[8] << 8 | v[9] << 16
            if msg_id not in decoders or v[1] + 12 + (13 if v[2] & 1 else 0) != len(v) or v[2] & ~1:
                continue                 # framing the link does before either decoder is asked
            a = _outcome(ref, None, v)
            b = _outcome(fast, decoders[msg_id], v)
            assert _counters(ref) == _counters(fast)     # before a deferred frame is unpacked
            if a is None:
                corrupted += 1
                assert b is None
            else:
                assert b is not None
                if deferred:
                    assert type(b) is Pending and b.get_type() == a.get_type()
                    assert bytes(b.get_msgbuf()) == bytes(a.get_msgbuf())
                    light = b.fields()                   # the values alone: the message's, by its names
                    assert light.get_type() == a.get_type() and light._fields == tuple(a.get_fieldnames())
                    assert all(_same_nan_deep(getattr(a, name), v) for name, v in zip(light._fields, light)
                               if type(v) is not bytes)  # (a string: the bytes the message class decodes)
                    b._link_addr = ("127.0.0.1", 1)      # what mavio.link sets reaches the message
                    b = b.message()
                    assert b._link_addr == ("127.0.0.1", 1)
                _same(a, b)
            assert _counters(ref) == _counters(fast)
    assert corrupted > 100               # the flips did reach the checks
    assert {f[7] for f in frames} >= {c.id & 0xFF for c in SIM_STREAM}   # every kind was drawn


def test_signing_policy_unsigned_wrong_key_and_replay():
    dec = FrameDecoder(mavlink.MAVLink_hil_actuator_controls_message)
    plain, plain_sink = _encoder(None)
    other, other_sink = _encoder(OTHER_KEY)
    good, good_sink = _encoder(KEY)
    for mav in (plain, other, good):
        mav.hil_actuator_controls_send(4000, [0.5] * 16, 128, 1)
    ref, fast = _receiver(KEY), _receiver(KEY)
    for frame in (plain_sink.frames[0], other_sink.frames[0], good_sink.frames[0], good_sink.frames[0]):
        a, b = _outcome(ref, None, frame), _outcome(fast, dec, frame)
        assert (a is None) == (b is None)
        assert _counters(ref) == _counters(fast)
    assert fast.signing.rejected == {"unsigned": 1, "bad_signature": 1, "replayed": 1}


def test_bad_framing_is_refused():
    dec = FrameDecoder(mavlink.MAVLink_hil_actuator_controls_message)
    enc, sink = _encoder(None)
    enc.hil_actuator_controls_send(1, [0.1] * 16, 0, 1)
    enc.heartbeat_send(2, 12, 0, 0, 0)
    mav = _receiver(None)
    with pytest.raises(FrameRejected):
        dec.decode(mav, bytearray(sink.frames[0][:-1]))       # short
    with pytest.raises(FrameRejected):
        dec.decode(mav, bytearray(sink.frames[1]))            # another message type
    with pytest.raises(FrameRejected):
        dec.decode(mav, bytearray(b"\xfe" + sink.frames[0][1:]))   # not MAVLink 2
    assert dec.decode(mav, bytearray(sink.frames[0])).controls == pytest.approx([0.1] * 16)


def test_installed_on_a_signed_udp_link():
    rx = open_link("udpin:127.0.0.1:0", system=200, component=1)
    port = rx._sock.getsockname()[1]
    tx = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    try:
        enable_signing(rx, KEY, 1)
        enable_signing(tx, KEY, 2)
        install(rx.mav, mavlink.MAVLink_hil_sensor_message)
        install(rx.mav, mavlink.MAVLink_hil_actuator_controls_message)    # a second call adds to the first
        tx.mav.heartbeat_send(2, 12, 0, 0, 0)
        tx.mav.hil_actuator_controls_send(8000, [0.25] * 4 + [0.0] * 12, 129, 1)
        tx.mav.hil_sensor_send(12000, *[0.5] * 13, 0x1FFF, 0)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        plain, sink = _encoder(None)
        plain.hil_sensor_send(16000, *[1.0] * 13, 0x1FFF, 0)
        stranger.sendto(sink.frames[0], ("127.0.0.1", port))
        stranger.close()
        deadline = time.monotonic() + 2.0
        got = []
        while time.monotonic() < deadline and len(got) < 3:
            got += rx.recv(timeout=0.05)
        assert [m.get_type() for m in got] == ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS", "HIL_SENSOR"]
        act, imu = got[1], got[2]
        assert isinstance(imu, mavlink.MAVLink_hil_sensor_message)
        assert act.time_usec == 8000 and act.mode == 129 and act.controls[:5] == [0.25] * 4 + [0.0]
        assert imu.time_usec == 12000 and imu.xacc == 0.5 and imu.fields_updated == 0x1FFF and imu.id == 0
        assert imu.get_signed() and imu._link_addr == got[0]._link_addr
        time.sleep(0.05)
        rx.recv()
        assert rejections(rx)["unsigned"] == 1 and rx.stats["rx_bad"] == 1
    finally:
        rx.close()
        tx.close()
