"""Commander: every transition, refusal and failsafe, timed on the flight clock."""
import math

import pytest

from autopilot.commander import (Commander, CommanderConfig, FlightInputs, LandedState, Mode, PrearmInputs, PrearmReport,
                                 Severity, custom_mode, mode_from_custom, mode_from_px4, prearm_failures)

CFG = CommanderConfig(fs_tgt_tmo=1.0, fs_tgt_land_t=5.0, fs_ekf_tmo=0.5, fs_bat_pct=15.0, fs_bat_tmo=2.0,
                      fs_gcs_enable=True, fs_gcs_land_t=4.0, auto_disarm_s=10.0, takeoff_timeout=15.0)


def ok_inputs(t, **kw):
    base = dict(t=t, range_age_s=0.01, flow_age_s=0.01, estimator_healthy=True, target_valid=True,
                battery_pct=80.0, gcs_lost=False, takeoff_done=False, touchdown=False)
    base.update(kw)
    return FlightInputs(**base)


def run(c, t0, t1, dt=0.004, **kw):
    """Feed samples from t0 to t1 (flight clock); returns the last t."""
    n = int(round((t1 - t0) / dt))
    t = t0
    for i in range(n + 1):
        t = t0 + i * dt
        c.update(ok_inputs(t, **kw))
    return t


def flying(mode=Mode.HOLD, cfg=CFG):
    c = Commander(cfg)
    assert c.arm(()).accepted
    assert c.takeoff(None).accepted
    c.update(ok_inputs(0.0, takeoff_done=True))
    assert c.mode == Mode.HOLD
    if mode == Mode.TRACK:
        assert c.set_mode(Mode.TRACK, target_valid=True).accepted
    c.drain_messages()
    return c


def texts(c):
    return " | ".join(t for _, t in c.drain_messages())


def test_px4_mode_numbers_match_the_brief():
    assert custom_mode(Mode.STANDBY) == 17039360
    assert custom_mode(Mode.TAKEOFF) == 33816576
    assert custom_mode(Mode.HOLD) == 50593792
    assert custom_mode(Mode.LAND) == 100925440
    assert custom_mode(Mode.TRACK) == 134479872
    for m in Mode:
        assert mode_from_custom(custom_mode(m)) == m
    assert mode_from_px4(3, 0) is None and mode_from_px4(4, 4) is None


def test_prearm_checks_each_reason():
    good = PrearmInputs(250.0, 0.01, 0.01, True, 90.0, 0.01, 9.8)
    assert prearm_failures(good, CFG) == ()
    cases = {
        "IMU rate": dict(imu_rate_hz=50.0), "rangefinder": dict(range_age_s=math.inf),
        "optical flow": dict(flow_age_s=2.0), "estimator not converged": dict(estimator_converged=False),
        "battery 20%": dict(battery_pct=20.0), "battery state unknown": dict(battery_pct=math.nan),
        "not at rest": dict(gyro_norm=0.5),
    }
    for reason, change in cases.items():
        fields = {f: getattr(good, f) for f in good.__dataclass_fields__}
        fields.update(change)
        failures = prearm_failures(PrearmInputs(**fields), CFG)
        assert len(failures) == 1 and reason in failures[0], (reason, failures)
    fields = {f: getattr(good, f) for f in good.__dataclass_fields__}
    fields["accel_norm"] = 12.0
    assert "not at rest" in prearm_failures(PrearmInputs(**fields), CFG)[0]


def test_arming_refused_by_prearm_then_accepted_and_forced():
    c = Commander(CFG)
    d = c.arm(("estimator not converged",))
    assert not d.accepted and "estimator not converged" in d.reason
    assert not c.armed
    msgs = c.drain_messages()
    assert msgs and msgs[0][0] == Severity.WARNING and "arming refused" in msgs[0][1]
    assert c.arm(("estimator not converged",), force=True).accepted and c.armed
    assert "armed" in texts(c)
    c2 = Commander(CFG)
    assert c2.arm(()).accepted and c2.mode == Mode.STANDBY and c2.landed_state == LandedState.ON_GROUND


