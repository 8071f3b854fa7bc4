"""The lockstep sample path's own frames: HIL_SENSOR decoded into ``mavio.fastparse.ImuFrame``
and LANDING_TARGET into ``TargetFrame`` (the values straight from the frame's bytes) against pymavlink's ``MAVLink.decode``
(the same values, refusals and counters on random, zero-truncated, corrupted, unsigned, wrongly
signed and replayed frames), and ``autopilot.services.sim_link.ActuatorFramer`` against
pymavlink's ``hil_actuator_controls_send`` (the same bytes, sequence, counters and signing
timestamp)."""

import random
import time
import types

import pytest

from autopilot.services.sim_link import ActuatorFramer
from mavio.fastparse import FrameDecoder, ImuFrame, TargetFrame
from mavio.link import mavlink
from mavio.signing import enable_signing

from tests.mavio.test_fastparse import (KEY, OTHER_KEY, _counters, _decoded_variants, _encoder, _receiver, _refusals, _same,
                                        _same_nan)

_HIL = mavlink.MAVLink_hil_sensor_message


def _hil_frames(mav, sink, rng, n):
    for k in range(n):
        # zeros (the trailing ones are truncated on the wire), NaN and inf (the gate's to refuse)
        v = [rng.choice((0.0, rng.uniform(-50, 50), float("nan"), float("inf"))) if k % 5 == 0
             else rng.choice((0.0, rng.uniform(-10, 10))) for _ in range(13)]
        mav.hil_sensor_send(rng.randrange(2**63), *v, rng.choice((0, 0x1FF, 0x8000003F, rng.randrange(2**32))),
                            rng.choice((0, rng.randrange(256))))
    return sink.frames


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_imu_frame_holds_what_the_message_holds(key):
    rng = random.Random(11)
    enc, sink = _encoder(key)
    frames = _hil_frames(enc, sink, rng, 400)
    rec = FrameDecoder(_HIL, record=True)
    ref, fast = _receiver(key), _receiver(key)
    refused = 0
    for frame in frames:
        for a, b in _decoded_variants(frame, rng, _HIL.id, ref, fast, rec):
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
    outcomes = _refusals(FrameDecoder(_HIL, record=True), lambda mav: mav.hil_sensor_send(4000, *[0.5] * 13, 0x1FFF, 0))
    assert [type(o) for o in outcomes] == [type(None), type(None), ImuFrame, type(None)]
    with pytest.raises(ValueError):
        FrameDecoder(mavlink.MAVLink_heartbeat_message, record=True)             # not a record's message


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


def _datagrams(rng, key):
    """Lone HIL_SENSOR frames (some corrupted, some signed with another key), two frames in one
    datagram, other messages, junk and truncated datagrams."""
    enc, sink = _encoder(key)
    other, other_sink = _encoder(OTHER_KEY if key is not None else None)
    frames = _hil_frames(enc, sink, rng, 300)
    enc.heartbeat_send(2, 12, 0, 0, 0)
    enc.distance_sensor_send(1000, 5, 400, 100, 0, 0, 25, 0)
    other.hil_sensor_send(4000, *[0.5] * 13, 0x1FF, 0)
    out = []
    for i, f in enumerate(frames):
        kind = i % 6
        if kind == 1:
            b = bytearray(f)
            b[rng.randrange(1, len(b))] ^= 1 << rng.randrange(8)
            f = bytes(b)
        elif kind == 2:
            f = f + frames[i - 1]
        elif kind == 3:
            f = sink.frames[-1] + f            # a range frame before the sample (a datagram of two)
        elif kind == 4:
            f = f[:-1] if i % 12 == 4 else b"\x00" + f
        out.append(f)
    out += [sink.frames[-2], other_sink.frames[0], frames[0], frames[5]]    # a replay, another key
    return out


def _snapshot(link):
    mav = link.mav
    return (dict(link.stats), mav.total_bytes_received, mav.total_packets_received, mav.total_receive_errors,
            _counters(mav))


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_a_lone_datagram_is_taken_as_the_framing_loop_takes_it(key):
    from autopilot.services.sim_link import SIM_STREAM
    from mavio.fastparse import decoder_of, install
    from mavio.link import Link

    links = []
    for lone in (False, True):
        link = Link.__new__(Link)             # the receive side only (no socket): its parsing and counts
        link.stats = {"rx_frames": 0, "rx_bad": 0, "tx_frames": 0, "rx_bytes": 0, "tx_errors": 0, "rx_foreign": 0}
        link.tlog = None
        link.between_frames = None            # (Link.__init__ sets it: no hook between a datagram's frames)
        link.mav = _receiver(key)
        install(link.mav, *SIM_STREAM, records=(_HIL,))
        link.lone_decoder = decoder_of(link.mav, _HIL).lone if lone else None
        links.append(link)
    generic, fast = links
    rng = random.Random(5)
    lone_taken = 0
    for data in _datagrams(rng, key):
        a = generic._parse_datagram(data)
        b = fast._parse_lone(data)
        if b is None:
            b = fast._parse_datagram(data)
        else:
            lone_taken += 1
        assert [m.get_type() for m in a] == [m.get_type() for m in b]
        for x, y in zip(a, b):
            if type(x) is ImuFrame:
                assert (x.time_usec, x.fields_updated, bytes(x.get_msgbuf())) == \
                    (y.time_usec, y.fields_updated, bytes(y.get_msgbuf()))
                assert all(_same_nan(u, v) for u, v in zip(x.accel + x.gyro + x.mag, y.accel + y.gyro + y.mag))
                assert type(y.message().get_msgbuf()) is bytearray
        assert _snapshot(generic) == _snapshot(fast)
    assert lone_taken > 150 and generic.stats["rx_bad"] > 50


