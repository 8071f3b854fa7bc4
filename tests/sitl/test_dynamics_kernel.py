"""The compiled physics step (``Multirotor.advance`` through ``sitl.dynamics_kernel``) against
the reference ``Multirotor.step``: the same flight, step for step, to round-off.

Flights cover what the kernel repeats of the reference: lift-off from the ground, drag
with wind, battery sag (voltage ratio), a failed rotor, tilted manoeuvres, touchdown and
rest on the ground, and the quad-X frame.
"""
import math
from pathlib import Path

import pytest

from sitl import dynamics_kernel
from sitl.dynamics import Multirotor, command_for_omega, hover_omega
from sitl.vehicle import DEFAULT_VEHICLE, load_vehicle

pytestmark = pytest.mark.skipif(dynamics_kernel.KERNEL is None, reason="numba not available")


def _state(m):
    return (*m.position, *m.velocity, *m.quaternion, *m.rates, *m.specific_force, *m.acceleration_ned,
            m.thrust, *m.torque, *m.motor_speeds, float(m.landed))


def _fly(frame: str, seconds: float = 6.0):
    name = "quadx100g.toml" if frame == "x" else "plus100g.toml"
    cfg = load_vehicle(Path(DEFAULT_VEHICLE).with_name(name)).airframe
    ref, fast = Multirotor(cfg), Multirotor(cfg)
    hover = command_for_omega(cfg, hover_omega(cfg))
    n = len(cfg.rotors)
    worst = 0.0
    saw_air = saw_ground_again = False
    for k in range(int(seconds * 250)):
        t = k * 0.004
        if t < 1.0:
            cmds = [hover * 1.3] * n                       # lift off
        elif t < 3.0:                                      # manoeuvre: roll and pitch
            d = 0.08 * math.sin(3.0 * t)
            cmds = [min(1.0, max(0.0, hover * (1.0 + d * (1 if i % 2 else -1) + 0.05 * math.cos(5 * t + i))))
                    for i in range(n)]
        elif t < 4.5:
            cmds = [hover * 0.7] * n                       # sink to the ground
        else:
            cmds = [0.0] * n                               # rest
        wind = (0.5 * math.sin(0.7 * t), -0.3, 0.1 * math.cos(t))
        scale = [1.0] * n
        if 2.0 < t < 2.5:
            scale[1] = 0.2                                 # a failing rotor
        ratio = 1.0 - 0.05 * t / seconds                   # battery sag
        for _ in range(4):
            ref.step(0.001, cmds, wind, scale, ratio)
        fast.advance(4, 0.001, cmds, wind, scale, ratio)
        a, b = _state(ref), _state(fast)
        worst = max(worst, max(abs(x - y) / (1.0 + abs(x)) for x, y in zip(a, b)))
        saw_air |= ref.height > 0.2
        saw_ground_again |= saw_air and ref.landed
    assert saw_air and saw_ground_again
    return worst


@pytest.mark.parametrize("frame", ["plus", "x"])
def test_compiled_step_follows_the_reference(frame):
    assert _fly(frame) < 1e-12


def test_advance_validates_like_step():
    cfg = load_vehicle().airframe
    m = Multirotor(cfg)
    with pytest.raises(ValueError, match="NaN"):
        m.advance(4, 0.001, [0.5, float("nan"), 0.5, 0.5])
    with pytest.raises(ValueError, match="motor commands"):
        m.advance(4, 0.001, [0.5] * 3)
    with pytest.raises(ValueError, match="dt"):
        m.advance(4, 0.0, [0.5] * 4)
    with pytest.raises(ValueError, match="wind"):
        m.advance(4, 0.001, [0.5] * 4, (float("inf"), 0.0, 0.0))


def test_state_moved_between_advances_is_honoured():
    """advance keeps the state in the kernel's array between calls; a state set (or stepped)
    in between must reach the kernel all the same."""
    cfg = load_vehicle().airframe
    hover = command_for_omega(cfg, hover_omega(cfg))
    cmds = [hover * 1.1] * 4
    moved, fresh = Multirotor(cfg), Multirotor(cfg)
    for _ in range(50):
        moved.advance(4, 0.001, cmds)
    for m in (moved, fresh):
        m.set_state(position=(1.0, 2.0, -3.0), velocity=(0.5, 0.0, -0.2), quaternion=(1.0, 0.0, 0.0, 0.0),
                    rates=(0.1, -0.2, 0.05), motor_speeds=[hover_omega(cfg)] * 4)
        m.advance(4, 0.001, cmds)
    assert _state(moved) == _state(fresh)
    moved.step(0.001, cmds)            # the reference path moves the state too
    fresh.step(0.001, cmds)
    moved.advance(4, 0.001, cmds)
    fresh.advance(4, 0.001, cmds)
    assert _state(moved) == _state(fresh)
