"""The compiled tick (``sitl.tick`` over ``sitl.tick_kernel``) against the Python models it
replaces (``Simulation._advance_models``, ``_sense_models``): the same seed gives the same
flight, bit for bit, over thousands of ticks of random commands, arming, gusty wind, a weak
rotor, noise scales, and failures and fault biases switching on and off (the ticks that
need the Python models take them, and hand the state back)."""
import math
import random

import numpy as np
import pytest

from sitl import tick_kernel
from sitl.simulation import Simulation
from sitl.tick import CompiledTick
from sitl.vehicle import load_vehicle
from sitl.world import load_world

PYTHON_FORMS = {"period": tick_kernel.period, "sense": tick_kernel.sense}


def _sim(tick_kernels):
    sim = Simulation(load_vehicle(), load_world(), seed=7)
    sim.compiled_tick = False
    sim.warm()
    sim.params.set("SIM_CAM_FAIL", 1.0)        # no frames: the camera is not what is compared here
    if tick_kernels is not None:
        sim._compiled = CompiledTick(sim, tick_kernels)
    return sim


def _state(sim):
    dyn, bat, imu = sim.dynamics, sim.battery, sim.imu
    return (dyn.position, dyn.velocity, dyn.quaternion, dyn.rates, dyn.specific_force, dyn.acceleration_ned,
            dyn.motor_speeds, dyn.landed, dyn.thrust, dyn.torque, bat.voltage, bat.current, bat.consumed_mah, bat.soc,
            imu.temperature, imu.bias(), sim.target.position, sim.time_usec)


# (tick, parameter, value): failures and biases on and off, noise, a weak rotor, held temperature
_EVENTS = [(300, "SIM_GUST", 0.6), (400, "SIM_WIND_N", 0.8), (700, "SIM_IMU_FAIL", 2.0), (760, "SIM_IMU_FAIL", 0.0),
           (800, "SIM_MAG_FAIL", 3.0), (820, "SIM_FAIL_BIAS", 0.05), (900, "SIM_MAG_FAIL", 0.0),
           (1000, "SIM_NOISE_SCALE", 2.5), (1100, "SIM_MOT2_EFF", 0.7), (1200, "SIM_IMU_FAIL", 1.0),
           (1210, "SIM_IMU_FAIL", 0.0), (1300, "SIM_MAG_DIST_N", 0.05), (1400, "SIM_IMU_BIAS_X", 0.3),
           (1450, "SIM_IMU_FAIL", 3.0), (1500, "SIM_IMU_FAIL", 0.0), (1600, "SIM_MAG_FAIL", 2.0),
           (1650, "SIM_MAG_FAIL", 0.0), (1700, "SIM_NOISE_SCALE", 0.0), (1800, "SIM_NOISE_SCALE", 1.0),
           (1900, "SIM_MOT2_EFF", 1.0), (2000, "held temperature", 31.0), (2100, "held temperature", None)]


def _fly(a, b, ticks=3000, seed=11):
    rnd = random.Random(seed)
    events = {k: (name, v) for k, name, v in _EVENTS}
    armed = False
    compiled_ticks = 0
    for k in range(ticks):
        if k in events:
            name, v = events[k]
            for sim in (a, b):
                if name == "held temperature":
                    sim.imu.temperature_c = v
                else:
                    sim.params.set(name, v)
        if k == 100:
            armed = True
        elif k == 2600:
            armed = False                          # falls back to the ground
        elif k == 2800:
            armed = True
        base = 0.62 if k < 1500 else 0.5
        cmds = tuple(min(1.2, max(-0.1, base + rnd.gauss(0.0, 0.05))) for _ in range(4)) + (0.0,) * 12
        if k % 97 == 0:
            cmds = (math.nan,) + cmds[1:]          # a NaN command stops its motor in both
        oa, ob = a.sample(), b.sample()
        assert oa.hil_sensor == ob.hil_sensor, k
        assert oa.battery == ob.battery, k
        compiled_ticks += b.imu.in_kernel
        a.prepare()
        b.prepare()
        a.advance(cmds, armed)
        b.advance(cmds, armed)
        assert _state(a) == _state(b), k
    return compiled_ticks


