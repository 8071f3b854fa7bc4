"""Vehicle dynamics of the simulated multirotor, readable top to bottom (RotorPy style).

Frames and state
================
World frame NED (north, east, down), origin = the start point on the ground, so the ground
is the plane ``pd = 0`` and the height is ``-pd``. Body frame FRD (forward, right, down),
origin at the centre of mass. The state is

* position ``p = (pn, pe, pd)`` [m] and velocity ``v`` [m/s], NED;
* attitude quaternion ``q = (w, x, y, z)`` (Hamilton, unit) rotating body to NED:
  ``v_ned = R(q) v_body``;
* body rates ``omega = (p, q, r)`` [rad/s];
* rotor speeds ``w_i`` [rad/s], one per rotor.

Rotors and motors
=================
Rotor ``i`` sits at ``(x_i, y_i, 0)`` in the body frame and spins with ``spin_i = +1``
(clockwise seen from above) or ``-1`` (counter-clockwise seen from above).

* Thrust ``T_i = s_i k_T w_i^2`` along body ``-z`` (up when level); ``s_i`` is the failure
  injection scale (1 = healthy, 0 = the rotor produces nothing).
* Moment of the thrust about the centre of mass: ``r_i x F_i = (x_i, y_i, 0) x (0, 0, -T_i)
  = (-y_i T_i, x_i T_i, 0)``. So a rotor on the right (``y > 0``) pushing harder gives a
  negative roll moment (the vehicle rolls left, right side up) and a rotor in front
  (``x > 0``) gives a positive pitch moment (nose up).
* Reaction (drag) torque. "Seen from above" means looking down, i.e. along ``+z`` of FRD.
  A rotation that looks clockwise to an observer looking along an axis is a positive
  rotation about that axis (right-hand rule), so a CW-from-above propeller spins with
  angular velocity ``+w_i`` about body ``+z`` (the same sense as a positive yaw rate, which
  turns the nose from north to east). The air's drag torque on the propeller opposes that,
  and the motor must supply ``+Q_i`` along ``+z`` to keep it spinning; by reaction the
  motor's stator pushes the body with ``-Q_i`` along ``+z``. Hence the body yaw torque is
  ``tau_z,i = -spin_i s_i k_Q w_i^2``: speeding up a CW rotor yaws the vehicle CCW (negative
  yaw acceleration), a CCW rotor yaws it CW (positive). This is PX4's sign: in its Quad-X
  geometry the CCW motors 1 and 2 carry a positive yaw coefficient.
* Command map (fixed project-wide, the autopilot's mixer relies on it)::

      cmd <= 0          -> w_sp = 0                            (motor stopped)
      0 < cmd           -> w_sp = max(w_min, w_top sqrt(min(cmd, 1)))
      w_top             =  w_max * voltage_ratio                (battery sag)

  so the steady thrust ``k_T w_sp^2 = cmd k_T w_top^2`` is linear in the command (an ESC
  with thrust linearisation), a command of exactly 0 stops the motor and any positive
  command spins it at least at the ESC idle speed ``w_min``. ``voltage_ratio`` = battery
  voltage / ``voltage_ref``: an open-loop ESC drives the motor at a duty cycle, so its speed
  scales with the supply voltage (speed ~ Kv V duty).
* Motor lag: ``dw_i/dt = (w_sp,i - w_i) / tau``. The set point is held over a step, so the
  solution is exact: ``w_i(t + h) = w_sp + (w_i(t) - w_sp) exp(-h / tau)``; the rigid-body
  integrator evaluates it at the RK4 stage times (0, dt/2, dt).

Forces and the equations of motion
==================================
Air-relative velocity in the body frame: ``u = R(q)^T (v - v_wind)``. Drag, per body axis
``j`` (acting at the centre of mass, so it makes no moment)::

    D_j = -(c_lin,j + k_rot,j sum_i w_i) u_j - c_quad,j |u_j| u_j

(``k_rot sum w`` is the rotor drag / H-force that makes a multirotor's drag nearly linear,
RotorPy's ``k_d`` and Förster's K_aero; ``c_quad`` is the frame's parasitic drag.)

Body force ``F = (D_x, D_y, D_z - sum T_i)``, body torque ``tau = sum (-y_i T_i, x_i T_i,
-spin_i s_i k_Q w_i^2)``::

    dp/dt     = v
    dv/dt     = R(q) F / m + (0, 0, g)
    dq/dt     = 1/2 q (x) (0, p, q, r)                          (quaternion kinematics)
    J domega/dt = tau - omega x (J omega),  J = diag(Ixx, Iyy, Izz)          # eq. 6
    i.e. dp/dt = (tau_x + (Iyy - Izz) q r) / Ixx, dq/dt = (tau_y + (Izz - Ixx) r p) / Iyy,
         dr/dt = (tau_z + (Ixx - Iyy) p q) / Izz

The paper's eq. 6 writes these with Euler-angle rates in place of the body rates and with
index slips (``(J_y - J_z)/J_x`` in the pitch and yaw lines); the BRIEF asks for the correct
rigid-body form above, and this module implements that. The paper's translational lines of
eq. 6 are the thrust part of ``R(q) F / m + g``. Integration: classic RK4 with a fixed step
chosen by the caller (1 kHz by default in the SITL), the quaternion renormalised after each
step. Not modelled: rotor inertia (gyroscopic precession and the yaw reaction of rotor
acceleration), blade flapping moments, ground effect, products of inertia.

Specific force (what an ideal accelerometer at the centre of mass reads, body FRD):
``f = (F + N) / m`` with ``N`` the ground's contact force; in the air ``f = F / m``; resting
on the ground ``f = R^T (0, 0, -g)``, which is ``(0, 0, -g)`` since the ground levels it.

Ground contact
==============
The ground is ``pd = 0``; the vehicle's reference point (centre of mass) rests on it. On the
ground the vehicle is held at rest (friction: no sliding, no spinning, no tipping), levelled
to zero roll and pitch at its current yaw, until the upward component of the rotor thrust
exceeds the weight; then it lifts off and integrates freely. In the air, a step that ends at
``pd >= 0`` clamps the height to the ground and kills the downward velocity; if the thrust
cannot hold the weight the vehicle comes to rest (``landed``), otherwise it skims and lifts
off again. The touchdown impulse is not modelled in the specific force (a real IMU would
show a spike).

Hot path: plain floats and ``math`` (the BRIEF measured 103 us per RK4 step with numpy small
arrays against 8-9 us with floats).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from mavio.jit import entry_point

__all__ = [
    "RotorConfig", "AirframeConfig", "Multirotor", "GRAVITY",
    "hover_omega", "command_for_omega", "omega_for_command",
]

GRAVITY = 9.80665  # [m/s^2] standard gravity, the default of the world file


@dataclass(frozen=True, slots=True)
class RotorConfig:
    """One rotor: hub position in the body frame FRD [m] and spin direction."""
    x: float
    y: float
    spin: int  # +1 clockwise seen from above, -1 counter-clockwise

    def __post_init__(self) -> None:
        if self.spin not in (1, -1):
            raise ValueError(f"rotor spin must be +1 (CW) or -1 (CCW), got {self.spin!r}")


@dataclass(frozen=True, slots=True)
class AirframeConfig:
    """Everything the dynamics need about the vehicle (built by sitl.vehicle from the file)."""
    mass: float                                  # [kg]
    ixx: float                                   # [kg m^2] principal moments of inertia
    iyy: float
    izz: float
    rotors: tuple[RotorConfig, ...]              # motor i+1 = rotors[i] = controls[i]
    k_thrust: float                              # T = k_T w^2 [N/(rad/s)^2]
    k_torque: float                              # Q = k_Q w^2 [N m/(rad/s)^2]
    motor_tau: float                             # first-order motor time constant [s]
    omega_min: float                             # ESC idle speed for any cmd > 0 [rad/s]
    omega_max: float                             # speed at cmd = 1 and voltage_ref [rad/s]
    drag_linear: tuple[float, float, float]      # [N/(m/s)] body axes, air-relative velocity
    frame: str                                   # "plus" | "x" | "custom"
    drag_rotor: tuple[float, float, float] = (0.0, 0.0, 0.0)      # [N/(m/s)/(rad/s)] x sum w
    drag_quadratic: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N/(m/s)^2]
    voltage_ref: float = 3.7                     # supply voltage at which omega_max holds [V]
    motor_efficiency: float = 0.6                # shaft power / electrical power (motor+ESC)
    avionics_current: float = 0.0                # constant electrical load [A]

    def __post_init__(self) -> None:
        for name in ("mass", "ixx", "iyy", "izz", "k_thrust", "k_torque", "motor_tau",
                     "omega_max", "voltage_ref", "motor_efficiency"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if not (0.0 <= self.omega_min < self.omega_max):
            raise ValueError(f"omega_min must be in [0, omega_max), got {self.omega_min!r}")
        if not self.rotors:
            raise ValueError("an airframe needs at least one rotor")
        # Triangle inequality of a physical inertia tensor (a rigid body cannot violate it).
        i = (self.ixx, self.iyy, self.izz)
        if i[0] > i[1] + i[2] or i[1] > i[0] + i[2] or i[2] > i[0] + i[1]:
            raise ValueError(f"inertia {i} violates the triangle inequality")
        for name in ("drag_linear", "drag_rotor", "drag_quadratic"):
            values = getattr(self, name)
            if len(values) != 3 or not all(math.isfinite(c) and c >= 0.0 for c in values):
                raise ValueError(f"{name} must be three non-negative numbers, got {values!r}")

    @property
    def max_thrust(self) -> float:
        """Total thrust at full command and the reference voltage [N]."""
        return len(self.rotors) * self.k_thrust * self.omega_max ** 2


def hover_omega(cfg: AirframeConfig, gravity: float = GRAVITY) -> float:
    """Rotor speed at which equal rotors carry the weight: ``n k_T w^2 = m g``."""
    return math.sqrt(cfg.mass * gravity / (len(cfg.rotors) * cfg.k_thrust))


def omega_for_command(cfg: AirframeConfig, cmd: float, voltage_ratio: float = 1.0) -> float:
    """The documented command map: steady rotor speed for a motor command in [0, 1]."""
    if not cmd > 0.0:          # 0, negative (and NaN is refused by Multirotor.step)
        return 0.0
    top = cfg.omega_max * voltage_ratio
    speed = top * math.sqrt(cmd if cmd < 1.0 else 1.0)
    return speed if speed > cfg.omega_min else cfg.omega_min


def command_for_omega(cfg: AirframeConfig, omega: float, voltage_ratio: float = 1.0) -> float:
    """Inverse of the command map: ``cmd = (w / (w_max voltage_ratio))^2``, clamped to [0, 1].

    A speed below the idle speed cannot be held steadily; its command still maps back to
    (about) the idle speed, and 0 stops the motor.
    """
    if omega <= 0.0:
        return 0.0
    cmd = (omega / (cfg.omega_max * voltage_ratio)) ** 2
    return cmd if cmd < 1.0 else 1.0


def _make_derivative(cfg: AirframeConfig, gravity: float):
    """Build the rigid-body right-hand side with the constants bound as closure cells.

    Returns ``f(vn, ve, vd, qw, qx, qy, qz, p, q, r, thrust, tx, ty, tz, wsum, wn, we, wd)``
    giving ``(dvn, dve, dvd, dqw, dqx, dqy, dqz, dp, dq, dr)`` (``dp/dt = v`` is taken from
    the velocity stages directly).
    """
    inv_m = 1.0 / cfg.mass
    ixx, iyy, izz = cfg.ixx, cfg.iyy, cfg.izz
    inv_ixx, inv_iyy, inv_izz = 1.0 / ixx, 1.0 / iyy, 1.0 / izz
    cyz, czx, cxy = iyy - izz, izz - ixx, ixx - iyy
    lx, ly, lz = cfg.drag_linear
    rx, ry, rz = cfg.drag_rotor
    kx, ky, kz = cfg.drag_quadratic
    has_drag = any(c > 0.0 for c in (*cfg.drag_linear, *cfg.drag_rotor, *cfg.drag_quadratic))
    g = gravity

    def derivative(vn, ve, vd, qw, qx, qy, qz, p, q, r, thrust, tx, ty, tz, wsum, wn, we, wd):
        # R(q), body -> NED (rows: N, E, D).
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        xy, xz, yz = qx * qy, qx * qz, qy * qz
        wx, wy, wz = qw * qx, qw * qy, qw * qz
        r02 = 2.0 * (xz + wy)
        r12 = 2.0 * (yz - wx)
        r22 = 1.0 - 2.0 * (xx + yy)
        if has_drag:
            r00 = 1.0 - 2.0 * (yy + zz)
            r01 = 2.0 * (xy - wz)
            r10 = 2.0 * (xy + wz)
            r11 = 1.0 - 2.0 * (xx + zz)
            r20 = 2.0 * (xz - wy)
            r21 = 2.0 * (yz + wx)
            an, ae, ad = vn - wn, ve - we, vd - wd          # air-relative velocity, NED
            ux = r00 * an + r10 * ae + r20 * ad             # ... in the body frame (R^T)
            uy = r01 * an + r11 * ae + r21 * ad
            uz = r02 * an + r12 * ae + r22 * ad
            fx = -(lx + rx * wsum + kx * abs(ux)) * ux
            fy = -(ly + ry * wsum + ky * abs(uy)) * uy
            fz = -(lz + rz * wsum + kz * abs(uz)) * uz - thrust
            dvn = (r00 * fx + r01 * fy + r02 * fz) * inv_m
            dve = (r10 * fx + r11 * fy + r12 * fz) * inv_m
            dvd = (r20 * fx + r21 * fy + r22 * fz) * inv_m + g
        else:
            a = -thrust * inv_m
            dvn = r02 * a
            dve = r12 * a
            dvd = r22 * a + g
        # Quaternion kinematics: dq/dt = 1/2 q (x) (0, p, q, r).
        dqw = -0.5 * (qx * p + qy * q + qz * r)
        dqx = 0.5 * (qw * p + qy * r - qz * q)
        dqy = 0.5 * (qw * q + qz * p - qx * r)
        dqz = 0.5 * (qw * r + qx * q - qy * p)
        # Euler's equations, J domega/dt = tau - omega x J omega.             # eq. 6
        dp = (tx + cyz * q * r) * inv_ixx
        dq = (ty + czx * r * p) * inv_iyy
        dr = (tz + cxy * p * q) * inv_izz
        return dvn, dve, dvd, dqw, dqx, dqy, dqz, dp, dq, dr

    return derivative


class Multirotor:
    """The simulated vehicle: rigid body + rotors + drag + ground contact.

    Read the truth after each :meth:`step` through the properties (plain floats/tuples).
    """

    def __init__(self, cfg: AirframeConfig, gravity: float = GRAVITY) -> None:
        if not (math.isfinite(gravity) and gravity >= 0.0):
            raise ValueError(f"gravity must be a finite non-negative number, got {gravity!r}")
        self.cfg = cfg
        self.gravity = float(gravity)
        self._derivative = _make_derivative(cfg, self.gravity)
        n = len(cfg.rotors)
        self._n = n
        # Per-rotor coefficients multiplying the thrust T_i: roll arm, pitch arm, yaw ratio.
        self._roll_arm = tuple(-rot.y for rot in cfg.rotors)
        self._pitch_arm = tuple(rot.x for rot in cfg.rotors)
        self._yaw_ratio = tuple(-rot.spin * cfg.k_torque / cfg.k_thrust for rot in cfg.rotors)
        self._weight = cfg.mass * self.gravity
        self._healthy = (1.0,) * n
        self._decay_dt = -1.0          # dt of the cached motor-lag decay factors
        self._kc = None                # constants and buffers of the compiled kernel (advance)
        self._kfresh = False           # True: the kernel's arrays hold the state (kernel_unpack since)
        self._decay_half = self._decay_full = 0.0
        self.reset()

    # ------------------------------------------------------------------ state setting
    def reset(self, pn: float = 0.0, pe: float = 0.0, pd: float = 0.0, yaw: float = 0.0) -> None:
        """Put the vehicle at rest with motors stopped; on the ground unless ``pd < 0``."""
        self.set_state(position=(pn, pe, pd), velocity=(0.0, 0.0, 0.0),
                       quaternion=(math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)),
                       rates=(0.0, 0.0, 0.0), motor_speeds=(0.0,) * self._n)

    def set_state(self, *, position: Sequence[float] | None = None,
                  velocity: Sequence[float] | None = None,
                  quaternion: Sequence[float] | None = None,
                  rates: Sequence[float] | None = None,
                  motor_speeds: Sequence[float] | None = None) -> None:
        """Overwrite parts of the state (tests, scenario starts). ``pd >= 0`` means on the
        ground: the vehicle is then placed at rest, level, on it."""
        if position is not None:
            self._pn, self._pe, self._pd = _finite3(position, "position")
        if velocity is not None:
            self._vn, self._ve, self._vd = _finite3(velocity, "velocity")
        if quaternion is not None:
            if len(quaternion) != 4 or not all(math.isfinite(c) for c in quaternion):
                raise ValueError(f"quaternion must be 4 finite numbers, got {quaternion!r}")
            norm = math.sqrt(sum(c * c for c in quaternion))
            if norm < 1e-9:
                raise ValueError("quaternion must not be zero")
            self._qw, self._qx, self._qy, self._qz = (float(c) / norm for c in quaternion)
        if rates is not None:
            self._p, self._q, self._r = _finite3(rates, "rates")
        if motor_speeds is not None:
            if len(motor_speeds) != self._n or not all(
                    math.isfinite(w) and w >= 0.0 for w in motor_speeds):
                raise ValueError(f"motor_speeds must be {self._n} non-negative numbers, "
                                 f"got {motor_speeds!r}")
            self._w = [float(w) for w in motor_speeds]
        self._landed = self._pd >= 0.0
        if self._landed:
            self._rest_on_ground()
        self._update_outputs(*self._rotor_loads(self._w, self._healthy))

    # ------------------------------------------------------------------ stepping
    def step(self, dt: float, commands: Sequence[float],
             wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
             thrust_scale: Sequence[float] | None = None,
             voltage_ratio: float = 1.0) -> None:
        """Advance by ``dt`` seconds with the motor ``commands`` (0..1) held over the step.

        ``wind_ned`` is the air's velocity [m/s, NED]; ``thrust_scale[i]`` scales rotor i's
        thrust and torque (failure injection, 1 = healthy, None = all healthy);
        ``voltage_ratio`` is the battery
        voltage over ``cfg.voltage_ref`` and scales the achievable rotor speed.
        """
        self._kfresh = False               # the state moves here, not in the kernel's arrays
        if not (dt > 0.0 and dt < 1.0):
            raise ValueError(f"dt must be in (0, 1) s, got {dt!r}")
        n = self._n
        if len(commands) != n:
            raise ValueError(f"expected {n} motor commands, got {len(commands)}")
        if thrust_scale is None:
            thrust_scale = self._healthy
        elif len(thrust_scale) != n:
            raise ValueError(f"expected {n} thrust scales, got {len(thrust_scale)}")
        wn, we, wd = wind_ned
        if not math.isfinite(wn + we + wd):
            raise ValueError(f"wind must be finite, got {wind_ned!r}")
        if not (voltage_ratio >= 0.0 and voltage_ratio < 10.0):
            raise ValueError(f"voltage_ratio must be in [0, 10), got {voltage_ratio!r}")

        cfg = self.cfg
        if dt != self._decay_dt:
            self._decay_dt = dt
            self._decay_half = math.exp(-0.5 * dt / cfg.motor_tau)
            self._decay_full = math.exp(-dt / cfg.motor_tau)
        e_half, e_full = self._decay_half, self._decay_full
        w_min = cfg.omega_min
        top = cfg.omega_max * voltage_ratio
        k_t = cfg.k_thrust

        # Rotor loads at the RK4 stage times 0, dt/2, dt from the exact motor-lag solution.
        t0 = x0 = y0 = z0 = s0 = 0.0
        t1 = x1 = y1 = z1 = s1 = 0.0
        t2 = x2 = y2 = z2 = s2 = 0.0
        speeds = self._w
        for i in range(n):
            cmd = commands[i]
            if cmd != cmd:
                raise ValueError(f"motor command {i + 1} is NaN")
            if cmd > 0.0:
                sp = top * math.sqrt(cmd) if cmd < 1.0 else top
                if sp < w_min:
                    sp = w_min
            else:
                sp = 0.0
            w0 = speeds[i]
            dw = w0 - sp
            wm = sp + dw * e_half
            w1 = sp + dw * e_full
            speeds[i] = w1
            scale = thrust_scale[i]
            if scale != scale:
                raise ValueError(f"thrust scale {i + 1} is NaN")
            c = k_t * (scale if scale > 0.0 else 0.0)
            ra, pa, ya = self._roll_arm[i], self._pitch_arm[i], self._yaw_ratio[i]
            f = c * w0 * w0
            t0 += f; x0 += ra * f; y0 += pa * f; z0 += ya * f; s0 += w0
            f = c * wm * wm
            t1 += f; x1 += ra * f; y1 += pa * f; z1 += ya * f; s1 += wm
            f = c * w1 * w1
            t2 += f; x2 += ra * f; y2 += pa * f; z2 += ya * f; s2 += w1

        if self._landed:
            # Held at rest by the ground until the thrust (level: all of it is upward)
            # exceeds the weight.
            if t2 <= self._weight:
                self._update_outputs(t2, x2, y2, z2, s2, wn, we, wd)
                return
            self._landed = False

        self._rk4(dt, (t0, x0, y0, z0, s0), (t1, x1, y1, z1, s1), (t2, x2, y2, z2, s2),
                  wn, we, wd)

        if self._pd >= 0.0:                      # touched (or stayed on) the ground
            self._pd = 0.0
            if self._vd > 0.0:
                self._vd = 0.0
            thrust_up = t2 * (1.0 - 2.0 * (self._qx * self._qx + self._qy * self._qy))
            if thrust_up <= self._weight:
                self._landed = True
                self._rest_on_ground()
        self._update_outputs(t2, x2, y2, z2, s2, wn, we, wd)

    def advance(self, steps: int, dt: float, commands: Sequence[float],
                wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
                thrust_scale: Sequence[float] | None = None,
                voltage_ratio: float = 1.0) -> None:
        """``steps`` calls of :meth:`step` with the same arguments, in one compiled call when
        numba is there (``sitl.dynamics_kernel``: the same arithmetic, held to the reference
        by tests), else by calling :meth:`step`."""
        kernel = _kernel()
        if kernel is None or steps < 1:
            for _ in range(steps):
                self.step(dt, commands, wind_ned, thrust_scale, voltage_ratio)
            return
        n = self._n
        if not (dt > 0.0 and dt < 1.0):
            raise ValueError(f"dt must be in (0, 1) s, got {dt!r}")
        if len(commands) != n:
            raise ValueError(f"expected {n} motor commands, got {len(commands)}")
        if thrust_scale is None:
            thrust_scale = self._healthy
        elif len(thrust_scale) != n:
            raise ValueError(f"expected {n} thrust scales, got {len(thrust_scale)}")
        for i in range(n):
            if commands[i] != commands[i]:
                raise ValueError(f"motor command {i + 1} is NaN")
            if thrust_scale[i] != thrust_scale[i]:
                raise ValueError(f"thrust scale {i + 1} is NaN")
        wn, we, wd = wind_ned
        if not math.isfinite(wn + we + wd):
            raise ValueError(f"wind must be finite, got {wind_ned!r}")
        if not (voltage_ratio >= 0.0 and voltage_ratio < 10.0):
            raise ValueError(f"voltage_ratio must be in [0, 10), got {voltage_ratio!r}")
        st, w = self.kernel_arrays()
        cmd, sc = self._kcmd, self._kscale
        cmd[:] = commands
        sc[:] = thrust_scale
        entry = self._kentry
        if entry is None:
            kernel(st, w, cmd, sc, self._kc[0], self._kc[1], int(steps), float(dt), float(wn), float(we), float(wd),
                   float(voltage_ratio))
            # numba's compiled entry point for the one signature used here skips the
            # dispatcher's type resolution of 12 arguments on every later call
            self._kentry = entry_point(kernel)
        else:
            entry(st, w, cmd, sc, self._kc[0], self._kc[1], int(steps), float(dt), float(wn), float(we), float(wd),
                  float(voltage_ratio))
        self.kernel_unpack()

    def kernel_arrays(self):
        """The compiled kernel's state and rotor-speed arrays (``sitl.dynamics_kernel``), holding
        this vehicle's state now: they keep what the last kernel call left unless something else
        moved the state since (set_state, step, a test), then they are refilled. Comparing the
        tuples costs less than refilling (the same float objects compare by identity). The
        specific force (14-16) is current too (``sitl.tick_kernel.sense`` reads it). A caller
        that runs the kernel on them (``advance``, ``sitl.tick``) calls ``kernel_unpack`` after."""
        if self._kfresh:
            return self._ks, self._kw      # nothing moved the state since the last kernel call
        if self._kc is None:
            import numpy as np

            from sitl.dynamics_kernel import N_STATE, constants

            n = self._n
            self._kc = constants(self.cfg, self.gravity)
            self._ks = np.zeros(N_STATE)
            self._kw = np.zeros(n)
            self._kcmd = np.zeros(n)
            self._kscale = np.zeros(n)
            self._kstate = None            # the state tuple the kernel's array holds
            self._kw_list = None           # the rotor-speed list the kernel's array holds
            self._ksf = None               # the specific-force tuple the kernel's array holds
            self._kentry = None
        st, w = self._ks, self._kw
        state = (self._pn, self._pe, self._pd, self._vn, self._ve, self._vd, self._qw, self._qx, self._qy,
                 self._qz, self._p, self._q, self._r, 1.0 if self._landed else 0.0)
        if state != self._kstate:
            st[0:14] = state
        if self._w is not self._kw_list:
            w[:] = self._w
        if self._sf is not self._ksf:
            st[14:17] = self._sf
            self._ksf = self._sf
        return st, w

    def kernel_unpack(self) -> None:
        """The state a kernel call left in ``kernel_arrays()``, back into this object."""
        st = self._ks
        out = st.tolist()
        (self._pn, self._pe, self._pd, self._vn, self._ve, self._vd, self._qw, self._qx, self._qy, self._qz,
         self._p, self._q, self._r, landed, sfx, sfy, sfz, an, ae, ad, thrust, tx, ty, tz) = out
        self._kstate = tuple(out[:14])
        self._landed = landed > 0.5
        self._sf = self._ksf = (sfx, sfy, sfz)
        self._acc = (an, ae, ad)
        self._thrust = thrust
        self._torque = (tx, ty, tz)
        self._w = self._kw_list = self._kw.tolist()
        self._kfresh = True

    def _rk4(self, h, loads0, loads1, loads2, wn, we, wd) -> None:
        f = self._derivative
        pn, pe, pd = self._pn, self._pe, self._pd
        vn, ve, vd = self._vn, self._ve, self._vd
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        p, q, r = self._p, self._q, self._r
        ta, xa, ya, za, sa = loads0
        tb, xb, yb, zb, sb = loads1
        tc, xc, yc, zc, sc = loads2
        hh = 0.5 * h

        a1n, a1e, a1d, k1w, k1x, k1y, k1z, k1p, k1q, k1r = f(
            vn, ve, vd, qw, qx, qy, qz, p, q, r, ta, xa, ya, za, sa, wn, we, wd)
        v2n, v2e, v2d = vn + hh * a1n, ve + hh * a1e, vd + hh * a1d
        a2n, a2e, a2d, k2w, k2x, k2y, k2z, k2p, k2q, k2r = f(
            v2n, v2e, v2d,
            qw + hh * k1w, qx + hh * k1x, qy + hh * k1y, qz + hh * k1z,
            p + hh * k1p, q + hh * k1q, r + hh * k1r, tb, xb, yb, zb, sb, wn, we, wd)
        v3n, v3e, v3d = vn + hh * a2n, ve + hh * a2e, vd + hh * a2d
        a3n, a3e, a3d, k3w, k3x, k3y, k3z, k3p, k3q, k3r = f(
            v3n, v3e, v3d,
            qw + hh * k2w, qx + hh * k2x, qy + hh * k2y, qz + hh * k2z,
            p + hh * k2p, q + hh * k2q, r + hh * k2r, tb, xb, yb, zb, sb, wn, we, wd)
        v4n, v4e, v4d = vn + h * a3n, ve + h * a3e, vd + h * a3d
        a4n, a4e, a4d, k4w, k4x, k4y, k4z, k4p, k4q, k4r = f(
            v4n, v4e, v4d,
            qw + h * k3w, qx + h * k3x, qy + h * k3y, qz + h * k3z,
            p + h * k3p, q + h * k3q, r + h * k3r, tc, xc, yc, zc, sc, wn, we, wd)

        h6 = h / 6.0
        self._pn = pn + h6 * (vn + 2.0 * (v2n + v3n) + v4n)
        self._pe = pe + h6 * (ve + 2.0 * (v2e + v3e) + v4e)
        self._pd = pd + h6 * (vd + 2.0 * (v2d + v3d) + v4d)
        self._vn = vn + h6 * (a1n + 2.0 * (a2n + a3n) + a4n)
        self._ve = ve + h6 * (a1e + 2.0 * (a2e + a3e) + a4e)
        self._vd = vd + h6 * (a1d + 2.0 * (a2d + a3d) + a4d)
        qw += h6 * (k1w + 2.0 * (k2w + k3w) + k4w)
        qx += h6 * (k1x + 2.0 * (k2x + k3x) + k4x)
        qy += h6 * (k1y + 2.0 * (k2y + k3y) + k4y)
        qz += h6 * (k1z + 2.0 * (k2z + k3z) + k4z)
        inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)   # renormalise
        self._qw, self._qx, self._qy, self._qz = qw * inv, qx * inv, qy * inv, qz * inv
        self._p = p + h6 * (k1p + 2.0 * (k2p + k3p) + k4p)
        self._q = q + h6 * (k1q + 2.0 * (k2q + k3q) + k4q)
        self._r = r + h6 * (k1r + 2.0 * (k2r + k3r) + k4r)

    def _rest_on_ground(self) -> None:
        """At rest on the ground: pd = 0, no motion, roll and pitch levelled, yaw kept."""
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        self._qw, self._qx, self._qy, self._qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        self._pd = 0.0
        self._vn = self._ve = self._vd = 0.0
        self._p = self._q = self._r = 0.0

    def _rotor_loads(self, speeds, scales):
        t = x = y = z = s = 0.0
        for i, w in enumerate(speeds):
            f = self.cfg.k_thrust * scales[i] * w * w
            t += f; x += self._roll_arm[i] * f; y += self._pitch_arm[i] * f
            z += self._yaw_ratio[i] * f; s += w
        return t, x, y, z, s, 0.0, 0.0, 0.0

    def _update_outputs(self, thrust, tx, ty, tz, wsum, wn, we, wd) -> None:
        """Specific force and NED acceleration at the end of a step."""
        self._kfresh = False               # set_state and step end here: the kernel's arrays are stale
        self._torque = (tx, ty, tz)
        self._thrust = thrust
        g = self.gravity
        if self._landed:
            # The ground's normal force and friction balance everything: a = 0 and the
            # accelerometer reads R^T (0, 0, -g) = (0, 0, -g) for the levelled attitude.
            self._sf = (0.0, 0.0, -g)
            self._acc = (0.0, 0.0, 0.0)
            return
        # In the air: f = F / m with the same drag as the derivative (gravity excluded).
        dvn, dve, dvd, *_ = self._derivative(
            self._vn, self._ve, self._vd, self._qw, self._qx, self._qy, self._qz,
            self._p, self._q, self._r, thrust, tx, ty, tz, wsum, wn, we, wd)
        an, ae, ad = dvn, dve, dvd - g                 # non-gravitational acceleration, NED
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        xy, xz, yz = qx * qy, qx * qz, qy * qz
        wx, wy, wz = qw * qx, qw * qy, qw * qz
        self._sf = ((1.0 - 2.0 * (yy + zz)) * an + 2.0 * (xy + wz) * ae + 2.0 * (xz - wy) * ad,
                    2.0 * (xy - wz) * an + (1.0 - 2.0 * (xx + zz)) * ae + 2.0 * (yz + wx) * ad,
                    2.0 * (xz + wy) * an + 2.0 * (yz - wx) * ae + (1.0 - 2.0 * (xx + yy)) * ad)
        self._acc = (dvn, dve, dvd)

    # ------------------------------------------------------------------ truth
    @property
    def position(self) -> tuple[float, float, float]:
        return (self._pn, self._pe, self._pd)

    @property
    def velocity(self) -> tuple[float, float, float]:
        return (self._vn, self._ve, self._vd)

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return (self._qw, self._qx, self._qy, self._qz)

    @property
    def rates(self) -> tuple[float, float, float]:
        return (self._p, self._q, self._r)

    @property
    def specific_force(self) -> tuple[float, float, float]:
        return self._sf

    @property
    def acceleration_ned(self) -> tuple[float, float, float]:
        return self._acc

    @property
    def motor_speeds(self) -> tuple[float, ...]:
        return tuple(self._w)

    @property
    def landed(self) -> bool:
        return self._landed

    @property
    def height(self) -> float:
        """Height of the centre of mass above the ground [m] (= -pd)."""
        return -self._pd

    @property
    def thrust(self) -> float:
        """Total rotor thrust at the end of the last step [N]."""
        return self._thrust

    @property
    def torque(self) -> tuple[float, float, float]:
        """Rotor torque about the centre of mass at the end of the last step [N m], body."""
        return self._torque

    def euler(self) -> tuple[float, float, float]:
        """Z-Y-X Euler angles (roll, pitch, yaw) of the attitude, eq. 1 [rad]."""
        qw, qx, qy, qz = self._qw, self._qx, self._qy, self._qz
        roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        s = 2.0 * (qw * qy - qz * qx)
        pitch = math.asin(1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        return roll, pitch, yaw

    def total_current(self, voltage: float,
                      thrust_scale: Sequence[float] | None = None) -> float:
        """Electrical current drawn from the battery [A] at supply ``voltage`` [V].

        Shaft power of rotor i is ``Q_i w_i = s_i k_Q w_i^3``; the motor and ESC turn
        electrical into shaft power with ``motor_efficiency``; the avionics draw a constant
        current on top.
        """
        if not (voltage > 0.1 and math.isfinite(voltage)):
            voltage = 0.1                      # a dead battery: avoid dividing by zero
        k_q = self.cfg.k_torque
        scales = thrust_scale if thrust_scale is not None else (1.0,) * self._n
        shaft = 0
        for s, w in zip(scales, self._w):     # the sum's order and start (0) as sum() had them
            shaft += k_q * max(s, 0.0) * w * w * w
        return shaft / (self.cfg.motor_efficiency * voltage) + self.cfg.avionics_current


def _kernel():
    """The compiled step (``sitl.dynamics_kernel.KERNEL``) or None; imported on first use so
    that importing this module stays light."""
    global _KERNEL
    if _KERNEL is False:
        from sitl.dynamics_kernel import KERNEL

        _KERNEL = KERNEL
    return _KERNEL


_KERNEL = False


def _finite3(values: Sequence[float], name: str) -> tuple[float, float, float]:
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be 3 finite numbers, got {values!r}")
    return float(values[0]), float(values[1]), float(values[2])
