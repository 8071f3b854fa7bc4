"""The simulator's lockstep echo: HIL_ACTUATOR_CONTROLS decoded into
``mavio.fastparse.ActuatorFrame`` (its values straight from the frame's bytes, no message
object) against pymavlink's ``MAVLink.decode``: the same values, refusals and counters on
random, zero-truncated, corrupted, unsigned, wrongly signed and replayed frames; and quad-sitl's
``AutopilotLink`` taking the echo over UDP, alone in its datagram or behind a HEARTBEAT."""

import random
import time

import pytest

from mavio.fastparse import ActuatorFrame, FrameDecoder
from mavio.link import mavlink

from tests.mavio.test_fastparse import KEY, _decoded_variants, _encoder, _receiver, _refusals, _same, _same_nan

_ECHO = mavlink.MAVLink_hil_actuator_controls_message


def _echo_frames(mav, sink, rng, n):
    for k in range(n):
        # zero controls and a zero mode / flags: the trailing zeros are truncated on the wire
        controls = [rng.choice((0.0, rng.uniform(0, 1), 1.0, -0.5, float("nan"))) for _ in range(4)] + \
            [rng.choice((0.0, 0.0, rng.uniform(-1, 1))) for _ in range(12)]
        mav.hil_actuator_controls_send(rng.randrange(2**63), controls, rng.choice((0, 1, 129, rng.randrange(256))),
                                       rng.choice((0, 1, rng.randrange(2**64))))
    return sink.frames


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_actuator_frame_holds_what_the_message_holds(key):
    rng = random.Random(17)
    enc, sink = _encoder(key)
    frames = _echo_frames(enc, sink, rng, 300)
    rec = FrameDecoder(_ECHO, record=True)
    ref, fast = _receiver(key), _receiver(key)
    refused = taken = 0
    for frame in frames:
        for a, b in _decoded_variants(frame, rng, _ECHO.id, ref, fast, rec):
            if a is None:
                refused += 1
                assert b is None
                continue
            taken += 1
            assert type(b) is ActuatorFrame and b.get_type() == "HIL_ACTUATOR_CONTROLS"
            assert (b.time_usec, b.mode, b.flags) == (a.time_usec, a.mode, a.flags)
            assert type(b.controls) is tuple and len(b.controls) == 16
            assert all(_same_nan(x, y) for x, y in zip(b.controls, a.controls, strict=True))
            assert bytes(b.get_msgbuf()) == bytes(a.get_msgbuf())
            b._link_addr = ("127.0.0.1", 1)
            m = b.message()
            assert m._link_addr == ("127.0.0.1", 1)
            if all(x == x for x in a.controls):
                _same(a, m)
    assert refused > 100 and taken > 250


def test_actuator_frame_refusals():
    outcomes = _refusals(FrameDecoder(_ECHO, record=True),
                         lambda mav: mav.hil_actuator_controls_send(4000, [0.5] * 16, 129, 1))
    assert [type(o) for o in outcomes] == [type(None), type(None), ActuatorFrame, type(None)]


@pytest.mark.parametrize("signed", [False, True])
def test_autopilot_link_takes_the_echo_alone_or_behind_a_heartbeat(signed):
    from mavio.link import open_link
    from mavio.ports import free_udp_ports
    from mavio.signing import enable_signing
    from sitl.link import AutopilotLink

    port, = free_udp_ports(1)
    sitl = AutopilotLink(f"udpin:127.0.0.1:{port}")
    ap = open_link(f"udpout:127.0.0.1:{port}", system=1, component=1)
    try:
        if signed:
            enable_signing(sitl.link, KEY, 1)
            enable_signing(ap, KEY, 2)
        mav = ap.mav
        got = []
        controls = [0.25, 0.5, 0.75, 1.0] + [0.0] * 12
        mav.hil_actuator_controls_send(4000, controls, 129, 1)                   # alone
        hb = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4).pack(mav)
        echo = mav.hil_actuator_controls_encode(8000, controls[::-1], 0, 1).pack(mav)
        ap.write(hb + echo)                                                      # behind a heartbeat
        deadline = time.monotonic() + 2.0
        while len(got) < 3 and time.monotonic() < deadline:
            got += sitl.link.recv(timeout=0.05)
        assert [m.get_type() for m in got] == ["HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "HIL_ACTUATOR_CONTROLS"]
        first, last = got[0], got[2]
        assert type(first) is ActuatorFrame and first._link_addr is not None
        sitl.take_actuator(first)
        assert (sitl.controls, sitl.armed) == (tuple(controls), True)
        sitl.take_actuator(last)
        assert (last.time_usec, sitl.controls, sitl.armed) == (8000, tuple(controls[::-1]), False)
        assert sitl.link.stats["rx_bad"] == 0 and sitl.link.stats["rx_frames"] == 3
    finally:
        sitl.link.close()
        ap.close()


@pytest.mark.parametrize("signed", [False, True])
def test_autopilot_link_sends_a_lone_sample_as_pymavlinks_frame(signed):
    """A tick with the HIL_SENSOR alone leaves as that one frame (not through the batch), and the
    sequence and counters move on as pymavlink's own send moves them; a tick with more is one
    datagram, HIL_SENSOR last."""
    import socket
    import types

    from mavio.ports import free_udp_ports
    from mavio.signing import enable_signing
    from sitl.link import AutopilotLink
    from sitl.simulation import HilSensorOut, RangeOut, TickOutput

    class Sink:
        def __init__(self):
            self.frames = []

        def write(self, b):
            self.frames.append(bytes(b))

    port, = free_udp_ports(1)
    sitl = AutopilotLink(f"udpin:127.0.0.1:{port}")
    ref = mavlink.MAVLink(Sink(), srcSystem=200, srcComponent=1)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.settimeout(2.0)
    try:
        if signed:
            for mav in (sitl.link, types.SimpleNamespace(mav=ref)):
                enable_signing(mav, KEY, 1, clock=lambda: 1.8e9)
        peer.connect(("127.0.0.1", port))
        enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        if signed:
            enable_signing(types.SimpleNamespace(mav=enc), KEY, 2, clock=lambda: 1.8e9)
        peer.send(enc.heartbeat_encode(2, 12, 0, 0, 4).pack(enc))
        deadline = time.monotonic() + 2.0
        while not sitl.link.clients and time.monotonic() < deadline:
            sitl.link.recv(timeout=0.05)
        rng = random.Random(2)
        for k in range(20):
            h = HilSensorOut(k * 4000, *(rng.uniform(-10, 10) for _ in range(9)), 30.0, 0x11FF if k else 0x800011FF)
            distance = RangeOut(k * 4000, 1.0, 0.02, 4.0, 0.01) if k % 5 == 0 else None
            sitl.send_tick(TickOutput(k * 4000, None, distance, None, None, None, h))
            if distance is not None:
                ref.distance_sensor_send(k * 4, 2, 400, 100, mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                         mavlink.MAV_SENSOR_ROTATION_PITCH_270, 1, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), 100)
            ref.hil_sensor_send(h.time_usec, h.xacc, h.yacc, h.zacc, h.xgyro, h.ygyro, h.zgyro, h.xmag, h.ymag,
                                h.zmag, 0.0, 0.0, 0.0, h.temperature, h.fields_updated, 0)
            got = peer.recv(4096)
            want = b"".join(ref.file.frames)
            ref.file.frames.clear()
            assert got == want, k
        assert (sitl.mav.seq, sitl.mav.total_packets_sent, sitl.mav.total_bytes_sent) == \
            (ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
    finally:
        sitl.link.close()
        peer.close()
