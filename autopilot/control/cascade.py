"""The whole control cascade, run on every IMU sample (250 Hz) by the autopilot app.

    pos_err, vel_ff, acc_ff --> HorizontalControl --> acc_ne --+
    height_sp / descend, eps -> AltitudeControl ---> u_z ------+--> thrust.py (eqs. 13, 17, 18)
                                                                      | q_sp, collective
                                                     AttitudeControl <+
                                                          | rates_sp
                                                     RateControl --> torque --> Mixer --> motors 0..1

Two parts, as PX4 runs them (docs/control.md, "The loops' order"): ``outer_step`` (altitude,
horizontal, thrust direction and collective) leaves an attitude setpoint and a collective
held; ``inner_step`` (attitude, rate, mixer) turns the latest held setpoint and a sample's
attitude and rates into motor commands. quad-autopilot runs the inner step before its send
and the outer step after it, so the outer loops act one sample later; ``update`` and
``command`` run both on one sample (outer, then inner: the single-rate law).

Anti-windup across loops: while the mixer saturated on the previous inner step the rate
integrators are frozen, while the tilt limit cut the horizontal demand on the previous
outer step the velocity integrators are; while the collective is at its minimum (on the
ground, before lift-off) every integrator is frozen so nothing winds up against the floor.
"""
from __future__ import annotations

import math
import struct

from mavio.jit import entry_point

from . import kernels as _k
from .altitude import AltitudeControl
from .attitude import AttitudeControl
from .mixer import Mixer
from .position import HorizontalControl
from .rate import RateControl
from .thrust import attitude_from_acceleration
from .types import HORIZONTAL_MODES, ControlInput, ControlParams, ControlSetpoint, ControlStatus

__all__ = ["Cascade"]

GRAVITY = 9.80665
_CUT_STATUS = ControlStatus((0.0, 0.0), (0.0, 0.0), 0.0, 0.0, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0,
                            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False, None)
_NO_INNER = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False)     # an inner step's status values before the first
_HELD_CUT = "cut"          # the held setpoint of a thrust cut: the inner step gives zeros
_HELD_KERNEL = "kernel"    # the held setpoint lives in the compiled step's state (S_SP_Q, S_SP_THRUST)


def _finite_input(dt: float, inp: ControlInput, sp: ControlSetpoint) -> bool:
    return _finite(dt, inp.q, inp.roll, inp.pitch, inp.yaw, inp.rates, inp.vel_ned, inp.height, inp.climb_rate, sp)


def _finite(dt, q4, roll, pitch, yaw, rates, vel_ned, h, climb, sp: ControlSetpoint) -> bool:
    # one expression instead of a loop of isfinite calls (it runs every sample): v - v is 0.0
    # for a finite v and NaN for an infinite or NaN one, so the sum is 0.0 iff all are finite
    if not (dt > 0.0 and dt - dt == 0.0):
        return False
    qw, qx, qy, qz = q4
    p, q, r = rates
    vn, ve, vd = vel_ned
    en, ee = sp.pos_err_ne
    fn, fe = sp.vel_ff_ne
    an, ae = sp.acc_ff_ne
    yaw_sp = sp.yaw_sp
    total = ((qw - qw) + (qx - qx) + (qy - qy) + (qz - qz) + (roll - roll) + (pitch - pitch) + (yaw - yaw)
             + (p - p) + (q - q) + (r - r) + (vn - vn) + (ve - ve) + (vd - vd) + (h - h) + (climb - climb)
             + (en - en) + (ee - ee) + (fn - fn) + (fe - fe) + (an - an) + (ae - ae) + (yaw_sp - yaw_sp))
    if sp.attitude_ff is not None:
        ff_roll, ff_pitch = sp.attitude_ff
        total += (ff_roll - ff_roll) + (ff_pitch - ff_pitch)
    return total == 0.0


