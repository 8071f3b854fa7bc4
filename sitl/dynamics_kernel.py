"""The rigid body + rotors + drag + ground step of ``sitl.dynamics``, compiled with numba.

``Multirotor.step`` (plain floats, readable top to bottom) is the reference; this module is
the same arithmetic, statement for statement, over a state array, so that one call runs all
the physics steps of an IMU period: 4 RK4 steps at 1 kHz cost about 60 us in CPython and a
few microseconds here (docs/performance.md). ``tests/sitl/test_dynamics_kernel.py`` holds
the two to 1e-12 over flights with drag, wind, battery sag, failed rotors and ground
contact, so they cannot drift apart.

Compiled once and cached on disk (``cache=True``: the next process loads it in about 0.1 s);
``make venv`` warms the cache. Without numba (``QUADTRACK_NO_NUMBA=1`` or not installed)
``KERNEL`` is None and ``Multirotor.advance`` falls back to ``step``.

State ``s`` (float64): 0-2 position NED, 3-5 velocity NED, 6-9 quaternion (w, x, y, z),
10-12 body rates, 13 landed (0/1), 14-16 specific force, 17-19 acceleration NED,
20 thrust, 21-23 torque. ``w``: rotor speeds. ``c``: constants (see ``constants``).
"""
from __future__ import annotations

import math

from mavio.jit import njit

__all__ = ["KERNEL", "constants", "N_STATE", "warm"]

N_STATE = 24


def quat_dcm(qw, qx, qy, qz):
    """R(q) of a unit quaternion (body -> NED), row-major: its nine entries, as
    ``_derivative`` and ``sitl.dynamics.Multirotor`` write them out. A helper of the other
    sitl kernel sets (sitl.tick_kernel's magnetometer, sitl.frame_kernel's pose), compiled
    there; the physics step keeps its own form (it builds only the entries it needs)."""
    return (1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy),
            2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx),
            2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))


def constants(cfg, gravity: float):
    """The constant array ``c`` of the kernel and the per-rotor arms (roll, pitch, yaw)."""
    import numpy as np

    lx, ly, lz = cfg.drag_linear
    rx, ry, rz = cfg.drag_rotor
    kx, ky, kz = cfg.drag_quadratic
    has_drag = any(v > 0.0 for v in (*cfg.drag_linear, *cfg.drag_rotor, *cfg.drag_quadratic))
    c = np.array([1.0 / cfg.mass, 1.0 / cfg.ixx, 1.0 / cfg.iyy, 1.0 / cfg.izz,
                  cfg.iyy - cfg.izz, cfg.izz - cfg.ixx, cfg.ixx - cfg.iyy,
                  lx, ly, lz, rx, ry, rz, kx, ky, kz, 1.0 if has_drag else 0.0, gravity,
                  cfg.mass * gravity, cfg.k_thrust, cfg.omega_min, cfg.omega_max, cfg.motor_tau])
    arms = np.array([[-rot.y for rot in cfg.rotors], [rot.x for rot in cfg.rotors],
                     [-rot.spin * cfg.k_torque / cfg.k_thrust for rot in cfg.rotors]])
    return c, arms


def _derivative(c, vn, ve, vd, qw, qx, qy, qz, p, q, r, thrust, tx, ty, tz, wsum, wn, we, wd):
    inv_m = c[0]
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    r02 = 2.0 * (xz + wy)
    r12 = 2.0 * (yz - wx)
    r22 = 1.0 - 2.0 * (xx + yy)
    g = c[17]
    if c[16] > 0.0:
        r00 = 1.0 - 2.0 * (yy + zz)
        r01 = 2.0 * (xy - wz)
        r10 = 2.0 * (xy + wz)
        r11 = 1.0 - 2.0 * (xx + zz)
        r20 = 2.0 * (xz - wy)
        r21 = 2.0 * (yz + wx)
        an, ae, ad = vn - wn, ve - we, vd - wd
        ux = r00 * an + r10 * ae + r20 * ad
        uy = r01 * an + r11 * ae + r21 * ad
        uz = r02 * an + r12 * ae + r22 * ad
        fx = -(c[7] + c[10] * wsum + c[13] * abs(ux)) * ux
        fy = -(c[8] + c[11] * wsum + c[14] * abs(uy)) * uy
        fz = -(c[9] + c[12] * wsum + c[15] * abs(uz)) * uz - thrust
        dvn = (r00 * fx + r01 * fy + r02 * fz) * inv_m
        dve = (r10 * fx + r11 * fy + r12 * fz) * inv_m
        dvd = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
    else:
        a = -thrust * inv_m
        dvn = r02 * a
        dve = r12 * a
        dvd = r22 * a + g
    dqw = -0.5 * (qx * p + qy * q + qz * r)
    dqx = 0.5 * (qw * p + qy * r - qz * q)
    dqy = 0.5 * (qw * q + qz * p - qx * r)
    dqz = 0.5 * (qw * r + qx * q - qy * p)
    dp = (tx + c[4] * q * r) * c[1]                                        # eq. 6
    dq = (ty + c[5] * r * p) * c[2]
    dr = (tz + c[6] * p * q) * c[3]
    return dvn, dve, dvd, dqw, dqx, dqy, dqz, dp, dq, dr


