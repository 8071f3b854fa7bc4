"""Benchmark of the vehicle physics step (prints figures, asserts nothing).

Compares, in the same process:
* ``Multirotor.step`` (plain floats + math, RK4, rotors, drag, ground logic) at 1 kHz;
* a naive numpy RK4 of the same equations on small arrays (the style the BRIEF measured
  at about 103 us a step);
* the wind (Dryden) sample and the battery step, which the SITL calls at the same rate.

Run: .venv/bin/python bench/bench_physics.py [--steps N]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from sitl.battery import Battery
from sitl.dynamics import Multirotor, command_for_omega, hover_omega
from sitl.vehicle import load_vehicle
from sitl.wind import WindModel


def best_of(repeats: int, fn, steps: int) -> float:
    """Best wall time per call [s] over ``repeats`` runs of ``steps`` calls."""
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn(steps)
        best = min(best, (time.perf_counter() - start) / steps)
    return best


def numpy_rk4_factory(cfg, gravity):
    """The same rigid body + rotor + drag equations, written the naive numpy way."""
    J = np.diag([cfg.ixx, cfg.iyy, cfg.izz])
    J_inv = np.linalg.inv(J)
    pos = np.array([[r.x, r.y, 0.0] for r in cfg.rotors])
    spin = np.array([r.spin for r in cfg.rotors], dtype=float)
    lin = np.array(cfg.drag_linear)
    rot = np.array(cfg.drag_rotor)
    quad = np.array(cfg.drag_quadratic)
    g = np.array([0.0, 0.0, gravity])

    def rotation(q):
        w, x, y, z = q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])

    def f(state, speeds, wind):
        v, q, w = state[3:6], state[6:10], state[10:13]
        thrusts = cfg.k_thrust * speeds ** 2
        forces = np.zeros((len(speeds), 3))
        forces[:, 2] = -thrusts
        torque = np.cross(pos, forces).sum(axis=0)
        torque[2] += np.sum(-spin * cfg.k_torque * speeds ** 2)
        R = rotation(q)
        u = R.T @ (v - wind)
        drag = -(lin + rot * speeds.sum() + quad * np.abs(u)) * u
        F = drag + np.array([0.0, 0.0, -thrusts.sum()])
        dv = R @ F / cfg.mass + g
        omega_quat = np.array([0.0, *w])
        qw, qx, qy, qz = q
        L = np.array([[qw, -qx, -qy, -qz], [qx, qw, -qz, qy], [qy, qz, qw, -qx],
                      [qz, -qy, qx, qw]])
        dq = 0.5 * L @ omega_quat
        dw = J_inv @ (torque - np.cross(w, J @ w))
        return np.concatenate([v, dv, dq, dw])

    def step(state, speeds, setpoint, dt, wind):
        decay_half = math.exp(-0.5 * dt / cfg.motor_tau)
        decay = math.exp(-dt / cfg.motor_tau)
        mid = setpoint + (speeds - setpoint) * decay_half
        end = setpoint + (speeds - setpoint) * decay
        k1 = f(state, speeds, wind)
        k2 = f(state + 0.5 * dt * k1, mid, wind)
        k3 = f(state + 0.5 * dt * k2, mid, wind)
        k4 = f(state + dt * k3, end, wind)
        state = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        state[6:10] /= np.linalg.norm(state[6:10])
        return state, end

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    steps, repeats = args.steps, args.repeats

    vehicle_cfg = load_vehicle()
    cfg = vehicle_cfg.airframe
    g = 9.80665
    w_hover = hover_omega(cfg, g)
    cmd = command_for_omega(cfg, w_hover)
    commands = (cmd * 1.01, cmd * 0.99, cmd * 1.01, cmd * 0.99)
    wind = (0.4, 0.2, 0.0)
    dt = 0.001

    vehicle = Multirotor(cfg, g)

    def run_float(n):
        vehicle.set_state(position=(0.0, 0.0, -50.0), velocity=(0.0, 0.0, 0.0),
                          quaternion=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0),
                          motor_speeds=(w_hover,) * 4)
        step = vehicle.step
        for _ in range(n):
            step(dt, commands, wind)

    np_step = numpy_rk4_factory(cfg, g)
    np_setpoint = np.array([cfg.omega_max * math.sqrt(c) for c in commands])
    np_wind = np.array(wind)

    def run_numpy(n):
        state = np.zeros(13)
        state[2] = -50.0
        state[6] = 1.0
        speeds = np.full(4, w_hover)
        for _ in range(n):
            state, speeds = np_step(state, speeds, np_setpoint, dt, np_wind)

    def run_bare_loop(n):
        x = 0.0
        for _ in range(n):
            x += 1.0

    wind_model = WindModel(rng=1, steady=wind, gust=0.3)

    def run_wind(n):
        sample = wind_model.sample
        for _ in range(n):
            sample(dt, 1.0)

    battery = Battery(vehicle_cfg.battery)

    def run_battery(n):
        bstep = battery.step
        for _ in range(n):
            bstep(dt, 5.0)

    # A short check that the two implementations integrate the same motion.
    run_float(200)
    state = np.zeros(13); state[2] = -50.0; state[6] = 1.0
    speeds = np.full(4, w_hover)
    for _ in range(200):
        state, speeds = np_step(state, speeds, np_setpoint, dt, np_wind)
    gap = max(abs(a - b) for a, b in zip(vehicle.position + vehicle.quaternion,
                                         list(state[0:3]) + list(state[6:10])))

    t_float = best_of(repeats, run_float, steps)
    t_numpy = best_of(repeats, run_numpy, max(steps // 10, 100))
    t_bare = best_of(repeats, run_bare_loop, steps)
    t_wind = best_of(repeats, run_wind, steps)
    t_batt = best_of(repeats, run_battery, steps)

    print("physics step (RK4, 4 rotors, drag, ground), dt = 1 ms, CPython, best of "
          f"{repeats}")
    print(f"  float + math (Multirotor.step): {t_float * 1e6:8.2f} us/step  "
          f"{1.0 / t_float:10.0f} steps/s  real-time factor at 1 kHz {1e-3 / t_float:6.1f}")
    print(f"  naive numpy RK4 (baseline)    : {t_numpy * 1e6:8.2f} us/step  "
          f"{1.0 / t_numpy:10.0f} steps/s")
    print(f"  ratio numpy / float           : {t_numpy / t_float:8.1f} x")
    print(f"  bare Python loop iteration    : {t_bare * 1e6:8.3f} us")
    print(f"  implementations agree to      : {gap:.2e} (position m / quaternion) after 200 steps")
    print(f"  wind sample (Dryden)          : {t_wind * 1e6:8.2f} us")
    print(f"  battery step                  : {t_batt * 1e6:8.2f} us")


if __name__ == "__main__":
    main()