def _finite_outer(dt, roll, pitch, yaw, vel_ned, h, climb, sp: ControlSetpoint) -> bool:
    """``_finite`` for what the outer step reads (not the attitude quaternion and rates)."""
    if not (dt > 0.0 and dt - dt == 0.0):
        return False
    vn, ve, vd = vel_ned
    en, ee = sp.pos_err_ne
    fn, fe = sp.vel_ff_ne
    an, ae = sp.acc_ff_ne
    yaw_sp = sp.yaw_sp
    total = ((roll - roll) + (pitch - pitch) + (yaw - yaw) + (vn - vn) + (ve - ve) + (vd - vd) + (h - h)
             + (climb - climb) + (en - en) + (ee - ee) + (fn - fn) + (fe - fe) + (an - an) + (ae - ae)
             + (yaw_sp - yaw_sp))
    if sp.attitude_ff is not None:
        ff_roll, ff_pitch = sp.attitude_ff
        total += (ff_roll - ff_roll) + (ff_pitch - ff_pitch)
    return total == 0.0


def _finite_inner(dt, q4, rates) -> bool:
    """``_finite`` for what the inner step reads: dt, the attitude quaternion, the rates."""
    if not (dt > 0.0 and dt - dt == 0.0):
        return False
    qw, qx, qy, qz = q4
    p, q, r = rates
    return (qw - qw) + (qx - qx) + (qy - qy) + (qz - qz) + (p - p) + (q - q) + (r - r) == 0.0