def _outputs(c, s, thrust, tx, ty, tz, wsum, wn, we, wd):
    s[20] = thrust
    s[21], s[22], s[23] = tx, ty, tz
    g = c[17]
    if s[13] > 0.5:
        s[14], s[15], s[16] = 0.0, 0.0, -g
        s[17], s[18], s[19] = 0.0, 0.0, 0.0
        return
    dvn, dve, dvd, _, _, _, _, _, _, _ = _derivative(c, s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11],
                                                     s[12], thrust, tx, ty, tz, wsum, wn, we, wd)
    an, ae, ad = dvn, dve, dvd - g
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    s[14] = (1.0 - 2.0 * (yy + zz)) * an + 2.0 * (xy + wz) * ae + 2.0 * (xz - wy) * ad
    s[15] = 2.0 * (xy - wz) * an + (1.0 - 2.0 * (xx + zz)) * ae + 2.0 * (yz + wx) * ad
    s[16] = 2.0 * (xz + wy) * an + 2.0 * (yz - wx) * ae + (1.0 - 2.0 * (xx + yy)) * ad
    s[17], s[18], s[19] = dvn, dve, dvd


def _rest_on_ground(s):
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    s[6], s[7], s[8], s[9] = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
    s[2] = 0.0
    s[3] = s[4] = s[5] = 0.0
    s[10] = s[11] = s[12] = 0.0


