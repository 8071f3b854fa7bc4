"""The lockstep stream's frames (HIL_OPTICAL_FLOW, DISTANCE_SENSOR, LANDING_TARGET, packed by
mavio.fastpack in AutopilotLink) are byte for byte what pymavlink's *_send writes, signed and
unsigned, and the encoder's sequence and signing state move on the same way."""
import random
import types

import pytest

from autopilot.vision.features import TargetFeatures
from autopilot.vision.landing_target import landing_target_fields
from autopilot.vision.pinhole import CameraIntrinsics
from mavio.link import mavlink
from mavio.signing import enable_signing
from sitl.link import AutopilotLink
from sitl.sensors.flow import FlowSample
from sitl.simulation import FlowOut, FrameOut, HilSensorOut, RangeOut, TickOutput


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, buf):
        self.frames.append(bytes(buf))


def _reference(mav, out):
    """The messages of one tick as pymavlink's *_send writes them (the SITL's former encoding)."""
    t = out.time_usec
    if out.flow is not None:
        f = out.flow.sample
        mav.hil_optical_flow_send(t, 0, f.integration_time_us, f.integrated_x, f.integrated_y,
                                  f.integrated_xgyro, f.integrated_ygyro, f.integrated_zgyro,
                                  int(round(out.hil_sensor.temperature * 100.0)), f.quality, 0, f.distance)
    if out.distance is not None:
        r = out.distance
        current, quality = (0, 0) if r.distance is None else (int(round(r.distance * 100.0)), 100)
        cov = min(254, int(round((r.std * 100.0) ** 2)))
        mav.distance_sensor_send(t // 1000, int(round(r.min_distance * 100.0)), int(round(r.max_distance * 100.0)),
                                 current, mavlink.MAV_DISTANCE_SENSOR_LASER, 0,
                                 mavlink.MAV_SENSOR_ROTATION_PITCH_270, cov, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0), quality)
    if out.frame is not None and out.frame.landing_target is not None:
        mav.landing_target_send(out.frame.time_usec, **out.frame.landing_target)


def _ticks(rng, n):
    intr = CameraIntrinsics(320, 240, 1.5707963267948966)
    for k in range(n):
        t = k * 4000
        flow = FlowOut(t, FlowSample(*(rng.choice((0.0, rng.uniform(-0.05, 0.05))) for _ in range(5)),
                                     rng.choice((0, 20000)), rng.randrange(256),
                                     rng.choice((-1.0, 0.0, rng.uniform(0.1, 3.0))))) if k % 2 else None
        rng_out = RangeOut(t, rng.choice((None, 0.0, rng.uniform(0.05, 4.0))), 0.02, 4.0,
                           rng.uniform(0.0, 0.2)) if k % 3 else None
        frame = None
        if k % 4:
            feat = TargetFeatures(u=rng.uniform(40, 280), v=rng.uniform(40, 200), length_px=rng.uniform(10, 80),
                                  heading=rng.uniform(-3.1, 3.1), bbox_w=20.0, bbox_h=30.0, area_px=300.0,
                                  bbox_left=100.0, bbox_top=90.0)
            lt = landing_target_fields(feat, intr, 0.2) if k % 5 else None
            frame = FrameOut(t, k, None, feat if lt else None, lt, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))
        hil = HilSensorOut(t, *(rng.uniform(-10, 10) for _ in range(9)), rng.uniform(20, 40), 0x11FF)
        yield TickOutput(t, flow, rng_out, frame, None, None, hil)


@pytest.mark.parametrize("signed", [False, True])
def test_stream_frames_are_pymavlinks(signed):
    ap = AutopilotLink("udpin:127.0.0.1:0")
    ref = mavlink.MAVLink(_Sink(), srcSystem=200, srcComponent=1)
    try:
        if signed:
            for mav in (ap.link, types.SimpleNamespace(mav=ref)):
                enable_signing(mav, bytes(range(32)), 1, clock=lambda: 1.8e9)
        fast = _Sink()
        ap.mav.file = fast
        rng = random.Random(3)
        for out in _ticks(rng, 400):
            ap._encode_tick(out)
            _reference(ref, out)
            h = out.hil_sensor
            ref.hil_sensor_send(h.time_usec, h.xacc, h.yacc, h.zacc, h.xgyro, h.ygyro, h.zgyro, h.xmag, h.ymag,
                                h.zmag, 0.0, 0.0, 0.0, h.temperature, h.fields_updated, 0)
        assert len(fast.frames) > 800 and fast.frames == ref.file.frames
        assert (ap.mav.seq, ap.mav.total_packets_sent, ap.mav.total_bytes_sent) == \
            (ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
    finally:
        ap.mav.file = ap.link
        ap.link.close()
