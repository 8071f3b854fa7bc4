"""Acceptance tests of the sensor models (IMU eq. 8, magnetometer, rangefinder, optical flow)."""
import dataclasses
import math

import numpy as np
import pytest

from sitl.config import ConfigError, load_section, load_toml
from sitl.sensors import (Failure, FlowConfig, Imu, ImuConfig, MagConfig, Magnetometer, OpticalFlow, Rangefinder,
                          RangefinderConfig)

from tests.helpers import dcm_from_euler, quat_from_euler

G = 9.80665
LEVEL = (1.0, 0.0, 0.0, 0.0)
REST_FORCE = (0.0, 0.0, -G)


def quiet_imu_cfg(**kw):
    """No biases, no temperature effect, no walk: only white noise (and what kw sets)."""
    base = dict(accel_bias_x=0.0, accel_bias_y=0.0, accel_bias_z=0.0, gyro_bias_x=0.0, gyro_bias_y=0.0,
                gyro_bias_z=0.0, accel_tempco_x=0.0, accel_tempco_y=0.0, accel_tempco_z=0.0, gyro_tempco_x=0.0,
                gyro_tempco_y=0.0, gyro_tempco_z=0.0, accel_bias_walk=0.0, gyro_bias_walk=0.0)
    base.update(kw)
    return ImuConfig(**base)


def run_imu(imu, n, force=REST_FORCE, rates=(0.0, 0.0, 0.0), dt=0.004, temperature=None):
    out = np.empty((n, 6))
    for i in range(n):
        s = imu.sample(dt, force, rates, temperature)
        out[i] = (s.ax, s.ay, s.az, s.gx, s.gy, s.gz)
    return out


# ----------------------------------------------------------------------------- IMU

def test_imu_at_rest_reads_minus_g_within_noise():
    cfg = quiet_imu_cfg()
    data = run_imu(Imu(cfg, np.random.default_rng(1)), 2000)
    mean = data.mean(axis=0)
    tol_a = 4 * cfg.accel_std / math.sqrt(len(data))
    tol_g = 4 * cfg.gyro_std / math.sqrt(len(data))
    assert abs(mean[0]) < tol_a and abs(mean[1]) < tol_a and abs(mean[2] + G) < tol_a
    assert np.all(np.abs(mean[3:]) < tol_g)
    assert np.all(np.abs(data[:, 2] + G) < 6 * cfg.accel_std)


def test_imu_default_at_rest_is_near_minus_g():
    data = run_imu(Imu(ImuConfig(), np.random.default_rng(2)), 250)
    assert np.allclose(data[:, :3].mean(axis=0), (0.0, 0.0, -G), atol=0.1)   # biases are centi-g
    assert np.allclose(data[:, 3:].mean(axis=0), 0.0, atol=0.01)


@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_imu_noise_std_matches_density_at_the_rate(rate):
    cfg = quiet_imu_cfg(rate_hz=rate)
    data = run_imu(Imu(cfg, np.random.default_rng(3)), 10_000, dt=1.0 / rate, temperature=25.0)
    std = data.std(axis=0)
    # per-sample std = density * sqrt(rate), computed here from the datasheet-style densities
    exp_a = cfg.accel_noise_density * math.sqrt(rate)
    exp_g = cfg.gyro_noise_density * math.sqrt(rate)
    assert np.all(np.abs(std[:3] / exp_a - 1.0) < 0.05)
    assert np.all(np.abs(std[3:] / exp_g - 1.0) < 0.05)


def test_imu_constant_bias_is_the_mean_and_tempco_shifts_it():
    cfg = quiet_imu_cfg(accel_bias_x=0.2, gyro_bias_z=-0.05, accel_tempco_y=0.01, gyro_tempco_x=0.001)
    n = 4000
    at_ref = run_imu(Imu(cfg, np.random.default_rng(4)), n, temperature=25.0).mean(axis=0)
    warm = run_imu(Imu(cfg, np.random.default_rng(5)), n, temperature=45.0).mean(axis=0)
    ta = 4 * cfg.accel_std / math.sqrt(n)
    tg = 4 * cfg.gyro_std / math.sqrt(n)
    assert abs(at_ref[0] - 0.2) < ta and abs(at_ref[5] + 0.05) < tg
    assert abs(at_ref[1]) < ta and abs(at_ref[3]) < tg
    # 20 K warmer: +0.2 m/s^2 on ay, +0.02 rad/s on gx, nothing else moves
    assert abs((warm[1] - at_ref[1]) - 0.2) < 2 * ta
    assert abs((warm[3] - at_ref[3]) - 0.02) < 2 * tg
    assert abs(warm[0] - at_ref[0]) < 2 * ta


