"""Acceptance tests of the vehicle physics (issue 2): sitl.dynamics on the packaged vehicles."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.dynamics import (AirframeConfig, Multirotor, RotorConfig, command_for_omega,
                           hover_omega, omega_for_command)
from sitl.vehicle import VEHICLES_DIR, load_vehicle

G = 9.80665
DT = 0.001


@pytest.fixture(scope="module")
def plus() -> AirframeConfig:
    return load_vehicle().airframe


@pytest.fixture(scope="module")
def quadx() -> AirframeConfig:
    return load_vehicle(VEHICLES_DIR / "quadx100g.toml").airframe


def no_drag(cfg: AirframeConfig) -> AirframeConfig:
    return dataclasses.replace(cfg, drag_linear=(0.0, 0.0, 0.0), drag_rotor=(0.0, 0.0, 0.0),
                               drag_quadratic=(0.0, 0.0, 0.0))


def hovering(cfg: AirframeConfig, height: float = 1.0, gravity: float = G):
    """A vehicle in the air with its rotors at the exact hover speed, and the hover command."""
    vehicle = Multirotor(cfg, gravity)
    w_hover = hover_omega(cfg, gravity)
    vehicle.set_state(position=(0.0, 0.0, -height), motor_speeds=(w_hover,) * len(cfg.rotors))
    return vehicle, command_for_omega(cfg, w_hover)


def rotate(q, v):
    """R(q) v for a body->NED quaternion, written independently of the module (numpy)."""
    w, x, y, z = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return r @ np.asarray(v)


# ----------------------------------------------------------------------------- hover
@pytest.mark.parametrize("name", ["plus", "quadx"])
def test_exact_hover_stays_within_a_millimetre_for_10_s(name, request):
    cfg = request.getfixturevalue(name)
    vehicle, cmd = hovering(cfg, height=1.0)
    assert 0.45 < cmd < 0.55            # thrust-to-weight about 2 -> hover command about 0.5
    worst = 0.0
    for _ in range(10_000):
        vehicle.step(DT, (cmd,) * 4)
        pn, pe, pd = vehicle.position
        worst = max(worst, math.dist((pn, pe, pd), (0.0, 0.0, -1.0)))
    assert worst < 1e-3
    assert not vehicle.landed
    assert vehicle.specific_force == pytest.approx((0.0, 0.0, -G), abs=1e-6)


# ----------------------------------------------------------------------------- free fall
def test_free_fall_matches_half_g_t_squared_then_rests_on_the_ground(plus):
    vehicle = Multirotor(no_drag(plus))
    vehicle.set_state(position=(0.3, -0.2, -1.0))
    assert not vehicle.landed
    t_contact = math.sqrt(2.0 * 1.0 / G)
    t = 0.0
    while t + DT < t_contact:
        vehicle.step(DT, (0.0,) * 4)
        t += DT
        assert vehicle.position[2] == pytest.approx(-1.0 + 0.5 * G * t * t, abs=1e-9)
        assert vehicle.velocity[2] == pytest.approx(G * t, abs=1e-9)
        assert vehicle.specific_force == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
        assert not vehicle.landed
    for _ in range(500):
        vehicle.step(DT, (0.0,) * 4)
        assert vehicle.position[2] <= 0.0
    assert vehicle.landed
    assert vehicle.position == pytest.approx((0.3, -0.2, 0.0))
    assert vehicle.velocity == (0.0, 0.0, 0.0)
    assert vehicle.specific_force == pytest.approx((0.0, 0.0, -G))


# ----------------------------------------------------------------------------- rigid body
def test_torque_free_spin_keeps_angular_momentum_and_energy():
    # An asymmetric body spinning mostly about its unstable intermediate axis tumbles:
    # a demanding check of the Euler equations and the quaternion kinematics.
    cfg = AirframeConfig(mass=0.1, ixx=4.0e-5, iyy=7.0e-5, izz=9.0e-5,
                         rotors=tuple(RotorConfig(x, y, s) for x, y, s in
                                      ((-0.05, 0, 1), (0, 0.05, -1), (0.05, 0, 1), (0, -0.05, -1))),
                         k_thrust=1.25e-7, k_torque=1.08e-9, motor_tau=0.03, omega_min=300.0,
                         omega_max=1980.0, drag_linear=(0.0, 0.0, 0.0), frame="plus")
    vehicle = Multirotor(cfg, gravity=0.0)
    q0 = (math.cos(0.3), math.sin(0.3) * 0.6, math.sin(0.3) * 0.0, math.sin(0.3) * 0.8)
    vehicle.set_state(position=(0.0, 0.0, -5.0), quaternion=q0, rates=(0.4, 3.0, -0.7))
    inertia = np.array([cfg.ixx, cfg.iyy, cfg.izz])

    def invariants():
        w = np.array(vehicle.rates)
        return rotate(vehicle.quaternion, inertia * w), 0.5 * float(w @ (inertia * w))

    l0, e0 = invariants()
    rates_seen = []
    for i in range(10_000):
        vehicle.step(DT, (0.0,) * 4)
        if i % 1000 == 0:
            rates_seen.append(vehicle.rates)
    l1, e1 = invariants()
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-6
    assert abs(e1 - e0) / e0 < 1e-6
    # It really tumbled (the body rates changed a lot), so the check was not trivial.
    assert max(abs(r[1] - 3.0) for r in rates_seen) > 1.0
    assert vehicle.position == pytest.approx((0.0, 0.0, -5.0))


# ----------------------------------------------------------------------------- rotor signs
# Expected signs of (roll, pitch, yaw) acceleration when motor i alone speeds up, from the
# frame description and the derivation in sitl/dynamics.py: thrust on the right rolls left
# (negative roll), thrust in front pitches the nose up (positive pitch), a CW rotor's
# reaction torque yaws the body CCW (negative yaw).
PLUS_SIGNS = {1: (0, -1, -1),    # back, CW
              2: (-1, 0, +1),    # right, CCW
              3: (0, +1, -1),    # front, CW
              4: (+1, 0, +1)}    # left, CCW
QUADX_SIGNS = {1: (-1, +1, +1),  # front-right, CCW
               2: (+1, -1, +1),  # rear-left, CCW
               3: (+1, +1, -1),  # front-left, CW
               4: (-1, -1, -1)}  # rear-right, CW


@pytest.mark.parametrize("name,signs", [("plus", PLUS_SIGNS), ("quadx", QUADX_SIGNS)])
@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_raising_one_motor_gives_the_expected_rotation(name, signs, motor, request):
    cfg = request.getfixturevalue(name)
    vehicle, cmd = hovering(cfg, height=2.0)
    commands = [cmd] * 4
    commands[motor - 1] = cmd * 1.2
    for _ in range(20):
        vehicle.step(DT, commands)
    rates = vehicle.rates
    largest = max(abs(r) for r in rates)
    assert largest > 1e-3
    for axis, expected in enumerate(signs[motor]):
        if expected == 0:     # only the gyroscopic coupling (I_a - I_b) w_a w_b feeds it
            assert abs(rates[axis]) < 1e-3 * largest
        else:
            assert rates[axis] * expected > 0.0, (axis, rates)


def test_losing_the_front_motor_pitches_the_nose_down(plus):
    vehicle, cmd = hovering(plus, height=2.0)
    for _ in range(30):
        vehicle.step(DT, (cmd,) * 4, thrust_scale=(1.0, 1.0, 0.0, 1.0))
    assert vehicle.rates[1] < -0.1
    assert vehicle.velocity[2] > 0.0          # it lost a quarter of its lift: sinking


def test_yaw_torque_from_spin_direction(plus):
    # All four at hover but the CW pair faster: net CCW (negative) yaw, no roll/pitch.
    vehicle, cmd = hovering(plus, height=2.0)
    for _ in range(50):
        vehicle.step(DT, (cmd * 1.1, cmd, cmd * 1.1, cmd))
    p, q, r = vehicle.rates
    assert r < -1e-3
    assert abs(p) < 1e-9 and abs(q) < 1e-9
    assert vehicle.torque[2] < 0.0


# ----------------------------------------------------------------------------- motor map
def test_command_map_and_motor_lag(plus):
    w_max, w_min = plus.omega_max, plus.omega_min
    assert omega_for_command(plus, 0.0) == 0.0
    assert omega_for_command(plus, 1e-6) == w_min            # ESC idle
    assert omega_for_command(plus, 1.0) == w_max
    assert omega_for_command(plus, 2.0) == w_max             # clamped
    for cmd in (0.1, 0.25, 0.5, 0.9):                        # thrust linear in command
        thrust = plus.k_thrust * omega_for_command(plus, cmd) ** 2
        assert thrust == pytest.approx(cmd * plus.k_thrust * w_max ** 2)
        assert command_for_omega(plus, omega_for_command(plus, cmd)) == pytest.approx(cmd)
    assert omega_for_command(plus, 0.5, voltage_ratio=0.9) == pytest.approx(0.9 * w_max * math.sqrt(0.5))

    vehicle = Multirotor(plus)
    vehicle.step(plus.motor_tau, (1.0,) * 4)                 # one time constant
    assert vehicle.motor_speeds[0] == pytest.approx(w_max * (1 - math.exp(-1)))
    vehicle.set_state(motor_speeds=(1000.0,) * 4)
    for _ in range(int(10 * plus.motor_tau / DT)):
        vehicle.step(DT, (0.0,) * 4)
    assert max(vehicle.motor_speeds) < 1000.0 * math.exp(-9.0)


def test_low_voltage_lowers_thrust(plus):
    full, cmd = hovering(plus, height=2.0)
    sagged, _ = hovering(plus, height=2.0)
    for _ in range(500):
        full.step(DT, (cmd,) * 4, voltage_ratio=1.0)
        sagged.step(DT, (cmd,) * 4, voltage_ratio=0.9)
    assert abs(full.velocity[2]) < 1e-9
    assert sagged.velocity[2] > 0.05                     # sinking


def test_current_grows_with_rotor_speed(plus):
    vehicle, cmd = hovering(plus)
    hover_current = vehicle.total_current(3.8)
    assert 2.0 < hover_current < 10.0                   # a 100 g quad on 1S: a few amperes
    vehicle.set_state(motor_speeds=(plus.omega_max,) * 4)
    assert vehicle.total_current(3.8) > 2.0 * hover_current
    vehicle.set_state(motor_speeds=(0.0,) * 4)
    assert vehicle.total_current(3.8) == pytest.approx(plus.avionics_current)


# ----------------------------------------------------------------------------- wind
def test_in_steady_wind_the_air_relative_velocity_goes_to_zero(plus):
    vehicle, cmd = hovering(plus, height=3.0)
    wind = (1.0, -0.5, 0.0)
    dt = 0.002
    for _ in range(int(60.0 / dt)):
        vehicle.step(dt, (cmd,) * 4, wind)
    relative = [v - w for v, w in zip(vehicle.velocity, wind)]
    assert math.hypot(*relative) < 1e-2
    roll, pitch, _ = vehicle.euler()
    assert abs(roll) < 1e-9 and abs(pitch) < 1e-9       # drag acts at the centre of mass
    assert vehicle.position[2] == pytest.approx(-3.0, abs=1e-6)
    assert vehicle.position[0] > 30.0                   # it drifted downwind


def test_drag_opposes_air_relative_motion(plus):
    vehicle, cmd = hovering(plus, height=3.0)
    vehicle.set_state(velocity=(2.0, 0.0, 0.0))
    vehicle.step(DT, (cmd,) * 4)
    assert vehicle.specific_force[0] < 0.0              # decelerating: body x force < 0
    assert vehicle.acceleration_ned[0] < 0.0
    # The documented drag law: D_x = -(c_lin + k_rot sum w + c_quad |u|) u.
    u = vehicle.velocity[0]
    expected = -(plus.drag_linear[0] + plus.drag_rotor[0] * sum(vehicle.motor_speeds)
                 + plus.drag_quadratic[0] * abs(u)) * u / plus.mass
    assert vehicle.specific_force[0] == pytest.approx(expected, rel=1e-9)
    # Air moving with the vehicle: no drag at all.
    vehicle.step(DT, (cmd,) * 4, wind_ned=vehicle.velocity)
    assert vehicle.specific_force[0] == pytest.approx(0.0, abs=1e-12)


def test_custom_hexarotor_hovers(plus):
    # A six-rotor custom frame: the dynamics are not tied to four motors.
    arm = 0.08
    rotors = tuple(RotorConfig(arm * math.cos(k * math.pi / 3), arm * math.sin(k * math.pi / 3),
                               1 if k % 2 == 0 else -1) for k in range(6))
    hexa = dataclasses.replace(plus, rotors=rotors, frame="custom", mass=0.2)
    vehicle, cmd = hovering(hexa, height=1.0)
    for _ in range(2000):
        vehicle.step(DT, (cmd,) * 6)
    assert vehicle.position == pytest.approx((0.0, 0.0, -1.0), abs=1e-9)
    assert vehicle.rates == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert vehicle.total_current(3.8) > 0.0


# ----------------------------------------------------------------------------- ground
def test_never_below_the_ground_and_rests_landed(plus):
    rng = np.random.default_rng(7)
    vehicle = Multirotor(plus)
    vehicle.set_state(position=(0.0, 0.0, -2.0))
    deepest = -math.inf
    commands = (0.0,) * 4
    for i in range(6000):
        if i >= 1500 and i % 150 == 0:
            commands = tuple(rng.uniform(0.0, 0.8, 4))   # random, often tumbling
        if i >= 5000:
            commands = (0.0,) * 4
        vehicle.step(DT, commands)
        deepest = max(deepest, vehicle.position[2])
        if vehicle.landed:
            assert vehicle.position[2] == 0.0
            assert vehicle.specific_force == pytest.approx((0.0, 0.0, -G))
    assert deepest <= 0.0
    for _ in range(3000):                                # let any flight end
        vehicle.step(DT, (0.0,) * 4)
    assert vehicle.landed
    assert vehicle.position[2] == 0.0
    roll, pitch, _ = vehicle.euler()
    assert roll == 0.0 and pitch == 0.0


def test_takes_off_only_above_hover(plus):
    vehicle = Multirotor(plus)
    hover_cmd = command_for_omega(plus, hover_omega(plus))
    for _ in range(2000):
        vehicle.step(DT, (hover_cmd * 0.95,) * 4)
        assert vehicle.landed and vehicle.position == (0.0, 0.0, 0.0)
        assert vehicle.specific_force == pytest.approx((0.0, 0.0, -G))
    for _ in range(1000):
        vehicle.step(DT, (hover_cmd * 1.2,) * 4)
    assert not vehicle.landed
    assert vehicle.position[2] < -0.05
    assert vehicle.velocity[2] < 0.0


def test_specific_force_at_rest_on_the_ground(plus):
    vehicle = Multirotor(plus)
    vehicle.reset(pn=1.0, pe=2.0, yaw=1.0)
    vehicle.step(DT, (0.0,) * 4)
    assert vehicle.landed
    assert vehicle.specific_force == pytest.approx((0.0, 0.0, -G))
    for _ in range(200):
        vehicle.step(DT, (0.3,) * 4)                     # spinning, below hover
    assert vehicle.specific_force == pytest.approx((0.0, 0.0, -G))
    assert vehicle.euler()[2] == pytest.approx(1.0)


def test_touchdown_levels_the_vehicle(plus):
    vehicle = Multirotor(plus)
    tilt = 0.2
    vehicle.set_state(position=(0.0, 0.0, -0.05),
                      quaternion=(math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0),
                      velocity=(0.5, 0.0, 0.5))
    for _ in range(200):
        vehicle.step(DT, (0.0,) * 4)
    assert vehicle.landed
    assert vehicle.quaternion == pytest.approx((1.0, 0.0, 0.0, 0.0))
    assert vehicle.velocity == (0.0, 0.0, 0.0)


# ----------------------------------------------------------------------------- bad input
def test_bad_inputs_are_clear_errors(plus):
    vehicle = Multirotor(plus)
    with pytest.raises(ValueError, match="NaN"):
        vehicle.step(DT, (0.5, math.nan, 0.5, 0.5))
    with pytest.raises(ValueError, match="thrust scale 2"):
        vehicle.step(DT, (0.5,) * 4, thrust_scale=(1.0, math.nan, 1.0, 1.0))
    with pytest.raises(ValueError, match="4 motor commands"):
        vehicle.step(DT, (0.5, 0.5, 0.5))
    with pytest.raises(ValueError, match="dt"):
        vehicle.step(0.0, (0.5,) * 4)
    with pytest.raises(ValueError, match="wind"):
        vehicle.step(DT, (0.5,) * 4, (math.inf, 0.0, 0.0))
    with pytest.raises(ValueError, match="position"):
        vehicle.set_state(position=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match="triangle"):
        dataclasses.replace(plus, izz=plus.ixx + plus.iyy + 1e-6)
