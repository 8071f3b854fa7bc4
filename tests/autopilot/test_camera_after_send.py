"""Lockstep's camera sample: the camera's measurement (line of sight, course) fused before the
command, the magnetometer, range and flow after the send; or (``Autopilot._camera_after_send``)
the camera's too. Either way the same filter operations in the same order as the one-order
form (predict, camera, magnetometer, range, flow), bit for bit, with the
datagrams as the sim link hands them over (range, flow, battery and LANDING_TARGET frames as
mavio.fastparse.Pending)."""
import time

from autopilot.app import Autopilot
from autopilot.params import ParamTable
from mavio.link import mavlink
from tests.autopilot.test_aiding_after_send import _free_ports
from tests.autopilot.test_aiding_read_after_send import _datagrams, _same_state, _state
from tests.helpers import SendSpy


def _fused(ap):
    c = ap.ekf.counters
    return (c["target_accepted"] + c["target_rejected"], c["target_heading_accepted"] + c["target_heading_rejected"],
            c["flow_accepted"] + c["flow_rejected"], c["mag_accepted"] + c["mag_rejected"])


def _with_stale_frames(datagrams):
    """AP4's datagrams, and now and then a LANDING_TARGET stamped 0.6 s back (IN_STALE_S is
    0.5 s: the gate refuses it, once) before the HIL_SENSOR."""
    for k, msgs in enumerate(datagrams):
        if k % 97 == 50 and k < 900:
            t = msgs[-1].time_usec - 600_000
            msgs.insert(len(msgs) - 1, mavlink.MAVLink_landing_target_message(
                t, 0, mavlink.MAV_FRAME_BODY_FRD, 0.01, 0.0, 1.0, 0.2, 0.05, 0.0, 0.01, 1.0,
                (1.0, 0.0, 0.0, 0.0), mavlink.LANDING_TARGET_TYPE_VISION_OTHER, 1))
        yield msgs


def _fly(camera_after_send: bool):
    aps = []
    for split in (False, True):
        sim_port, gcs_port = _free_ports(2)
        ap = Autopilot(ParamTable(), sim_url=f"udpout:127.0.0.1:{sim_port}",
                       gcs_urls=(f"udpin:127.0.0.1:{gcs_port}",), log=None)
        ap._split_sample = split            # False: the one-order form, the reference
        ap._camera_after_send = camera_after_send
        aps.append(ap)
    one_order, lockstep = aps
    spies = [SendSpy(ap, _fused) for ap in aps]
    encoder = mavlink.MAVLink(type("Sink", (), {"write": lambda self, b: None})(), srcSystem=200, srcComponent=1)
    plain = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    decode = lockstep.sim.link.mav.decode
    try:
        for k, msgs in enumerate(_with_stale_frames(_datagrams(1500))):
            frames = [bytearray(m.pack(encoder)) for m in msgs]
            wall = time.monotonic()
            for f in frames:
                one_order._on_sim_message(plain.decode(bytearray(f)), wall)
            lockstep._on_sim_messages([decode(bytearray(f)) for f in frames], wall)
            assert not lockstep._early and not lockstep._pending_target
            assert _same_state(_state(one_order), _state(lockstep)), k
        assert one_order.ekf.counters["target_accepted"] > 50
        assert one_order.gate.counters["stale"] == 1 + 9       # the restart's flow frame, the 9 camera frames
        return list(zip(*(s.at_send for s in spies)))
    finally:
        for ap in aps:
            ap.close()


def test_the_line_of_sight_before_the_command_the_rest_after_the_same_filter():
    sends = _fly(False)
    camera_samples = 0
    for (_t, tgt_a, _course_a, flow_a, mag_a), (_t2, tgt_b, _course_b, flow_b, mag_b) in sends:
        assert tgt_b == tgt_a                      # the line of sight: before the command
        assert flow_b <= flow_a and mag_b <= mag_a
        camera_samples += tgt_a > 0 and mag_b < mag_a
    assert camera_samples > 0                      # camera samples with their magnetometer after the send


def test_the_camera_after_the_send_the_same_filter():
    sends = _fly(True)
    later = 0
    for (_t, tgt_a, *_), (_t2, tgt_b, *_) in sends:
        assert tgt_b <= tgt_a
        later += tgt_b < tgt_a
    assert later > 50                              # each camera sample's command: without its measurement
