"""EKF acceptance tests on synthetic data.

The truth is a kinematic trajectory written here (constant tilt, yaw turning at a constant
rate, a horizontal circle or line at 1 m height), from which the test computes the exact
IMU specific force and body rates, the magnetometer field, the rangefinder distance, the
optical-flow integrals and the LANDING_TARGET angles with its own pinhole math; noise and
biases are added with a seeded generator.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autopilot.estimation import Ekf, EkfParams
from autopilot.estimation import ekf_model as m

G = 9.80665
MAG_NED = (0.21, 0.0, 0.42)  # gauss, declination 0


def _rot(roll, pitch, yaw):
    return m.quat_to_dcm(m.quat_from_euler(roll, pitch, yaw))


def _mat_t_vec(r, v):
    return m.rotate_t(r, *v)


@dataclasses.dataclass
class Truth:
    roll: float
    pitch: float
    yaw: float
    yaw_rate: float
    pos: tuple
    vel: tuple
    acc: tuple
    tpos: tuple
    tvel: tuple


def circle_scenario(t, *, roll=math.radians(4.0), pitch=math.radians(-3.0), yaw0=0.3, yaw_rate=0.2,
                    radius=0.9, speed=1.0, offset=(0.15, -0.1), height=1.0, target_line=False):
    """Target on a circle (or a north-east line) at `speed`; vehicle follows it at an offset."""
    if target_line:
        vt = (speed * math.cos(0.5), speed * math.sin(0.5))
        tp = (vt[0] * t - 2.0, vt[1] * t - 1.0)
        at = (0.0, 0.0)
    else:
        w = speed / radius
        tp = (radius * math.cos(w * t), radius * math.sin(w * t))
        vt = (-radius * w * math.sin(w * t), radius * w * math.cos(w * t))
        at = (-w * w * tp[0], -w * w * tp[1])
    pos = (tp[0] - offset[0], tp[1] - offset[1], -height)
    vel = (vt[0], vt[1], 0.0)
    acc = (at[0], at[1], 0.0)
    return Truth(roll, pitch, yaw0 + yaw_rate * t, yaw_rate, pos, vel, acc, (tp[0], tp[1], 0.0),
                 (vt[0], vt[1]))


def body_rates(tr: Truth):
    # Z-Y-X with constant roll/pitch and yaw rate psi_dot: w_b = psi_dot (-s th, s ph c th, c ph c th)
    sp, cp = math.sin(tr.roll), math.cos(tr.roll)
    st, ct = math.sin(tr.pitch), math.cos(tr.pitch)
    return (-st * tr.yaw_rate, sp * ct * tr.yaw_rate, cp * ct * tr.yaw_rate)


class Sim:
    """Feeds an Ekf from a truth function with noisy sensors at their MAVLink rates."""

    def __init__(self, ekf: Ekf, scenario, *, seed=1, gyro_bias=(0.02, -0.015, 0.01), accel_bias_z=0.25,
                 accel_bias_xy=(0.02, -0.02), camera=True, align_roll_error=math.radians(10.0),
                 align_yaw_error=math.radians(30.0), range_during_align=False):
        self.ekf = ekf
        self.scn = scenario
        self.rng = np.random.default_rng(seed)
        self.bg = gyro_bias
        self.ba = (accel_bias_xy[0], accel_bias_xy[1], accel_bias_z)
        self.camera = camera
        self.align_roll_error = align_roll_error
        self.align_yaw_error = align_yaw_error
        self.range_during_align = range_during_align
        self.t_us = 1_000_000
        self.k = 0
        self.range_spike_at: int | None = None

    def step(self):
        """One 250 Hz IMU sample plus whatever sensors are due at it."""
        ekf, rng = self.ekf, self.rng
        self.t_us += 4000
        self.k += 1
        t = (self.t_us - 1_000_000) * 1e-6
        tr = self.scn(t)
        aligning = not ekf.aligned
        r = _rot(tr.roll, tr.pitch, tr.yaw)
        w = body_rates(tr)
        f = _mat_t_vec(r, (tr.acc[0], tr.acc[1], tr.acc[2] - G))
        if aligning:  # a disturbed alignment: the filter starts with a wrong attitude
            r_bad = _rot(tr.roll + self.align_roll_error, tr.pitch, tr.yaw + self.align_yaw_error)
            f = _mat_t_vec(r_bad, (0.0, 0.0, -G))
        gyro = tuple(w[i] + self.bg[i] + rng.normal(0, 0.003) for i in range(3))
        accel = tuple(f[i] + self.ba[i] + rng.normal(0, 0.05) for i in range(3))
        ekf.predict(self.t_us, gyro, accel)
        if self.k % 5 == 0:  # 50 Hz mag, range, flow
            rm = r_bad if aligning else r
            mb = _mat_t_vec(rm, MAG_NED)
            ekf.update_mag(tuple(mb[i] + rng.normal(0, 0.003) for i in range(3)))
            h = -tr.pos[2]
            d = h / r[2][2]
            if not aligning or self.range_during_align:
                dist = d + rng.normal(0, 0.01)
                if self.range_spike_at is not None and self.k == self.range_spike_at:
                    dist += 2.0
                ekf.update_range(dist)
            T = 0.02
            vb = _mat_t_vec(r, tr.vel)
            ix = (w[0] - vb[1] / d) * T + rng.normal(0, 0.02) * T
            iy = (w[1] + vb[0] / d) * T + rng.normal(0, 0.02) * T
            ekf.update_flow(ix, iy, w[0] * T, w[1] * T, T, 255, d)
        if self.camera and self.k % 8 == 0 and not aligning:  # ~30 Hz camera
            rel = (tr.tpos[0] - tr.pos[0], tr.tpos[1] - tr.pos[1], tr.tpos[2] - tr.pos[2])
            tb = _mat_t_vec(r, rel)
            ax = math.atan(tb[1] / tb[2]) + rng.normal(0, 0.003)
            ay = math.atan(-tb[0] / tb[2]) + rng.normal(0, 0.003)
            dist = math.sqrt(tb[0] ** 2 + tb[1] ** 2 + tb[2] ** 2) * (1.0 + rng.normal(0, 0.02))
            course = math.atan2(tr.tvel[1], tr.tvel[0])
            hd = m.wrap_pi(course - tr.yaw + rng.normal(0, 0.05))
            ekf.update_target(ax, ay, dist, (math.cos(hd / 2), 0.0, 0.0, math.sin(hd / 2)))
        return tr

    def run(self, seconds):
        tr = None
        for _ in range(int(round(seconds * 250))):
            tr = self.step()
        return tr


def _errors(ekf, tr):
    o = ekf.output()
    return {
        "roll": abs(m.wrap_pi(o.roll - tr.roll)),
        "pitch": abs(m.wrap_pi(o.pitch - tr.pitch)),
        "yaw": abs(m.wrap_pi(o.yaw - tr.yaw)),
        "height": abs(o.height - (-tr.pos[2])),
        "vel": math.dist(o.vel_ned, tr.vel),
        "target": math.dist(o.target_rel_ne, (tr.tpos[0] - tr.pos[0], tr.tpos[1] - tr.pos[1])),
        "tvel": math.dist(o.target_vel_ne, tr.tvel),
    }


@pytest.fixture(scope="module")
def converged_circle():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario)
    while not ekf.aligned:
        sim.step()
    start = ekf.output()
    tr = sim.run(12.0)
    return ekf, sim, start, tr


def test_starts_from_wrong_attitude(converged_circle):
    _, _, start, _ = converged_circle
    tr0 = circle_scenario((start.t_usec - 1_000_000) * 1e-6)
    assert start.aligned
    assert abs(start.roll - tr0.roll) > math.radians(7.0)
    assert abs(m.wrap_pi(start.yaw - tr0.yaw)) > math.radians(25.0)
    assert abs(start.height - 1.0) > 0.5


def test_converges_on_circle(converged_circle):
    ekf, _, _, tr = converged_circle
    e = _errors(ekf, tr)
    assert e["roll"] < math.radians(1.0), e
    assert e["pitch"] < math.radians(1.0), e
    assert e["yaw"] < math.radians(3.0), e
    assert e["height"] < 0.03, e
    assert e["vel"] < 0.1, e
    assert e["target"] < 0.05, e
    assert e["tvel"] < 0.25, e  # turning target: the random-acceleration model lags a little
    o = ekf.output()
    assert o.healthy and o.converged and o.target_valid
    assert ekf.counters["target_accepted"] > 300
    assert ekf.counters["flow_accepted"] > 500


def test_bias_estimates_approach_truth(converged_circle):
    ekf, sim, _, _ = converged_circle
    o = ekf.output()
    for i in range(2):
        assert abs(o.gyro_bias[i] - sim.bg[i]) < 0.002, (i, o.gyro_bias, sim.bg)
    assert abs(o.gyro_bias[2] - sim.bg[2]) < 0.004, o.gyro_bias  # through the mag only: slower
    assert abs(o.accel_bias[2] - sim.ba[2]) < 0.08, o.accel_bias


def test_target_velocity_from_camera_on_a_line():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, lambda t: circle_scenario(t, target_line=True, yaw_rate=0.1), seed=3)
    sim.run(8.0)
    sq = []
    for _ in range(250 * 2):
        tr = sim.step()
        sq.append(_errors(ekf, tr)["tvel"] ** 2)
    assert math.hypot(*tr.tvel) == pytest.approx(1.0)
    assert math.sqrt(sum(sq) / len(sq)) < 0.1  # RMS over 2 s
    assert max(sq) < 0.25 ** 2
    assert ekf.counters["target_heading_accepted"] > 0


def test_range_spike_is_gated_and_counted():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, seed=5)
    sim.run(4.0)
    sim.range_spike_at = sim.k + 5
    before = dict(ekf.counters)
    h_before = ekf.output().height
    tr = sim.run(0.1)
    assert ekf.counters["range_rejected"] == before["range_rejected"] + 1
    assert ekf.output().test_ratios.hagl_ratio <= 1.0  # the next samples are consistent again
    assert abs(ekf.output().height - h_before) < 0.05
    assert abs(ekf.output().height - (-tr.pos[2])) < 0.05


def test_nan_inputs_refused():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, camera=False)
    sim.run(2.0)
    x_before = ekf._kf.x.copy()
    n = ekf.counters["nan_refused"]
    nan = float("nan")
    t = sim.t_us + 4000
    ekf.predict(t, (nan, 0.0, 0.0), (0.0, 0.0, -G))
    ekf.predict(t, (0.0, 0.0, 0.0), (0.0, math.inf, -G))
    assert not ekf.update_range(nan)
    assert not ekf.update_mag((nan, 0.1, 0.4))
    assert not ekf.update_flow(0.0, nan, 0.0, 0.0, 0.02, 255, 1.0)
    assert not ekf.update_target(nan, 0.0, 1.0, None)
    assert not ekf.update_target(0.0, 0.0, 1.0, (nan, 0.0, 0.0, 1.0))
    assert not ekf.update_target(0.0, 0.0, nan, None)                       # each optional value checked
    assert not ekf.update_target(0.0, 0.0, None, None, 0.1, math.inf)
    assert ekf.counters["nan_refused"] == n + 9
    assert np.array_equal(ekf._kf.x, x_before)
    assert np.isfinite(ekf.P).all()
    assert ekf.output().healthy


def test_bad_dt_restarts_the_step_instead_of_integrating():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, camera=False)
    sim.run(2.0)
    before = ekf.output()
    n = ekf.counters["dt_rejected"]
    ekf.predict(sim.t_us, (0.0, 0.0, 0.0), (0.0, 0.0, -G))          # repeated time
    ekf.predict(sim.t_us - 4000, (0.0, 0.0, 0.0), (0.0, 0.0, -G))   # going back
    ekf.predict(sim.t_us + 500_000, (0.0, 0.0, 0.0), (0.0, 0.0, -G))  # 0.5 s gap
    assert ekf.counters["dt_rejected"] == n + 3
    after = ekf.output()
    assert after.vel_ned == before.vel_ned and after.pos_ned == before.pos_ned
    sim.t_us += 500_000
    sim.run(1.0)  # the filter carries on from the new time base
    assert ekf.output().healthy


def test_reset_reinitialises_and_realigns():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario, camera=True)
    sim.run(3.0)
    assert ekf.output().target_valid
    ekf.reset()
    o = ekf.output()
    assert not o.aligned and not o.healthy and not o.converged and not o.target_valid
    assert o.pos_ned == (0.0, 0.0, 0.0) and ekf.counters["predict"] == 0
    assert ekf.counters["resets"] == 1
    sim.t_us = 1_000_000  # a restarted SITL starts its clock again
    sim.k = 0
    tr = sim.run(8.0)
    e = _errors(ekf, tr)
    assert e["roll"] < math.radians(1.0) and e["height"] < 0.03, e


def test_converged_at_rest_after_a_couple_of_seconds_and_not_before():
    """Pre-arm: on the ground, no flow and no range; alignment from accel + mag."""
    rest = lambda t: Truth(0.01, -0.02, 1.0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                           (0.0, 0.0, 0.0), (0.0, 0.0))
    ekf = Ekf(EkfParams())
    rng = np.random.default_rng(7)
    bg = (0.004, -0.003, 0.002)
    t = 0
    flags = []
    for k in range(250 * 4):
        t += 4000
        tr = rest(t * 1e-6)
        r = _rot(tr.roll, tr.pitch, tr.yaw)
        f = _mat_t_vec(r, (0.0, 0.0, -G))
        ekf.predict(t, tuple(bg[i] + rng.normal(0, 0.003) for i in range(3)),
                    tuple(f[i] + rng.normal(0, 0.05) for i in range(3)))
        if k % 5 == 0:
            mb = _mat_t_vec(r, MAG_NED)
            ekf.update_mag(tuple(v + rng.normal(0, 0.003) for v in mb))
        flags.append(ekf.output().converged)
    o = ekf.output()
    assert not flags[10]  # not before the alignment has settled
    assert o.converged, (o.std_attitude, o.std_yaw)
    first = flags.index(True) / 250
    assert first < 3.5  # the gyro-bias std is the slowest criterion
    assert abs(o.roll - 0.01) < math.radians(0.5) and abs(o.pitch + 0.02) < math.radians(0.5)
    assert abs(m.wrap_pi(o.yaw - 1.0)) < math.radians(2.0)
    assert ekf.counters["fake_vel_accepted"] > 0


def _rest_on_the_ground(ekf, seconds, hz=50):
    """At rest, level, no flow, no range (below its minimum on the ground), no target."""
    rng = np.random.default_rng(3)
    r = _rot(0.01, -0.02, 1.0)
    f = _mat_t_vec(r, (0.0, 0.0, -G))
    mb = _mat_t_vec(r, MAG_NED)
    step = int(1e6 / hz)
    for k in range(int(seconds * hz)):
        ekf.predict((k + 1) * step, tuple(rng.normal(0, 0.003) for _ in range(3)),
                    tuple(f[i] + rng.normal(0, 0.05) for i in range(3)))
        if k % 2 == 0:
            ekf.update_mag(tuple(v + rng.normal(0, 0.003) for v in mb))
    return ekf.output()


def test_waiting_on_the_ground_stays_healthy_height_held_and_target_bounded():
    """A clean-clone run waited ~8 minutes of simulated time on the ground (the suite's
    earlier tests) and pre-arm then failed: the height's variance, with the rangefinder below its
    minimum range, grew past the health limit (1 m std after ~470 s). Landed, the height is held
    at the ground; the never-seen target's block stays bounded either way (it had reached 1e4 m)."""
    landed = Ekf(EkfParams())
    landed.landed = True
    o = _rest_on_the_ground(landed, 120.0)
    assert o.healthy and o.converged
    assert o.std_height < 0.05 and abs(o.height) < 0.05
    assert landed.counters["ground_height_accepted"] > 0
    assert o.std_target < 10 * EkfParams().init_target_pos_std
    flying = Ekf(EkfParams())                   # the same samples, not told it is on the ground
    f = _rest_on_the_ground(flying, 120.0)
    assert f.std_height > 0.5                   # the growth the ground constraint stops
    assert flying.counters["ground_height_accepted"] == 0
    assert f.std_target < 10 * EkfParams().init_target_pos_std


