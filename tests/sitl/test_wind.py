"""Steady wind and Dryden turbulence (sitl.wind)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.wind import WindConfig, WindModel, mil_low_altitude_scales


def run(model: WindModel, n: int, dt: float, airspeed: float) -> np.ndarray:
    return np.array([model.sample(dt, airspeed) for _ in range(n)])


def test_mil_low_altitude_scales_at_one_metre():
    l_h, l_w, ratio = mil_low_altitude_scales(1.0)
    assert l_w == pytest.approx(1.0)
    # h = 3.2808 ft: L_u = h / (0.177 + 0.000823 h)^1.2 in feet.
    h_ft = 1.0 / 0.3048
    assert l_h == pytest.approx(h_ft / (0.177 + 0.000823 * h_ft) ** 1.2 * 0.3048)
    assert 7.0 < l_h < 9.0 and 0.45 < ratio < 0.55
    defaults = WindConfig()
    assert (defaults.length_horizontal, defaults.length_vertical) == (l_h, l_w)


def test_same_seed_same_sequence_other_seed_other_sequence():
    a = run(WindModel(rng=42, gust=0.5), 200, 0.01, 2.0)
    b = run(WindModel(rng=np.random.default_rng(42), gust=0.5), 200, 0.01, 2.0)
    c = run(WindModel(rng=43, gust=0.5), 200, 0.01, 2.0)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("dt", [0.05, 0.2])
def test_rms_matches_the_intensity_and_the_mean_is_zero(dt):
    gust = 0.4
    cfg = WindConfig()
    model = WindModel(cfg, rng=1, gust=gust)
    samples = run(model, 60_000, dt, airspeed=10.0)
    rms = np.sqrt(np.mean(samples ** 2, axis=0))
    assert rms[0] == pytest.approx(gust, rel=0.10)          # longitudinal (north)
    assert rms[1] == pytest.approx(gust, rel=0.10)          # lateral (east)
    assert rms[2] == pytest.approx(gust * cfg.vertical_ratio, rel=0.10)
    assert np.all(np.abs(samples.mean(axis=0)) < 0.1 * gust)


def test_correlation_time_follows_length_scale_over_airspeed():
    # The longitudinal component is a first-order process: its autocorrelation at lag
    # T = L / V is exp(-1).
    cfg = WindConfig(length_horizontal=5.0)
    dt, airspeed = 0.05, 5.0
    samples = run(WindModel(cfg, rng=3, gust=1.0), 80_000, dt, airspeed)[:, 0]
    lag = int(round(cfg.length_horizontal / airspeed / dt))
    rho = np.corrcoef(samples[:-lag], samples[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)
    # The vertical scale is shorter: it decorrelates faster.
    vertical = run(WindModel(cfg, rng=3, gust=1.0), 20_000, dt, airspeed)[:, 2]
    rho_w = np.corrcoef(vertical[:-lag], vertical[lag:])[0, 1]
    assert rho_w < rho - 0.2


def test_steady_wind_exact_without_gusts_and_changeable_while_running():
    model = WindModel(rng=0, steady=(0.5, 0.1, 0.0))
    assert model.sample(0.001, 0.0) == (0.5, 0.1, 0.0)
    model.set_steady(-1.0, 2.0, 0.2)
    assert model.sample(0.001, 0.0) == (-1.0, 2.0, 0.2)
    model.set_gust(0.3)
    gusty = run(model, 2000, 0.01, 1.0)
    assert gusty.std(axis=0)[0] > 0.0
    assert np.abs(gusty.mean(axis=0) - (-1.0, 2.0, 0.2)).max() < 1.0
    model.set_gust(0.0)                                    # turbulence off at once
    assert model.sample(0.001, 0.0) == (-1.0, 2.0, 0.2)


def test_longitudinal_axis_follows_the_steady_wind_direction():
    # Wind toward the east: the (first-order, long-correlated) longitudinal gust lies
    # along east, the lateral along -north.
    gust = 1.0
    along_east = run(WindModel(rng=5, steady=(0.0, 3.0, 0.0), gust=gust), 3000, 0.01, 1.0)
    along_north = run(WindModel(rng=5, steady=(3.0, 0.0, 0.0), gust=gust), 3000, 0.01, 1.0)
    assert np.allclose(along_east[:, 1] - 3.0, along_north[:, 0] - 3.0)
    assert np.allclose(-along_east[:, 0], along_north[:, 1])


def test_bad_values_are_refused():
    model = WindModel(rng=0)
    with pytest.raises(ValueError):
        model.set_gust(-0.1)
    with pytest.raises(ValueError):
        model.set_gust(math.nan)
    with pytest.raises(ValueError):
        model.set_steady(math.inf, 0.0, 0.0)
    with pytest.raises(ValueError):
        model.sample(0.0, 1.0)
    with pytest.raises(ValueError):
        model.sample(0.01, math.nan)