def test_imu_temperature_drifts_by_self_heating():
    cfg = quiet_imu_cfg(temperature_initial_c=20.0, temperature_final_c=40.0, temperature_tau_s=10.0,
                        accel_tempco_z=0.01)
    imu = Imu(cfg, np.random.default_rng(6))
    imu.noise_scale = 0.0
    s = None
    for _ in range(2500):              # 10 s = one time constant
        s = imu.sample(0.004, REST_FORCE, (0, 0, 0))
    expected_t = 40.0 - 20.0 / math.e
    assert s.temperature == pytest.approx(expected_t, abs=1e-6)
    assert s.az == pytest.approx(-G + 0.01 * (expected_t - 25.0), abs=1e-9)
    imu.temperature_c = 30.0           # settable
    assert imu.sample(0.004, REST_FORCE, (0, 0, 0)).temperature == 30.0


def test_imu_bias_random_walk_variance_grows_linearly():
    walk_a, walk_g = 0.02, 0.001
    cfg = quiet_imu_cfg(accel_bias_walk=walk_a, gyro_bias_walk=walk_g)
    runs, dt = 300, 0.004
    b1, b2 = [], []
    for k in range(runs):
        imu = Imu(cfg, np.random.default_rng(100 + k))
        for i in range(500):
            imu.sample(dt, REST_FORCE, (0, 0, 0), 25.0)
            if i == 124:
                b1.append(imu.bias())
        b2.append(imu.bias())
    v1, v2 = np.var(b1, axis=0), np.var(b2, axis=0)
    t1, t2 = 125 * dt, 500 * dt
    # variance = walk^2 t (sampling error of a variance from 300 runs: about 8 %)
    assert np.all(np.abs(v2[:3] / (walk_a ** 2 * t2) - 1.0) < 0.3)
    assert np.all(np.abs(v2[3:] / (walk_g ** 2 * t2) - 1.0) < 0.3)
    assert np.all(np.abs((v2 / v1) / (t2 / t1) - 1.0) < 0.4)


def test_imu_scale_factor_applies():
    cfg = quiet_imu_cfg(accel_scale_z=1.02, gyro_scale_y=0.97)
    imu = Imu(cfg, np.random.default_rng(7))
    imu.noise_scale = 0.0
    s = imu.sample(0.004, (1.0, 2.0, -G), (0.1, 2.0, -0.3))
    assert (s.ax, s.ay, s.az) == pytest.approx((1.0, 2.0, -G * 1.02))
    assert (s.gx, s.gy, s.gz) == pytest.approx((0.1, 2.0 * 0.97, -0.3))


def test_imu_saturates_at_full_scale():
    imu = Imu(quiet_imu_cfg(gyro_range=10.0), np.random.default_rng(8))
    s = imu.sample(0.004, (0, 0, -500.0), (20.0, -20.0, 0.0))
    assert s.az == -235.0 and s.gx == 10.0 and s.gy == -10.0