def test_takeoff_refusals_and_height():
    c = Commander(CFG)
    d = c.takeoff(None)
    assert not d.accepted and "disarmed" in d.reason and "refused" in texts(c)
    c.arm(())
    assert not c.takeoff(7.0).accepted                      # out of range
    assert c.takeoff(math.nan).accepted and c.takeoff_height == CFG.takeoff_height
    assert c.mode == Mode.TAKEOFF and c.landed_state == LandedState.TAKEOFF
    assert "TAKEOFF" in texts(c)
    c.update(ok_inputs(0.5))
    assert c.mode == Mode.TAKEOFF
    c.update(ok_inputs(1.0, takeoff_done=True))
    assert c.mode == Mode.HOLD and c.landed_state == LandedState.IN_AIR
    assert not c.takeoff(1.5).accepted                      # already flying
    c3 = Commander(CFG)
    c3.arm(())
    assert c3.takeoff(1.7).accepted and c3.takeoff_height == 1.7


def test_takeoff_timeout_goes_to_hold():
    c = Commander(CFG)
    c.arm(())
    c.takeoff(None)
    run(c, 0.0, 14.9)
    assert c.mode == Mode.TAKEOFF
    run(c, 14.9, 15.1)
    assert c.mode == Mode.HOLD and "timed out" in texts(c)


def test_mode_requests_and_refusals():
    c = Commander(CFG)
    for m in (Mode.HOLD, Mode.TRACK, Mode.LAND):
        assert not c.set_mode(m, target_valid=True).accepted      # disarmed
    c.arm(())
    assert not c.set_mode(Mode.HOLD).accepted                     # on the ground
    assert not c.set_mode(Mode.TRACK, target_valid=True).accepted
    c = flying()
    d = c.set_mode(Mode.TRACK, target_valid=False)
    assert not d.accepted and "no target" in d.reason and "TRACK refused" in texts(c)
    assert c.set_mode(Mode.TRACK, target_valid=True).accepted and c.mode == Mode.TRACK
    assert "HOLD -> TRACK" in texts(c)
    assert not c.set_mode(Mode.STANDBY).accepted and c.mode == Mode.TRACK
    assert c.set_mode(Mode.HOLD).accepted and c.mode == Mode.HOLD
    assert c.set_mode(Mode.LAND).accepted and c.landed_state == LandedState.LANDING


def test_disarm_in_air_needs_force_and_land_disarms_on_touchdown():
    c = flying()
    d = c.disarm()
    assert not d.accepted and "in the air" in d.reason and c.armed
    c.set_mode(Mode.LAND)
    c.update(ok_inputs(1.0))
    assert c.armed
    c.update(ok_inputs(1.1, touchdown=True))
    assert not c.armed and c.mode == Mode.STANDBY and "touchdown" in texts(c)
    c = flying()
    assert c.disarm(force=True).accepted and not c.armed and c.mode == Mode.STANDBY


def test_auto_disarm_on_ground():
    c = Commander(CFG)
    c.arm(())
    run(c, 0.0, 9.9)
    assert c.armed
    run(c, 9.9, 10.1)
    assert not c.armed and "no take-off" in texts(c)


def test_target_lost_in_track_holds_after_T_then_lands_after_T2():
    c = flying(Mode.TRACK)
    run(c, 0.0, 1.0)
    run(c, 1.0, 1.0 + 0.996, target_valid=False)        # just under T
    assert c.mode == Mode.TRACK
    run(c, 1.996, 2.02, target_valid=False)
    assert c.mode == Mode.HOLD and "target lost" in texts(c)
    run(c, 2.02, 2.0 + 4.98, target_valid=False)         # T2 = 5 s measured from the HOLD
    assert c.mode == Mode.HOLD
    run(c, 6.98, 7.1, target_valid=False)
    assert c.mode == Mode.LAND and "still lost" in texts(c)


def test_target_reacquired_in_failsafe_hold_cancels_land():
    c = flying(Mode.TRACK)
    run(c, 0.0, 1.2, target_valid=False)
    assert c.mode == Mode.HOLD
    run(c, 1.2, 2.0, target_valid=True)
    assert "reacquired" in texts(c)
    run(c, 2.0, 12.0, target_valid=False)
    assert c.mode == Mode.HOLD                       # no pending LAND any more


