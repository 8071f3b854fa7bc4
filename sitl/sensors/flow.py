"""Downward optical-flow sensor (PMW3901 class, Bitcraze Flow deck), aligned with the body.

Sign convention (MAVLink HIL_OPTICAL_FLOW / PX4 sensor_optical_flow): integrated_x is the
flow *about* the body x axis, integrated_y about the body y axis, each positive for a
right-handed rotation of the sensor about that axis.  A floor point on the optical axis
(body (0, 0, d)) moves, relative to the body, with  -v_b - w x (0, 0, d)
= (-v_x - q d, -v_y + p d, .): a forward speed v_x and a pitch rate q both move the image
the same way (toward body -x), a side speed v_y moves it opposite to a roll rate p.  Hence

    integrated_x = (p - v_y / d) * T        integrated_y = (q + v_x / d) * T
    integrated_xgyro = p T,  integrated_ygyro = q T,  integrated_zgyro = r T

with (v_x, v_y) the body-frame velocity over the (static) floor, d = height / (cos roll
cos pitch) the distance along the optical axis (the tilt effect), T the integration time.
A yaw rate gives no flow at the centre of the field.  The rates are taken at the sample
instant over the whole interval (rectangle rule): call `sample` once per flow period.

Quality is 0 (and the flow fields 0) when the floor is texture-less, when it is too dark,
when d is outside the working range or the tilt too large, or when the flow rate exceeds
what the sensor tracks; otherwise `quality_nominal`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .failure import (FailureInjector, FailureMixin, NormalStream, check_finite, check_quaternion, cos_tilt,
                      ned_to_body, validate_ranges)


def _f(default, lo, hi, doc):
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class FlowConfig:
    """`[flow]` section.  Noise figures are per-sample stds of the *rates* (rad/s) at the
    configured rate; the integrated angles therefore carry std = noise_std * T."""

    rate_hz: float = _f(100.0, 1.0, 1000.0, "output rate [Hz] (PMW3901 read at 100 Hz on the Flow deck)")
    noise_std: float = _f(0.05, 0.0, 5.0, "flow-rate white noise per sample and axis [rad/s]")
    gyro_noise_std: float = _f(0.005, 0.0, 1.0, "noise of the integrated-gyro rates [rad/s]")
    min_range: float = _f(0.08, 0.0, 10.0, "shortest working distance [m] (PMW3901: 80 mm)")
    max_range: float = _f(4.0, 0.1, 100.0, "longest working distance [m]")
    max_tilt_deg: float = _f(45.0, 0.0, 89.0, "largest tilt with a valid flow [deg]")
    max_rate: float = _f(7.4, 0.1, 100.0, "largest trackable flow rate [rad/s] (PMW3901: 7.4 rad/s)")
    quality_nominal: int = _f(200, 1, 255, "quality reported over a textured, lit floor in range (0..255)")

    def __post_init__(self):
        validate_ranges(self)
        if self.min_range >= self.max_range:
            raise ValueError(f"FlowConfig.min_range ({self.min_range}) must be below max_range ({self.max_range})")


@dataclass(frozen=True, slots=True)
class FlowSample:
    """The HIL_OPTICAL_FLOW fields the sensor fills (rad, us, 0..255, m; distance < 0: unknown)."""

    integrated_x: float
    integrated_y: float
    integrated_xgyro: float
    integrated_ygyro: float
    integrated_zgyro: float
    integration_time_us: int
    quality: int
    distance: float


def flow_rates(velocity_b_x: float, velocity_b_y: float, p: float, q: float, distance: float) -> tuple[float, float]:
    """Ideal flow rates (about body x, about body y) [rad/s] at the optical-axis distance."""
    return (p - velocity_b_y / distance, q + velocity_b_x / distance)


def _add_flow_bias(s: FlowSample, bias) -> FlowSample:
    bx, by = bias
    t = s.integration_time_us * 1e-6
    return FlowSample(s.integrated_x + bx * t, s.integrated_y + by * t, s.integrated_xgyro, s.integrated_ygyro,
                      s.integrated_zgyro, s.integration_time_us, s.quality, s.distance)


class OpticalFlow(FailureMixin):
    """`failure` / `fault_bias` ((bx, by) rad/s added to the flow rates), `noise_scale`."""

    def __init__(self, cfg: FlowConfig, rng: np.random.Generator):
        self.cfg = cfg
        self._n = NormalStream(rng)
        self.noise_scale = 1.0
        self._cos_max_tilt = math.cos(math.radians(cfg.max_tilt_deg))
        self._inject = FailureInjector(_add_flow_bias, (0.0, 0.0))

    def sample(self, dt: float, velocity_ned, rates_b, quaternion, height_agl: float, textured: bool = True,
               *, lit: bool = True, distance: float | None = None) -> FlowSample | None:
        """One integration interval of dt [s] ending now.  `distance` is the rangefinder
        reading copied into the message (None: unknown, sent as -1)."""
        vn, ve, vd = velocity_ned
        p, q, r = rates_b
        if not math.isfinite(dt + vn + ve + vd + p + q + r + height_agl) or dt <= 0.0:   # the usual case: one test
            check_finite("OpticalFlow.sample dt", dt)
            if dt <= 0.0:
                raise ValueError(f"OpticalFlow.sample dt must be > 0, got {dt!r}")
            check_finite("OpticalFlow.sample velocity_ned", vn, ve, vd)
            check_finite("OpticalFlow.sample rates_b", p, q, r)
            check_finite("OpticalFlow.sample height_agl", height_agl)
        quat = check_quaternion(quaternion)
        c = self.cfg
        s_flow = c.noise_std * self.noise_scale
        s_gyro = c.gyro_noise_std * self.noise_scale
        n_fx, n_fy, n_gx, n_gy, n_gz = self._n.take(5)
        ct = cos_tilt(quat)
        fx = fy = 0.0
        quality = 0
        if textured and lit and ct >= self._cos_max_tilt and ct > 1e-6:
            d = height_agl / ct
            if c.min_range <= d <= c.max_range:
                vx, vy, _ = ned_to_body(quat, vn, ve, vd)
                rx, ry = flow_rates(vx, vy, p, q, d)
                if math.hypot(rx, ry) <= c.max_rate:
                    fx = (rx + s_flow * n_fx) * dt
                    fy = (ry + s_flow * n_fy) * dt
                    quality = int(c.quality_nominal)
        if distance is not None:
            check_finite("OpticalFlow.sample distance", distance)
        fresh = FlowSample(fx, fy, (p + s_gyro * n_gx) * dt, (q + s_gyro * n_gy) * dt, (r + s_gyro * n_gz) * dt,
                           int(round(dt * 1e6)), quality, -1.0 if distance is None else float(distance))
        return self._inject.apply(fresh)
