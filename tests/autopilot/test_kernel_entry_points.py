"""The autopilot's kernel sets after enable() (APCAM9): KERNELS holds each kernel's compiled entry
point (mavio.jit.KernelSet(entry_points=True): no type resolution a call), and the filter and the
cascade run through them exactly as through the dispatchers: bit for bit."""
import random

import pytest

from autopilot.control import Cascade, ControlParams, Mixer, frame_rotors
from autopilot.control import kernels as control_kernels
from autopilot.estimation import Ekf, EkfParams, ekf_kernels, frenet_kernel
from mavio.jit import entry_point

from .test_aiding_kernels import _same
from .test_cascade_command import _estimate
from .test_control_kernels import _inputs
from .test_target_delay import weaving
from .test_ekf import Sim

pytestmark = pytest.mark.skipif(ekf_kernels._compile() is None, reason="numba not available")


@pytest.mark.parametrize("module", [ekf_kernels, control_kernels, frenet_kernel], ids=lambda m: m.__name__)
def test_enable_leaves_the_entry_points(monkeypatch, module):
    monkeypatch.setattr(module, "KERNELS", None)
    assert module.enable()
    for name, k in module.KERNELS.items():
        assert not hasattr(k, "overloads"), name          # not a dispatcher
        assert entry_point(k) is k, name                  # (idempotent: a second enable() the same)
    assert module.enable()


def test_the_filter_through_the_entry_points_is_the_one_through_the_dispatchers(monkeypatch):
    monkeypatch.setattr(ekf_kernels, "KERNELS", None)
    assert ekf_kernels.enable()
    entries, dispatchers = ekf_kernels.KERNELS, ekf_kernels._compile()
    a, b = Ekf(EkfParams()), Ekf(EkfParams())
    sa, sb = Sim(a, weaving, seed=3), Sim(b, weaving, seed=3)
    for _ in range(1500):                     # 6 s: alignment, flow, range, magnetometer and the camera
        monkeypatch.setattr(ekf_kernels, "KERNELS", entries)
        sa.step()
        monkeypatch.setattr(ekf_kernels, "KERNELS", dispatchers)
        sb.step()
    _same(a, b)
    assert a.counters["target_accepted"] > 20 and a.counters["flow_accepted"] > 100


def test_the_cascade_through_the_entry_points_is_the_one_through_the_dispatchers(monkeypatch):
    monkeypatch.setattr(control_kernels, "KERNELS", None)
    assert control_kernels.enable()
    cascades = []
    for kernel_set in (control_kernels.KERNELS, control_kernels._compile()):
        monkeypatch.setattr(control_kernels, "KERNELS", kernel_set)
        c = Cascade(ControlParams(), Mixer.from_geometry(frame_rotors("plus", 0.05), 0.0086))
        assert c.use_kernel()
        cascades.append(c)
    fast, ref = cascades
    rng = random.Random(9)
    for k in range(1500):
        inp, sp = _inputs(rng, k)
        est = _estimate(inp)
        size = inp.target_size_px
        if k % 4 == 0:                        # the whole step (a camera sample), else outer + inner
            assert fast.command(0.004, est, size, sp) == ref.command(0.004, est, size, sp), k
        else:
            assert fast.outer_step(0.004, est, size, sp) == ref.outer_step(0.004, est, size, sp), k
            assert fast.inner_step(0.004, est.q, est.rates) == ref.inner_step(0.004, est.q, est.rates), k
    assert fast.status == ref.status
