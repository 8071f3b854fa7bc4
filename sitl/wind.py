"""Wind: a steady air velocity plus seeded Dryden turbulence (MIL-F-8785C, low altitude).

Conventions: the wind vector is the air's velocity in NED [m/s]; ``(1, 0, 0)`` is air
moving toward the north (as ``SIM_WIND_N/E/D``). ``SIM_GUST`` is the turbulence intensity
``sigma`` as an RMS speed [m/s]: the RMS of each horizontal gust component.

Dryden spectra (MIL-F-8785C), for airspeed ``V`` over the turbulence field::

    H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)                      longitudinal
    H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2  lateral
    H_w(s) = sigma_w sqrt(L_w / (pi V)) (1 + sqrt(3) (L_w/V) s) / (1 + (L_w/V) s)^2  vertical

Low-altitude form (h < 1000 ft, h in feet in these formulas)::

    L_w = h,   L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_u = sigma_v = sigma,   sigma_w = sigma (0.177 + 0.000823 h)^0.4

At the tracking height h = 1 m (3.28 ft): L_u = L_v = 7.8 m, L_w = 1.0 m and
sigma_w = 0.50 sigma. (Indoors there is no boundary-layer turbulence in the MIL sense;
the model stands for fans, doors and draughts and keeps the standard's shape and scales;
every value is a field of :class:`WindConfig`.)

Discretisation, exact for a zero-order-held step ``dt`` and keeping the RMS exact at any
step size (``T = L / V``, ``h = dt / T``; the filter states are kept at unit variance and
scaled by ``sigma`` on output, so ``set_gust`` takes effect at once):

* first order (u): ``x <- a x + sqrt(1 - a^2) n``, ``a = exp(-h)``;
* second order (v, w): the shaping filter is the cascade ``y1 = 1/(1 + T s) white``,
  ``y2 = 1/(1 + T s) y1``, output ``sqrt(3) y1 + (1 - sqrt(3)) y2``; its two states are
  propagated with the transition ``exp(-h) [[1, 0], [h, 1]]`` and the exactly integrated
  process-noise covariance ``Q = int_0^h exp(-2u) [[1, u], [u, u^2]] du`` (drawn with its
  Cholesky factor), whose stationary value ``[[1/2, 1/4], [1/4, 1/4]]`` gives the output
  unit variance.

The airspeed ``V`` is floored at ``min_airspeed``: the Dryden model assumes the vehicle
flies through a frozen field (Taylor's hypothesis) and would freeze at hover otherwise.
The longitudinal axis u is along the steady wind's horizontal direction (north when there
is none), v is 90 degrees to its right, w is down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["WindConfig", "WindModel", "mil_low_altitude_scales"]

_FT = 0.3048
_SQRT3 = math.sqrt(3.0)
_BLOCK = 4096           # normal draws fetched from the generator at a time


def mil_low_altitude_scales(height_m: float) -> tuple[float, float, float]:
    """MIL-F-8785C low-altitude (L_u = L_v, L_w, sigma_w/sigma_u) at ``height_m``."""
    h_ft = max(height_m, 0.3) / _FT     # the standard's formulas need h > 0
    base = 0.177 + 0.000823 * h_ft
    return (h_ft / base ** 1.2) * _FT, h_ft * _FT, base ** 0.4


_L_H, _L_W, _RATIO_W = mil_low_altitude_scales(1.0)


@dataclass(frozen=True, slots=True)
class WindConfig:
    """Turbulence shape; defaults are MIL-F-8785C low altitude at 1 m."""
    length_horizontal: float = field(default=_L_H, metadata={
        "range": (0.1, 1000.0), "doc": "L_u = L_v [m]"})
    length_vertical: float = field(default=_L_W, metadata={
        "range": (0.1, 1000.0), "doc": "L_w [m]"})
    vertical_ratio: float = field(default=_RATIO_W, metadata={
        "range": (0.0, 2.0), "doc": "sigma_w / sigma_u"})
    min_airspeed: float = field(default=1.0, metadata={
        "range": (0.01, 100.0), "doc": "floor on V in L/V [m/s]"})


class WindModel:
    """Steady wind + Dryden gusts. ``rng``: a ``numpy.random.Generator`` or an integer seed."""

    def __init__(self, cfg: WindConfig | None = None,
                 rng: np.random.Generator | int | None = 0,
                 steady: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 gust: float = 0.0) -> None:
        self.cfg = cfg if cfg is not None else WindConfig()
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._noise: list[float] = []
        self._k = 0
        self._cache_key = (-1.0, -1.0)
        self.set_steady(*steady)
        self.set_gust(gust)
        # Start the filters in their stationary distribution (unit output variance).
        self._u = self._normal()
        self._v1, self._v2 = self._stationary_pair()
        self._w1, self._w2 = self._stationary_pair()
        self._last = self._steady

    # ------------------------------------------------------------------ settings
    def set_steady(self, north: float, east: float, down: float) -> None:
        """Set the steady wind [m/s, NED, the air's velocity]; effective from the next sample."""
        if not all(math.isfinite(c) for c in (north, east, down)):
            raise ValueError(f"steady wind must be finite, got {(north, east, down)!r}")
        self._steady = (float(north), float(east), float(down))
        horizontal = math.hypot(north, east)
        if horizontal > 1e-9:
            self._cu, self._su = north / horizontal, east / horizontal
        else:
            self._cu, self._su = 1.0, 0.0

    def set_gust(self, rms: float) -> None:
        """Set the turbulence intensity ``SIM_GUST`` (RMS speed of a horizontal component)."""
        if not (math.isfinite(rms) and rms >= 0.0):
            raise ValueError(f"gust intensity must be a finite non-negative number, got {rms!r}")
        self._sigma = float(rms)

    @property
    def steady(self) -> tuple[float, float, float]:
        return self._steady

    @property
    def gust(self) -> float:
        return self._sigma

    @property
    def last(self) -> tuple[float, float, float]:
        """The wind returned by the last :meth:`sample` (the steady wind before any)."""
        return self._last

    # ------------------------------------------------------------------ sampling
    def sample(self, dt: float, airspeed: float = 0.0) -> tuple[float, float, float]:
        """Advance the turbulence by ``dt`` [s] and return the wind (NED, m/s)."""
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number, got {dt!r}")
        if not math.isfinite(airspeed):
            raise ValueError(f"airspeed must be finite, got {airspeed!r}")
        speed = abs(airspeed)
        if speed < self.cfg.min_airspeed:
            speed = self.cfg.min_airspeed
        if (dt, speed) != self._cache_key:
            self._coefficients(dt, speed)
        au, bu, (av, hv, l11v, l21v, l22v), (aw, hw, l11w, l21w, l22w) = self._coef

        noise = self._noise
        k = self._k
        if k + 5 > len(noise):
            noise = self._noise = self._rng.standard_normal(_BLOCK).tolist()
            k = 0
        n0, n1, n2, n3, n4 = noise[k], noise[k + 1], noise[k + 2], noise[k + 3], noise[k + 4]
        self._k = k + 5

        u = self._u = au * self._u + bu * n0
        v1, v2 = self._v1, self._v2
        self._v1 = av * v1 + l11v * n1
        self._v2 = av * (hv * v1 + v2) + l21v * n1 + l22v * n2
        w1, w2 = self._w1, self._w2
        self._w1 = aw * w1 + l11w * n3
        self._w2 = aw * (hw * w1 + w2) + l21w * n3 + l22w * n4

        sigma = self._sigma
        gu = sigma * u
        gv = sigma * (_SQRT3 * self._v1 + (1.0 - _SQRT3) * self._v2)
        gw = sigma * self.cfg.vertical_ratio * (_SQRT3 * self._w1 + (1.0 - _SQRT3) * self._w2)
        sn, se, sd = self._steady
        self._last = (sn + self._cu * gu - self._su * gv,
                      se + self._su * gu + self._cu * gv,
                      sd + gw)
        return self._last

    # ------------------------------------------------------------------ internals
    def _normal(self) -> float:
        if self._k >= len(self._noise):
            self._noise = self._rng.standard_normal(_BLOCK).tolist()
            self._k = 0
        value = self._noise[self._k]
        self._k += 1
        return value

    def _stationary_pair(self) -> tuple[float, float]:
        n1, n2 = self._normal(), self._normal()
        return math.sqrt(0.5) * n1, math.sqrt(0.125) * n1 + math.sqrt(0.125) * n2

    def _coefficients(self, dt: float, speed: float) -> None:
        self._cache_key = (dt, speed)
        hu = dt * speed / self.cfg.length_horizontal
        au = math.exp(-hu)
        bu = math.sqrt(-math.expm1(-2.0 * hu))          # sqrt(1 - a^2) without cancellation
        hw = dt * speed / self.cfg.length_vertical
        self._coef = (au, bu, _second_order(hu), _second_order(hw))


def _second_order(h: float) -> tuple[float, float, float, float, float]:
    """(a, h, l11, l21, l22) of the exact discrete second-order shaping filter."""
    if h < 1e-3:
        # Series of the integrals; the closed forms below lose digits to cancellation.
        q11 = h - h * h + (2.0 / 3.0) * h ** 3 - h ** 4 / 3.0
        q12 = h * h / 2.0 - (2.0 / 3.0) * h ** 3 + h ** 4 / 2.0
        q22 = h ** 3 / 3.0 - h ** 4 / 2.0 + 0.4 * h ** 5
    else:
        e = math.exp(-2.0 * h)
        q11 = 0.5 * (1.0 - e)
        q12 = 0.25 * (1.0 - e * (1.0 + 2.0 * h))
        q22 = 0.25 * (1.0 - e * (1.0 + 2.0 * h + 2.0 * h * h))
    l11 = math.sqrt(q11)
    l21 = q12 / l11
    l22 = math.sqrt(max(q22 - l21 * l21, 0.0))
    return math.exp(-h), h, l11, l21, l22
