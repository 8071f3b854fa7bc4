"""Rate, attitude, thrust (eqs. 13, 17, 18), horizontal and altitude (eqs. 14-16) loops, params, cascade."""
import ast
import math
from dataclasses import fields
from pathlib import Path

import pytest

import autopilot.control as control
from autopilot.control import (AltitudeControl, AttitudeControl, Cascade, ControlInput, ControlParams,
                               ControlSetpoint, HorizontalControl, Mixer, RateControl, acceleration_from_attitude,
                               attitude_from_acceleration, frame_rotors, quat_from_euler, quat_to_euler,
                               vision_depth, vision_height)

G = 9.80665
DT = 0.004
DEG = math.pi / 180.0


# -- rate loop ---------------------------------------------------------------------------
def test_rate_loop_signs_and_zero_at_setpoint():
    rc = RateControl()
    assert rc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT) == (0.0, 0.0, 0.0)
    rc.reset()
    torque = rc.update((1.0, -1.0, 0.5), (0.0, 0.0, 0.0), DT)
    assert torque[0] > 0 and torque[1] < 0 and torque[2] > 0


def test_rate_loop_damps_on_measured_angular_acceleration_not_on_setpoint_steps():
    rc = RateControl(((0.05, 0.0, 0.002),) * 3, d_cutoff_hz=0.0)
    rc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    step = rc.update((2.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT)[0]
    assert step == pytest.approx(0.05 * 2.0)                  # P only: no derivative kick
    # the body starts to roll: the D term opposes the angular acceleration
    accelerating = rc.update((2.0, 0.0, 0.0), (0.4, 0.0, 0.0), DT)[0]
    assert accelerating == pytest.approx(0.05 * 1.6 - 0.002 * 0.4 / DT)


def test_rate_feed_forward():
    rc = RateControl(((0.0, 0.0, 0.0),) * 3, feed_forward=(0.1, 0.0, 0.0))
    assert rc.update((2.0, 0.0, 0.0), (2.0, 0.0, 0.0), DT)[0] == pytest.approx(0.2)


def test_rate_integrator_freezes_while_the_mixer_saturates():
    rc = RateControl()
    for _ in range(50):
        rc.update((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT, freeze_integral=True)
    assert rc.integrals == (0.0, 0.0, 0.0)
    rc.update((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    assert rc.integrals[0] > 0.0


def test_rate_loop_rejects_nan_gyro():
    rc = RateControl()
    good = rc.update((0.5, 0.0, 0.0), (0.0, 0.0, 0.0), DT)
    assert rc.update((0.5, 0.0, 0.0), (math.nan, 0.0, 0.0), DT) == good


# -- attitude loop ---------------------------------------------------------------------------
def test_attitude_loop_signs():
    ac = AttitudeControl((6.0, 6.0, 3.0), yaw_weight=0.5, rate_limits=(10.0, 10.0, 10.0))
    level = quat_from_euler(0.0, 0.0, 0.0)
    p, q, r = ac.update(quat_from_euler(0.1, 0.0, 0.0), level)
    assert p == pytest.approx(6.0 * 0.1, rel=0.01) and abs(q) < 1e-9 and abs(r) < 1e-9
    p, q, r = ac.update(quat_from_euler(0.0, -0.1, 0.0), level)
    assert q == pytest.approx(-0.6, rel=0.01) and abs(p) < 1e-9
    p, q, r = ac.update(quat_from_euler(0.0, 0.0, 0.2), level)
    assert r == pytest.approx(3.0 * 0.2, rel=0.02) and abs(p) < 1e-9 and abs(q) < 1e-9


def test_attitude_yaw_error_across_pi_takes_the_short_way():
    ac = AttitudeControl((6.0, 6.0, 3.0), yaw_weight=1.0, rate_limits=(10.0, 10.0, 10.0))
    r = ac.update(quat_from_euler(0.0, 0.0, -3.0), quat_from_euler(0.0, 0.0, 3.0))[2]
    assert r > 0      # from +3 rad to -3 rad: 0.28 rad clockwise through pi
    assert r == pytest.approx(3.0 * (2 * math.pi - 6.0), rel=0.02)


def test_attitude_tilt_is_corrected_directly_with_reduced_yaw_priority():
    """Reduced attitude (PX4): with a low yaw weight the roll/pitch rates turn the thrust axis
    straight onto the desired one, whatever the yaw error."""
    ac = AttitudeControl((6.0, 6.0, 3.0), yaw_weight=0.3, rate_limits=(50.0, 50.0, 50.0))
    tilt, yaw_err = 0.3, 1.0
    p, q, r = ac.update(quat_from_euler(tilt, 0.0, yaw_err), quat_from_euler(0.0, 0.0, 0.0))
    # the desired thrust axis leans toward yaw_err + 90 deg: the rotation axis is at yaw_err
    assert math.atan2(q, p) == pytest.approx(yaw_err, abs=0.15)
    assert math.hypot(p, q) == pytest.approx(6.0 * tilt, rel=0.1)
    assert r == pytest.approx(3.0 * yaw_err, rel=0.15)      # MC_YAW_P kept despite the weight
    # with full yaw weight the same error is one combined rotation: the tilt path differs
    pf, qf, _ = AttitudeControl((6.0, 6.0, 3.0), yaw_weight=1.0, rate_limits=(50.0,) * 3).update(
        quat_from_euler(tilt, 0.0, yaw_err), quat_from_euler(0.0, 0.0, 0.0))
    assert abs(math.atan2(qf, pf) - yaw_err) > 0.2


def test_attitude_rate_limits():
    ac = AttitudeControl((20.0, 20.0, 20.0), yaw_weight=1.0, rate_limits=(1.0, 2.0, 0.5))
    p, q, r = ac.update(quat_from_euler(1.0, 1.0, 1.0), quat_from_euler(0.0, 0.0, 0.0))
    assert abs(p) <= 1.0 and abs(q) <= 2.0 and abs(r) <= 0.5


def test_euler_quaternion_round_trip():
    for angles in [(0.1, -0.2, 0.3), (-0.5, 0.4, -2.5), (0.0, 0.0, math.pi - 0.01)]:
        assert quat_to_euler(quat_from_euler(*angles)) == pytest.approx(angles)


# -- thrust.py: eqs. 13, 17, 18 ---------------------------------------------------------------
def test_north_acceleration_at_yaw_zero_pitches_nose_down():
    sp = attitude_from_acceleration(1.0, 0.0, 0.0, 0.0)
    assert sp.pitch < 0 and abs(sp.roll) < 1e-12
    assert sp.pitch == pytest.approx(-math.atan(1.0 / G))


def test_north_acceleration_at_yaw_ninety_rolls():
    # nose east: north is to the vehicle's left, so it must roll left (negative)
    sp = attitude_from_acceleration(1.0, 0.0, 0.0, math.pi / 2)
    assert sp.roll < 0 and abs(sp.pitch) < 1e-12
    sp = attitude_from_acceleration(0.0, 1.0, 0.0, 0.0)       # east at yaw 0: roll right
    assert sp.roll > 0


@pytest.mark.parametrize("acc", [(1.0, 0.5, 0.0), (-2.0, 1.0, -1.0), (0.3, -2.5, 1.5)])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_setpoint_inverts_the_eq13_model(acc, yaw):
    """The attitude and thrust produce exactly the demanded acceleration (eq. 13, any yaw)."""
    hover = 0.5
    sp = attitude_from_acceleration(*acc, yaw, thr_hover=hover, tilt_max=80 * DEG)
    specific_thrust = sp.thrust / hover * G
    assert acceleration_from_attitude(sp.roll, sp.pitch, yaw, specific_thrust) == pytest.approx(acc, abs=1e-9)


def test_tilt_limit_binds_and_keeps_the_vertical_demand():
    sp = attitude_from_acceleration(20.0, 0.0, 0.0, 0.0, tilt_max=30 * DEG)
    tilt = math.acos(math.cos(sp.roll) * math.cos(sp.pitch))
    assert tilt == pytest.approx(30 * DEG)
    specific_thrust = sp.thrust / 0.5 * G
    a = acceleration_from_attitude(sp.roll, sp.pitch, 0.0, specific_thrust)
    assert a[2] == pytest.approx(0.0, abs=1e-9)              # still holds height
    assert a[0] == pytest.approx(G * math.tan(30 * DEG))     # as much north as the tilt allows
    assert sp.acc_ne_used[0] == pytest.approx(a[0])


def test_thrust_compensates_tilt_and_hover_is_the_hover_command():
    assert attitude_from_acceleration(0.0, 0.0, 0.0, 0.0, thr_hover=0.45).thrust == pytest.approx(0.45)
    sp = attitude_from_acceleration(G * math.tan(20 * DEG), 0.0, 0.0, 0.0, thr_hover=0.45)
    assert sp.thrust == pytest.approx(0.45 / math.cos(20 * DEG))
    assert attitude_from_acceleration(0.0, 0.0, -G, 0.0, thr_hover=0.5, thr_max=0.9).thrust == 0.9


def test_setpoint_quaternion_matches_the_angles():
    sp = attitude_from_acceleration(1.0, -2.0, 0.5, 1.0)
    assert quat_to_euler(sp.q) == pytest.approx((sp.roll, sp.pitch, sp.yaw))


# -- horizontal loop ------------------------------------------------------------------------
def test_horizontal_loop_moves_toward_the_error_and_uses_feed_forward():
    hc = HorizontalControl(1.0, (2.0, 0.0, 0.0), pos_i=0.0)
    a = hc.update((1.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), DT)
    assert a == pytest.approx((2.0, 0.0))
    hc.reset()
    # on the target's velocity with no error: only the acceleration feed-forward remains
    a = hc.update((0.0, 0.0), (0.5, 0.5), (0.5, 0.5), (0.0, -0.3), DT)
    assert a == pytest.approx((0.0, -0.3))
    assert hc.vel_sp == pytest.approx((0.5, 0.5))


def test_horizontal_limits_keep_direction():
    hc = HorizontalControl(10.0, (10.0, 0.0, 0.0), pos_i=0.0, vel_max=1.0, acc_max=2.0)
    a_n, a_e = hc.update((3.0, 4.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), DT)
    assert math.hypot(a_n, a_e) == pytest.approx(2.0)
    assert a_e / a_n == pytest.approx(4.0 / 3.0)
    assert math.hypot(*hc.vel_sp) == pytest.approx(1.0)


def test_position_integrator_only_inside_its_zone():
    hc = HorizontalControl(1.0, (1.0, 0.0, 0.0), pos_i=1.0, pos_i_zone=0.2)
    for _ in range(100):
        hc.update((0.5, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), DT)
    assert hc.vel_sp == pytest.approx((0.5, 0.0))           # far: no integration
    for _ in range(100):
        hc.update((0.1, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), DT)
    assert hc.vel_sp[0] > 0.1 + 0.03                          # near: integrates


# -- altitude loop (eqs. 14-16) ------------------------------------------------------------------
def test_vision_depth_and_height_are_the_pinhole_relations():
    assert vision_depth(32.0, 160.0, 0.2) == pytest.approx(1.0)
    assert vision_height(32.0, 160.0, 0.2, 0.2, -0.1) == pytest.approx(math.cos(0.2) * math.cos(0.1))


def test_altitude_loop_below_setpoint_demands_up_acceleration():
    ac = AltitudeControl((4.0, 0.0, 2.0))
    ac.update(1.0, 0.0, DT, height_sp=1.0)                   # setpoint initialised at 1 m
    u_z = ac.update(0.8, 0.0, DT, height_sp=1.0)
    assert u_z < 0                                              # NED: up is negative
    assert u_z == pytest.approx(-4.0 * 0.2, rel=0.05)


def test_size_law_agrees_with_the_rangefinder_near_the_setpoint():
    """Eq. 16 (corrected): the size error scaled by f L / eps^2 is the height error, linearised."""
    f, length = 160.0, 0.2
    vision_only = AltitudeControl((4.0, 0.0, 0.0), vision_weight=1.0, focal_px=f, target_length_m=length)
    range_only = AltitudeControl((4.0, 0.0, 0.0), vision_weight=0.0, focal_px=f, target_length_m=length)
    true_height = 0.97
    eps = f * length / true_height                              # what the camera sees, level
    for ac in (vision_only, range_only):
        ac.update(1.0, 0.0, DT, height_sp=1.0)                    # setpoint initialised at 1 m
    u_vis = vision_only.update(true_height, 0.0, DT, height_sp=1.0, target_size_px=eps)
    u_rng = range_only.update(true_height, 0.0, DT, height_sp=1.0, target_size_px=eps)
    assert u_vis < 0 and u_rng < 0
    assert u_vis == pytest.approx(u_rng, rel=0.05)               # first order in the 3 % error
    assert vision_only.vision_height == pytest.approx(true_height)


def test_vision_height_corrects_for_tilt():
    f, length = 160.0, 0.2
    ac = AltitudeControl((4.0, 0.0, 0.0), vision_weight=1.0, focal_px=f, target_length_m=length)
    roll = 20 * DEG
    eps = f * length / (1.0 / math.cos(roll))                  # exactly at 1 m height, tilted: longer depth
    ac.update(1.0, 0.0, DT, height_sp=1.0)
    u = ac.update(1.0, 0.0, DT, height_sp=1.0, target_size_px=eps, roll=roll)
    assert u == pytest.approx(0.0, abs=1e-9)
    assert ac.vision_height == pytest.approx(1.0)


def test_take_off_setpoint_ramps_at_the_climb_limit():
    ac = AltitudeControl(vel_max_up=0.5, sp_acc=100.0)
    for _ in range(250):                                        # 1 s
        ac.update(0.0, 0.0, DT, height_sp=1.0)
    assert ac.setpoint == pytest.approx(0.5, abs=0.01)          # bounded by err_max too: 0.5 m


def test_landing_descends_at_the_descent_rate():
    ac = AltitudeControl(sp_acc=100.0, err_max=5.0)
    for k in range(250):
        ac.update(1.0 - 0.3 * k * DT, -0.3, DT, height_sp=None, descend_rate=0.3)
    assert ac.setpoint == pytest.approx(1.0 - 0.3, abs=0.01)


# -- params and cascade ------------------------------------------------------------------
def test_params_have_names_ranges_docs_and_defaults_inside_them():
    for f in fields(ControlParams):
        assert len(f.name) <= 16, f.name
        assert f.name == f.name.upper()
        lo, hi = f.metadata["range"]
        assert lo <= getattr(ControlParams(), f.name) <= hi
        assert f.metadata["doc"]
    assert ControlParams().MPC_TILTMAX_AIR == pytest.approx(30 * DEG)


def test_bad_params_name_the_source_and_the_field():
    with pytest.raises(ValueError, match="vehicle.toml.*MPC_XY_P"):
        ControlParams.from_mapping({"MPC_XY_P": -1.0}, "vehicle.toml")
    with pytest.raises(ValueError, match="vehicle.toml.*MC_BOGUS"):
        ControlParams.from_mapping({"MC_BOGUS": 1.0}, "vehicle.toml")
    with pytest.raises(ValueError, match="MC_ROLL_P"):
        ControlParams(MC_ROLL_P=math.nan)
    assert ControlParams.from_mapping({"MPC_XY_P": 2}, "x.toml").MPC_XY_P == 2.0


def _hover_input(**kw):
    base = dict(q=(1.0, 0.0, 0.0, 0.0), roll=0.0, pitch=0.0, yaw=0.0, rates=(0.0, 0.0, 0.0),
                vel_ned=(0.0, 0.0, 0.0), height=1.0, climb_rate=0.0, target_size_px=None)
    base.update(kw)
    return ControlInput(**base)


def test_cascade_hover_gives_the_hover_command_on_every_motor():
    c = Cascade(ControlParams(MPC_THR_HOVER=0.47), Mixer.from_geometry(frame_rotors("plus", 0.05), 0.006))
    motors, status = c.update(DT, _hover_input(), ControlSetpoint("hold", height_sp=1.0))
    assert motors == pytest.approx((0.47,) * 4)
    assert status.thrust_sp == pytest.approx(0.47) and not status.saturated


def test_cascade_north_error_pitches_down_through_the_front_motor():
    c = Cascade(ControlParams(), Mixer.from_geometry(frame_rotors("plus", 0.05), 0.006))
    motors, status = c.update(DT, _hover_input(), ControlSetpoint("hold", pos_err_ne=(1.0, 0.0), height_sp=1.0))
    assert status.acc_sp_ne[0] > 0 and status.pitch_sp < 0 and status.rates_sp[1] < 0
    assert motors[0] > motors[2]           # back motor up, front down: nose goes down


def test_cascade_thrust_cut_and_level_mode():
    c = Cascade(ControlParams(), Mixer.from_geometry(frame_rotors("x", 0.05), 0.006))
    motors, status = c.update(DT, _hover_input(), ControlSetpoint("hold", thrust_cut=True))
    assert motors == (0.0,) * 4 and status.thrust_sp == 0.0
    _m, status = c.update(DT, _hover_input(), ControlSetpoint("level", pos_err_ne=(5.0, 5.0), height_sp=1.0))
    assert status.acc_sp_ne == (0.0, 0.0) and status.roll_sp == 0.0 and status.pitch_sp == 0.0
    with pytest.raises(ValueError, match="horizontal"):
        c.update(DT, _hover_input(), ControlSetpoint("orbit"))


def test_control_package_imports_nothing_of_sitl_or_groundstation():
    root = Path(control.__file__).parent
    for path in root.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            for name in names:
                top = name.split(".")[0]
                if name == "mavio.jit":
                    continue     # the numba switch: no I/O, no MAVLink (the control loops stay I/O-free)
                assert top not in ("sitl", "groundstation", "mavio", "pymavlink"), f"{path.name} imports {name}"


@pytest.mark.parametrize("bad", [dict(height=math.nan), dict(rates=(0.0, math.inf, 0.0)), dict(q=(math.nan, 0, 0, 0))])
def test_cascade_holds_the_last_command_on_a_bad_sample(bad):
    c = Cascade(ControlParams(), Mixer.from_geometry(frame_rotors("plus", 0.05), 0.006))
    sp = ControlSetpoint("hold", pos_err_ne=(0.2, 0.0), height_sp=1.0)
    good, status = c.update(DT, _hover_input(), sp)
    again, status_bad = c.update(DT, _hover_input(**bad), sp)
    assert again == good and status_bad is status and c.rejected == 1
    assert all(math.isfinite(v) for v in c.update(DT, _hover_input(), sp)[0])
    assert c.update(0.0, _hover_input(), sp)[0] == c.update(-1.0, _hover_input(), sp)[0]
