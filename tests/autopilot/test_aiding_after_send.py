"""Lockstep (the sitl profile): the range and flow measurements that arrived since the last IMU
sample are fused after the command went out, a camera measurement before it (with predict and
the magnetometer first, as in the one-order form); the filter does the same operations in the
same order either way, bit for bit (docs/performance.md, docs/autopilot.md)."""
import math
import random
import time

import numpy as np

from autopilot.app import Autopilot
from autopilot.params import ParamTable
from mavio.link import mavlink


from tests.helpers import SendSpy
from tests.integration.conftest import free_udp_ports as _free_ports  # loopback UDP ports free now


def _stream(n_samples, seed=1):
    """A hovering vehicle's sensor messages, as the simulator batches them: the aiding of a tick
    before its HIL_SENSOR (flow and range at 50 Hz, the camera every 8th sample)."""
    rng = random.Random(seed)
    g = 9.80665
    for k in range(n_samples):
        t = 1_000_000 + 4000 * k
        msgs = []
        if k % 5 == 0:
            msgs.append(mavlink.MAVLink_hil_optical_flow_message(
                t, 0, 20000, rng.gauss(0, 1e-3), rng.gauss(0, 1e-3), rng.gauss(0, 1e-3), rng.gauss(0, 1e-3), 0.0,
                2000, 255, 0, 1.0))
        if k % 5 == 2:
            msgs.append(mavlink.MAVLink_distance_sensor_message(
                t // 1000, 5, 400, 100 + rng.randint(-1, 1), mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                mavlink.MAV_SENSOR_ROTATION_PITCH_270, 1, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), 100))
        if k % 8 == 3 and k > 600:
            ax, ay = rng.gauss(0.02, 0.005), rng.gauss(-0.01, 0.005)
            msgs.append(mavlink.MAVLink_landing_target_message(
                t, 0, mavlink.MAV_FRAME_BODY_FRD, ax, ay, 1.0, 0.2, 0.05, -math.tan(ay), math.tan(ax), 1.0,
                (1.0, 0.0, 0.0, 0.0), mavlink.LANDING_TARGET_TYPE_VISION_OTHER, 1))
        msgs.append(mavlink.MAVLink_hil_sensor_message(
            t, rng.gauss(0, 0.05), rng.gauss(0, 0.05), -g + rng.gauss(0, 0.05), rng.gauss(0, 0.003),
            rng.gauss(0, 0.003), rng.gauss(0, 0.003), 0.2, 0.0, 0.43, 1013.0, 0.0, 0.0, 20.0, 0x1FF))
        yield msgs


def _fused(ap):
    """What the filter had fused when a command went out."""
    c = ap.ekf.counters
    return (c.get("flow_accepted", 0) + c.get("flow_rejected", 0),
            c.get("range_accepted", 0) + c.get("range_rejected", 0), c.get("target_accepted", 0))


def test_range_and_flow_after_the_send_the_camera_before_the_same_filter():
    aps = []
    for split in (True, False):
        sim_port, gcs_port = _free_ports(2)
        ap = Autopilot(ParamTable(), sim_url=f"udpout:127.0.0.1:{sim_port}",
                       gcs_urls=(f"udpin:127.0.0.1:{gcs_port}",), log=None)
        ap._split_sample = split           # False: the one-order form (a board's), the reference
        aps.append(ap)
    lockstep, one_order = aps
    spies = [SendSpy(ap, _fused) for ap in aps]
    try:
        for k, msgs in enumerate(_stream(1500)):
            for ap in aps:
                for m in msgs:
                    ap._on_sim_message(m, time.monotonic())
            a, b = lockstep.ekf, one_order.ekf
            assert np.array_equal(a._kf.x, b._kf.x) and np.array_equal(a.P, b.P) and a._q == b._q, k
            assert a.counters == b.counters, k
        c = one_order.ekf.counters
        assert c["flow_accepted"] > 100 and c["range_accepted"] > 100 and c["target_accepted"] > 50
        deferred = camera_first = 0
        for (t, flow_a, range_a, tgt_a), (_t, flow_b, range_b, tgt_b) in zip(*(s.at_send for s in spies)):
            assert tgt_a == tgt_b                       # a camera measurement: fused before the command
            if flow_b > flow_a or range_b > range_a:
                deferred += 1                           # fused after it, in lockstep
                assert (flow_b - flow_a) + (range_b - range_a) == 1
            camera_first += tgt_b > 0
        assert deferred > 300 and camera_first > 0
    finally:
        for ap in aps:
            ap.close()
