"""Downward time-of-flight rangefinder (VL53L1x class) along body +z to a flat floor.

    distance = height_agl / (cos roll cos pitch) + eta,  std(eta) = sqrt(c^2 + (k d)^2)

No reading (None) when the true distance is outside [min_range, max_range], when the
tilt exceeds `max_tilt_deg`, or when the body z axis does not point at the floor.
Feeds DISTANCE_SENSOR and the `distance` field of HIL_OPTICAL_FLOW.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .failure import FailureInjector, FailureMixin, NormalStream, check_finite, check_quaternion, cos_tilt, validate_ranges


def _f(default, lo, hi, doc):
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class RangefinderConfig:
    """`[rangefinder]` section."""

    rate_hz: float = _f(50.0, 1.0, 1000.0, "output rate [Hz] (VL53L1x short mode: up to 50 Hz)")
    min_range: float = _f(0.04, 0.0, 10.0, "shortest reading [m] (VL53L1x: 4 cm)")
    max_range: float = _f(4.0, 0.1, 100.0, "longest reading [m] (VL53L1x long mode, dark indoor: 4 m)")
    max_tilt_deg: float = _f(45.0, 0.0, 89.0, "largest tilt of body z from the vertical with a reading [deg]")
    noise_const: float = _f(0.005, 0.0, 1.0, "constant part of the noise std [m]")
    noise_prop: float = _f(0.01, 0.0, 0.5, "noise std proportional to distance [-] (VL53L1x: +-1..3 %)")

    def __post_init__(self):
        validate_ranges(self)
        if self.min_range >= self.max_range:
            raise ValueError(f"RangefinderConfig.min_range ({self.min_range}) must be below max_range ({self.max_range})")


def slant_distance(height_agl: float, quaternion) -> float | None:
    """Distance along body +z to the floor (height / (cos roll cos pitch)); None if it misses."""
    c = cos_tilt(quaternion)
    if c <= 1e-6:
        return None
    return height_agl / c


class Rangefinder(FailureMixin):
    """`failure` / `fault_bias` (one float, metres), `noise_scale`."""

    def __init__(self, cfg: RangefinderConfig, rng: np.random.Generator):
        self.cfg = cfg
        self._n = NormalStream(rng)
        self.noise_scale = 1.0
        self._cos_max_tilt = math.cos(math.radians(cfg.max_tilt_deg))
        self._inject = FailureInjector(lambda d, b: d + float(b), 0.0)

    def sample(self, height_agl: float, quaternion) -> float | None:
        check_finite("Rangefinder.sample height_agl", height_agl)
        q = check_quaternion(quaternion)
        c = self.cfg
        noise = self._n.next()     # drawn every call, so the stream does not depend on validity
        ct = cos_tilt(q)
        fresh = None
        if ct >= self._cos_max_tilt and ct > 1e-6:
            d = height_agl / ct
            if c.min_range <= d <= c.max_range:
                std = math.sqrt(c.noise_const ** 2 + (c.noise_prop * d) ** 2) * self.noise_scale
                fresh = max(0.0, d + std * noise)
        return self._inject.apply(fresh)