def _advance(s, w, cmds, scales, c, arms, steps, dt, wn, we, wd, voltage_ratio):
    """``steps`` calls of ``Multirotor.step(dt, cmds, (wn, we, wd), scales, voltage_ratio)``."""
    e_half = math.exp(-0.5 * dt / c[22])
    e_full = math.exp(-dt / c[22])
    w_min = c[20]
    top = c[21] * voltage_ratio
    k_t = c[19]
    n = w.shape[0]
    h = dt
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(steps):
        t0 = x0 = y0 = z0 = s0 = 0.0
        t1 = x1 = y1 = z1 = s1 = 0.0
        t2 = x2 = y2 = z2 = s2 = 0.0
        for i in range(n):
            cmd = cmds[i]
            if cmd > 0.0:
                sp = top * math.sqrt(cmd) if cmd < 1.0 else top
                if sp < w_min:
                    sp = w_min
            else:
                sp = 0.0
            w0 = w[i]
            dw = w0 - sp
            wm = sp + dw * e_half
            w1 = sp + dw * e_full
            w[i] = w1
            scale = scales[i]
            cf = k_t * (scale if scale > 0.0 else 0.0)
            ra, pa, ya = arms[0, i], arms[1, i], arms[2, i]
            f = cf * w0 * w0
            t0 += f
            x0 += ra * f
            y0 += pa * f
            z0 += ya * f
            s0 += w0
            f = cf * wm * wm
            t1 += f
            x1 += ra * f
            y1 += pa * f
            z1 += ya * f
            s1 += wm
            f = cf * w1 * w1
            t2 += f
            x2 += ra * f
            y2 += pa * f
            z2 += ya * f
            s2 += w1
        if s[13] > 0.5:
            if t2 <= c[18]:
                _outputs(c, s, t2, x2, y2, z2, s2, wn, we, wd)
                continue
            s[13] = 0.0
        pn, pe, pd = s[0], s[1], s[2]
        vn, ve, vd = s[3], s[4], s[5]
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        p, q, r = s[10], s[11], s[12]
        a1n, a1e, a1d, k1w, k1x, k1y, k1z, k1p, k1q, k1r = _derivative(
            c, vn, ve, vd, qw, qx, qy, qz, p, q, r, t0, x0, y0, z0, s0, wn, we, wd)
        v2n, v2e, v2d = vn + hh * a1n, ve + hh * a1e, vd + hh * a1d
        a2n, a2e, a2d, k2w, k2x, k2y, k2z, k2p, k2q, k2r = _derivative(
            c, v2n, v2e, v2d, qw + hh * k1w, qx + hh * k1x, qy + hh * k1y, qz + hh * k1z,
            p + hh * k1p, q + hh * k1q, r + hh * k1r, t1, x1, y1, z1, s1, wn, we, wd)
        v3n, v3e, v3d = vn + hh * a2n, ve + hh * a2e, vd + hh * a2d
        a3n, a3e, a3d, k3w, k3x, k3y, k3z, k3p, k3q, k3r = _derivative(
            c, v3n, v3e, v3d, qw + hh * k2w, qx + hh * k2x, qy + hh * k2y, qz + hh * k2z,
            p + hh * k2p, q + hh * k2q, r + hh * k2r, t1, x1, y1, z1, s1, wn, we, wd)
        v4n, v4e, v4d = vn + h * a3n, ve + h * a3e, vd + h * a3d
        a4n, a4e, a4d, k4w, k4x, k4y, k4z, k4p, k4q, k4r = _derivative(
            c, v4n, v4e, v4d, qw + h * k3w, qx + h * k3x, qy + h * k3y, qz + h * k3z,
            p + h * k3p, q + h * k3q, r + h * k3r, t2, x2, y2, z2, s2, wn, we, wd)
        s[0] = pn + h6 * (vn + 2.0 * (v2n + v3n) + v4n)
        s[1] = pe + h6 * (ve + 2.0 * (v2e + v3e) + v4e)
        s[2] = pd + h6 * (vd + 2.0 * (v2d + v3d) + v4d)
        s[3] = vn + h6 * (a1n + 2.0 * (a2n + a3n) + a4n)
        s[4] = ve + h6 * (a1e + 2.0 * (a2e + a3e) + a4e)
        s[5] = vd + h6 * (a1d + 2.0 * (a2d + a3d) + a4d)
        qw += h6 * (k1w + 2.0 * (k2w + k3w) + k4w)
        qx += h6 * (k1x + 2.0 * (k2x + k3x) + k4x)
        qy += h6 * (k1y + 2.0 * (k2y + k3y) + k4y)
        qz += h6 * (k1z + 2.0 * (k2z + k3z) + k4z)
        inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        s[6], s[7], s[8], s[9] = qw * inv, qx * inv, qy * inv, qz * inv
        s[10] = p + h6 * (k1p + 2.0 * (k2p + k3p) + k4p)
        s[11] = q + h6 * (k1q + 2.0 * (k2q + k3q) + k4q)
        s[12] = r + h6 * (k1r + 2.0 * (k2r + k3r) + k4r)
        if s[2] >= 0.0:
            s[2] = 0.0
            if s[5] > 0.0:
                s[5] = 0.0
            thrust_up = t2 * (1.0 - 2.0 * (s[7] * s[7] + s[8] * s[8]))
            if thrust_up <= c[18]:
                s[13] = 1.0
                _rest_on_ground(s)
        _outputs(c, s, t2, x2, y2, z2, s2, wn, we, wd)


def _compile():
    # fastmath off: the kernel must give the reference's IEEE results (to round-off of
    # reassociation, which numba does not do without it)
    jit = njit(cache=True, fastmath=False)
    if jit is None:
        return None
    g = globals()
    g["_derivative"] = jit(_derivative)
    g["_outputs"] = jit(_outputs)
    g["_rest_on_ground"] = jit(_rest_on_ground)
    return jit(_advance)


KERNEL = _compile()


def warm() -> bool:
    """Compile (or load from the cache) now, not at the first physics step: a first step
    that takes a second would look like a stalled simulator to the autopilot. True when
    the kernel is there."""
    if KERNEL is None:
        return False
    import numpy as np

    s = np.zeros(N_STATE)
    s[6] = 1.0
    s[13] = 1.0
    KERNEL(s, np.zeros(4), np.zeros(4), np.ones(4), np.ones(23), np.zeros((3, 4)), 1, 0.001, 0.0, 0.0, 0.0, 1.0)
    return True


if __name__ == "__main__":     # make venv: python -m sitl.dynamics_kernel fills the cache
    print("sitl.dynamics_kernel:", "compiled" if warm() else "numba not available, plain Python steps")
