"""A synthetic run written as real MAVLink frames: the messages the SITL and the autopilot
send, with known errors, so the metrics have exact expected values."""
import math
import os

from mavio.link import mavlink
from mavio.tlog import TlogWriter

TRACK_CUSTOM = 4 << 16 | 8 << 24
STANDBY_CUSTOM = 4 << 16 | 1 << 24
LAND_CUSTOM = 4 << 16 | 6 << 24


class _Buf:
    def __init__(self):
        self.frames = []

    def write(self, b):
        self.frames.append(bytes(b))


def _enc(system):
    buf = _Buf()
    mav = mavlink.MAVLink(buf, srcSystem=system, srcComponent=1)
    return mav, buf


def quat_from_euler(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def target_at(t):
    return 1.0 * math.cos(0.5 * t), 1.0 * math.sin(0.5 * t)


def write_run(run_dir, *, offset=(0.1, 0.0), height=1.05, roll_err_deg=2.0, est_height_err=0.05,
              rel_err=(0.03, 0.04, 0.0), gap=(4.0, 4.7), t_track=(2.0, 8.0), t_end=10.0, rtf=10.0, heartbeat_phase_ms=0):
    """sim.tlog + autopilot.tlog. TRACK from t_track[0] (COMMAND_ACK of DO_FOLLOW) to
    t_track[1] (ACK of NAV_LAND); no detections inside ``gap``."""
    os.makedirs(run_dir, exist_ok=True)
    sim_w = TlogWriter(os.path.join(run_dir, "sim.tlog"))
    ap_w = TlogWriter(os.path.join(run_dir, "autopilot.tlog"))
    sim, sim_buf = _enc(200)
    tgt, tgt_buf = _enc(201)
    ap, ap_buf = _enc(1)
    gcs, gcs_buf = _enc(255)
    wall0 = 1.7e9

    def flush(writer, buf, t):
        for f in buf.frames:
            writer.write(f, t_unix=wall0 + t / rtf)
        buf.frames.clear()

    mode = STANDBY_CUSTOM
    frame_index = 0
    steps = int(round(t_end * 1000))
    for ms in range(0, steps + 1, 2):  # a 500 Hz grid of ms; streams at their own rates
        t = ms / 1000.0
        tn, te = target_at(t)
        vn, ve, vd = tn + offset[0], te + offset[1], -height
        if ms % 20 == 0:  # 50 Hz truth and estimates
            sim.local_position_ned_send(ms, vn, ve, vd, 0, 0, 0)
            sim.hil_state_quaternion_send(ms * 1000, quat_from_euler(0.0, 0.0, 0.3), 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
            tgt.local_position_ned_send(ms, tn, te, 0.0, 0, 0, 0)
            tgt.attitude_send(ms, 0, 0, 0.5 * t + math.pi / 2, 0, 0, 0)
            ap.attitude_send(ms, math.radians(roll_err_deg), 0.0, 0.3, 0, 0, 0)
            ap.local_position_ned_send(ms, vn, ve, vd - est_height_err, 0, 0, 0)
            ap.landing_target_send(ms * 1000, 0, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, 0, 0, 1, 0, 0,
                                   tn - vn + rel_err[0], te - ve + rel_err[1], 0.0 - vd + rel_err[2],
                                   [1, 0, 0, 0], 0, 1)
        if ms == round(t_track[0] * 1000):
            gcs.command_long_send(1, 1, 32, 0, 201, 0, 0, 0, 0, 0, 0)
            ap.command_ack_send(32, 0)
            mode = TRACK_CUSTOM
        if ms == round(t_track[1] * 1000):
            gcs.command_long_send(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
            ap.command_ack_send(21, 0)
            mode = LAND_CUSTOM
        if ms % 1000 == heartbeat_phase_ms:
            ap.heartbeat_send(2, 12, 1 | 128, mode, 4)
        if ms % 34 == 0:  # ~30 Hz frames
            sim.camera_image_captured_send(ms, 0, 0, 0, 0, 0, 0, [1, 0, 0, 0], frame_index, 1, b"")
            if not (gap[0] <= t < gap[1]):
                sim.landing_target_send(ms * 1000, 0, mavlink.MAV_FRAME_BODY_FRD, 0, 0, 1, 0, 0, 0, 0, 1,
                                        [1, 0, 0, 0], 0, 1)
            frame_index += 1
        flush(sim_w, sim_buf, t)
        flush(sim_w, tgt_buf, t)
        flush(ap_w, gcs_buf, t)
        flush(ap_w, ap_buf, t)
    ap.param_value_send(b"CAM_WIDTH", 320.0, 9, 20, 3)
    flush(ap_w, ap_buf, t_end)
    sim_w.close()
    ap_w.close()
    return {"frames": frame_index}