def test_imu_seeded_reproducibility():
    a = run_imu(Imu(ImuConfig(), np.random.default_rng(42)), 300)
    b = run_imu(Imu(ImuConfig(), np.random.default_rng(42)), 300)
    c = run_imu(Imu(ImuConfig(), np.random.default_rng(43)), 300)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_imu_failure_modes_and_stream_independence():
    ref = run_imu(Imu(ImuConfig(), np.random.default_rng(9)), 40)
    imu = Imu(ImuConfig(), np.random.default_rng(9))
    got = [imu.sample(0.004, REST_FORCE, (0, 0, 0)) for _ in range(10)]
    imu.failure = Failure.STOP
    assert all(imu.sample(0.004, REST_FORCE, (0, 0, 0)) is None for _ in range(5))
    imu.failure = 2                                       # FREEZE, as a parameter value
    frozen = [imu.sample(0.004, REST_FORCE, (0, 0, 0)) for _ in range(5)]
    assert all(f == got[-1] for f in frozen)
    imu.failure = Failure.BIAS
    imu.fault_bias = (1.0, 0.0, 0.0, 0.0, 0.0, 0.5)
    s = imu.sample(0.004, REST_FORCE, (0, 0, 0))
    assert s.ax == pytest.approx(ref[20, 0] + 1.0) and s.gz == pytest.approx(ref[20, 5] + 0.5)
    imu.failure = Failure.NONE
    s = imu.sample(0.004, REST_FORCE, (0, 0, 0))
    # the noise stream advanced during the failure exactly as without it
    assert (s.ax, s.gz) == (ref[21, 0], ref[21, 5])
    with pytest.raises(ValueError):
        imu.failure = 7


