"""Closed-loop flights of the Cascade on true state (no estimator, no sensors).

The physics is ``sitl.dynamics.Multirotor`` loaded from the vehicle files
(sitl/vehicles/plus100g.toml, quadx100g.toml).  1 kHz physics, 250 Hz control, and the motor command
computed from sample k is applied from sample k+1 on (one-sample delay, as in lockstep).
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from autopilot.control import (Cascade, ControlInput, ControlParams, ControlSetpoint, Mixer, frame_rotors,
                               quat_to_euler)
from sitl.dynamics import Multirotor
from sitl.vehicle import DEFAULT_VEHICLE, load_vehicle

GRAVITY = 9.80665
PHYSICS_DT = 0.001
CONTROL_EVERY = 4          # 250 Hz


def make_vehicle(frame="plus"):
    """(physics, rotors, hover command, k_Q/k_T, description) of the frame's default vehicle file."""
    name = "quadx100g.toml" if frame == "x" else "plus100g.toml"
    cfg = load_vehicle(Path(DEFAULT_VEHICLE).with_name(name)).airframe
    rotors = tuple((r.x, r.y, r.spin) for r in cfg.rotors)
    # the autopilot's own airframe description must agree with the simulated vehicle
    arm = math.hypot(rotors[0][0], rotors[0][1])
    for mine, sims in zip(frame_rotors(frame, arm), rotors):
        assert mine == pytest.approx(sims, abs=1e-12), f"{name}: rotor {mine} != {sims}"
    hover = cfg.mass * GRAVITY / cfg.max_thrust
    return Multirotor(cfg), rotors, hover, cfg.k_torque / cfg.k_thrust, f"sitl.dynamics.Multirotor {name}"