@pytest.mark.parametrize("field,value,word", [("range_age_s", 5.0, "rangefinder"), ("flow_age_s", 5.0, "optical flow")])
def test_sensor_loss_lands(field, value, word):
    c = flying(Mode.TRACK)
    c.update(ok_inputs(1.0, **{field: value}))
    assert c.mode == Mode.LAND and word in texts(c) and c.last_failsafe in ("range", "flow")
    # acted once: the operator may take over while the cause persists
    assert c.set_mode(Mode.HOLD).accepted
    c.update(ok_inputs(1.1, **{field: value}))
    assert c.mode == Mode.HOLD


def test_estimator_unhealthy_lands_after_its_delay():
    c = flying()
    run(c, 0.0, 0.48, estimator_healthy=False)
    assert c.mode == Mode.HOLD
    run(c, 0.48, 0.52, estimator_healthy=False)
    assert c.mode == Mode.LAND and "estimator" in texts(c)


def test_battery_low_lands_after_persistence():
    c = flying()
    run(c, 0.0, 1.9, battery_pct=10.0)
    assert c.mode == Mode.HOLD
    run(c, 1.9, 2.1, battery_pct=10.0)
    assert c.mode == Mode.LAND and "battery" in texts(c)
    c = flying()
    run(c, 0.0, 5.0, battery_pct=math.nan)       # unknown is not low
    assert c.mode == Mode.HOLD


def test_gcs_loss_holds_then_lands_and_is_off_by_default():
    c = flying(Mode.TRACK)
    run(c, 0.0, 0.1, gcs_lost=True)
    assert c.mode == Mode.HOLD and "ground-station link lost" in texts(c)
    run(c, 0.1, 3.9, gcs_lost=True)
    assert c.mode == Mode.HOLD
    run(c, 3.9, 4.2, gcs_lost=True)
    assert c.mode == Mode.LAND
    c = flying(Mode.TRACK, cfg=CommanderConfig())   # default: FS_GCS_ENABLE = 0
    run(c, 0.0, 30.0, gcs_lost=True)
    assert c.mode == Mode.TRACK


def test_gcs_regained_cancels_pending_land():
    c = flying()
    run(c, 0.0, 1.0, gcs_lost=True)
    run(c, 1.0, 1.1, gcs_lost=False)
    assert "regained" in texts(c)
    run(c, 1.1, 10.0)
    assert c.mode == Mode.HOLD


def test_imu_lost_terminates_in_air_and_blocks_arming():
    c = flying()
    c.on_imu_lost()
    assert not c.armed and c.terminated and c.mode == Mode.STANDBY
    msgs = c.drain_messages()
    assert any(sev == Severity.EMERGENCY and "flight termination" in t for sev, t in msgs)
    assert not c.arm(()).accepted
    c.on_imu_restored()
    assert c.arm(()).accepted
    c = Commander(CFG)
    c.on_imu_lost()
    assert "IMU lost" in texts(c) and not c.terminated


def test_prearm_report_says_a_settled_failure_once_on_change_and_every_30_s_never_armed():
    r = PrearmReport(settle_s=2.0, repeat_s=30.0)
    conv, bat = ("estimator not converged",), ("battery 20% below 30%",)
    assert r.update(conv, False, 0.0) is None          # start-up: not yet news
    assert r.update(conv, False, 1.9) is None
    assert r.update(conv, False, 2.0) == "pre-arm: estimator not converged"
    assert r.update(conv, False, 10.0) is None         # said; not every health update
    assert r.update(conv + bat, False, 11.0) == "pre-arm: estimator not converged; battery 20% below 30%"
    assert r.update(conv + bat, False, 40.9) is None
    assert r.update(conv + bat, False, 41.0) is not None   # every 30 s while it lasts
    assert r.update((), False, 42.0) is None           # passes: silent, and forgotten
    assert r.update(bat, False, 43.0) is None          # a new failure settles again
    assert r.update(bat, False, 45.0) == "pre-arm: battery 20% below 30%"
    assert r.update(bat, True, 46.0) is None           # armed (forced): nothing said
    assert r.update(bat, False, 47.0) is None          # disarmed again: settles again
    assert r.update(bat, False, 49.0) == "pre-arm: battery 20% below 30%"
