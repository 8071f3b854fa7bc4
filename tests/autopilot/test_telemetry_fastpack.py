"""The high-rate telemetry packed from its values (Telemetry.values + mavio.fastpack.FramePacker)
is byte for byte the frame pymavlink writes for the builder's message, signed and unsigned, over
many random states (NaN, infinities, extremes, the target valid or not, above or below the
camera), and the encoder's sequence, counters and signing timestamp move on the same way. The
stream scheduler's early return (nothing due before its earliest stream) gives what a full scan
gives."""
import math
import random
from dataclasses import dataclass

import pytest

from autopilot.estimation.types import NavEstimate, TestRatios
from autopilot.services.telemetry import FAST, MSG, StreamScheduler, Telemetry
from mavio.link import mavlink
from tests.helpers import Wire


@dataclass
class _View:
    """What the builders read (the app's VehicleView), set directly."""
    time_boot_ms: int = 0
    time_usec: int = 0
    armed: bool = False
    custom_mode: int = 0
    landed_state: int = 0
    prearm_ok: bool = True
    battery_v: float = 4.0
    battery_pct: float = 80.0
    origin: tuple = (47.397742, 8.545594, 488.0)
    estimate: object = None
    sensors_ok: int = 0


def _value(rng):
    r = rng.random()
    if r < 0.03:
        return rng.choice([0.0, -0.0, math.nan, math.inf, -math.inf, 1e30, -1e-30])
    return rng.uniform(-50.0, 50.0) * (10.0 ** rng.randint(-3, 2))


def _estimate(rng):
    v = lambda n: tuple(_value(rng) for _ in range(n))    # noqa: E731
    pos = (rng.uniform(-500, 500), rng.uniform(-500, 500), rng.uniform(-30, 0.5))
    valid = rng.random() < 0.7
    return NavEstimate(rng.randrange(2 ** 40), (1.0, 0.0, 0.0, 0.0), _value(rng), _value(rng),
                       rng.uniform(-math.pi, math.pi), v(3), (rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(-3, 3)),
                       v(3), pos, rng.choice([-pos[2], -0.0, 0.0, -0.3, rng.uniform(0.0, 5.0)]), v(2), v(2), valid,
                       None, 0.0, v(3), v(3), _value(rng), _value(rng), _value(rng), _value(rng), _value(rng),
                       TestRatios(*v(6)), rng.random() < 0.5, True, rng.random() < 0.5)


def _encoders(signed):
    out = []
    for _ in range(2):
        mav = mavlink.MAVLink(Wire(), srcSystem=1, srcComponent=1)
        if signed:
            mav.signing.secret_key = bytes(range(1, 33))
            mav.signing.sign_outgoing = True
            mav.signing.link_id = 7
            mav.signing.timestamp = 987654321
        out.append(mav)
    return out


@pytest.mark.parametrize("signed", [False, True])
def test_fast_frames_are_the_builders_frames_from_pymavlink(signed):
    rng = random.Random(6 if signed else 5)
    ref, fast = _encoders(signed)
    view = _View()
    by_builder, by_values = Telemetry(ref, view), Telemetry(fast, view)
    packers = Telemetry.packers(fast)
    sent = dict.fromkeys(FAST, 0)
    nothing = 0
    for k in range(3000):     # the sequence number wraps many times
        view.time_boot_ms = rng.randrange(2 ** 32)
        view.time_usec = rng.randrange(2 ** 50)
        view.origin = (rng.uniform(-80, 80), rng.uniform(-180, 180), rng.uniform(-100, 3000))
        view.estimate = None if rng.random() < 0.02 else _estimate(rng)
        msgid = rng.choice(list(FAST))
        msg = by_builder.build(msgid)
        values = by_values.values(msgid)
        assert (msg is None) == (values is None)
        if msg is None:
            nothing += 1
            continue
        ref.send(msg)
        fast.file.write(packers[msgid].pack(*values))
        sent[msgid] += 1
    assert fast.file.frames == ref.file.frames
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent, fast.signing.timestamp) == \
        (ref.seq, ref.total_packets_sent, ref.total_bytes_sent, ref.signing.timestamp)
    assert min(sent.values()) > 300 and nothing > 20
    # and they decode as what the builder said (the receiving side's check)
    rx = mavlink.MAVLink(None, 1, 1)
    if signed:
        rx.signing.secret_key = bytes(range(1, 33))
    decoded = [rx.decode(bytearray(f)) for f in fast.file.frames[:50]]
    assert all(m is not None and m.get_msgId() in FAST for m in decoded)


