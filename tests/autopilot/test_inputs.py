"""Input validation and the lockstep handshake verdicts."""
import math

import pytest

from autopilot.inputs import IMU_BITS, MAG_BITS, RESET_BIT, InputGate, InputLimits, Verdict

G = (0.0, 0.0, -9.81)
W = (0.01, -0.02, 0.0)
M = (0.2, 0.0, 0.4)
ALL = IMU_BITS | MAG_BITS


def test_in_order_samples_are_new_and_advance_the_clock():
    g = InputGate()
    v, s = g.imu(1000, G, W, M, ALL)
    assert v == Verdict.NEW and s.accel == G and s.gyro == W and s.mag == M
    v, s = g.imu(5000, G, W, M, ALL)
    assert v == Verdict.NEW and g.flight_usec == 5000
    assert g.counters["imu_accepted"] == 2


def test_repeated_time_usec_is_a_repeat_and_not_fed():
    g = InputGate()
    g.imu(4000, G, W, M, ALL)
    v, s = g.imu(4000, G, W, M, ALL)
    assert v == Verdict.REPEAT and s is None
    assert g.counters["repeated"] == 1 and g.counters["imu_accepted"] == 1


def test_out_of_order_is_rejected_and_counted():
    g = InputGate()
    g.imu(8000, G, W, M, ALL)
    v, s = g.imu(4000, G, W, M, ALL)
    assert v == Verdict.OLD and s is None and g.counters["out_of_order"] == 1
    assert g.last_t_usec == 8000 and g.flight_usec == 8000


@pytest.mark.parametrize("acc,gyro,counter", [
    ((math.nan, 0.0, -9.8), W, "nan"), (G, (0.0, math.inf, 0.0), "nan"),
    ((0.0, 0.0, -500.0), W, "absurd"), (G, (40.0, 0.0, 0.0), "absurd"),
])
def test_nan_and_absurd_imu_samples_are_rejected(acc, gyro, counter):
    g = InputGate()
    g.imu(4000, G, W, M, ALL)
    v, s = g.imu(8000, acc, gyro, M, ALL)
    assert v == Verdict.REJECT and s is None and g.counters[counter] == 1
    # time moved on: its resend is a repeat, the next one is new
    assert g.imu(8000, G, W, M, ALL)[0] == Verdict.REPEAT
    assert g.imu(12000, G, W, M, ALL)[0] == Verdict.NEW


def test_bad_mag_is_dropped_but_imu_kept_and_mag_needs_its_bits():
    g = InputGate()
    v, s = g.imu(4000, G, W, (math.nan, 0.0, 0.0), ALL)
    assert v == Verdict.NEW and s.mag is None and g.counters["mag_refused"] == 1
    v, s = g.imu(8000, G, W, (9.0, 0.0, 0.0), ALL)
    assert s.mag is None and g.counters["mag_refused"] == 2
    v, s = g.imu(12000, G, W, M, IMU_BITS)
    assert s.mag is None                      # not updated this sample


def test_reset_bit_reinitialises_and_the_flight_clock_keeps_counting():
    g = InputGate()
    for t in range(4000, 40001, 4000):
        g.imu(t, G, W, M, ALL)
    assert g.flight_usec == 40000
    v, s = g.imu(0, G, W, M, ALL | RESET_BIT)         # SITL restarted at t = 0
    assert v == Verdict.RESET and s is not None and g.counters["reset"] == 1
    assert g.flight_usec == 44000                      # one period later, never backward
    v, _ = g.imu(0, G, W, M, ALL | RESET_BIT)          # its resend
    assert v == Verdict.REPEAT
    v, _ = g.imu(4000, G, W, M, ALL | RESET_BIT)       # further samples of the start-up
    assert v == Verdict.NEW and g.flight_usec == 48000
    v, _ = g.imu(8000, G, W, M, ALL)
    assert v == Verdict.NEW and g.flight_usec == 52000


def test_without_reset_bit_an_older_time_is_out_of_order_not_a_restart():
    g = InputGate()
    g.imu(40000, G, W, M, ALL)
    assert g.imu(0, G, W, M, ALL)[0] == Verdict.OLD


def test_long_gap_is_reported():
    g = InputGate(limits=InputLimits(max_dt_s=0.1))
    g.imu(4000, G, W, M, ALL)
    assert g.imu(504000, G, W, M, ALL)[0] == Verdict.GAP and g.counters["gap"] == 1


