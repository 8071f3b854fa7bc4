"""The input gate's IMU sample: its finiteness test written as one expression (``v - v`` summed)
refuses exactly what the per-value ``math.isfinite`` test refuses (NaN, +-inf, in any of the six
accelerometer and gyro values and the three magnetometer ones), with the same counters."""

import math
import random

from autopilot.inputs import InputGate, Verdict

_SPECIAL = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e308, -1e308, 5e-324)


def _value(rng):
    return rng.choice(_SPECIAL) if rng.random() < 0.15 else rng.uniform(-20.0, 20.0)


def test_finite_test_matches_isfinite_on_every_value():
    rng = random.Random(17)
    gate = InputGate()
    t = 4000
    refused_nan = refused_mag = 0
    for _ in range(4000):
        acc = (_value(rng), _value(rng), _value(rng) - 9.8)
        gyro = (_value(rng) * 0.1, _value(rng) * 0.1, _value(rng) * 0.1)
        mag = (_value(rng) * 0.02, _value(rng) * 0.02, _value(rng) * 0.02)
        before = dict(gate.counters)
        verdict, sample = gate.imu(t, acc, gyro, mag, 0x1FF)
        t += 4000
        finite = all(math.isfinite(v) for v in acc + gyro)
        if not finite:
            refused_nan += 1
            assert sample is None and verdict == Verdict.REJECT
            assert gate.counters["nan"] == before["nan"] + 1
            continue
        assert gate.counters["nan"] == before["nan"]
        if sample is not None and not all(math.isfinite(v) for v in mag):
            refused_mag += 1
            assert sample.mag is None and gate.counters["mag_refused"] == before["mag_refused"] + 1
    assert refused_nan > 1000 and refused_mag > 50
