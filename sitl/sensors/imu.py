"""MEMS IMU model: accelerometer and gyroscope, paper eq. 8 per axis.

    measured = k * true + beta(T, t) + eta                                   # eq. 8

with k the scale factor, beta the bias and eta zero-mean white noise.  The paper only says
the bias is "strongly dependent on temperature"; we model it as

    beta(T, t) = beta_0 + c_T * (T - T_ref) + b_rw(t),   b_rw' = w,  w ~ white, density s_rw

(a constant offset, a linear temperature coefficient per axis, and a random walk).
The accelerometer measures specific force (body FRD): the caller passes the dynamics'
`specific_force` (at rest (0, 0, -g)).  Noise figures are densities, converted for the
configured output rate (see `ImuConfig`).  Defaults are datasheet-order values for a
BMI088-class IMU; docs/sensors-and-camera.md lists them and their sources.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .failure import FailureInjector, FailureMixin, NormalStream, check_finite, tuple_add, validate_ranges

STANDARD_GRAVITY = 9.80665


def _f(default, lo, hi, doc):
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """`[imu]` section of a vehicle file.

    White noise: `*_noise_density` is the continuous-time density; a sample at the
    configured output rate has std = density * sqrt(rate_hz) (the Kalibr / PX4-SITL
    convention: white noise averaged over one sample period).  Bias random walk:
    `*_bias_walk` is the density of the bias rate; over a step dt the bias moves by a
    normal draw of std = walk * sqrt(dt), so its variance grows as walk^2 * t.
    """

    rate_hz: float = _f(250.0, 10.0, 8000.0, "output rate [Hz]; sets the per-sample white-noise std")
    accel_noise_density: float = _f(1.72e-3, 0.0, 1.0,
                                    "accelerometer white noise [m/s^2/sqrt(Hz)] (BMI088: 175 ug/sqrt(Hz))")
    gyro_noise_density: float = _f(2.44e-4, 0.0, 0.1,
                                   "gyro white noise [rad/s/sqrt(Hz)] (BMI088: 0.014 deg/s/sqrt(Hz))")
    accel_bias_walk: float = _f(6.0e-3, 0.0, 1.0,
                                "accelerometer bias random walk [m/s^3/sqrt(Hz)] (PX4 SITL IMU default)")
    gyro_bias_walk: float = _f(3.88e-5, 0.0, 0.1,
                               "gyro bias random walk [rad/s^2/sqrt(Hz)] (PX4 SITL IMU default)")
    accel_bias_x: float = _f(0.03, -2.0, 2.0, "accelerometer constant bias x [m/s^2] (residual after calibration)")
    accel_bias_y: float = _f(-0.02, -2.0, 2.0, "accelerometer constant bias y [m/s^2]")
    accel_bias_z: float = _f(0.04, -2.0, 2.0, "accelerometer constant bias z [m/s^2]")
    gyro_bias_x: float = _f(0.003, -0.5, 0.5, "gyro constant bias x [rad/s] (residual after calibration)")
    gyro_bias_y: float = _f(-0.002, -0.5, 0.5, "gyro constant bias y [rad/s]")
    gyro_bias_z: float = _f(0.001, -0.5, 0.5, "gyro constant bias z [rad/s]")
    accel_tempco_x: float = _f(1.96e-3, -0.1, 0.1,
                               "accelerometer bias temperature coefficient x [m/s^2/K] (BMI088: 0.2 mg/K)")
    accel_tempco_y: float = _f(-1.5e-3, -0.1, 0.1, "accelerometer bias temperature coefficient y [m/s^2/K]")
    accel_tempco_z: float = _f(1.0e-3, -0.1, 0.1, "accelerometer bias temperature coefficient z [m/s^2/K]")
    gyro_tempco_x: float = _f(2.6e-4, -0.01, 0.01,
                              "gyro bias temperature coefficient x [rad/s/K] (BMI088: 0.015 deg/s/K)")
    gyro_tempco_y: float = _f(-2.0e-4, -0.01, 0.01, "gyro bias temperature coefficient y [rad/s/K]")
    gyro_tempco_z: float = _f(1.5e-4, -0.01, 0.01, "gyro bias temperature coefficient z [rad/s/K]")
    accel_scale_x: float = _f(1.0, 0.5, 1.5, "accelerometer scale factor x (k of eq. 8)")
    accel_scale_y: float = _f(1.0, 0.5, 1.5, "accelerometer scale factor y")
    accel_scale_z: float = _f(1.0, 0.5, 1.5, "accelerometer scale factor z")
    gyro_scale_x: float = _f(1.0, 0.5, 1.5, "gyro scale factor x (k of eq. 8)")
    gyro_scale_y: float = _f(1.0, 0.5, 1.5, "gyro scale factor y")
    gyro_scale_z: float = _f(1.0, 0.5, 1.5, "gyro scale factor z")
    accel_range: float = _f(235.0, 10.0, 1000.0, "accelerometer full scale [m/s^2] (BMI088 +-24 g)")
    gyro_range: float = _f(34.9, 1.0, 100.0, "gyro full scale [rad/s] (+-2000 deg/s)")
    temperature_ref_c: float = _f(25.0, -40.0, 85.0, "temperature at which the constant biases hold [degC]")
    temperature_initial_c: float = _f(25.0, -40.0, 85.0, "die temperature at power-up [degC]")
    temperature_final_c: float = _f(35.0, -40.0, 85.0, "die temperature after self-heating [degC]")
    temperature_tau_s: float = _f(300.0, 1.0, 1e5, "self-heating time constant [s]")

    def __post_init__(self):
        validate_ranges(self)

    @property
    def accel_std(self) -> float:
        """Per-sample accelerometer white-noise std at `rate_hz` [m/s^2]."""
        return self.accel_noise_density * math.sqrt(self.rate_hz)

    @property
    def gyro_std(self) -> float:
        """Per-sample gyro white-noise std at `rate_hz` [rad/s]."""
        return self.gyro_noise_density * math.sqrt(self.rate_hz)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU reading, body FRD: specific force [m/s^2], rates [rad/s], die temperature [degC]."""

    ax: float
    ay: float
    az: float
    gx: float
    gy: float
    gz: float
    temperature: float = 25.0