@pytest.mark.skipif(tick_kernel._compile() is None, reason="numba not available")
def test_compiled_tick_is_the_models_bit_for_bit():
    a, b = _sim(None), _sim(tick_kernel._compile())
    used = _fly(a, b)
    assert used > 2000                              # most ticks took the compiled path
    assert a.dynamics.height > 0.0 or a.dynamics.landed


def test_python_form_of_the_kernels_is_the_models_bit_for_bit():
    a, b = _sim(None), _sim(PYTHON_FORMS)
    assert _fly(a, b, ticks=1500) > 1000


def test_refused_input_raises_as_the_models_do():
    sim = _sim(PYTHON_FORMS)
    sim.sample()
    with pytest.raises(ValueError, match="motor commands"):
        sim.advance((0.5, 0.5), True)
    sim.thrust_scale[0] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        sim.advance((0.5,) * 4, True)
    sim.thrust_scale[0] = 1.0
    sim.advance((0.5,) * 4, True)                   # and carries on
    sim.field_ned = (math.nan, 0.0, 0.0)
    with pytest.raises(ValueError, match="field_ned"):
        sim.sample()


def test_a_freeze_after_compiled_ticks_repeats_the_last_compiled_reading():
    sim = _sim(PYTHON_FORMS)
    for _ in range(5):
        last = sim.sample().hil_sensor
        sim.advance((0.0,) * 4, False)
    sim.params.set("SIM_IMU_FAIL", 2.0)
    sim.params.set("SIM_MAG_FAIL", 2.0)
    frozen = sim.sample().hil_sensor
    assert (frozen.xacc, frozen.zgyro, frozen.xmag, frozen.zmag) == (last.xacc, last.zgyro, last.xmag, last.zmag)


def test_the_draws_are_the_streams_own():
    """A NormalStream read through reserve/skip gives the draws take() gives, across batches."""
    from sitl.sensors.failure import NormalStream

    a, b = NormalStream(np.random.default_rng(3), batch=50), NormalStream(np.random.default_rng(3), batch=50)
    got, want = [], []
    for k in range(40):
        n = 12 if k % 3 else 3
        arr, i = b.reserve(n)
        got += arr[i:i + n].tolist()
        b.skip(n)
        want += a.take(n)
        if k % 5 == 0:
            want.append(a.next())
            got.append(b.next())
    assert got == want


def test_the_python_tick_switch(monkeypatch):
    """$QUADTRACK_SITL_PYTHON_TICK=1 (the A/B switch): the models' tick and the echo as the message."""
    from mavio.link import mavlink
    from sitl.link import AutopilotLink
    from sitl.simulation import PYTHON_TICK_ENV

    monkeypatch.setenv(PYTHON_TICK_ENV, "1")
    sim = Simulation(load_vehicle(), load_world(), seed=7)
    sim.sample()
    assert sim._compiled is None and not sim.imu.in_kernel
    link = AutopilotLink("udpin:127.0.0.1:0")
    try:
        enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        m = link.mav.decode(bytearray(enc.hil_actuator_controls_encode(4000, [0.5] * 16, 129, 1).pack(enc)))
        assert isinstance(m, mavlink.MAVLink_hil_actuator_controls_message) and link.link.lone_decoder is None
    finally:
        link.link.close()
    monkeypatch.delenv(PYTHON_TICK_ENV)
    sim = Simulation(load_vehicle(), load_world(), seed=7)
    sim.sample()
    assert (sim._compiled is not None) == (tick_kernel.KERNELS is not None)


def test_an_emptying_battery_is_the_models_bit_for_bit():
    """The state of charge through 0 (the OCV curve's clamped ends), the voltage sagging with it."""
    forms = tick_kernel._compile() or PYTHON_FORMS
    a, b = _sim(None), _sim(forms)
    for sim in (a, b):
        sim.battery.reset(0.0008)
    compiled = 0
    for k in range(400):
        assert a.sample().hil_sensor == b.sample().hil_sensor
        compiled += b.imu.in_kernel
        for sim in (a, b):
            sim.advance((0.7,) * 4, k > 20)
        assert _state(a) == _state(b), k
    assert a.battery.soc == 0.0 and compiled == 400
