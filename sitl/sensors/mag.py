"""Magnetometer: the world field rotated into the body, plus hard-iron bias, a settable
disturbance, and white noise.  Gauss, body FRD (HIL_SENSOR xmag / ymag / zmag).

    m_b = R(q)^T (B_ned + d_ned) + b_hard + d_body + eta
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .failure import (FailureInjector, FailureMixin, NormalStream, check_finite, check_quaternion, ned_to_body,
                      tuple_add, validate_ranges)

DEFAULT_FIELD_NED = (0.21, 0.0, 0.43)   # gauss: mid-latitude Europe, about 48 uT total, 64 deg dip


def _f(default, lo, hi, doc):
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class MagConfig:
    """`[mag]` section.  Noise is a per-sample std (gauss) at whatever rate the SITL samples."""

    rate_hz: float = _f(100.0, 1.0, 1000.0, "output rate [Hz] (IST8310 / QMC5883L class: up to 200 Hz)")
    noise_std: float = _f(0.003, 0.0, 0.5, "white noise per sample and axis [gauss] (QMC5883L: 2 mG RMS)")
    hard_iron_x: float = _f(0.01, -2.0, 2.0, "hard-iron offset x [gauss] (residual after calibration)")
    hard_iron_y: float = _f(-0.008, -2.0, 2.0, "hard-iron offset y [gauss]")
    hard_iron_z: float = _f(0.005, -2.0, 2.0, "hard-iron offset z [gauss]")
    field_range: float = _f(8.0, 0.5, 50.0, "full scale [gauss] (QMC5883L +-8 G)")

    def __post_init__(self):
        validate_ranges(self)


class Magnetometer(FailureMixin):
    """Attributes settable at run time: `noise_scale`, `disturbance_ned` (an external field
    anomaly, e.g. steel in the floor, added to the world field before rotation),
    `disturbance_body` (a body-fixed one, e.g. motor currents), `failure` / `fault_bias`
    (3 values, gauss)."""

    def __init__(self, cfg: MagConfig, rng: np.random.Generator):
        self.cfg = cfg
        self._n = NormalStream(rng)
        self.noise_scale = 1.0
        self.disturbance_ned = (0.0, 0.0, 0.0)
        self.disturbance_body = (0.0, 0.0, 0.0)
        self._inject = FailureInjector(tuple_add, (0.0, 0.0, 0.0))
        # the compiled tick (sitl.tick) writes its readings into an array of 3; True: the
        # array holds the latest, which a FREEZE after it repeats (``_sync``)
        self.kernel_state = None
        self.in_kernel = False

    def _sync(self) -> None:
        self.in_kernel = False
        v = self.kernel_state.tolist()
        self._inject._last = None if v[0] != v[0] else (v[0], v[1], v[2])

    def kernel_load(self):
        """The compiled tick's array of the last reading (NaN: none yet), owned by it from now on."""
        if not self.in_kernel:
            last = self._inject._last
            self.kernel_state[:] = last if last is not None else (math.nan,) * 3
            self.in_kernel = True
        return self.kernel_state

    def sample(self, quaternion, field_ned=DEFAULT_FIELD_NED) -> tuple[float, float, float] | None:
        if self.in_kernel:
            self._sync()
        q = check_quaternion(quaternion)
        bn, be, bd = field_ned
        if not math.isfinite(bn + be + bd):
            check_finite("Magnetometer.sample field_ned", bn, be, bd)
        dn, de, dd = self.disturbance_ned
        bx, by, bz = ned_to_body(q, bn + dn, be + de, bd + dd)
        c = self.cfg
        s = c.noise_std * self.noise_scale
        n0, n1, n2 = self._n.take(3)
        xb, yb, zb = self.disturbance_body
        lim = c.field_range
        out = (max(-lim, min(lim, bx + c.hard_iron_x + xb + s * n0)),
               max(-lim, min(lim, by + c.hard_iron_y + yb + s * n1)),
               max(-lim, min(lim, bz + c.hard_iron_z + zb + s * n2)))
        return self._inject.apply(out)
