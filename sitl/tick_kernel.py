"""The simulator's tick compiled with numba: one call for the IMU period's physics, motor
current and battery, one for the IMU and magnetometer readings of the sample.

The Python models stay the reference and the path for everything else (``sitl.tick`` decides
per tick): ``Multirotor.advance`` + ``Multirotor.total_current`` + ``Battery.step`` are
``period``; ``Imu.sample`` + ``Magnetometer.sample`` (no failure, no fault bias, no held
temperature) are ``sense``: the same arithmetic, statement for statement and in the same
order, over arrays, so the results are the same doubles (``tests/sitl/test_tick_kernel.py``
holds them equal over thousands of ticks, bit for bit). The normal draws are the models'
own streams (``NormalStream``'s numpy block, read at its index): the same seed gives the
same flight whichever path ran.

Arrays (float64):

* ``s``, ``w``: the physics kernel's state and rotor speeds (``sitl.dynamics_kernel``);
* ``B`` battery: ``B_CONSUMED`` [A s], ``B_VPOL`` [V], ``B_CURRENT`` [A], ``B_VOLTAGE`` [V],
  ``B_SOC0``; ``BC`` its constants (``battery_constants``), ``ocv`` the per-cell curve;
* ``I`` IMU state: time since power-up, die temperature, the six bias walks, the last six
  outputs (what a later FREEZE repeats); ``IC`` its constants (``imu_constants``);
* ``MV`` magnetometer inputs (``mag_inputs``), ``M`` its last three outputs;
* ``O`` the sample: ax, ay, az, gx, gy, gz, mx, my, mz, temperature.

``period`` and ``sense`` check their inputs before they move anything and return a status
(0: done); on any other the caller runs the Python models, which raise the usual errors.
"""
from __future__ import annotations

import math

from mavio.jit import KernelSet
from sitl.dynamics_kernel import _advance as _physics
from sitl.dynamics_kernel import quat_dcm as _dcm

__all__ = ["KERNELS", "enable", "warm", "period", "sense", "battery_constants", "imu_constants",
           "N_BATTERY", "N_IMU", "N_MAG_IN", "N_OUT", "B_CONSUMED", "B_VPOL", "B_CURRENT", "B_VOLTAGE", "B_SOC0",
           "OK", "BAD_INPUT"]

OK = 0
BAD_INPUT = 1          # something the Python model refuses with a ValueError: it runs and raises

B_CONSUMED, B_VPOL, B_CURRENT, B_VOLTAGE, B_SOC0 = range(5)
N_BATTERY = 5
# BC: soc0 is state (reset() moves it); the rest are the pack's and the motors' constants
BC_CAPACITY, BC_RPOL, BC_DECAY, BC_RINT, BC_CELLS, BC_VREF, BC_KQ, BC_EFF, BC_AVIONICS = range(9)
N_BATTERY_CONST = 9

I_T, I_TEMP, I_WALK, I_LAST = 0, 1, 2, 8
N_IMU = 14
IC_SCALE, IC_BIAS, IC_TEMPCO, IC_STD, IC_WALK, IC_RANGE = 0, 6, 12, 18, 24, 30
IC_TREF, IC_TINIT, IC_TFINAL, IC_TAU = 36, 37, 38, 39
N_IMU_CONST = 40

# MV: noise scales, the mag's constants, its disturbances, the world field
MV_IMU_NS, MV_MAG_NS, MV_HARD, MV_STD, MV_RANGE, MV_DIST_NED, MV_DIST_BODY, MV_FIELD = 0, 1, 2, 5, 6, 7, 10, 13
N_MAG_IN = 16
N_OUT = 10


def battery_constants(battery_cfg, airframe, dt: float):
    """``BC`` for IMU periods of ``dt`` seconds (the polarisation's decay as Battery.step has it)."""
    import numpy as np

    return np.array([battery_cfg.capacity_mah * 3.6, battery_cfg.r_polarization,
                     math.exp(-dt / battery_cfg.tau_polarization), battery_cfg.r_internal, float(battery_cfg.cells),
                     airframe.voltage_ref, airframe.k_torque, airframe.motor_efficiency, airframe.avionics_current])


