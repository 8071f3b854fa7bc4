"""A camera measurement fused with the state at its capture time (Ekf.update_target's t_usec).

The synthetic truth of test_ekf.py, with a vehicle that circles around a target driving a line
(relative velocity ~0.6 m/s) while it yaws at 1 rad/s, so that a frame's line of sight moves
between its capture and its fusion; its LANDING_TARGET angles are computed at the capture and
fused some samples later, either stamped with the capture time or as if captured "now".
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from autopilot.app import Autopilot
from autopilot.estimation import Ekf, EkfParams
from autopilot.estimation.ekf_model import I_P, I_R, I_TH, I_V, I_VT
from autopilot.params import ParamTable
from mavio.link import mavlink
from tests.autopilot.test_ekf import Sim, Truth, _errors, circle_scenario
from tests.integration.conftest import free_udp_ports


def weaving(t, w=2.0, a=0.3, yaw_rate=1.0):
    """The target on a 1 m/s line; the vehicle on a 0.3 m circle around it, yawing at 1 rad/s."""
    base = circle_scenario(t, target_line=True, yaw_rate=yaw_rate)
    tp, vt = base.tpos, base.tvel
    off = (a * math.cos(w * t), a * math.sin(w * t))
    doff = (-a * w * math.sin(w * t), a * w * math.cos(w * t))
    pos = (tp[0] - off[0], tp[1] - off[1], -1.0)
    vel = (vt[0] - doff[0], vt[1] - doff[1], 0.0)
    acc = (w * w * off[0], w * w * off[1], 0.0)
    return Truth(base.roll, base.pitch, base.yaw, base.yaw_rate, pos, vel, acc, tp, vt)


def _delayed_flight(delay_samples: int, stamped: bool, seed: int, seconds: float = 11.0):
    """RMS of the target-offset error over the last 3 s; the camera's measurements (drawn at
    their capture, as the Sim draws them) fused ``delay_samples`` IMU samples later."""
    ekf = Ekf(EkfParams())
    fuse, predict = ekf.update_target, ekf.predict
    held = []

    def capture(*args):              # the Sim calls this right after the capture sample's predict
        held.append((ekf.t_usec + 4000 * delay_samples, ekf.t_usec, args))
        return True

    def predict_then_release(t_usec, gyro, accel):
        predict(t_usec, gyro, accel)
        while held and held[0][0] <= t_usec:
            _, t_capture, args = held.pop(0)
            fuse(*args, t_usec=t_capture if stamped else None)

    if delay_samples:
        ekf.update_target = capture
        ekf.predict = predict_then_release
    sim = Sim(ekf, weaving, seed=seed)
    sim.run(seconds - 3.0)
    sq = []
    for _ in range(250 * 3):
        sq.append(_errors(ekf, sim.step())["target"] ** 2)
    return math.sqrt(sum(sq) / len(sq)), ekf


@pytest.mark.parametrize("seed", [4, 7])
def test_a_delayed_frame_fused_at_its_stamp_estimates_as_an_undelayed_one(seed):
    undelayed, _ = _delayed_flight(0, True, seed)
    stamped, ekf = _delayed_flight(8, True, seed)          # 32 ms: about one camera period
    as_now, _ = _delayed_flight(8, False, seed)
    assert ekf.counters["target_accepted"] > 250 and ekf.counters["target_late"] == 0
    assert undelayed < 0.01
    # the stamped one knows 32 ms less of the target's motion (it is predicted over it): a
    # little worse; fused as "now" the line of sight is misregistered by the yaw and the motion
    assert stamped < 1.4 * undelayed, (undelayed, stamped, as_now)
    assert as_now > 1.8 * undelayed and as_now > 1.5 * stamped, (undelayed, stamped, as_now)


def test_a_long_latency_fused_at_its_stamp_holds():
    undelayed, _ = _delayed_flight(0, True, 4)
    stamped, _ = _delayed_flight(25, True, 4)             # 100 ms
    as_now, _ = _delayed_flight(25, False, 4)
    assert stamped < 2.5 * undelayed and as_now > 2.5 * stamped, (undelayed, stamped, as_now)


def _aligned_ekf():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, weaving, seed=2)
    sim.run(3.0)
    return ekf, sim


def _seen(sim):
    """The true LANDING_TARGET angles and distance at the Sim's current sample (no noise)."""
    from autopilot.estimation import ekf_model as m

    tr = weaving((sim.t_us - 1_000_000) * 1e-6)
    r = m.quat_to_dcm(m.quat_from_euler(tr.roll, tr.pitch, tr.yaw))
    tb = m.rotate_t(r, tr.tpos[0] - tr.pos[0], tr.tpos[1] - tr.pos[1], tr.tpos[2] - tr.pos[2])
    return math.atan(tb[1] / tb[2]), math.atan(-tb[0] / tb[2]), math.sqrt(sum(v * v for v in tb))


def _state(ekf):
    return ekf._kf.x.copy(), ekf.P.copy(), ekf._q, dict(ekf.counters)


def test_a_stamp_of_now_is_the_unstamped_update_bit_for_bit():
    a, sim = _aligned_ekf()
    b, _ = _aligned_ekf()
    seen = _seen(sim)
    assert a.update_target(*seen, (1.0, 0.0, 0.0, 0.0))
    assert b.update_target(*seen, (1.0, 0.0, 0.0, 0.0), t_usec=b.t_usec)
    xa, pa, qa, ca = _state(a)
    xb, pb, qb, cb = _state(b)
    assert np.array_equal(xa, xb) and np.array_equal(pa, pb) and qa == qb and ca == cb


