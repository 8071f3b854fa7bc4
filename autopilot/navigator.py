"""The navigator: what each flight mode asks of the control cascade (a ``ControlSetpoint``).

As PX4's navigator sits between the commander (which mode) and the position controller
(how), this module turns the mode and the estimate into setpoints, and reports the two
events the commander waits for: the take-off height reached, and touchdown.

* TAKEOFF: hold the horizontal position where the climb began, height setpoint = the
  take-off height (the cascade ramps it at MPC_Z_VEL_MAX_UP); done within TKO_ALT_TOL.
* HOLD: hold the point where HOLD began, from the flow-aided velocity and position;
  when the target is in view and slower than HLD_TGT_SPD, hold over the target instead
  (the camera then bounds the drift that flow alone accumulates).
* TRACK: drive the target's relative position to zero at TRK_HEIGHT, with the estimated
  target velocity as feed-forward; with TRK_FRENET = 1 the Frenet-Serret reference
  (eqs. 9-12, autopilot.estimation.frenet.FrenetReference) sets the yaw along the target's
  path and the roll/pitch feed-forward of its curvature (the target's acceleration from its
  velocity through a TRK_FRENET_FC low-pass differentiator); below TRK_FRENET_VMIN (frame
  undefined) the yaw is held and the feed-forward is zero.  TRK_LEAD_GAIN > 0 (off by
  default) moves the setpoint toward the inside of the turn so that the banked camera keeps
  the target in view (``camera_lead``, docs/control.md).
* LAND: hold as in HOLD and descend at MPC_LAND_SPEED; touchdown = low climb rate, low
  collective (a fraction of hover) and the rangefinder at its minimum, all for LND_TD_TIME.
* STANDBY armed: motors idle (the app sends ARM_IDLE_THR without running the cascade);
  disarmed: thrust cut.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.commander import Mode
from autopilot.control.types import ControlInput, ControlSetpoint
from autopilot.estimation.frenet import FrenetReference, tilt_for_acceleration
from autopilot.estimation.types import AttitudeReference, NavEstimate

__all__ = ["NavigatorConfig", "Navigator", "control_input", "camera_lead"]

_CUT = ControlSetpoint("level", thrust_cut=True)
_NO_LEAD = (0.0, 0.0, 1.0)      # camera_lead's answer for a gain <= 0
_ZERO2 = (0.0, 0.0)             # ControlSetpoint's default acc_ff_ne


@dataclass(frozen=True, slots=True)
class NavigatorConfig:
    takeoff_tol: float = 0.08
    track_height: float = 1.0
    frenet: bool = True
    frenet_vmin: float = 0.3
    frenet_fc: float = 2.0
    lead_gain: float = 0.0
    lead_tilt: float = math.radians(15.0)
    hold_target_speed: float = 0.3
    land_speed: float = 0.3
    td_climb_rate: float = 0.15
    td_thrust_frac: float = 0.8
    td_range: float = 0.08
    td_time: float = 0.5
    thr_hover: float = 0.5
    tilt_max: float = math.radians(30.0)
    gravity: float = 9.80665

    @classmethod
    def from_params(cls, p) -> "NavigatorConfig":
        return cls(takeoff_tol=p["TKO_ALT_TOL"], track_height=p["TRK_HEIGHT"], frenet=p["TRK_FRENET"] >= 0.5,
                   frenet_vmin=p["TRK_FRENET_VMIN"], frenet_fc=p["TRK_FRENET_FC"],
                   lead_gain=p["TRK_LEAD_GAIN"], lead_tilt=p["TRK_LEAD_TILT"], hold_target_speed=p["HLD_TGT_SPD"],
                   land_speed=p["MPC_LAND_SPEED"], td_climb_rate=p["LND_TD_VZ"], td_thrust_frac=p["LND_TD_THR"],
                   td_range=p["LND_TD_RNG"], td_time=p["LND_TD_TIME"], thr_hover=p["MPC_THR_HOVER"],
                   tilt_max=p["MPC_TILTMAX_AIR"], gravity=p["EKF_GRAV"])


def camera_lead(acc_ne, curvature: float, height: float, gravity: float, gain: float,
                free_tilt: float) -> tuple[float, float, float]:
    """The setpoint's lead toward the inside of the target's turn: (offset north, east, scale).

    A body-fixed camera tilts with the thrust, so in a turn it looks away from the turn's
    centre by the bank angle; a setpoint offset d toward the centre turns the line of sight
    back by atan(d / h) and puts the vehicle on a smaller circle, which needs less bank.
    d = gain x h x (|a| / g - tan free_tilt), zero below free_tilt (slow paths fly on the
    target), at most half the radius of curvature.  The offset point moves on the inner
    circle at (1 - d kappa) of the target's speed and acceleration: ``scale``.
    """
    an, ae = acc_ne
    a = math.hypot(an, ae)
    if gain <= 0.0 or not a > 0.0 or height <= 0.0:
        return 0.0, 0.0, 1.0
    d = gain * height * (a / gravity - math.tan(free_tilt))
    if not d > 0.0:
        return 0.0, 0.0, 1.0
    if curvature > 0.0:
        d = min(d, 0.5 / curvature)
    scale = max(0.0, 1.0 - d * curvature)
    return d * an / a, d * ae / a, scale


def control_input(est: NavEstimate, target_size_px: float | None) -> ControlInput:
    """The cascade's input from the estimate (height up positive, climb rate = -v_down)."""
    return ControlInput(est.q, est.roll, est.pitch, est.yaw, est.rates, est.vel_ned, est.height,
                        -est.vel_ned[2], target_size_px)


