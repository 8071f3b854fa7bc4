"""The control link's per-tick copies (vehicle and target truth, CAMERA_IMAGE_CAPTURED,
LANDING_TARGET; packed by mavio.fastpack in ControlLink) are byte for byte what pymavlink's
*_send wrote (two encoders, 200 and 201, each its own sequence), signed and unsigned; and a
deferred tick (ControlLink.defer_tick, the lockstep's wait) leaves the ground stations'
stream exactly as if it had been sent at once: the same frames, order and sequence numbers,
whatever the link sends in between, and nothing is lost."""
import math
import random
import types

import pytest

from autopilot.vision.features import TargetFeatures
from autopilot.vision.landing_target import landing_target_fields
from autopilot.vision.pinhole import CameraIntrinsics
from mavio.link import BATCH_BYTES, mavlink
from mavio.signing import enable_signing
from sitl.simulation import FrameOut, HilSensorOut, TickOutput, TruthOut
from sitl.world import OriginConfig
from tests.helpers import control_link_and_reference, pymavlink_copies

ORIGIN = OriginConfig(47.397742, 8.545594, 488.0)


def _vec(rng, scale, n=3):
    # zeros too (MAVLink 2 truncates a payload's trailing zeros), and values past the int16 clamps
    return tuple(rng.choice((0.0, rng.uniform(-scale, scale), rng.uniform(-400 * scale, 400 * scale)))
                 for _ in range(n))


def _unit_quaternion(rng):
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def _ticks(rng, n):
    intr = CameraIntrinsics(320, 240, 1.5707963267948966)
    hil = HilSensorOut(0, *(0.0,) * 9, 25.0, 0x1FFF)
    for k in range(n):
        t = k * 4000 + rng.randrange(4000)
        truth = None
        if k % 3 != 2:
            truth = TruthOut(t, (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-30, 0.5)), _vec(rng, 5.0),
                             _unit_quaternion(rng), _vec(rng, 3.0), _vec(rng, 3.0), _vec(rng, 12.0), _vec(rng, 3.0),
                             (rng.uniform(-50, 50), rng.uniform(-50, 50), 0.0), _vec(rng, 2.0),
                             rng.uniform(-12.0, 12.0), _vec(rng, 4.0), False)
        frame = None
        if k % 2:
            feat = TargetFeatures(u=rng.uniform(40, 280), v=rng.uniform(40, 200), length_px=rng.uniform(10, 80),
                                  heading=rng.uniform(-3.1, 3.1), bbox_w=20.0, bbox_h=30.0, area_px=300.0,
                                  bbox_left=100.0, bbox_top=90.0)
            lt = landing_target_fields(feat, intr, 0.2) if k % 5 else None
            frame = FrameOut(t - 2000, k // 2, None, feat if lt else None, lt,
                             (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-30, 0.5)),
                             _unit_quaternion(rng))
        yield TickOutput(t, None, None, frame, None, truth, hil)


def _link(signed: bool):
    return control_link_and_reference(ORIGIN, signed)


@pytest.mark.parametrize("signed", [False, True])
def test_truth_and_frame_copies_are_pymavlinks(signed):
    ctl, sink, ref, ref201, ref_sink = _link(signed)
    try:
        rng = random.Random(6)
        n = 0
        for k, out in enumerate(_ticks(rng, 600)):   # both sequences wrap
            url = f"file:///tmp/frames/{k:06d}.png" if k % 7 == 1 else ""
            sent = len(sink.frames)
            ctl.send_tick(out, url)
            before = len(ref_sink.frames)
            pymavlink_copies(ref, ref201, ORIGIN, out, url)
            tick_frames = ref_sink.frames[before:]
            # one datagram per tick with copies: its frames in the order pymavlink sent them
            assert sink.frames[sent:] == ([b"".join(tick_frames)] if tick_frames else [])
            n += len(tick_frames)
        assert len(sink.frames) == 500 and n > 1500
        for fast_mav, ref_mav in ((ctl.mav, ref), (ctl.mav201, ref201)):
            assert (fast_mav.seq, fast_mav.total_packets_sent, fast_mav.total_bytes_sent) == \
                (ref_mav.seq, ref_mav.total_packets_sent, ref_mav.total_bytes_sent)
        # and the ground station's parser takes every frame back (signed: with the key)
        rx = mavlink.MAVLink(None)
        if signed:
            enable_signing(types.SimpleNamespace(mav=rx), bytes(range(32)), 9, clock=lambda: 1.8e9)
        decoded = [m for d in sink.frames for m in (rx.parse_buffer(d) or [])]
        assert len(decoded) == n and all(m.get_type() != "BAD_DATA" for m in decoded)
    finally:
        ctl.close()


def _stream(deferred: bool, signed: bool, batch: int = 1):
    """A run of ticks with other control-link output in between (STATUSTEXT, HEARTBEAT, a
    parameter reply, a mission upload answer): sent at once, or deferred and flushed only
    sometimes (as the lockstep's wait does when it has the time), ``batch`` ticks a datagram."""
    ctl, sink, *_ = _link(signed)
    ctl.batch_ticks = batch
    rng = random.Random(11)
    try:
        for k, out in enumerate(_ticks(rng, 300)):
            if deferred:
                ctl.defer_tick(out)
                if k % 3 == 0:
                    ctl.flush()
            else:
                ctl.send_tick(out)
            if k % 17 == 3:
                ctl.statustext(mavlink.MAV_SEVERITY_INFO, f"event {k}" * (1 + k % 9))
            if k % 23 == 5:
                ctl._next_heartbeat = 0.0
                ctl.heartbeats(1.0)
            if k % 29 == 7:
                req = mavlink.MAVLink_param_request_read_message(200, 1, b"SIM_WIND_N", -1)
                ctl.handle(req)
            if k % 31 == 11:
                ctl.handle(mavlink.MAVLink_mission_count_message(201, 1, 0, 0))
        ctl.close()               # a tick still deferred (or held) goes out before the link closes
        return sink.frames, dict(ctl.deferred)
    finally:
        ctl.link.close()