def imu_constants(cfg):
    """``IC`` of an ``ImuConfig`` (the same tuples ``Imu`` keeps)."""
    import numpy as np

    c = cfg
    return np.array([c.accel_scale_x, c.accel_scale_y, c.accel_scale_z, c.gyro_scale_x, c.gyro_scale_y, c.gyro_scale_z,
                     c.accel_bias_x, c.accel_bias_y, c.accel_bias_z, c.gyro_bias_x, c.gyro_bias_y, c.gyro_bias_z,
                     c.accel_tempco_x, c.accel_tempco_y, c.accel_tempco_z,
                     c.gyro_tempco_x, c.gyro_tempco_y, c.gyro_tempco_z,
                     c.accel_std, c.accel_std, c.accel_std, c.gyro_std, c.gyro_std, c.gyro_std,
                     c.accel_bias_walk, c.accel_bias_walk, c.accel_bias_walk,
                     c.gyro_bias_walk, c.gyro_bias_walk, c.gyro_bias_walk,
                     c.accel_range, c.accel_range, c.accel_range, c.gyro_range, c.gyro_range, c.gyro_range,
                     c.temperature_ref_c, c.temperature_initial_c, c.temperature_final_c, c.temperature_tau_s])


def _finite(x):
    return not (math.isnan(x) or math.isinf(x))


def period(s, w, raw, n, armed, cmd, scales, c, arms, steps, dt, wn, we, wd, B, BC, ocv, imu_dt):
    """One IMU period: Simulation.advance's clamp of the commands (zero unless ``armed``),
    ``Multirotor.advance(steps, dt, cmd, wind, scales, voltage / voltage_ref)``, then
    ``Battery.step(imu_dt, Multirotor.total_current(voltage, scales))``."""
    # the checks Multirotor.advance makes, first: nothing moves on a refusal
    if not (dt > 0.0 and dt < 1.0) or steps < 1:
        return BAD_INPUT
    if not _finite(wn + we + wd):
        return BAD_INPUT
    for i in range(n):
        if scales[i] != scales[i]:
            return BAD_INPUT
    ratio = B[B_VOLTAGE] / BC[BC_VREF]
    if not (ratio >= 0.0 and ratio < 10.0):
        return BAD_INPUT
    for i in range(n):
        if armed:
            v = raw[i]
            cmd[i] = v if 0.0 <= v <= 1.0 else (0.0 if not v > 0.0 else 1.0)
        else:
            cmd[i] = 0.0
    voltage = B[B_VOLTAGE]
    _physics(s, w, cmd, scales, c, arms, steps, dt, wn, we, wd, ratio)
    # Multirotor.total_current(voltage, scales): the sum from 0 in rotor order
    if not (voltage > 0.1 and _finite(voltage)):
        voltage = 0.1
    k_q = BC[BC_KQ]
    shaft = 0.0
    for i in range(n):
        sc = scales[i]
        wi = w[i]
        shaft += k_q * (sc if not 0.0 > sc else 0.0) * wi * wi * wi
    current = shaft / (BC[BC_EFF] * voltage) + BC[BC_AVIONICS]
    # Battery.step(imu_dt, current)
    B[B_CURRENT] = current
    B[B_CONSUMED] += current * imu_dt
    target = current * BC[BC_RPOL]
    B[B_VPOL] = target + (B[B_VPOL] - target) * BC[BC_DECAY]
    soc = B[B_SOC0] - B[B_CONSUMED] / BC[BC_CAPACITY]
    soc = soc if not 0.0 > soc else 0.0
    soc = soc if not soc > 1.0 else 1.0                   # min(max(soc, 0.0), 1.0)
    last = ocv.shape[0] - 1
    x = last * (soc if not 0.0 > soc else 0.0)
    x = x if not x > last else float(last)                # (len - 1) * min(max(soc, 0), 1)
    j = int(x)
    if j > last - 1:
        j = last - 1
    cell = ocv[j] + (ocv[j + 1] - ocv[j]) * (x - j) - current * BC[BC_RINT] - B[B_VPOL]
    B[B_VOLTAGE] = BC[BC_CELLS] * (cell if not 0.0 > cell else 0.0)
    return OK


def _clip(v, lim):
    return lim if v > lim else (-lim if v < -lim else v)


def _clamp(v, lim):
    # max(-lim, min(lim, v)) as Python evaluates it
    m = v if v < lim else lim
    return m if m > -lim else -lim