class Navigator:
    """Per-mode setpoints; call ``setpoint`` once per IMU sample after the commander."""

    def __init__(self, cfg: NavigatorConfig | None = None):
        self.cfg = cfg or NavigatorConfig()
        self.frenet = FrenetReference(v_min=self.cfg.frenet_vmin, cutoff_hz=self.cfg.frenet_fc,
                                      tilt_max=self.cfg.tilt_max,
                                      gravity=self.cfg.gravity)
        self._k_step = None     # the compiled reference (use_kernel), else self.frenet runs
        self.reset()

    def configure(self, cfg: NavigatorConfig) -> None:
        self.cfg = cfg
        self.frenet.v_min = cfg.frenet_vmin
        self.frenet.diff.set_cutoff(cfg.frenet_fc)
        self.frenet.tilt_max = cfg.tilt_max
        self.frenet.gravity = cfg.gravity
        if self._k_step is not None:
            self._k_C = self._fk.constants(self.frenet)

    def use_kernel(self) -> bool:
        """The TRACK sample's Frenet reference through ``frenet_kernel.reference_step`` from now
        on (when ``frenet_kernel.enable()`` found numba; False otherwise): the same reference in
        one compiled call (tests/autopilot/test_frenet_kernel.py). ``self.frenet`` keeps the
        parameters; the kernel's state array the differentiator and the held yaw (so
        ``self.frenet``'s own state is not updated meanwhile)."""
        from autopilot.estimation import frenet_kernel as fk

        if fk.KERNELS is None:
            return False
        import numpy as np

        f = self.frenet
        self._fk = fk
        self._k_S = fk.new_state(f._yaw)
        if f.diff._t is not None:       # a reference already running: carried over
            self._k_S[fk.S_T:fk.S_AE + 1] = (f.diff._t, *f.diff._v, *f.diff.value)
        self._k_C = fk.constants(f)
        self._k_out = np.zeros(fk.N_OUT)
        self._k_step = fk.KERNELS["reference_step"]
        return True

    @property
    def last_reference(self) -> AttitudeReference | None:
        """The Frenet reference of the last TRACK sample (for logs; the compiled step's values
        are built into one when read)."""
        ref = self._last_ref
        if type(ref) is list:
            ref = self._last_ref = AttitudeReference(ref[0] == 1.0, ref[1], ref[2], ref[3], (ref[4], ref[5]),
                                                     ref[6], ref[7])
        return ref

    def reset(self) -> None:
        self._mode: Mode | None = None
        self._hold_ne = (0.0, 0.0)
        self._hold_yaw = 0.0
        self._hold_h = 1.0
        self._over_target = False
        self._td_since: float | None = None
        self.takeoff_done = False
        self.touchdown = False
        self._last_ref = None        # the Frenet reference of the last TRACK sample (last_reference)

    def _capture(self, est: NavEstimate) -> None:
        self._hold_ne = (est.pos_ned[0], est.pos_ned[1])
        self._hold_yaw = est.yaw

    def setpoint(self, mode: Mode, armed: bool, est: NavEstimate, t: float, *, takeoff_height: float,
                 range_m: float | None, last_thrust: float | None) -> ControlSetpoint:
        cfg = self.cfg
        if mode != self._mode:
            entering, previous = mode, self._mode
            self._mode = mode
            self._td_since = None
            self.takeoff_done = False
            self.touchdown = False
            self._over_target = False
            self._capture(est)
            # HOLD keeps the height the vehicle was asked for, else the one it has
            if previous == Mode.TAKEOFF:
                self._hold_h = takeoff_height
            elif previous == Mode.TRACK:
                self._hold_h = cfg.track_height
            else:
                self._hold_h = max(0.3, est.height)
            if entering == Mode.TRACK:
                self.frenet.reset(est.yaw)
                if self._k_step is not None:
                    self._k_S[:] = self._fk.new_state(est.yaw)
        if not armed or mode == Mode.STANDBY:
            return _CUT
        pn, pe = est.pos_ned[0], est.pos_ned[1]

        if mode == Mode.TRACK:
            rel = est.target_rel_ne
            tv = est.target_vel_ne
            yaw_sp = self._hold_yaw
            att_ff = None
            err = (rel[0], rel[1])
            vff = (tv[0], tv[1])
            if cfg.frenet:
                if self._k_step is None:
                    ref = self.frenet.update(t, tv)      # eqs. 9-12
                    self._last_ref = ref
                    valid = ref.valid
                    if valid:
                        yaw, roll, pitch, curvature = ref.yaw, ref.roll, ref.pitch, ref.curvature
                        acc_n, acc_e = ref.accel_ne
                else:
                    # the same reference in one compiled call (frenet_kernel), the record built when read
                    out = self._k_out
                    self._k_step(self._k_S, self._k_C, t, float(tv[0]), float(tv[1]), out)
                    status, yaw, roll, pitch, acc_n, acc_e, curvature, _speed = o = out.tolist()
                    if status == 2.0:     # what frenet_frame raises (a non-finite acceleration)
                        raise ValueError(f"frenet_frame: non-finite input vel={(float(tv[0]), float(tv[1]), 0.0)!r} "
                                         f"acc={(acc_n, acc_e, 0.0)!r}")
                    self._last_ref = o
                    valid = status == 1.0
                if valid:
                    yaw_sp = yaw
                    att_ff = (roll, pitch)
                    self._hold_yaw = yaw
                    # the lead is off by default (TRK_LEAD_GAIN 0: camera_lead returns no offset)
                    dn, de, scale = camera_lead((acc_n, acc_e), curvature, cfg.track_height, cfg.gravity,
                                                cfg.lead_gain, cfg.lead_tilt) if cfg.lead_gain > 0.0 else _NO_LEAD
                    if scale != 1.0 or dn or de:
                        err = (rel[0] + dn, rel[1] + de)
                        vff = (tv[0] * scale, tv[1] * scale)
                        att_ff = tilt_for_acceleration(acc_n * scale, acc_e * scale, 0.0,
                                                       yaw, cfg.gravity, cfg.tilt_max)
            # positional (horizontal, pos_err_ne, vel_ff_ne, acc_ff_ne, height_sp, descend_rate, yaw_sp,
            # attitude_ff): the same setpoint, without keyword matching every TRACK sample
            return ControlSetpoint("track", err, vff, _ZERO2, cfg.track_height, None, yaw_sp, att_ff)

        # TAKEOFF, HOLD, LAND: a hold point, over the target when it is in view and slow
        pos_err = (self._hold_ne[0] - pn, self._hold_ne[1] - pe)
        if mode != Mode.TAKEOFF:
            tv = est.target_vel_ne
            slow = math.hypot(tv[0], tv[1]) < cfg.hold_target_speed
            if est.target_valid and slow:
                rel = est.target_rel_ne
                pos_err = (rel[0], rel[1])
                self._over_target = True
            elif self._over_target:
                # target left the view: hold where we are now, not where HOLD began
                self._over_target = False
                self._hold_ne = (pn, pe)
                pos_err = (0.0, 0.0)

        if mode == Mode.TAKEOFF:
            if est.height >= takeoff_height - cfg.takeoff_tol:
                self.takeoff_done = True
            return ControlSetpoint("hold", pos_err_ne=pos_err, height_sp=takeoff_height, yaw_sp=self._hold_yaw)
        if mode == Mode.HOLD:
            return ControlSetpoint("hold", pos_err_ne=pos_err, height_sp=self._hold_h,
                                   yaw_sp=self._hold_yaw)
        # LAND
        climb = -est.vel_ned[2]
        thrust_low = last_thrust is not None and last_thrust < cfg.td_thrust_frac * cfg.thr_hover
        range_low = range_m is None or range_m <= cfg.td_range
        if abs(climb) < cfg.td_climb_rate and thrust_low and range_low and est.height < 0.3:
            if self._td_since is None:
                self._td_since = t
            if t - self._td_since >= cfg.td_time:
                self.touchdown = True
        else:
            self._td_since = None
        return ControlSetpoint("hold", pos_err_ne=pos_err, descend_rate=cfg.land_speed, yaw_sp=self._hold_yaw)