def _add_imu_bias(s: ImuSample, bias) -> ImuSample:
    ax, ay, az, gx, gy, gz = tuple_add((s.ax, s.ay, s.az, s.gx, s.gy, s.gz), bias)
    return ImuSample(ax, ay, az, gx, gy, gz, s.temperature)


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)


class Imu(FailureMixin):
    """Accelerometer + gyro.  `sample()` once per IMU period.

    Attributes settable at run time: `noise_scale` (multiplies white noise and bias walk;
    0 gives a noiseless, walk-free IMU), `temperature_c` (None: the self-heating drift of
    the config; a number: held there), `failure` / `fault_bias` (6 values: ax..gz).
    """

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator):
        self.cfg = cfg
        self._n = NormalStream(rng)
        self.noise_scale = 1.0
        self.temperature_c: float | None = None
        self._inject = FailureInjector(_add_imu_bias, (0.0,) * 6)
        self._walk = [0.0] * 6           # random-walk part of the bias, ax..gz
        self._t = 0.0                    # time since power-up [s]
        self._temp = cfg.temperature_initial_c
        c = cfg
        self._scale = (c.accel_scale_x, c.accel_scale_y, c.accel_scale_z,
                       c.gyro_scale_x, c.gyro_scale_y, c.gyro_scale_z)
        self._bias0 = (c.accel_bias_x, c.accel_bias_y, c.accel_bias_z,
                       c.gyro_bias_x, c.gyro_bias_y, c.gyro_bias_z)
        self._tempco = (c.accel_tempco_x, c.accel_tempco_y, c.accel_tempco_z,
                        c.gyro_tempco_x, c.gyro_tempco_y, c.gyro_tempco_z)
        self._std = (c.accel_std,) * 3 + (c.gyro_std,) * 3
        self._walk_density = (c.accel_bias_walk,) * 3 + (c.gyro_bias_walk,) * 3
        self._range = (c.accel_range,) * 3 + (c.gyro_range,) * 3
        # the compiled tick (sitl.tick) keeps this state in an array while it samples; True:
        # the array holds the latest (``_sync`` brings it back before any Python reads it)
        self.kernel_state = None
        self.in_kernel = False

    def _sync(self) -> None:
        """The compiled tick's state (``sitl.tick_kernel``'s I array) back into this object, with
        its last reading as the one a FREEZE repeats."""
        self.in_kernel = False
        v = self.kernel_state.tolist()
        self._t, self._temp = v[0], v[1]
        self._walk = v[2:8]
        # NaN: no reading yet (kernel_load found none and no compiled sample was taken)
        self._inject._last = None if v[8] != v[8] else ImuSample(v[8], v[9], v[10], v[11], v[12], v[13], v[1])

    def kernel_load(self):
        """The compiled tick's I array holding this object's state, which it owns from now on."""
        if not self.in_kernel:
            last = self._inject._last
            if last is None:
                last = ImuSample(*(math.nan,) * 6, self._temp)
            self.kernel_state[:] = (self._t, self._temp, *self._walk, last.ax, last.ay, last.az, last.gx, last.gy,
                                    last.gz)
            self.in_kernel = True
        return self.kernel_state

    @property
    def temperature(self) -> float:
        """Die temperature of the latest sample [degC]."""
        if self.in_kernel:
            self._sync()
        return self._temp

    def bias(self) -> tuple[float, ...]:
        """The true current bias ax..gz (for tests and ground-truth logs)."""
        if self.in_kernel:
            self._sync()
        dT = self._temp - self.cfg.temperature_ref_c
        return tuple(self._bias0[i] + self._tempco[i] * dT + self._walk[i] for i in range(6))

    def sample(self, dt: float, specific_force_b, rates_b, temperature_c: float | None = None) -> ImuSample | None:
        """Advance the bias state by dt [s] and return a reading of the true specific force
        [m/s^2] and body rates [rad/s] (body FRD), or None while the IMU is stopped."""
        if self.in_kernel:
            self._sync()
        fx, fy, fz = specific_force_b
        p, q, r = rates_b
        if not math.isfinite(dt + fx + fy + fz + p + q + r):   # the usual case costs one test
            check_finite("Imu.sample dt", dt)
            check_finite("Imu.sample specific_force_b", fx, fy, fz)
            check_finite("Imu.sample rates_b", p, q, r)
        if dt < 0.0:
            raise ValueError(f"Imu.sample dt must be >= 0, got {dt!r}")
        cfg = self.cfg
        self._t += dt
        if temperature_c is None:
            temperature_c = self.temperature_c
        if temperature_c is None:
            # First-order self-heating toward the final die temperature.
            self._temp = cfg.temperature_final_c + (cfg.temperature_initial_c - cfg.temperature_final_c) * math.exp(
                -self._t / cfg.temperature_tau_s)
        else:
            check_finite("Imu.sample temperature_c", temperature_c)
            self._temp = float(temperature_c)
        dT = self._temp - cfg.temperature_ref_c
        ns = self.noise_scale
        sqdt = math.sqrt(dt)
        walk = self._walk
        wd, k, b0, tc, sd, lim = self._walk_density, self._scale, self._bias0, self._tempco, self._std, self._range
        # per axis: a bias-walk draw, then a white-noise draw (12 draws in that order); written
        # out axis by axis (the same arithmetic as a loop, statement for statement, without its
        # indexing: this runs 250 times a simulated second on the lockstep's critical path)
        n0, n1, n2, n3, n4, n5, n6, n7, n8, n9, n10, n11 = self._n.take(12)
        w0 = walk[0] = walk[0] + wd[0] * sqdt * ns * n0
        w1 = walk[1] = walk[1] + wd[1] * sqdt * ns * n2
        w2 = walk[2] = walk[2] + wd[2] * sqdt * ns * n4
        w3 = walk[3] = walk[3] + wd[3] * sqdt * ns * n6
        w4 = walk[4] = walk[4] + wd[4] * sqdt * ns * n8
        w5 = walk[5] = walk[5] + wd[5] * sqdt * ns * n10
        fresh = ImuSample(  # eq. 8 per axis
            _clip(k[0] * fx + b0[0] + tc[0] * dT + w0 + sd[0] * ns * n1, lim[0]),
            _clip(k[1] * fy + b0[1] + tc[1] * dT + w1 + sd[1] * ns * n3, lim[1]),
            _clip(k[2] * fz + b0[2] + tc[2] * dT + w2 + sd[2] * ns * n5, lim[2]),
            _clip(k[3] * p + b0[3] + tc[3] * dT + w3 + sd[3] * ns * n7, lim[3]),
            _clip(k[4] * q + b0[4] + tc[4] * dT + w4 + sd[4] * ns * n9, lim[4]),
            _clip(k[5] * r + b0[5] + tc[5] * dT + w5 + sd[5] * ns * n11, lim[5]),
            self._temp)
        return self._inject.apply(fresh)