def sense(s, dt, I, IC, ibuf, ii, MV, M, mbuf, mi, O):
    """Imu.sample(dt, specific force s[14:17], rates s[10:13]) (no held temperature) and
    Magnetometer.sample(quaternion s[6:10], field), each with no failure: into ``O``, their
    state into ``I`` and ``M``; ``ibuf[ii:ii + 12]`` and ``mbuf[mi:mi + 3]`` the draws."""
    fx, fy, fz = s[14], s[15], s[16]
    p, q, r = s[10], s[11], s[12]
    if not _finite(dt + fx + fy + fz + p + q + r) or dt < 0.0:
        return BAD_INPUT
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    n2 = qw * qw + qx * qx + qy * qy + qz * qz
    if not _finite(n2) or abs(n2 - 1.0) > 1e-3:
        return BAD_INPUT
    bn, be, bd = MV[MV_FIELD], MV[MV_FIELD + 1], MV[MV_FIELD + 2]
    if not _finite(bn + be + bd):
        return BAD_INPUT
    # --- Imu.sample
    t = I[I_T] + dt
    I[I_T] = t
    temp = IC[IC_TFINAL] + (IC[IC_TINIT] - IC[IC_TFINAL]) * math.exp(-t / IC[IC_TAU])
    I[I_TEMP] = temp
    dT = temp - IC[IC_TREF]
    ns = MV[MV_IMU_NS]
    sqdt = math.sqrt(dt)
    for k in range(6):
        wk = I[I_WALK + k] + IC[IC_WALK + k] * sqdt * ns * ibuf[ii + 2 * k]
        I[I_WALK + k] = wk
    for k in range(6):
        true = fx if k == 0 else fy if k == 1 else fz if k == 2 else p if k == 3 else q if k == 4 else r
        v = _clip(IC[IC_SCALE + k] * true + IC[IC_BIAS + k] + IC[IC_TEMPCO + k] * dT + I[I_WALK + k]
                  + IC[IC_STD + k] * ns * ibuf[ii + 2 * k + 1], IC[IC_RANGE + k])
        I[I_LAST + k] = v
        O[k] = v
    O[9] = temp
    # --- Magnetometer.sample
    vx = bn + MV[MV_DIST_NED]
    vy = be + MV[MV_DIST_NED + 1]
    vz = bd + MV[MV_DIST_NED + 2]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _dcm(qw, qx, qy, qz)
    bx = r00 * vx + r10 * vy + r20 * vz
    by = r01 * vx + r11 * vy + r21 * vz
    bz = r02 * vx + r12 * vy + r22 * vz
    sd = MV[MV_STD] * MV[MV_MAG_NS]
    lim = MV[MV_RANGE]
    M[0] = O[6] = _clamp(bx + MV[MV_HARD] + MV[MV_DIST_BODY] + sd * mbuf[mi], lim)
    M[1] = O[7] = _clamp(by + MV[MV_HARD + 1] + MV[MV_DIST_BODY + 1] + sd * mbuf[mi + 1], lim)
    M[2] = O[8] = _clamp(bz + MV[MV_HARD + 2] + MV[MV_DIST_BODY + 2] + sd * mbuf[mi + 2], lim)
    return OK


def _warm_up(kernels) -> None:
    import numpy as np

    s = np.zeros(24)
    s[6] = 1.0
    s[13] = 1.0
    s[16] = -9.8
    B = np.array([0.0, 0.0, 0.0, 4.0, 1.0])
    BC = np.ones(N_BATTERY_CONST)
    kernels["period"](s, np.zeros(4), np.zeros(4), 4, True, np.zeros(4), np.ones(4), np.ones(23), np.zeros((3, 4)),
                      1, 0.001, 0.0, 0.0, 0.0, B, BC, np.array([3.5, 4.2]), 0.004)
    IC = np.ones(N_IMU_CONST)
    kernels["sense"](s, 0.004, np.zeros(N_IMU), IC, np.zeros(16), 0, np.ones(N_MAG_IN), np.zeros(3), np.zeros(4), 0,
                     np.zeros(N_OUT))


# the helpers first: the entries call them through these module globals (the physics step is
# sitl.dynamics_kernel's own function, its helpers compiled there)
_KERNEL_SET = KernelSet(globals(), helpers=("_physics", "_dcm", "_finite", "_clip", "_clamp"), entries=("period", "sense"),
                        sample=_warm_up, cache=True, fastmath=False)
_compile = _KERNEL_SET.compile      # a fresh compiled set (tests hold their own handle)
KERNELS = None
enable = _KERNEL_SET.enable         # compiled from now on (Simulation.warm); False without numba
warm = _KERNEL_SET.warm


if __name__ == "__main__":     # python -m sitl.tick_kernel fills the cache
    print("sitl.tick_kernel:", "compiled" if enable() else "numba not available, the Python models")
