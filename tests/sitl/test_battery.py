"""LiPo battery model (sitl.battery) with the packaged vehicle's pack."""

from __future__ import annotations

import math

import pytest

from sitl.battery import Battery
from sitl.vehicle import load_vehicle


@pytest.fixture()
def battery() -> Battery:
    return Battery(load_vehicle().battery)


def test_full_pack_at_rest_reads_its_open_circuit_voltage(battery):
    assert battery.voltage == pytest.approx(4.20)
    status = battery.status()
    assert (status.voltage_mv, status.current_ca, status.consumed_mah, status.remaining_pct) == (
        4200, 0, 0, 100)


def test_voltage_sags_under_load_and_recovers(battery):
    cfg = battery.cfg
    battery.step(0.001, 5.0)
    immediate = battery.voltage
    assert 4.20 - immediate == pytest.approx(5.0 * cfg.r_internal, rel=0.05)   # ohmic part
    for _ in range(int(3 * cfg.tau_polarization / 0.01)):
        battery.step(0.01, 5.0)
    loaded = battery.voltage
    rest_ocv = battery.ocv(battery.soc)
    # After a few time constants the sag is about I (R0 + Rp).
    assert rest_ocv - loaded == pytest.approx(5.0 * (cfg.r_internal + cfg.r_polarization), rel=0.1)
    battery.step(0.01, 0.0)
    just_after = battery.voltage
    assert just_after > loaded + 0.9 * 5.0 * cfg.r_internal         # ohmic sag gone at once
    assert just_after < rest_ocv - 0.5 * 5.0 * cfg.r_polarization   # polarisation lingers
    for _ in range(int(5 * cfg.tau_polarization / 0.01)):
        battery.step(0.01, 0.0)
    assert battery.voltage == pytest.approx(rest_ocv, abs=2e-3)


def test_remaining_decreases_with_consumed_charge(battery):
    capacity = battery.cfg.capacity_mah
    previous = battery.remaining_pct
    for _ in range(36):                       # 4.5 A for 36 s = 45 mAh
        battery.step(1.0, 4.5)
        assert battery.remaining_pct < previous
        previous = battery.remaining_pct
    assert battery.consumed_mah == pytest.approx(45.0)
    assert battery.remaining_pct == pytest.approx(100.0 * (1 - 45.0 / capacity))
    status = battery.status()
    assert status.consumed_mah == 45 and status.current_ca == 450
    assert status.remaining_pct == round(100.0 * (1 - 45.0 / capacity))


def test_open_circuit_voltage_falls_with_the_charge(battery):
    socs = [i / 40 for i in range(41)]
    ocvs = [battery.ocv(s) for s in socs]
    assert all(b >= a for a, b in zip(ocvs, ocvs[1:]))
    assert ocvs[0] == pytest.approx(battery.cfg.ocv_curve[0])
    assert ocvs[-1] == pytest.approx(battery.cfg.ocv_curve[-1])


def test_empty_battery_stays_at_zero_remaining(battery):
    battery.step(3600.0, 1.0)                 # 1000 mAh from a 450 mAh pack
    assert battery.remaining_pct == 0.0
    assert battery.voltage < 3.3
    assert battery.status().remaining_pct == 0


def test_bad_inputs(battery):
    with pytest.raises(ValueError):
        battery.step(0.01, math.nan)
    with pytest.raises(ValueError):
        battery.step(-1.0, 1.0)
    with pytest.raises(ValueError):
        battery.reset(soc=1.5)