def test_a_stamp_in_the_future_or_older_than_the_history_is_refused_and_counted():
    ekf, sim = _aligned_ekf()
    seen = _seen(sim)
    x0, p0, q0, c0 = _state(ekf)
    now = ekf.t_usec
    assert not ekf.update_target(*seen, None, t_usec=now + 1)
    assert not ekf.update_target(*seen, None, t_usec=now - int(ekf.params.target_delay_max_s * 1e6) - 4000)
    assert not ekf.update_target(*seen, None, t_usec=ekf._hist_t[0] - 1)     # before the alignment
    x1, p1, q1, c1 = _state(ekf)
    assert np.array_equal(x0, x1) and np.array_equal(p0, p1) and q0 == q1
    assert c1["target_future"] == c0["target_future"] + 1
    assert c1["target_late"] == c0["target_late"] + 2
    assert c1["target_accepted"] == c0["target_accepted"] and c1["nan_refused"] == c0["nan_refused"]
    # within the history: taken (the nearest sample's attitude)
    assert ekf.update_target(*seen, None, t_usec=now - 1)
    # the history stays bounded by target_delay_max_s over a long flight
    ekf2, sim2 = _aligned_ekf()
    sim2.run(12.0)
    span = (ekf2._hist_t[-1] - ekf2._hist_t[0]) * 1e-6
    assert len(ekf2._hist_t) <= 2048 and span < 8.5


def test_the_delayed_models_velocity_jacobian_matches_finite_differences():
    ekf, _ = _aligned_ekf()
    from autopilot.estimation import ekf_model as m

    x = ekf._kf.x
    x[I_V:I_V + 3] = (0.4, -0.3, 0.1)
    x[I_VT:I_VT + 2] = (0.8, 0.5)
    x[I_R:I_R + 2] = (0.2, -0.1)
    tau = 0.04
    r = m.quat_to_dcm(ekf._q)
    H = np.zeros((3, x.size))
    pred = np.array(ekf._line_of_sight_at(H, r, tau, True))
    for i in (I_V, I_V + 1, I_V + 2, I_VT, I_VT + 1, I_R, I_R + 1, I_P + 2):
        h = 1e-6
        x[i] += h
        up = np.array(ekf._line_of_sight_at(np.zeros((3, x.size)), r, tau, True))
        x[i] -= 2 * h
        down = np.array(ekf._line_of_sight_at(np.zeros((3, x.size)), r, tau, True))
        x[i] += h
        np.testing.assert_allclose((up - down) / (2 * h), H[:, i], atol=1e-7, err_msg=str(i))
    assert np.all(H[:, I_TH:I_TH + 3] != 0.0) and pred[2] > 0.5


def _target_message(t_usec):
    return mavlink.MAVLink_landing_target_message(
        t_usec, 0, mavlink.MAV_FRAME_BODY_FRD, 0.02, -0.01, 1.0, 0.2, 0.05, 0.01, 0.02, 1.0,
        (1.0, 0.0, 0.0, 0.0), mavlink.LANDING_TARGET_TYPE_VISION_OTHER, 1)


def _imu_message(t_usec):
    return mavlink.MAVLink_hil_sensor_message(t_usec, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.2, 0.0, 0.43,
                                              1013.0, 0.0, 0.0, 20.0, 0x1FF)


def test_the_autopilot_fuses_a_landing_target_at_its_stamp_less_plnd_lag():
    """sitl profile: the stamp (the simulator's clock, the IMU's) less PLND_LAG; an unstamped
    frame: now, or the sample it is fused at less PLND_LAG."""
    sim_port, gcs_port = free_udp_ports(2)
    params = ParamTable()
    ap = Autopilot(params, sim_url=f"udpout:127.0.0.1:{sim_port}", gcs_urls=(f"udpin:127.0.0.1:{gcs_port}",),
                   log=None)
    seen = []
    fuse = ap.ekf.update_target

    def spy(*args, **kw):
        seen.append((ap.ekf.t_usec, args[6] if len(args) > 6 else kw.get("t_usec")))
        return fuse(*args, **kw)

    ap.ekf.update_target = spy
    try:
        t = 1_000_000
        for k in range(400):                               # aligned after 1 s
            ap._on_sim_message(_imu_message(t + 4000 * k), time.monotonic())
        t += 4000 * 400
        cases = [(t - 4000, 0.0, t - 4000), (t - 8000, 0.008, t - 16000), (0, 0.0, None), (0, 0.012, -12000)]
        for stamp, lag, _expected in cases:
            params.set("PLND_LAG", lag)
            ap._on_sim_message(_target_message(stamp), time.monotonic())
            ap._on_sim_message(_imu_message(t), time.monotonic())
            t += 4000
        assert len(seen) == len(cases)
        for (now, t_capture), (_stamp, _lag, expected) in zip(seen, cases):
            if expected is not None and expected < 0:
                expected = now + expected                  # unstamped: the sample it is fused at, less the lag
            assert t_capture == expected, (now, t_capture, expected)
        assert ap.ekf.counters["target_late"] == 0 and ap.ekf.counters["target_future"] == 0
    finally:
        ap.close()