class Cascade:
    def __init__(self, params: ControlParams, mixer: Mixer, *, gravity: float = GRAVITY) -> None:
        if not isinstance(mixer, Mixer):
            raise ValueError("Cascade needs the airframe's Mixer (Mixer.from_geometry(frame_rotors(...)))")
        self.mixer = mixer
        self.gravity = gravity
        self.rate = RateControl()
        self.attitude = AttitudeControl()
        self.horizontal = HorizontalControl()
        self.altitude = AltitudeControl()
        self.params = ControlParams()
        self.set_params(params if params is not None else ControlParams())
        self._mixer_saturated = False
        self._tilt_limited = False
        self._zero = (0.0,) * mixer.n
        self._last_motors = self._zero
        self.rejected = 0          # steps whose input was not finite (the last command or setpoint was held)
        self._kernel = None        # the compiled step (use_kernel), else the loop objects run
        self._k_mixer = None
        self._held = None          # the setpoint the inner step uses: None (none yet), _HELD_CUT,
        #                            _HELD_KERNEL, or (q_sp, thrust) of the loop objects' outer step
        self._outer_vals = None    # the loop objects' last outer step: its ControlStatus values
        self._inner_vals = _NO_INNER
        self.status = None         # ControlStatus | None (a property: built from the last steps when read)

    # -- the status: the compiled step leaves its output values, built into a ControlStatus when read
    @property
    def status(self) -> ControlStatus | None:
        """The intermediate setpoints: the held outer setpoints with the last inner step's rates,
        torques and saturation (None after a reset)."""
        if self._status_due:
            self._status_due = False
            if self._kernel is not None:
                o = self._OUT.tolist()
                vision = o[_k.O_VISION]
                self._status = ControlStatus((o[0], o[1]), (o[2], o[3]), o[4], o[5], o[6], o[7], o[8],
                                             (o[9], o[10], o[11], o[12]), o[13], (o[14], o[15], o[16]),
                                             (o[17], o[18], o[19]), o[20] != 0.0,
                                             None if vision != vision else vision)
            else:
                vel_sp, acc, u_z, h_sp, roll, pitch, yaw, q_sp, thrust, vision = self._outer_vals
                rates_sp, torque, saturated = self._inner_vals
                self._status = ControlStatus(vel_sp, acc, u_z, h_sp, roll, pitch, yaw, q_sp, thrust, rates_sp,
                                             torque, saturated, vision)
        return self._status

    @status.setter
    def status(self, value: ControlStatus | None) -> None:
        self._status = value
        self._status_due = False
        self._thrust_sp = None if value is None else value.thrust_sp

    @property
    def has_setpoint(self) -> bool:
        """An outer step (or a thrust cut) left a setpoint for ``inner_step`` since the last reset."""
        return self._held is not None

    # -- the compiled step (kernels.py): the same numerics over arrays, for the lockstep path
    def use_kernel(self) -> bool:
        """Run ``update`` through ``kernels.cascade_step`` from now on (when kernels.enable()
        found numba; False otherwise). The loop objects keep the gains and limits (their
        setters validate them); the compiled step keeps the loops' state, so ``rate``,
        ``horizontal``, ``altitude`` and ``mixer.last_status`` are not updated meanwhile:
        ``status`` is the cascade's output either way."""
        if _k.KERNELS is None:
            return False
        import numpy as np

        self._np = np
        self._S = np.zeros(_k.N_STATE)
        self._G = np.zeros(_k.N_GAINS)
        self._C = np.zeros(_k.N_CONST)
        # the inputs: IN views these bytes, written by one struct.pack_into a sample (a C loop; a numpy
        # slice store of the tuple converts value by value): the same float64s
        self._in_buf = bytearray(8 * _k.N_IN)
        self._IN = np.frombuffer(self._in_buf, dtype=np.float64)
        self._in_pack = struct.Struct(f"={_k.N_IN}d").pack_into
        self._in_pack_inner = struct.Struct(f"={_k.I_VEL}d").pack_into    # the inner step's: IN[:I_VEL]
        self._load_state()
        self._pack_constants()
        self._kernel = _k.KERNELS["cascade_step"]
        self._k_outer = _k.KERNELS["outer_step"]
        self._k_inner = _k.KERNELS["inner_step"]
        self._k_inner_entry = None
        self._k_mixer = None
        self._OUT = np.zeros(_k.N_OUT + self.mixer.n)
        if self._held is not None and self._held is not _HELD_CUT:
            self._held = _HELD_KERNEL
        self._status_due = False
        return True

    def _pids(self):
        return (*self.rate._pids, self.horizontal._pid_n, self.horizontal._pid_e, self.altitude._pid)

    def _pack_constants(self) -> None:
        G, C = self._G, self._C
        for k, pid in enumerate(self._pids()):
            G[8 * k:8 * k + 8] = (pid.kp, pid.ki, pid.kd, pid.i_limit, pid.out_min, pid.out_max, pid.d_cutoff_hz,
                                  pid._d_tau)
        r, a, h, z, p = self.rate, self.attitude, self.horizontal, self.altitude, self.params
        C[_k.C_RATE_FF:_k.C_RATE_FF + 3] = r._ff
        C[_k.C_ATT_GAIN:_k.C_ATT_GAIN + 3] = a._gain
        C[_k.C_YAW_WEIGHT] = a._yaw_weight
        C[_k.C_RATE_LIMIT:_k.C_RATE_LIMIT + 3] = a._rate_limit
        C[_k.C_POS_P], C[_k.C_POS_I], C[_k.C_I_ZONE] = h._pos_p, h._pos_i, h._i_zone
        C[_k.C_POS_I_LIM], C[_k.C_VEL_MAX], C[_k.C_ACC_MAX] = h._pos_integral[2], h._vel_max, h._acc_max
        C[_k.C_VEL_UP], C[_k.C_VEL_DN], C[_k.C_ERR_MAX], C[_k.C_SP_ACC] = z._vel_up, z._vel_dn, z._err_max, z._sp_acc
        C[_k.C_VIS_W], C[_k.C_FOCAL], C[_k.C_LENGTH] = z._vis_w, z._focal, z._length
        C[_k.C_GRAVITY], C[_k.C_THR_HOVER], C[_k.C_TILT_MAX] = self.gravity, p.MPC_THR_HOVER, p.MPC_TILTMAX_AIR
        C[_k.C_THR_MIN], C[_k.C_THR_MAX] = p.MPC_THR_MIN, p.MPC_THR_MAX

    def _load_state(self) -> None:
        """The loop objects' state into the compiled step's (when it takes over)."""
        S = self._S
        for k, pid in enumerate(self._pids()):
            S[5 * k:5 * k + 5] = (pid._integral, pid._prev_error, pid._d_filtered, float(pid._has_prev), pid._output)
        r, h, z = self.rate, self.horizontal, self.altitude
        S[_k.S_RATE_PREV:_k.S_RATE_PREV + 3] = r._prev_rates
        S[_k.S_RATE_HAS_PREV] = float(r._has_prev)
        S[_k.S_RATE_OUT:_k.S_RATE_OUT + 3] = r._output
        S[_k.S_POS_INT:_k.S_POS_INT + 2] = h._pos_integral[:2]
        S[_k.S_PREV_VEL:_k.S_PREV_VEL + 2] = h._prev_vel
        S[_k.S_HOR_HAS_PREV] = float(h._has_prev)
        S[_k.S_VEL_SP:_k.S_VEL_SP + 2] = h.vel_sp
        S[_k.S_HOR_LIMITED] = float(h.limited)
        S[_k.S_ALT_SP], S[_k.S_ALT_SP_VALID], S[_k.S_ALT_SP_RATE] = z._sp, float(z._sp_valid), z._sp_rate
        S[_k.S_ALT_VISION] = math.nan if z.vision_height is None else z.vision_height
        S[_k.S_MIX_SATURATED] = float(self._mixer_saturated)
        S[_k.S_TILT_LIMITED] = float(self._tilt_limited)
        if type(self._held) is tuple:
            (qw, qx, qy, qz), thrust = self._held
            S[_k.S_SP_Q:_k.S_SP_Q + 4] = (qw, qx, qy, qz)
            S[_k.S_SP_THRUST] = thrust

    def _tables(self) -> None:
        mixer = self.mixer
        if self._k_mixer is not mixer:           # a new airframe table (CA_* applied at a disarm)
            np = self._np
            yf = mixer.yaw_factors
            pairs = [(i, j) for i in range(mixer.n) for j in range(mixer.n) if yf[i] != yf[j]]
            self._k_tables = (np.array(mixer.roll_factors), np.array(mixer.pitch_factors), np.array(yf),
                              np.array(pairs, dtype=np.int64).reshape(-1, 2))
            out = np.zeros(_k.N_OUT + mixer.n)
            out[:_k.N_OUT] = self._OUT[:_k.N_OUT]       # the held setpoint's status values stay
            self._OUT = out
            self._k_mixer = mixer

    def _pack(self, dt: float, q, roll, pitch, rates, vel, height, climb, target_size_px,
              sp: ControlSetpoint, grounded: bool, p) -> None:
        nan = math.nan
        descend = sp.descend_rate if sp.descend_rate is not None else \
            (p.MPC_LAND_SPEED if sp.height_sp is None else None)
        ff = sp.attitude_ff
        # IN[:] = (...), the same float64s written by one struct.pack_into into the bytes IN views
        self._in_pack(self._in_buf, 0,
                      dt, q[0], q[1], q[2], q[3], roll, pitch, rates[0], rates[1], rates[2], vel[0], vel[1],
                      height, climb, nan if target_size_px is None else target_size_px,
                      1.0 if sp.horizontal == "level" else 0.0, sp.pos_err_ne[0], sp.pos_err_ne[1], sp.vel_ff_ne[0],
                      sp.vel_ff_ne[1], sp.acc_ff_ne[0], sp.acc_ff_ne[1], nan if sp.height_sp is None else sp.height_sp,
                      nan if descend is None else descend, sp.yaw_sp, 0.0 if ff is None else 1.0,
                      0.0 if ff is None else ff[0], 0.0 if ff is None else ff[1], 1.0 if grounded else 0.0)

    def _update_compiled(self, dt: float, q, roll, pitch, rates, vel, height, climb, target_size_px,
                         sp: ControlSetpoint, grounded: bool, p) -> tuple[float, ...]:
        """Both steps on one sample (kernels.cascade_step: outer, then inner)."""
        self._tables()
        self._pack(dt, q, roll, pitch, rates, vel, height, climb, target_size_px, sp, grounded, p)
        rf, pf, yf, pairs = self._k_tables
        OUT = self._OUT
        self._kernel(self._S, self._G, self._C, rf, pf, yf, pairs, self._IN, OUT)
        o = OUT.tolist()
        motors = tuple(o[_k.O_MOTORS:])
        self._held = _HELD_KERNEL
        self._status_due = True        # the ControlStatus is built when read (status)
        self._thrust_sp = o[_k.O_THRUST]
        self._last_motors = motors
        return motors

    def _outer_compiled(self, dt: float, q, roll, pitch, rates, vel, height, climb, target_size_px,
                        sp: ControlSetpoint, grounded: bool, p) -> None:
        self._pack(dt, q, roll, pitch, rates, vel, height, climb, target_size_px, sp, grounded, p)
        self._k_outer(self._S, self._G, self._C, self._IN, self._OUT)
        self._held = _HELD_KERNEL
        self._status_due = True
        self._thrust_sp = self._OUT.item(_k.O_THRUST)

    def _inner_compiled(self, dt: float, q, rates) -> tuple[float, ...]:
        self._tables()
        # IN[:I_VEL]: dt, q, rates (roll and pitch between them are the outer step's: it packs them itself)
        self._in_pack_inner(self._in_buf, 0, dt, q[0], q[1], q[2], q[3], 0.0, 0.0, rates[0], rates[1], rates[2])
        rf, pf, yf, pairs = self._k_tables
        OUT = self._OUT
        entry = self._k_inner_entry
        if entry is None:
            self._k_inner(self._S, self._G, self._C, rf, pf, yf, pairs, self._IN, OUT)
            self._k_inner_entry = entry_point(self._k_inner)   # the inner step runs before the send
        else:
            entry(self._S, self._G, self._C, rf, pf, yf, pairs, self._IN, OUT)
        motors = tuple(OUT[_k.O_MOTORS:].tolist())
        self._status_due = True
        self._last_motors = motors
        return motors

    def _outer_objects(self, dt: float, roll, pitch, vel, height, climb, target_size_px, sp: ControlSetpoint,
                       grounded: bool, p) -> None:
        """The outer loops (the loop objects): the attitude setpoint and collective held."""
        # -- vertical: u_z (eqs. 14-16)
        u_z = self.altitude.update(height, climb, dt, height_sp=sp.height_sp,
                                   descend_rate=sp.descend_rate if sp.descend_rate is not None else
                                   (p.MPC_LAND_SPEED if sp.height_sp is None else None),
                                   target_size_px=target_size_px, roll=roll, pitch=pitch)
        # -- horizontal
        if sp.horizontal == "level":
            self.horizontal.reset()
            acc_n = acc_e = 0.0
        else:
            acc_n, acc_e = self.horizontal.update(sp.pos_err_ne, (vel[0], vel[1]), sp.vel_ff_ne, sp.acc_ff_ne, dt,
                                                  freeze_integral=grounded or self._tilt_limited)
        if sp.attitude_ff is not None:
            # roll/pitch feed-forward (e.g. Frenet) as the equivalent heading-frame acceleration
            roll_ff, pitch_ff = sp.attitude_ff
            g_uz = self.gravity - u_z
            fwd = -g_uz * math.tan(pitch_ff)
            right = g_uz * math.tan(roll_ff) / math.cos(pitch_ff)
            cy, sy = math.cos(sp.yaw_sp), math.sin(sp.yaw_sp)
            acc_n += cy * fwd - sy * right
            acc_e += sy * fwd + cy * right
        # -- attitude setpoint and collective (eqs. 13, 17, 18)
        att = attitude_from_acceleration(acc_n, acc_e, u_z, sp.yaw_sp, gravity=self.gravity,
                                         thr_hover=p.MPC_THR_HOVER, tilt_max=p.MPC_TILTMAX_AIR,
                                         thr_min=p.MPC_THR_MIN, thr_max=p.MPC_THR_MAX)
        thrust = att.thrust
        self._tilt_limited = att.acc_ne_used[0] != acc_n or att.acc_ne_used[1] != acc_e
        self._held = (att.q, thrust)
        self._outer_vals = (self.horizontal.vel_sp if sp.horizontal != "level" else (0.0, 0.0), att.acc_ne_used,
                            u_z, self.altitude.setpoint, att.roll, att.pitch, att.yaw, att.q, thrust,
                            self.altitude.vision_height)
        self._thrust_sp = thrust
        self._status_due = True

    def _inner_objects(self, dt: float, q, rates) -> tuple[float, ...]:
        """The inner loops (the loop objects) on the held setpoint."""
        q_sp, thrust = self._held
        rates_sp = self.attitude.update(q_sp, q)
        torque = self.rate.update(rates_sp, rates, dt,
                                  freeze_integral=self._mixer_saturated or thrust <= self.params.MPC_THR_MIN + 1e-9)
        motors = self.mixer.mix(torque[0], torque[1], torque[2], thrust)
        mix_status = self.mixer.last_status
        self._mixer_saturated = mix_status.rp_scale < 1.0 or mix_status.yaw_scale < 1.0
        self._inner_vals = (rates_sp, torque, mix_status.saturated)
        self._status_due = True
        self._last_motors = motors
        return motors

    def set_params(self, p: ControlParams) -> None:
        """Apply a (validated) parameter set to every loop; the loops keep their state."""
        self.params = p
        self.rate.set_gains(0, p.MC_ROLLRATE_P, p.MC_ROLLRATE_I, p.MC_ROLLRATE_D)
        self.rate.set_gains(1, p.MC_PITCHRATE_P, p.MC_PITCHRATE_I, p.MC_PITCHRATE_D)
        self.rate.set_gains(2, p.MC_YAWRATE_P, p.MC_YAWRATE_I, p.MC_YAWRATE_D)
        self.rate.set_integrator_limits((p.MC_RR_INT_LIM, p.MC_PR_INT_LIM, p.MC_YR_INT_LIM))
        self.rate.set_derivative_cutoff(p.MC_DTERM_CUTOFF)
        self.rate.set_feed_forward((p.MC_ROLLRATE_FF, p.MC_PITCHRATE_FF, p.MC_YAWRATE_FF))
        self.attitude.set_gains((p.MC_ROLL_P, p.MC_PITCH_P, p.MC_YAW_P))
        self.attitude.set_yaw_weight(p.MC_YAW_WEIGHT)
        self.attitude.set_rate_limits((p.MC_ROLLRATE_MAX, p.MC_PITCHRATE_MAX, p.MC_YAWRATE_MAX))
        self.horizontal.set_position_gain(p.MPC_XY_P)
        self.horizontal.set_position_integrator(p.MPC_XY_I, p.MPC_XY_I_ZONE, p.MPC_XY_I_LIM)
        self.horizontal.set_velocity_gains(p.MPC_XY_VEL_P, p.MPC_XY_VEL_I, p.MPC_XY_VEL_D, p.MPC_XY_VEL_I_LIM)
        self.horizontal.set_limits(p.MPC_XY_VEL_MAX, p.MPC_ACC_HOR_MAX)
        self.altitude.set_gains(p.MPC_Z_P, p.MPC_Z_I, p.MPC_Z_D, p.MPC_Z_I_LIM)
        self.altitude.set_limits(p.MPC_Z_VEL_MAX_UP, p.MPC_Z_VEL_MAX_DN, p.MPC_Z_ERR_MAX,
                                 p.MPC_ACC_UP_MAX, p.MPC_ACC_DOWN_MAX, p.MPC_Z_SP_ACC)
        self.altitude.set_vision(p.TRK_Z_VIS_W, p.TRK_FOCAL_PX, p.TRK_TGT_LEN)
        if getattr(self, "_kernel", None) is not None:
            self._pack_constants()

    def reset(self) -> None:
        """Every loop at rest, no setpoint held (the next sample runs both steps)."""
        self.rate.reset()
        self.horizontal.reset()
        self.altitude.reset()
        self._mixer_saturated = False
        self._tilt_limited = False
        self._last_motors = self._zero
        self._held = None
        self._outer_vals = None
        self._inner_vals = _NO_INNER
        self.status = None
        if self._kernel is not None:
            self._load_state()        # the loops just reset: their state is the compiled step's again
            self._OUT[_k.O_RATES_SP:_k.O_VISION] = 0.0      # no inner step yet (as _NO_INNER)

    # -- the two parts, for quad-autopilot's order: inner_step before the send, outer_step after it
    def outer_step(self, dt: float, est, target_size_px: float | None, sp: ControlSetpoint) -> float | None:
        """The outer loops (altitude, horizontal, thrust direction and collective, eqs. 13-18) on
        ``est`` (NavEstimate's names: roll, pitch, yaw, vel_ned, height; climb rate = -v_down):
        the attitude setpoint and collective the following ``inner_step`` calls use. Returns the
        collective (``thrust_sp``). A thrust cut resets every loop and holds zeros; a non-finite
        input (or dt <= 0) changes nothing (counted in ``rejected``): the held setpoint stays."""
        if sp.thrust_cut:
            self.reset()
            self.status = _CUT_STATUS
            self._held = _HELD_CUT
            return self._thrust_sp
        vel = est.vel_ned
        climb = -vel[2]
        roll, pitch, height = est.roll, est.pitch, est.height
        if not _finite_outer(dt, roll, pitch, est.yaw, vel, height, climb, sp):
            self.rejected += 1
            return self._thrust_sp
        grounded = self._grounded(sp)
        if self._kernel is not None:
            self._tables()
            self._outer_compiled(dt, est.q, roll, pitch, est.rates, vel, height, climb, target_size_px, sp,
                                 grounded, self.params)
        else:
            self._outer_objects(dt, roll, pitch, vel, height, climb, target_size_px, sp, grounded, self.params)
        return self._thrust_sp

    def inner_step(self, dt: float, q, rates) -> tuple[float, ...]:
        """The inner loops (attitude, rate, mixer) on the sample's attitude quaternion ``q`` and
        body ``rates`` against the held setpoint: the motor commands (motor i+1 at index i,
        0..1). A non-finite input (or dt <= 0) changes nothing and returns the last command
        (counted in ``rejected``). Needs a setpoint (``has_setpoint``: an ``outer_step``,
        ``command`` or ``update`` since the last reset)."""
        held = self._held
        if held is None:
            raise RuntimeError("Cascade.inner_step: no setpoint held since the last reset (run outer_step, "
                               "command or update first)")
        if held is _HELD_CUT:
            return (0.0,) * self.mixer.n
        if not _finite_inner(dt, q, rates):
            self.rejected += 1
            return self._last_motors
        if self._kernel is not None:
            return self._inner_compiled(dt, q, rates)
        return self._inner_objects(dt, q, rates)

    def command(self, dt: float, est, target_size_px: float | None,
                sp: ControlSetpoint) -> tuple[tuple[float, ...], float]:
        """``update(dt, ControlInput from est, sp)`` for the lockstep critical path: the motor
        commands and the collective (``thrust_sp``) of the status ``update`` would return.

        ``est`` is any estimate with NavEstimate's names (the filter's FlightEstimate): its
        fields go to the compiled step directly, as ``navigator.control_input`` maps them
        (climb rate = -v_down), and ``status`` is built only when read. Without the compiled
        step it is ``update`` itself. The same commands and status bit for bit
        (tests/autopilot/test_cascade_command.py)."""
        if self._kernel is None or sp.thrust_cut:
            vel = est.vel_ned
            motors, status = self.update(dt, ControlInput(est.q, est.roll, est.pitch, est.yaw, est.rates, vel,
                                                          est.height, -vel[2], target_size_px), sp)
            return motors, status.thrust_sp
        q, roll, pitch, rates, vel, height = est.q, est.roll, est.pitch, est.rates, est.vel_ned, est.height
        climb = -vel[2]
        if not _finite(dt, q, roll, pitch, est.yaw, rates, vel, height, climb, sp):
            self.rejected += 1
            status = self.status
            return self._last_motors, (status if status is not None else _CUT_STATUS).thrust_sp
        p = self.params
        motors = self._update_compiled(dt, q, roll, pitch, rates, vel, height, climb, target_size_px, sp,
                                       self._grounded(sp), p)
        return motors, self._thrust_sp

    def _grounded(self, sp: ControlSetpoint) -> bool:
        """The checks both entry points make of an admitted sample: a known horizontal mode,
        and whether the collective sat at its floor on the last sample (on the ground: the
        horizontal I holds)."""
        if sp.horizontal not in HORIZONTAL_MODES:
            raise ValueError(f"ControlSetpoint.horizontal must be one of {HORIZONTAL_MODES}, got {sp.horizontal!r}")
        last = self._thrust_sp
        return last is not None and last <= self.params.MPC_THR_MIN + 1e-9

    def update(self, dt: float, inp: ControlInput, sp: ControlSetpoint) -> tuple[tuple[float, ...], ControlStatus]:
        """Motor commands (motor i+1 at index i, 0..1) and the intermediate setpoints.

        A sample with a non-finite input (or dt <= 0) changes no state and returns the last
        command: one bad estimate must neither stop the motors nor poison the integrators.
        """
        if sp.thrust_cut:
            self.reset()
            status = _CUT_STATUS
            self.status = status
            self._held = _HELD_CUT
            return (0.0,) * self.mixer.n, status    # the mixer may be swapped (frame parameter)
        if not _finite_input(dt, inp, sp):
            self.rejected += 1
            return self._last_motors, self.status if self.status is not None else _CUT_STATUS
        grounded = self._grounded(sp)
        p = self.params
        if self._kernel is not None:
            motors = self._update_compiled(dt, inp.q, inp.roll, inp.pitch, inp.rates, inp.vel_ned, inp.height,
                                           inp.climb_rate, inp.target_size_px, sp, grounded, p)
            return motors, self.status
        self._outer_objects(dt, inp.roll, inp.pitch, inp.vel_ned, inp.height, inp.climb_rate, inp.target_size_px,
                            sp, grounded, p)
        motors = self._inner_objects(dt, inp.q, inp.rates)
        return motors, self.status