class Flight:
    """Cascade + physics, true state, one-sample command delay."""

    def __init__(self, frame="plus", params=None, start_yaw=0.0):
        self.body, rotors, hover, yaw_ratio, self.physics = make_vehicle(frame)
        self.body.reset(0.0, 0.0, 0.0, start_yaw)
        self.params = params or ControlParams().with_values(MPC_THR_HOVER=hover)
        self.cascade = Cascade(self.params, Mixer.from_geometry(rotors, yaw_ratio))
        self.commands = (0.0,) * len(rotors)
        self.time = 0.0
        self.status = None
        self.rotors = rotors
        self.wind_ned = (0.0, 0.0, 0.0)

    def state(self):
        b = self.body
        roll, pitch, yaw = quat_to_euler(b.quaternion)
        return ControlInput(q=b.quaternion, roll=roll, pitch=pitch, yaw=yaw, rates=b.rates,
                            vel_ned=b.velocity, height=-b.position[2], climb_rate=-b.velocity[2],
                            target_size_px=None)

    def run(self, seconds, setpoint_fn, on_sample=None, command_override=None):
        steps = int(round(seconds / PHYSICS_DT))
        for _ in range(steps // CONTROL_EVERY):
            inp = self.state()
            sp = setpoint_fn(self.time, inp)
            new_commands, self.status = self.cascade.update(PHYSICS_DT * CONTROL_EVERY, inp, sp)
            if command_override is not None:
                new_commands = command_override(new_commands)
            for _ in range(CONTROL_EVERY):
                self.body.step(PHYSICS_DT, self.commands, self.wind_ned)   # last sample's command
                self.time += PHYSICS_DT
            self.commands = new_commands
            if on_sample is not None:
                on_sample(self.time, self.state(), self.status, new_commands)


def _hold(flight, north=0.0, east=0.0, height=1.0, yaw=0.0):
    def setpoint(_t, _inp):
        pn, pe, _pd = flight.body.position
        return ControlSetpoint("hold", pos_err_ne=(north - pn, east - pe), height_sp=height, yaw_sp=yaw)
    return setpoint


def _take_off(flight, height=1.0, seconds=6.0):
    flight.run(seconds, _hold(flight, height=height))


# ---------------------------------------------------------------------------------------------
def test_take_off_to_one_metre_and_hover_within_a_centimetre():
    flight = Flight()
    heights = []
    flight.run(3.0, lambda t, inp: ControlSetpoint("level", height_sp=1.0))
    flight.run(5.0, _hold(flight), on_sample=lambda t, s, st, c: heights.append((t, s.height)))
    assert not flight.body.landed
    peak = max(h for _t, h in heights)
    assert peak < 1.10, f"take-off overshoot to {peak:.3f} m ({flight.physics})"
    late = [h for t, h in heights if t > 6.0]
    worst = max(abs(h - 1.0) for h in late)
    assert worst < 0.01, f"hover error {worst * 100:.2f} cm ({flight.physics})"
    # level and still
    s = flight.state()
    assert abs(s.roll) < math.radians(1) and abs(s.pitch) < math.radians(1)
    assert math.hypot(*flight.body.position[:2]) < 0.05


def test_horizontal_step_in_hold_settles_with_limited_overshoot():
    flight = Flight()
    _take_off(flight)
    north = []
    flight.run(6.0, _hold(flight, north=1.0), on_sample=lambda t, s, st, c: north.append((t, flight.body.position[0])))
    peak = max(n for _t, n in north)
    assert peak < 1.15, f"overshoot {100 * (peak - 1):.1f} % ({flight.physics})"
    settle = [t for t, n in north if abs(n - 1.0) > 0.05]
    assert settle and settle[-1] - north[0][0] < 3.0, "not within 5 cm of the step after 3 s"
    assert abs(north[-1][1] - 1.0) < 0.01
    assert abs(flight.body.position[1]) < 0.02 and abs(-flight.body.position[2] - 1.0) < 0.03


def _circle(t, radius=1.0, speed=1.0):
    w = speed / radius
    pos = (radius * math.cos(w * t), radius * math.sin(w * t))
    vel = (-speed * math.sin(w * t), speed * math.cos(w * t))
    acc = (-speed * w * math.cos(w * t), -speed * w * math.sin(w * t))
    return pos, vel, acc


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_tracks_a_target_on_a_one_metre_circle_at_one_metre_per_second(frame):
    flight = Flight(frame)
    _take_off(flight)
    t0 = flight.time
    errors = []

    def track(t, _inp):
        pos, vel, acc = _circle(t - t0)
        pn, pe, _ = flight.body.position
        return ControlSetpoint("track", pos_err_ne=(pos[0] - pn, pos[1] - pe), vel_ff_ne=vel, acc_ff_ne=acc,
                               height_sp=1.0, yaw_sp=0.0)

    def record(t, _s, _st, _c):
        pos, _v, _a = _circle(t - t0)
        pn, pe, _ = flight.body.position
        if t - t0 > 6.0:
            errors.append((pos[0] - pn) ** 2 + (pos[1] - pe) ** 2)

    flight.run(16.0, track, on_sample=record)
    rms = math.sqrt(sum(errors) / len(errors))
    assert rms < 0.05, f"tracking RMS {rms * 100:.1f} cm ({flight.physics})"
    assert abs(-flight.body.position[2] - 1.0) < 0.05


def test_twenty_degree_roll_step():
    flight = Flight()
    _take_off(flight)
    rolls = []
    step = math.radians(20.0)

    def roll_step(_t, _inp):
        return ControlSetpoint("level", height_sp=1.0, attitude_ff=(step, 0.0))

    flight.run(0.6, roll_step, on_sample=lambda t, s, st, c: rolls.append((t, s.roll)))
    t0 = rolls[0][0]
    peak = max(r for _t, r in rolls)
    assert peak < step * 1.15, f"roll overshoot {math.degrees(peak):.1f} deg"
    rise = next(t for t, r in rolls if r > 0.9 * step) - t0
    assert rise < 0.25, f"roll rise time {rise:.3f} s"
    late = [r for t, r in rolls if t - t0 > 0.4]
    assert max(abs(r - step) for r in late) < math.radians(1.5)


def test_motor_saturation_keeps_attitude():
    """Full-throttle climb demand plus a 20 deg roll step: the mixer gives up collective, not attitude."""
    params = ControlParams().with_values(MPC_ACC_UP_MAX=15.0, MPC_Z_ERR_MAX=5.0, MPC_Z_VEL_MAX_UP=5.0,
                                         MPC_Z_SP_ACC=10.0)
    flight = Flight()
    _take_off(flight)
    flight.cascade.set_params(params.with_values(MPC_THR_HOVER=flight.params.MPC_THR_HOVER))
    step = math.radians(20.0)
    samples = []
    flight.run(0.5, lambda _t, _i: ControlSetpoint("level", height_sp=20.0, attitude_ff=(step, 0.0)),
               on_sample=lambda t, s, st, c: samples.append((s, st, c)))
    assert all(st.thrust_sp == pytest.approx(1.0) for _s, st, _c in samples[10:]), "collective not at its limit"
    assert sum(st.saturated for _s, st, _c in samples) > len(samples) // 2, "the mixer never saturated"
    assert max(max(c) for _s, _st, c in samples) == pytest.approx(1.0)
    late = [s for s, _st, _c in samples[75:]]           # after 0.3 s
    assert max(abs(s.roll - step) for s in late) < math.radians(3.0)
    assert max(abs(s.pitch) for s in late) < math.radians(3.0)
    assert max(abs(s.yaw) for s in late) < math.radians(5.0)
    assert samples[-1][0].climb_rate > 2.0, "the collective was given up entirely"


def test_hold_rejects_a_steady_wind():
    """The paper's 0.45 / 0.15 m/s wind (Fig. 10): the position integrator removes the offset."""
    flight = Flight()
    _take_off(flight)
    flight.wind_ned = (0.45, 0.15, 0.0)
    offsets = []
    flight.run(12.0, _hold(flight), on_sample=lambda t, s, st, c: offsets.append(math.hypot(*flight.body.position[:2])))
    # the stiff default position loops (issue 5 tuning) hold the first push to a few mm
    assert max(offsets) > 0.002, "the wind did not push the vehicle: the test would prove nothing"
    assert max(offsets[-500:]) < min(0.01, 0.25 * max(offsets)), \
        f"offset {max(offsets[-500:]) * 100:.2f} cm after 10 s of wind (peak {max(offsets) * 100:.2f} cm)"