def test_profiles_accept_and_ignore_the_right_messages():
    sitl = InputGate("sitl")
    assert sitl.wants("HIL_SENSOR") and sitl.wants("LANDING_TARGET")
    assert not sitl.wants("HIGHRES_IMU") and not sitl.wants("OPTICAL_FLOW_RAD") and not sitl.wants("SCALED_IMU")
    assert sitl.counters["ignored_profile"] == 3
    assert not sitl.wants("HEARTBEAT") and sitl.counters["ignored_profile"] == 3
    hw = InputGate("hardware")
    assert hw.wants("HIGHRES_IMU") and hw.wants("SCALED_IMU") and hw.wants("OPTICAL_FLOW_RAD")
    with pytest.raises(ValueError, match="profile"):
        InputGate("px4")


def test_flow_validation():
    g = InputGate()
    g.imu(1_000_000, G, W, M, ALL)
    s = g.flow(990_000, 0.01, -0.02, 0.001, 0.0, 20000, 200, 1.0)
    assert s is not None and s.integration_time_s == pytest.approx(0.02) and g.counters["flow_accepted"] == 1
    assert g.flow(990_000, math.nan, 0.0, 0.0, 0.0, 20000, 200, 1.0) is None and g.counters["nan"] == 1
    assert g.flow(100_000, 0.0, 0.0, 0.0, 0.0, 20000, 200, 1.0) is None and g.counters["stale"] == 1
    assert g.flow(990_000, 0.0, 0.0, 0.0, 0.0, 0, 200, 1.0) is None and g.counters["absurd"] == 1
    assert g.flow(990_000, 50.0, 0.0, 0.0, 0.0, 20000, 200, 1.0) is None and g.counters["absurd"] == 2
    s = g.flow(990_000, 0.0, 0.0, 0.0, 0.0, 20000, 0, -1.0)
    assert s is not None and s.quality == 0 and s.distance == -1.0   # alive, reading invalid


def test_range_validation():
    g = InputGate()
    g.imu(1_000_000, G, W, M, ALL)
    assert g.range(1000, 100, 2, 400, 25, 100) == (True, 1.0)
    assert g.range(1000, 1, 2, 400, 25, 100) == (True, None)        # below its minimum: alive, no reading
    assert g.range(1000, 100, 2, 400, 25, 0) == (True, None)
    assert g.range(1000, 100, 2, 400, 0, 100) == (False, None)      # not the downward sensor
    assert g.range(100, 100, 2, 400, 25, 100) == (False, None) and g.counters["stale"] == 1
    assert g.range(1000, 100, 500, 400, 25, 100) == (False, None) and g.counters["absurd"] == 1


def test_target_and_battery_validation():
    g = InputGate()
    g.imu(1_000_000, G, W, M, ALL)
    s = g.target(990_000, 0.1, -0.05, 1.0, 0.1, 0.1, [1, 0, 0, 0], 1, 12)
    assert s is not None and s.distance == 1.0 and s.heading_q == (1.0, 0.0, 0.0, 0.0)
    assert g.target(990_000, math.nan, 0.0, 1.0, 0.1, 0.1, [1, 0, 0, 0], 1, 12) is None
    assert g.target(990_000, 2.0, 0.0, 1.0, 0.1, 0.1, [1, 0, 0, 0], 1, 12) is None
    s = g.target(990_000, 0.1, 0.0, math.nan, 0.1, 0.1, [0, 0, 0, 0], 1, 12)
    assert s.distance is None and s.heading_q is None
    assert g.battery(3900, 80) == (pytest.approx(3.9), 80.0)
    v, pct = g.battery(3900, -1)
    assert math.isnan(pct)
    assert g.battery(65535, -1) is None


def _flying_from_10_s(g: InputGate) -> None:
    for t in range(10_000_000, 10_400_001, 4000):
        assert g.imu(t, G, W, M, ALL)[0] == Verdict.NEW


@pytest.mark.parametrize("profile", ["hardware", "sitl"])
def test_a_clock_restarted_without_the_reset_bit_is_a_reset_on_its_third_sample(profile):
    g = InputGate(profile)
    _flying_from_10_s(g)
    before = g.flight_usec
    assert g.imu(4000, G, W, M, IMU_BITS)[0] == Verdict.OLD      # a board rebooted: its clock from 0
    assert g.imu(8000, G, W, M, IMU_BITS)[0] == Verdict.OLD
    assert g.flight_usec == before                                 # not fed, the clock waits
    v, s = g.imu(12000, G, W, M, IMU_BITS)
    assert v == Verdict.RESET and s is not None and s.t_usec == 12000
    assert g.restarted_unflagged
    assert g.counters["reboot"] == 1 and g.counters["reset"] == 1 and g.counters["out_of_order"] == 2
    # one period past the last sample plus the two that were judged OLD: never backward
    assert g.flight_usec == before + 4000 + 8000
    t_reset = g.flight_usec
    v, _ = g.imu(16000, G, W, M, IMU_BITS)
    assert v == Verdict.NEW and g.flight_usec == t_reset + 4000
    assert g.imu(16000, G, W, M, IMU_BITS)[0] == Verdict.REPEAT
    # a flagged restart afterwards is told apart
    assert g.imu(0, G, W, M, ALL | RESET_BIT)[0] == Verdict.RESET
    assert not g.restarted_unflagged and g.counters["reboot"] == 1 and g.counters["reset"] == 2