def test_imu_bad_input_is_a_clear_error():
    imu = Imu(ImuConfig(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="specific_force"):
        imu.sample(0.004, (float("nan"), 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="dt"):
        imu.sample(-1.0, REST_FORCE, (0, 0, 0))
    with pytest.raises(ValueError, match="accel_noise_density"):
        ImuConfig(accel_noise_density=-1.0)


def test_sensor_sections_load_from_toml_with_clear_errors(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text("[imu]\nrate_hz = 500.0\ngyro_noise_density = 1e-4\n[flow]\nnoise_std = 'x'\n"
                 "[rangefinder]\nmin_range = 5.0\nmax_range = 4.0\n")
    table = load_toml(p)
    imu = load_section(table, p, "imu", ImuConfig)
    assert imu.rate_hz == 500.0 and imu.gyro_std == pytest.approx(1e-4 * math.sqrt(500.0))
    with pytest.raises(ConfigError, match=r"v\.toml.*flow\.noise_std"):
        load_section(table, p, "flow", FlowConfig)
    with pytest.raises(ConfigError, match=r"v\.toml.*min_range.*max_range"):
        load_section(table, p, "rangefinder", RangefinderConfig)


def test_every_noise_field_has_range_and_doc():
    for cls in (ImuConfig, MagConfig, RangefinderConfig, FlowConfig):
        for f in dataclasses.fields(cls):
            assert "range" in f.metadata and f.metadata["doc"], (cls.__name__, f.name)


# ----------------------------------------------------------------------------- magnetometer

def quiet_mag():
    m = Magnetometer(MagConfig(hard_iron_x=0.0, hard_iron_y=0.0, hard_iron_z=0.0), np.random.default_rng(10))
    m.noise_scale = 0.0
    return m


@pytest.mark.parametrize("euler", [(0, 0, 0), (0, 0, math.pi / 2), (0.3, -0.2, 1.1), (-0.5, 0.4, -2.5)])
def test_mag_reads_the_rotated_field(euler):
    field = (0.21, 0.0, 0.43)
    got = quiet_mag().sample(quat_from_euler(*euler), field)
    expected = dcm_from_euler(*euler).T @ np.array(field)
    assert np.allclose(got, expected, atol=1e-12)


def test_mag_yaw_east_reads_north_on_minus_y():
    got = quiet_mag().sample(quat_from_euler(0, 0, math.pi / 2), (0.21, 0.0, 0.43))
    assert got == pytest.approx((0.0, -0.21, 0.43), abs=1e-12)


def test_mag_disturbance_hard_iron_and_noise():
    m = quiet_mag()
    m.disturbance_ned = (0.0, 0.1, 0.0)
    assert m.sample(quat_from_euler(0, 0, math.pi / 2)) == pytest.approx((0.1, -0.21, 0.43), abs=1e-12)
    m.disturbance_body = (0.0, 0.0, -0.05)
    assert m.sample(quat_from_euler(0, 0, math.pi / 2))[2] == pytest.approx(0.38)
    noisy = Magnetometer(MagConfig(), np.random.default_rng(11))
    data = np.array([noisy.sample(LEVEL) for _ in range(4000)])
    assert np.allclose(data.mean(axis=0), (0.21 + 0.01, -0.008, 0.43 + 0.005), atol=4 * 0.003 / math.sqrt(4000) * 2)
    assert np.allclose(data.std(axis=0), 0.003, rtol=0.05)
    noisy.failure = Failure.BIAS
    noisy.fault_bias = (0.0, 0.0, 1.0)
    assert noisy.sample(LEVEL)[2] > 1.3


# ----------------------------------------------------------------------------- rangefinder

def quiet_range(**kw):
    r = Rangefinder(RangefinderConfig(**kw), np.random.default_rng(12))
    r.noise_scale = 0.0
    return r


def test_rangefinder_tilt_gives_slant_distance():
    r = quiet_range()
    assert r.sample(1.0, LEVEL) == pytest.approx(1.0)
    for roll, pitch in [(math.radians(30), 0.0), (0.0, math.radians(-25)), (math.radians(20), math.radians(20))]:
        assert r.sample(1.2, quat_from_euler(roll, pitch, 0.7)) == pytest.approx(1.2 / (math.cos(roll) * math.cos(pitch)))


def test_rangefinder_limits():
    r = quiet_range(max_tilt_deg=30.0)
    assert r.sample(1.0, quat_from_euler(math.radians(31), 0, 0)) is None
    assert r.sample(1.0, quat_from_euler(math.radians(29), 0, 0)) is not None
    assert r.sample(0.03, LEVEL) is None
    assert r.sample(0.05, LEVEL) == pytest.approx(0.05)
    assert r.sample(4.1, LEVEL) is None
    assert r.sample(3.9, quat_from_euler(0.3, 0, 0)) is None          # 3.9 / cos(0.3) = 4.08 m > max
    assert r.sample(1.0, quat_from_euler(math.pi, 0, 0)) is None        # upside down


def test_rangefinder_noise_is_proportional_plus_constant():
    r = Rangefinder(RangefinderConfig(noise_const=0.01, noise_prop=0.02), np.random.default_rng(13))
    d = np.array([r.sample(3.0, LEVEL) for _ in range(5000)])
    assert d.mean() == pytest.approx(3.0, abs=0.005)
    assert d.std() == pytest.approx(math.hypot(0.01, 0.06), rel=0.05)
    r.failure = Failure.BIAS
    r.fault_bias = 0.5
    assert r.sample(1.0, LEVEL) > 1.3


# ----------------------------------------------------------------------------- optical flow

def quiet_flow(**kw):
    f = OpticalFlow(FlowConfig(**kw), np.random.default_rng(14))
    f.noise_scale = 0.0
    return f


def test_flow_at_known_velocity_and_height():
    f = quiet_flow()
    T = 0.01
    s = f.sample(T, (0.5, 0.0, 0.0), (0, 0, 0), LEVEL, 1.0, True, distance=1.0)
    assert s.integrated_y == pytest.approx(0.5 / 1.0 * T) and s.integrated_x == pytest.approx(0.0)
    assert s.integration_time_us == 10_000 and s.quality > 0 and s.distance == 1.0
    # nose east, flying east at 0.4 m/s from 0.8 m: body +x motion, flow about +y
    s = f.sample(T, (0.0, 0.4, 0.0), (0, 0, 0), quat_from_euler(0, 0, math.pi / 2), 0.8)
    assert s.integrated_y == pytest.approx(0.4 / 0.8 * T) and s.integrated_x == pytest.approx(0.0, abs=1e-15)
    assert s.distance == -1.0                                            # unknown
    # sideways (body +y) motion gives negative flow about x
    s = f.sample(T, (0.0, 0.3, 0.0), (0, 0, 0), LEVEL, 1.5)
    assert s.integrated_x == pytest.approx(-0.3 / 1.5 * T)


def test_flow_rotation_gives_the_gyro_like_term():
    f = quiet_flow()
    T = 0.01
    s = f.sample(T, (0, 0, 0), (0.4, -0.2, 0.7), LEVEL, 1.0)
    assert s.integrated_x == pytest.approx(0.4 * T) and s.integrated_y == pytest.approx(-0.2 * T)
    assert (s.integrated_xgyro, s.integrated_ygyro, s.integrated_zgyro) == pytest.approx((0.4 * T, -0.2 * T, 0.7 * T))


def test_flow_sign_convention_from_geometry():
    """Move and rotate a camera a little and watch a floor point that was on the optical axis:
    a right-handed rotation of the sensor about x makes the point appear at +y (flow_x > 0),
    about y makes it appear at -x (flow_y > 0)."""
    f = quiet_flow()
    dt, h = 1e-4, 1.0
    for vel, rates in [((0.5, 0.0, 0.0), (0, 0, 0)), ((0.0, -0.7, 0.0), (0, 0, 0)), ((0, 0, 0), (0.3, 0, 0)),
                       ((0, 0, 0), (0, -0.4, 0)), ((0.2, 0.3, 0.0), (0.1, 0.2, 0.0))]:
        # at t = 0: level, yaw 0, point at (0, 0, 0) in NED, vehicle at (0, 0, -h)
        pos1 = np.array([0.0, 0.0, -h]) + np.array(vel) * dt
        R1 = dcm_from_euler(rates[0] * dt, rates[1] * dt, 0.0)      # small rotation, body rates ~ Euler rates
        d_body = R1.T @ (np.zeros(3) - pos1)
        flow_x_geom = d_body[1] / d_body[2] / dt
        flow_y_geom = -d_body[0] / d_body[2] / dt
        s = f.sample(1.0, vel, rates, LEVEL, h)
        assert s.integrated_x == pytest.approx(flow_x_geom, rel=1e-3, abs=1e-6)
        assert s.integrated_y == pytest.approx(flow_y_geom, rel=1e-3, abs=1e-6)


def test_flow_tilt_uses_the_optical_axis_distance():
    f = quiet_flow()
    roll = math.radians(20)
    s = f.sample(0.01, (0.5, 0.0, 0.0), (0, 0, 0), quat_from_euler(roll, 0, 0), 1.0)
    assert s.integrated_y == pytest.approx(0.5 / (1.0 / math.cos(roll)) * 0.01)


def test_flow_noise_matches_config():
    f = OpticalFlow(FlowConfig(noise_std=0.1), np.random.default_rng(15))
    data = np.array([(s.integrated_x, s.integrated_y) for s in
                     (f.sample(0.01, (0.5, 0, 0), (0, 0, 0), LEVEL, 1.0) for _ in range(5000))]) / 0.01
    assert data.mean(axis=0) == pytest.approx((0.0, 0.5), abs=0.01)
    assert data.std(axis=0) == pytest.approx((0.1, 0.1), rel=0.05)


def test_flow_quality_zero_without_texture_light_or_range():
    f = quiet_flow()
    args = (0.01, (0.5, 0.0, 0.0), (0.2, 0, 0))
    assert f.sample(*args, LEVEL, 1.0, True).quality == 200
    for s in (f.sample(*args, LEVEL, 1.0, False), f.sample(*args, LEVEL, 1.0, True, lit=False),
              f.sample(*args, LEVEL, 0.05, True), f.sample(*args, LEVEL, 5.0, True),
              f.sample(*args, quat_from_euler(math.radians(50), 0, 0), 1.0, True),
              f.sample(0.01, (5.0, 0, 0), (0.2, 0, 0), LEVEL, 0.3, True)):     # 16 rad/s: beyond tracking
        assert s.quality == 0 and s.integrated_x == 0.0 and s.integrated_y == 0.0
        assert s.integrated_xgyro == pytest.approx(0.2 * 0.01)   # the gyro still integrates


def test_flow_failure_modes():
    f = quiet_flow()
    f.failure = Failure.STOP
    assert f.sample(0.01, (0, 0, 0), (0, 0, 0), LEVEL, 1.0) is None
    f.failure = Failure.BIAS
    f.fault_bias = (0.5, -0.5)
    s = f.sample(0.01, (0, 0, 0), (0, 0, 0), LEVEL, 1.0)
    assert (s.integrated_x, s.integrated_y) == pytest.approx((0.005, -0.005))
    f.failure = Failure.FREEZE
    assert f.sample(0.01, (1, 0, 0), (0, 0, 0), LEVEL, 1.0) == s