def test_sim_link_hands_over_a_lone_sample_over_udp():
    from autopilot.services.sim_link import SimLink
    from mavio.link import open_link

    sitl = open_link("udpin:127.0.0.1:0", system=200, component=1)
    port = sitl._sock.getsockname()[1]
    ap = SimLink(f"udpout:127.0.0.1:{port}")
    try:
        enable_signing(sitl, KEY, 1)
        enable_signing(ap.link, KEY, 2)
        ap.send_actuators(0, (0.0,) * 4, False)           # the autopilot speaks first
        deadline = time.monotonic() + 2.0
        while not sitl.recv(timeout=0.05) and time.monotonic() < deadline:
            pass
        sitl.mav.hil_sensor_send(8000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 0, 0, 0, 0, 0x1FF, 0)
        got = []
        while not got and time.monotonic() < deadline:
            if ap.link.wait(0.05):
                got = ap.recv()
        assert len(got) == 1 and type(got[0]) is ImuFrame
        s = got[0]
        assert s.time_usec == 8000 and s.fields_updated == 0x1FF and s._link_addr == ap.link._dest
        assert s.accel == (pytest.approx(0.1), pytest.approx(0.2), pytest.approx(-9.8))
        assert s.message().get_signed() and ap.link.stats["rx_frames"] == 1
    finally:
        ap.close()
        sitl.close()


def test_recv_without_drain_leaves_the_rest_queued():
    import select
    import socket

    from mavio.link import open_link

    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link = open_link(f"udpout:127.0.0.1:{peer.getsockname()[1]}", system=1, component=1)
    try:
        mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        me = link._sock.getsockname()
        stranger.sendto(mav.heartbeat_encode(2, 12, 0, 99, 0).pack(mav), me)  # dropped (connected socket)
        for mode in (1, 2, 3):
            peer.sendto(mav.heartbeat_encode(2, 12, 0, mode, 0).pack(mav), me)
        assert select.select([link.fileno()], [], [], 1.0)[0]
        time.sleep(0.02)
        first = link.recv(drain=False)
        assert [m.custom_mode for m in first] == [1] and select.select([link.fileno()], [], [], 0.0)[0]
        assert [m.custom_mode for m in link.recv(drain=False)] == [2]
        assert [m.custom_mode for m in link.recv()] == [3] and not select.select([link.fileno()], [], [], 0.0)[0]
        assert link.recv(drain=False) == [] and link.stats["rx_frames"] == 3
    finally:
        link.close()
        peer.close()
        stranger.close()


_TARGET = mavlink.MAVLink_landing_target_message


def _target_frames(mav, sink, rng, n):
    for k in range(n):
        # zeros (the trailing ones are truncated on the wire), NaN and inf (the gate's to refuse)
        v = [rng.choice((0.0, rng.uniform(-3, 3), float("nan"), float("inf"))) if k % 5 == 0
             else rng.choice((0.0, rng.uniform(-1, 1))) for _ in range(8)]
        q = [rng.choice((0.0, rng.uniform(-1, 1))) for _ in range(4)]
        mav.landing_target_send(rng.randrange(2**63), rng.randrange(256), rng.choice((0, 12, 8)), *v[:5], *v[5:8], q,
                                rng.choice((0, 2)), rng.choice((0, 1)))
    return sink.frames


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_target_frame_holds_what_the_message_holds(key):
    rng = random.Random(13)
    enc, sink = _encoder(key)
    frames = _target_frames(enc, sink, rng, 400)
    rec = FrameDecoder(_TARGET, record=True)
    ref, fast = _receiver(key), _receiver(key)
    refused = 0
    for frame in frames:
        for a, b in _decoded_variants(frame, rng, _TARGET.id, ref, fast, rec):
            if a is None:
                refused += 1
                assert b is None
                continue
            assert type(b) is TargetFrame and b.get_type() == "LANDING_TARGET"
            assert (b.time_usec, b.position_valid, b.frame) == (a.time_usec, a.position_valid, a.frame)
            assert all(_same_nan(x, y) for x, y in zip((b.angle_x, b.angle_y, b.distance, b.size_x, b.size_y),
                                                       (a.angle_x, a.angle_y, a.distance, a.size_x, a.size_y),
                                                       strict=True))
            assert type(b.q) is tuple and all(_same_nan(x, y) for x, y in zip(b.q, a.q, strict=True))
            assert bytes(b.get_msgbuf()) == bytes(a.get_msgbuf())
            b._link_addr = ("127.0.0.1", 1)          # what mavio.link sets reaches the message
            m = b.message()
            assert m._link_addr == ("127.0.0.1", 1)
            if all(x == x for x in (a.angle_x, a.angle_y, a.distance, a.size_x, a.size_y, a.x, a.y, a.z)):
                _same(a, m)               # (NaN != NaN: the message's == cannot say it)
            assert _counters(ref) == _counters(fast)
    assert refused > 100


def test_target_frame_refusals():
    outcomes = _refusals(FrameDecoder(_TARGET, record=True),
                         lambda mav: mav.landing_target_send(4000, 0, 12, 0.1, -0.2, 1.1, 0.05, 0.04, 0.1, 0.2, 1.0,
                                                             [1.0, 0.0, 0.0, 0.0], 2, 1))
    assert [type(o) for o in outcomes] == [type(None), type(None), TargetFrame, type(None)]
