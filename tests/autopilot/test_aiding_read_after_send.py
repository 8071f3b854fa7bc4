"""Lockstep (the sitl profile): the range, flow and battery frames that precede a datagram's
HIL_SENSOR are unpacked and gated after the sample's command went out (Autopilot._on_sim_messages;
the sim link hands them over checked, as mavio.fastparse.Pending frames), with the input gate's clock as it was before the sample; a
camera frame keeps the datagram's order. The same gate verdicts and the same filter operations
in the same order as handling the datagram's messages one by one in order, bit for bit
(docs/performance.md, AP4)."""
import math
import random
import time

import numpy as np

from autopilot.app import Autopilot
from autopilot.params import ParamTable
from mavio.fastparse import Pending
from mavio.link import mavlink
from tests.autopilot.test_aiding_after_send import _free_ports
from tests.helpers import SendSpy

G = 9.80665


def _datagrams(n_samples, seed=3):
    """A hovering vehicle's datagrams as the simulator batches them (aiding first, HIL_SENSOR
    last), with what tells the two orders apart if the gate's clock were not restored: a flow
    frame exactly at the stale limit against the previous sample (0.5 s: kept), which the new
    sample's clock would call stale (0.504 s); a restart (reset bit) with flow in its datagram."""
    rng = random.Random(seed)
    for k in range(n_samples):
        t = 1_000_000 + 4000 * k - (3_000_000 if k >= 900 else 0)     # the restart: an earlier clock
        msgs = []
        if k % 5 == 0:
            msgs.append(mavlink.MAVLink_hil_optical_flow_message(
                t, 0, 20000, rng.gauss(0, 1e-3), rng.gauss(0, 1e-3), rng.gauss(0, 1e-3), rng.gauss(0, 1e-3), 0.0,
                2000, 255, 0, 1.0))
        if k % 50 == 25 and k > 200:
            msgs.append(mavlink.MAVLink_hil_optical_flow_message(
                t - 4000 - 500_000, 0, 20000, 1e-3, -1e-3, 0.0, 0.0, 0.0, 2000, 255, 0, 1.0))
        if k % 5 == 2:
            msgs.append(mavlink.MAVLink_distance_sensor_message(
                t // 1000, 5, 400, 100 + rng.randint(-1, 1), mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                mavlink.MAV_SENSOR_ROTATION_PITCH_270, 1, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), 100))
        if k % 100 == 7:
            msgs.append(mavlink.MAVLink_battery_status_message(
                0, 0, 1, 2500, [4100 - k // 10] + [65535] * 9, -1, -1, -1, 90 - k // 100, 0, 0, [0, 0, 0, 0], 0, 0))
        if k % 8 == 3 and k > 600:
            ax, ay = rng.gauss(0.02, 0.005), rng.gauss(-0.01, 0.005)
            msgs.append(mavlink.MAVLink_landing_target_message(
                t, 0, mavlink.MAV_FRAME_BODY_FRD, ax, ay, 1.0, 0.2, 0.05, -math.tan(ay), math.tan(ax), 1.0,
                (1.0, 0.0, 0.0, 0.0), mavlink.LANDING_TARGET_TYPE_VISION_OTHER, 1))
        fields = 0x1FF | (1 << 31 if k == 900 else 0)
        msgs.append(mavlink.MAVLink_hil_sensor_message(
            t, rng.gauss(0, 0.05), rng.gauss(0, 0.05), -G + rng.gauss(0, 0.05),
            rng.gauss(0, 0.003), rng.gauss(0, 0.003), rng.gauss(0, 0.003), 0.2, 0.0, 0.43, 1013.0, 0.0, 0.0, 20.0,
            fields))
        yield msgs


def _gated(ap):
    """The input gate's aiding counters when a command went out."""
    c = ap.gate.counters
    return c["flow_accepted"], c["range_accepted"], c["target_accepted"], c["stale"]


def _state(ap):
    e = ap.ekf
    return (e._kf.x.copy(), e.P.copy(), e._q, dict(e.counters), dict(ap.gate.counters), ap._range_m, ap._t_range,
            ap._t_flow, ap._t_target, ap.battery_v, ap.battery_pct, len(ap._pending_flow), ap._pending_range)


def _same_state(a, b):
    if not (np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])):
        return False
    return all(x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)) for x, y in zip(a[2:], b[2:]))


def test_aiding_read_after_the_send_the_same_filter_and_gate():
    aps = []
    for _ in range(2):
        sim_port, gcs_port = _free_ports(2)
        aps.append(Autopilot(ParamTable(), sim_url=f"udpout:127.0.0.1:{sim_port}",
                             gcs_urls=(f"udpin:127.0.0.1:{gcs_port}",), log=None))
    in_order, after_send = aps
    spies = [SendSpy(ap, _gated) for ap in aps]
    sink = type("Sink", (), {"write": lambda self, b: None})()
    encoder = mavlink.MAVLink(sink, srcSystem=200, srcComponent=1)
    plain = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)      # pymavlink's own decode: the reference
    decode = after_send.sim.link.mav.decode                         # the sim link's: range, flow, battery Pending
    read_after = 0
    try:
        for k, msgs in enumerate(_datagrams(1500)):
            frames = [bytearray(m.pack(encoder)) for m in msgs]
            wall = time.monotonic()
            for f in frames:                         # the reference: one by one, in the datagram's order
                in_order._on_sim_message(plain.decode(bytearray(f)), wall)
            decoded = [decode(bytearray(f)) for f in frames]
            deferrable = len(decoded) > 1 and all(type(m) is Pending for m in decoded[:-1])
            after_send._on_sim_messages(decoded, wall)
            assert not after_send._early
            read_after += deferrable
            assert _same_state(_state(in_order), _state(after_send)), k
        c = in_order.gate.counters
        assert c["flow_accepted"] > 300 and c["range_accepted"] > 250 and c["target_accepted"] > 100
        # stale: only the restart's own flow frame (judged against the clock before it, in both)
        assert c["stale"] == 1 and c["reset"] == 1 and in_order.ekf.counters["target_accepted"] > 50
        assert in_order.battery_v is not None and not math.isnan(in_order.battery_v)
        assert read_after > 500
        # at each send: the read-after-send one had gated none of that datagram's range or flow
        # (the camera's datagrams: everything before, as the reference)
        later = 0
        for (_ta, fa, ra, ta, _), (_tb, fb, rb, tb, _) in zip(*(s.at_send for s in spies)):
            assert ta == tb and fb <= fa and rb <= ra
            later += (fa - fb) + (ra - rb) > 0
        assert later > 500
    finally:
        for ap in aps:
            ap.close()