def test_health_flag_follows_covariance():
    ekf = Ekf(EkfParams())
    assert not ekf.output().healthy  # not aligned yet
    sim = Sim(ekf, circle_scenario, camera=False)
    sim.run(2.0)
    assert ekf.output().healthy
    ekf.P[8, 8] = 4.0  # a height std of 2 m: not healthy
    assert not ekf.output().healthy
    ekf.P[8, 8] = 1e-4
    ekf.P[3, 4] += 1.0  # an asymmetric covariance is not healthy
    assert not ekf.output().healthy


def test_target_relative_heading_exposed_and_validity_times_out():
    ekf = Ekf(EkfParams())
    sim = Sim(ekf, circle_scenario)
    tr = sim.run(3.0)
    o = ekf.output()
    course = math.atan2(tr.tvel[1], tr.tvel[0])
    assert abs(m.wrap_pi(o.target_rel_heading - (course - tr.yaw))) < 0.2
    assert o.target_valid and o.target_age_s < 0.05
    sim.camera = False
    sim.run(1.0)
    o = ekf.output()
    assert not o.target_valid and o.target_age_s > 0.9


def test_params_are_validated_with_field_names():
    with pytest.raises(ValueError, match="range_noise"):
        EkfParams(range_noise=-1.0)
    with pytest.raises(ValueError, match="flow_gate"):
        EkfParams(flow_gate=float("nan"))
    for f in dataclasses.fields(EkfParams):
        lo, hi = f.metadata["range"]
        assert lo <= f.default <= hi and f.metadata["doc"]