@pytest.mark.parametrize("signed", [False, True])
def test_a_deferred_tick_leaves_the_stream_as_if_sent_at_once(signed):
    at_once, counts0 = _stream(False, signed)
    deferred, counts = _stream(True, signed)
    assert counts0 == {"in_wait": 0, "late": 0}
    # every tick with copies was deferred: a third flushed by the wait, the rest by what came next
    assert counts["in_wait"] > 50 and counts["late"] > 100
    assert b"".join(deferred) == b"".join(at_once)
    # the same datagrams but for the deferred ones' boundaries (one datagram per tick either way)
    assert len(deferred) == len(at_once)


def test_flush_without_a_deferred_tick_sends_nothing():
    ctl, sink, *_ = _link(False)
    try:
        assert not ctl.pending and ctl.flush() is False and sink.frames == []
        out = next(_ticks(random.Random(1), 1))
        ctl.defer_tick(out)
        assert ctl.pending and sink.frames == []
        assert ctl.flush() is False          # one step of the wait's work: nothing more after it
        assert not ctl.pending and len(sink.frames) == 1 and ctl.deferred == {"in_wait": 1, "late": 0}
        ctl.flush()
        assert len(sink.frames) == 1
    finally:
        ctl.close()


def test_no_client_nothing_is_deferred_or_packed():
    ctl, sink, *_ = _link(False)
    try:
        ctl.link.clients.clear()
        seq = ctl.mav.seq
        for out in _ticks(random.Random(2), 20):
            ctl.defer_tick(out)
            assert not ctl.pending
        ctl.flush()
        assert sink.frames == [] and ctl.mav.seq == seq
    finally:
        ctl.close()


@pytest.mark.parametrize("signed", [False, True])
def test_copies_batched_over_ticks_are_the_same_bytes_in_fewer_datagrams(signed):
    at_once, _ = _stream(False, signed)
    batched, counts = _stream(True, signed, batch=4)
    assert b"".join(batched) == b"".join(at_once)
    assert counts["in_wait"] > 50 and len(batched) < 0.6 * len(at_once)
    # however many ticks a datagram may hold, it stays under an Ethernet MTU
    big, _ = _stream(True, signed, batch=32)
    assert b"".join(big) == b"".join(at_once) and max(map(len, big)) <= BATCH_BYTES < sum(map(len, big)) / 20


def test_a_held_datagram_goes_when_full_when_forced_or_before_other_output():
    ctl, sink, *_ = _link(False)
    try:
        ctl.batch_ticks = 3
        ticks = [t for t in _ticks(random.Random(4), 40) if t.truth is not None or t.frame is not None]
        for out in ticks[:2]:
            ctl.defer_tick(out)
            ctl.flush()
        assert sink.frames == [] and ctl.datagrams == 0          # two ticks held
        ctl.defer_tick(ticks[2])
        ctl.flush()
        assert len(sink.frames) == 1 and ctl.datagrams == 1      # the third fills the datagram
        ctl.defer_tick(ticks[3])
        ctl.flush(hold=False)                                    # a stall: out now
        assert len(sink.frames) == 2
        ctl.defer_tick(ticks[4])
        ctl.flush()
        ctl.statustext(mavlink.MAV_SEVERITY_INFO, "an event")     # held copies first, then the text
        rx = mavlink.MAVLink(None)
        assert [m.get_type() for m in rx.parse_buffer(sink.frames[-2])][0] != "STATUSTEXT"
        assert [m.get_type() for m in rx.parse_buffer(sink.frames[-1])] == ["STATUSTEXT"]
        ctl.defer_tick(ticks[5])
        ctl.send_tick(ticks[6])                                   # at once (free-running): all written
        assert not ctl.pending and ctl._held == 0
    finally:
        ctl.close()


def test_held_copies_go_with_the_tick_that_finds_them_older_than_the_wall_bound():
    import time

    from sitl.link import HOLD_WALL_S

    ctl, sink, *_ = _link(False)
    try:
        ctl.batch_ticks = 8
        ticks = [t for t in _ticks(random.Random(5), 40) if t.truth is not None or t.frame is not None]
        for out in ticks[:3]:                 # a fast pair: held, well within the bound
            ctl.defer_tick(out)
            ctl.flush()
        assert sink.frames == []
        time.sleep(HOLD_WALL_S * 1.5)         # a slow pair: the next tick finds them too old
        ctl.defer_tick(ticks[3])
        ctl.flush()
        assert len(sink.frames) == 1 and ctl._held == 0
        rx = mavlink.MAVLink(None)
        frames = rx.parse_buffer(sink.frames[0])
        times = {m.time_usec for m in frames if m.get_type() == "HIL_STATE_QUATERNION"}
        assert times == {t.truth.time_usec for t in ticks[:4] if t.truth is not None}   # all four, in it
    finally:
        ctl.close()
