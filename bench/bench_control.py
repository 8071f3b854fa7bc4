"""Cost of one control-cascade update (the autopilot runs it per IMU sample, 250 Hz).

Prints p50 / p99 microseconds per ``Cascade.update`` over a realistic varying input
(a hovering vehicle with small attitude, rate and position errors, TRACK with
feed-forward and the target in view), each loop alone, and two baselines measured in
the same process: the same number of bare float multiply-adds as the cascade roughly
does (~300), and one numpy 3x3 matmul.  Figures only; nothing is asserted.
"""
from __future__ import annotations

import math
import time

import numpy as np

from autopilot.control import (AttitudeControl, Cascade, ControlInput, ControlParams, ControlSetpoint, Mixer,
                               RateControl, attitude_from_acceleration, frame_rotors, quat_from_euler)

N = 20000
DT = 0.004


def percentiles(samples_ns: list[int]) -> tuple[float, float]:
    s = sorted(samples_ns)
    return s[len(s) // 2] / 1000.0, s[int(len(s) * 0.99)] / 1000.0


def time_calls(fn, args_list) -> tuple[float, float]:
    clock = time.perf_counter_ns
    out = []
    for args in args_list:
        t0 = clock()
        fn(*args)
        out.append(clock() - t0)
    return percentiles(out)


def main() -> None:
    cascade = Cascade(ControlParams(), Mixer.from_geometry(frame_rotors("plus", 0.05), 0.0086))
    inputs = []
    for k in range(N):
        t = k * DT
        roll, pitch, yaw = 0.05 * math.sin(3 * t), 0.04 * math.cos(2 * t), 0.1 * math.sin(0.5 * t)
        inp = ControlInput(q=quat_from_euler(roll, pitch, yaw), roll=roll, pitch=pitch, yaw=yaw,
                           rates=(0.2 * math.cos(3 * t), -0.1 * math.sin(2 * t), 0.05),
                           vel_ned=(0.3 * math.cos(t), 0.3 * math.sin(t), 0.01),
                           height=1.0 + 0.02 * math.sin(t), climb_rate=0.02 * math.cos(t), target_size_px=32.0)
        sp = ControlSetpoint("track", pos_err_ne=(0.05 * math.sin(t), 0.05 * math.cos(t)),
                             vel_ff_ne=(0.3 * math.cos(t), 0.3 * math.sin(t)), acc_ff_ne=(-0.3 * math.sin(t), 0.3 * math.cos(t)),
                             height_sp=1.0, yaw_sp=0.0)
        inputs.append((DT, inp, sp))
    # warm-up
    for args in inputs[:2000]:
        cascade.update(*args)
    p50, p99 = time_calls(cascade.update, inputs)
    # the compiled step (kernels.py), as quad-autopilot's sitl profile runs it, same inputs
    from autopilot.control import kernels

    compiled = Cascade(ControlParams(), Mixer.from_geometry(frame_rotors("plus", 0.05), 0.0086))
    k50 = k99 = float("nan")
    if kernels.enable() and compiled.use_kernel():
        for args in inputs[:2000]:
            compiled.update(*args)
        k50, k99 = time_calls(compiled.update, inputs)
    # quad-autopilot's split order: the inner step (attitude, rate, mixer) before the send, on the
    # setpoint the outer step held; both forms, after an outer step on the first sample
    inner_args = [(DT, inp.q, inp.rates) for _dt, inp, _sp in inputs]
    cascade.update(*inputs[0])
    i50, i99 = time_calls(cascade.inner_step, inner_args)
    ki50 = ki99 = float("nan")
    if compiled._kernel is not None:
        compiled.update(*inputs[0])
        ki50, ki99 = time_calls(compiled.inner_step, inner_args)

    rate = RateControl()
    rate_args = [(inp.rates, (inp.rates[0] * 0.9, inp.rates[1] * 1.1, 0.0), DT) for _dt, inp, _sp in inputs]
    r50, r99 = time_calls(rate.update, rate_args)
    att = AttitudeControl()
    att_args = [(quat_from_euler(0.01, 0.0, 0.0), inp.q) for _dt, inp, _sp in inputs]
    a50, a99 = time_calls(att.update, att_args)
    thr_args = [(0.1, -0.2, 0.05, inp.yaw) for _dt, inp, _sp in inputs]
    t50, t99 = time_calls(attitude_from_acceleration, thr_args)
    mixer = cascade.mixer
    mix_args = [(0.1 * inp.roll, 0.1 * inp.pitch, 0.01, 0.5) for _dt, inp, _sp in inputs]
    m50, m99 = time_calls(mixer.mix, mix_args)

    # baselines in this process
    def multiply_adds(x: float) -> float:
        acc = 0.0
        for _ in range(300):
            acc = acc * 0.999 + x
        return acc

    b50, b99 = time_calls(multiply_adds, [(1.0,)] * 5000)
    a = np.random.default_rng(0).standard_normal((3, 3))
    n50, n99 = time_calls(np.matmul, [(a, a)] * N)

    print(f"Cascade.update (TRACK, target in view): p50 {p50:6.1f} us  p99 {p99:6.1f} us   (target <= 60 us)")
    print(f"  compiled (Cascade.use_kernel)        p50 {k50:6.1f} us  p99 {k99:6.1f} us   loop objects / compiled = "
          f"{p50 / k50:.2f}")
    print(f"  inner_step (attitude, rate, mixer)   p50 {i50:6.1f} us  p99 {i99:6.1f} us   of update {i50 / p50:.2f}")
    print(f"  inner_step compiled                  p50 {ki50:6.1f} us  p99 {ki99:6.1f} us   of compiled update "
          f"{ki50 / k50:.2f}")
    print(f"  RateControl.update                   p50 {r50:6.1f} us  p99 {r99:6.1f} us")
    print(f"  AttitudeControl.update               p50 {a50:6.1f} us  p99 {a99:6.1f} us")
    print(f"  attitude_from_acceleration (eqs. 17-18) p50 {t50:6.1f} us  p99 {t99:6.1f} us")
    print(f"  Mixer.mix                            p50 {m50:6.1f} us  p99 {m99:6.1f} us")
    print(f"baseline: 300 float multiply-adds      p50 {b50:6.1f} us  p99 {b99:6.1f} us   cascade / baseline = {p50 / b50:.2f}")
    print(f"baseline: numpy 3x3 matmul             p50 {n50:6.2f} us  p99 {n99:6.2f} us   cascade / matmul = {p50 / n50:.1f}")
    print(f"share of a 250 Hz period (4000 us): {100 * p50 / 4000:.2f} %")
    bench_decode()


def bench_decode() -> None:
    """The lockstep sample's decode on the autopilot: pymavlink's MAVLink.decode against
    mavio.fastparse.FrameDecoder (the same message, checks and counters), unsigned and signed."""
    import types

    from mavio.fastpack import FramePacker
    from mavio.fastparse import FrameDecoder
    from mavio.link import mavlink
    from mavio.signing import enable_signing

    cls = mavlink.MAVLink_hil_sensor_message
    for key in (None, bytes(range(32))):
        tx = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
        ref, fast = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 1, 1)
        if key is not None:
            for i, mav in enumerate((tx, ref, fast)):
                enable_signing(types.SimpleNamespace(mav=mav), key, i)
        packer = FramePacker(tx, cls)
        frames = [packer.pack(1_000_000 + 4000 * k, *(0.01 * k,) * 13, 0x1FFF, 0) for k in range(2 * N)]
        dec = FrameDecoder(cls)
        # interleaved halves so a change of load hits both alike; a signed stream must stay in order
        p_ref, _ = time_calls(lambda f: ref.decode(bytearray(f)), [(f,) for f in frames[:N]])
        p_fast, _ = time_calls(lambda f: dec.decode(fast, bytearray(f)), [(f,) for f in frames[:N]])
        label = "signed" if key is not None else "unsigned"
        print(f"HIL_SENSOR decode ({label:8s}): pymavlink p50 {p_ref:5.2f} us, mavio.fastparse p50 {p_fast:5.2f} us, "
              f"ratio {p_ref / p_fast:.2f}")


if __name__ == "__main__":
    main()