def _reference(mav, view, msgid):
    """The messages as docs/mavlink.md defines them, written out from the estimate here."""
    e, t_ms, t_us = view.estimate, view.time_boot_ms, view.time_usec
    p, v = e.pos_ned, e.vel_ned
    if msgid == MSG["ATTITUDE"]:
        return mav.attitude_encode(t_ms, e.roll, e.pitch, e.yaw, *e.rates)
    if msgid == MSG["LOCAL_POSITION_NED"]:
        return mav.local_position_ned_encode(t_ms, *p, *v)
    if msgid == MSG["GLOBAL_POSITION_INT"]:
        lat0, lon0, alt0 = view.origin
        lat = lat0 + math.degrees(p[0] / 6378137.0)
        lon = lon0 + math.degrees(p[1] / (6378137.0 * math.cos(math.radians(lat0))))
        return mav.global_position_int_encode(t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                              int(round((alt0 - p[2]) * 1000)), int(round(-p[2] * 1000)),
                                              *(int(round(x * 100)) for x in v),
                                              int(round(math.degrees(e.yaw) * 100.0)) % 36000)
    if msgid == MSG["ESTIMATOR_STATUS"]:
        flags = (mavlink.ESTIMATOR_ATTITUDE if e.aligned else 0) | (
            mavlink.ESTIMATOR_VELOCITY_HORIZ | mavlink.ESTIMATOR_VELOCITY_VERT | mavlink.ESTIMATOR_POS_HORIZ_REL
            | mavlink.ESTIMATOR_POS_VERT_AGL | mavlink.ESTIMATOR_PRED_POS_HORIZ_REL if e.healthy else 0)
        tr = e.test_ratios
        return mav.estimator_status_encode(t_us, flags, tr.vel_ratio, tr.pos_horiz_ratio, tr.pos_vert_ratio,
                                           tr.mag_ratio, tr.hagl_ratio, tr.tas_ratio,
                                           e.std_target if e.target_valid else 0.0, e.std_height)
    if not e.target_valid:
        return None
    x, y, z = e.target_rel_ne[0], e.target_rel_ne[1], e.height
    return mav.landing_target_encode(t_us, 0, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                                     math.atan2(y, z) if z > 0 else 0.0, math.atan2(-x, z) if z > 0 else 0.0,
                                     math.sqrt(x * x + y * y + z * z), 0.0, 0.0, x, y, z, (1.0, 0.0, 0.0, 0.0),
                                     mavlink.LANDING_TARGET_TYPE_VISION_OTHER, 1)


def test_values_are_the_messages_defined():
    """Field by field against an independent reference (the frame test compares the two paths
    of one source of values; this one checks the values themselves)."""
    view = _View(time_boot_ms=1234, time_usec=5_678_000)
    rng = random.Random(9)
    tel = Telemetry(mavlink.MAVLink(Wire(), 1, 1), view)
    for _ in range(300):
        view.estimate = _estimate(rng)
        for msgid, cls in FAST.items():
            msg = _reference(tel.mav, view, msgid)
            values = tel.values(msgid)
            if msg is None:
                assert values is None and tel.build(msgid) is None
                continue
            assert msg.pack(tel.mav) == tel.build(msgid).pack(tel.mav)
            wire = []
            for name, n in zip(cls.ordered_fieldnames, cls.array_lengths):
                v = getattr(msg, name)
                wire.extend(v) if n else wire.append(v)
            assert len(wire) == len(values)
            for a, b in zip(wire, values):
                assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


def test_scheduler_early_return_is_a_full_scan():
    """Against a scheduler whose early return never applies (its earliest forgotten each call),
    through rate changes, off / default / faster intervals and clock jumps."""
    rng = random.Random(3)
    rates = {0: 1.0, 30: 50.0, 32: 30.0, 33: 5.0, 1: 1.0, 230: 5.0, 149: 30.0, 242: 0.2}
    fast, full = StreamScheduler(rates), StreamScheduler(rates)
    now = 0.0
    total = 0
    for k in range(20000):
        now += rng.choice([0.004, 0.004, 0.004, 0.0, 0.5, 0.001])
        if k % 997 == 0:
            msgid, us = rng.choice(list(rates)), rng.choice([-1, 0, 2000, 500_000, 10_000])
            assert fast.set_interval_us(msgid, us) == full.set_interval_us(msgid, us)
        if k % 1499 == 0:
            msgid, hz = rng.choice(list(rates)), rng.choice([0.0, 2.0, 100.0])
            fast.set_default(msgid, hz)
            full.set_default(msgid, hz)
        full._earliest = -math.inf
        got = fast.due(now)
        assert got == full.due(now), k
        total += len(got)
    assert total > 5000