def test_a_single_stray_old_datagram_stays_old():
    g = InputGate("hardware")
    _flying_from_10_s(g)
    last, before = g.last_t_usec, g.flight_usec
    assert g.imu(4000, G, W, M, IMU_BITS)[0] == Verdict.OLD       # far older, but alone
    assert g.imu(last + 4000, G, W, M, IMU_BITS)[0] == Verdict.NEW
    assert g.flight_usec == before + 4000
    # two more far-old ones later do not complete a run across the in-order sample between
    assert g.imu(8000, G, W, M, IMU_BITS)[0] == Verdict.OLD
    assert g.imu(12000, G, W, M, IMU_BITS)[0] == Verdict.OLD
    assert g.imu(last + 8000, G, W, M, IMU_BITS)[0] == Verdict.NEW
    assert g.counters["reboot"] == 0 and g.counters["reset"] == 0 and g.counters["out_of_order"] == 3


def test_a_duplicate_is_still_a_repeat_and_a_late_run_is_not_a_restart():
    g = InputGate("hardware")
    _flying_from_10_s(g)
    last = g.last_t_usec
    assert g.imu(last, G, W, M, IMU_BITS)[0] == Verdict.REPEAT
    # late datagrams within IN_STALE_S of the last one, however many in order: OLD
    for t in range(last - 200_000, last - 100_000, 4000):
        assert g.imu(t, G, W, M, IMU_BITS)[0] == Verdict.OLD
    # far-old ones not at a live stream's pace (over IN_MAX_DT apart), or not in order: OLD
    for t in (1_000_000, 2_000_000, 3_000_000, 2_500_000, 2_496_000, 2_492_000):
        assert g.imu(t, G, W, M, IMU_BITS)[0] == Verdict.OLD
    # the same far-old sample again neither completes nor breaks a run
    assert g.imu(100_000, G, W, M, IMU_BITS)[0] == Verdict.OLD
    assert g.imu(100_000, G, W, M, IMU_BITS)[0] == Verdict.OLD
    assert g.imu(104_000, G, W, M, IMU_BITS)[0] == Verdict.OLD
    assert g.imu(108_000, G, W, M, IMU_BITS)[0] == Verdict.RESET
    assert g.counters["reboot"] == 1 and g.counters["repeated"] == 1


@pytest.mark.parametrize("flagged", [True, False])
def test_a_restart_whose_sample_is_refused_reinitialises_on_the_next_good_one(flagged):
    g = InputGate("hardware")
    _flying_from_10_s(g)
    bits = ALL | RESET_BIT if flagged else IMU_BITS
    if not flagged:
        assert g.imu(4000, G, W, M, bits)[0] == Verdict.OLD
        assert g.imu(8000, G, W, M, bits)[0] == Verdict.OLD
    assert g.imu(12000, (math.nan, 0.0, 0.0), W, M, bits)[0] == Verdict.REJECT   # the restart's sample
    assert g.counters["reset"] == 0
    v, s = g.imu(16000, G, W, M, bits)
    assert v == Verdict.RESET and s is not None and g.restarted_unflagged == (not flagged)
    assert g.counters["reset"] == 1 and g.counters["reboot"] == (0 if flagged else 1)
    assert g.imu(20000, G, W, M, bits)[0] == Verdict.NEW


def test_a_gap_whose_sample_is_refused_reinitialises_on_the_next_good_one():
    g = InputGate("hardware")
    g.imu(4000, G, W, M, ALL)
    assert g.imu(504000, G, (0.0, 99.0, 0.0), M, ALL)[0] == Verdict.REJECT
    assert g.imu(508000, G, W, M, ALL)[0] == Verdict.GAP and g.counters["gap"] == 1
    assert g.imu(512000, G, W, M, ALL)[0] == Verdict.NEW
