"""Cascade.command (the lockstep path: the estimate's fields straight into the compiled step, the
status built when read) against Cascade.update(control_input(est, size), sp): bit for bit."""
import math
import random

import pytest

from autopilot.control import Cascade, ControlParams, ControlSetpoint, Mixer, frame_rotors
from autopilot.control import kernels
from autopilot.estimation.types import FlightEstimate
from autopilot.navigator import control_input

from .test_control_kernels import KERNELS, _inputs


def _estimate(inp) -> FlightEstimate:
    """A FlightEstimate (the filter's reused record) carrying the ControlInput's values."""
    e = FlightEstimate()
    e.q, e.roll, e.pitch, e.yaw, e.rates, e.vel_ned = inp.q, inp.roll, inp.pitch, inp.yaw, inp.rates, inp.vel_ned
    e.height = inp.height
    return e


def _pair(compiled: bool):
    cascades = []
    for _ in range(2):
        c = Cascade(ControlParams(), Mixer.from_geometry(frame_rotors("plus", 0.05), 0.0086))
        if compiled:
            assert c.use_kernel()
        cascades.append(c)
    return cascades


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=pytest.mark.skipif(
    KERNELS is None, reason="numba not available"))])
def test_command_is_update_bit_for_bit(monkeypatch, compiled):
    if compiled:
        monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    ref, fast = _pair(compiled)
    rng = random.Random(5)
    for k in range(2500):
        inp, sp = _inputs(rng, k)
        est = _estimate(inp)
        if k % 97 == 13:                    # a NaN: the held-command path
            est.vel_ned = (math.nan, est.vel_ned[1], est.vel_ned[2])
        if k == 1200:
            ref.reset()
            fast.reset()
        if k == 1800:
            sp = ControlSetpoint("hold", thrust_cut=True)
        size = inp.target_size_px
        m_ref, s_ref = ref.update(0.004, control_input(est, size), sp)
        if k % 3:
            _ = fast.status          # reading the status in between changes nothing
        m_fast, thrust = fast.command(0.004, est, size, sp)
        assert m_fast == m_ref, k
        assert thrust == s_ref.thrust_sp, k
        if k % 5 == 0:
            assert fast.status == s_ref, k
    assert fast.rejected == ref.rejected > 0
    assert fast.status == ref.status


@pytest.mark.skipif(KERNELS is None, reason="numba not available")
def test_status_after_command_then_update(monkeypatch):
    """The two entry points share the compiled step's state: mixing them changes nothing."""
    monkeypatch.setattr(kernels, "KERNELS", KERNELS)
    ref, fast = _pair(True)
    rng = random.Random(9)
    for k in range(600):
        inp, sp = _inputs(rng, k)
        est = _estimate(inp)
        inp = control_input(est, inp.target_size_px)      # climb rate = -v_down, as command reads it
        m_ref, s_ref = ref.update(0.004, inp, sp)
        if k % 2:
            m_fast, s_fast = fast.update(0.004, inp, sp)
        else:
            m_fast, _thrust = fast.command(0.004, est, inp.target_size_px, sp)
            s_fast = fast.status
        assert m_fast == m_ref and s_fast == s_ref, k
