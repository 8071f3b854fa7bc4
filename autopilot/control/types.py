"""Values passed into and out of the control cascade, and its parameter table.

``ControlParams`` fields are named as the MAVLink parameters that expose them (PX4-like,
at most 16 characters).  Unlike PX4, every value is SI / radians internally, including
the ones PX4 keeps in degrees (MPC_TILTMAX_AIR, MC_*RATE_MAX): the unit is in each
field's ``doc``.  Defaults are tuned for the paper's 100 g plus-frame quad
(sitl/vehicles/plus100g.toml) flying on true state; see docs/control.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

__all__ = ["ControlInput", "ControlSetpoint", "ControlStatus", "ControlParams", "HORIZONTAL_MODES"]

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

HORIZONTAL_MODES = ("track", "hold", "level")


@dataclass(frozen=True, slots=True)
class ControlInput:
    """The state the cascade closes its loops on (filled by the app from NavEstimate)."""
    q: Quat                     # body -> NED, (w, x, y, z)
    roll: float                 # rad, Z-Y-X Euler (eq. 1)
    pitch: float
    yaw: float
    rates: Vec3                 # body p, q, r [rad/s]
    vel_ned: Vec3               # [m/s]
    height: float               # height above the ground / target [m], up positive
    climb_rate: float           # d(height)/dt [m/s], up positive
    target_size_px: float | None = None   # eps of eq. 14 when the target is in view this frame


@dataclass(frozen=True, slots=True)
class ControlSetpoint:
    """What the flight mode asks of the cascade this sample."""
    horizontal: str             # "track" | "hold" | "level"
    pos_err_ne: Vec2 = (0.0, 0.0)     # desired - current [m]
    vel_ff_ne: Vec2 = (0.0, 0.0)      # [m/s]
    acc_ff_ne: Vec2 = (0.0, 0.0)      # [m/s^2]
    height_sp: float | None = None    # [m]; None with descend_rate for landing
    descend_rate: float | None = None  # [m/s] > 0 goes down
    yaw_sp: float = 0.0               # rad
    attitude_ff: tuple[float, float] | None = None  # roll, pitch feed-forward (rad), e.g. from Frenet
    thrust_cut: bool = False          # motors off


@dataclass(frozen=True, slots=True)
class ControlStatus:
    """The cascade's intermediate setpoints, for logging."""
    vel_sp_ne: Vec2
    acc_sp_ne: Vec2             # horizontal acceleration demand, NED [m/s^2]
    acc_sp_d: float             # u_z: vertical acceleration demand, NED down [m/s^2]
    height_sp: float            # the ramped height setpoint actually tracked [m]
    roll_sp: float
    pitch_sp: float
    yaw_sp: float
    q_sp: Quat
    thrust_sp: float            # collective 0..1 asked of the mixer
    rates_sp: Vec3
    torque_sp: Vec3             # normalised roll, pitch, yaw torque
    saturated: bool             # the mixer had to give something up
    vision_height: float | None  # height from the target size (eq. 14), when in view


def _p(default: float, lo: float, hi: float, doc: str) -> Any:
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class ControlParams:
    """Every gain and limit of the cascade.  Field name = MAVLink parameter name."""
    # -- rate loop (rate.py): output is the normalised torque command of the mixer
    MC_ROLLRATE_P: float = _p(0.040, 0.0, 1.0, "roll rate P [1/(rad/s)]")
    MC_ROLLRATE_I: float = _p(0.060, 0.0, 5.0, "roll rate I [1/rad]")
    MC_ROLLRATE_D: float = _p(0.0012, 0.0, 0.1, "roll rate D [1/(rad/s^2)]")
    MC_ROLLRATE_FF: float = _p(0.0, 0.0, 1.0, "roll rate feed-forward [1/(rad/s)]")
    MC_PITCHRATE_P: float = _p(0.040, 0.0, 1.0, "pitch rate P [1/(rad/s)]")
    MC_PITCHRATE_I: float = _p(0.060, 0.0, 5.0, "pitch rate I [1/rad]")
    MC_PITCHRATE_D: float = _p(0.0012, 0.0, 0.1, "pitch rate D [1/(rad/s^2)]")
    MC_PITCHRATE_FF: float = _p(0.0, 0.0, 1.0, "pitch rate feed-forward [1/(rad/s)]")
    MC_YAWRATE_P: float = _p(0.15, 0.0, 2.0, "yaw rate P [1/(rad/s)]")
    MC_YAWRATE_I: float = _p(0.10, 0.0, 5.0, "yaw rate I [1/rad]")
    MC_YAWRATE_D: float = _p(0.0, 0.0, 0.1, "yaw rate D [1/(rad/s^2)]")
    MC_YAWRATE_FF: float = _p(0.0, 0.0, 1.0, "yaw rate feed-forward [1/(rad/s)]")
    MC_RR_INT_LIM: float = _p(0.15, 0.0, 1.0, "roll rate integrator limit [normalised torque]")
    MC_PR_INT_LIM: float = _p(0.15, 0.0, 1.0, "pitch rate integrator limit [normalised torque]")
    MC_YR_INT_LIM: float = _p(0.15, 0.0, 1.0, "yaw rate integrator limit [normalised torque]")
    MC_DTERM_CUTOFF: float = _p(40.0, 0.0, 125.0, "rate D-term low-pass cut-off [Hz], 0 = off")
    # -- attitude loop (attitude.py)
    # 10 (was 7): the faster tilt response the stiffer position loops below need (issue 5 sweep)
    MC_ROLL_P: float = _p(10.0, 0.0, 20.0, "roll angle P [(rad/s)/rad]")
    MC_PITCH_P: float = _p(10.0, 0.0, 20.0, "pitch angle P [(rad/s)/rad]")
    MC_YAW_P: float = _p(3.0, 0.0, 10.0, "yaw angle P [(rad/s)/rad]")
    MC_YAW_WEIGHT: float = _p(0.4, 0.0, 1.0, "yaw priority against roll/pitch in the attitude error [-]")
    MC_ROLLRATE_MAX: float = _p(6.0, 0.0, 30.0, "roll rate setpoint limit [rad/s]")
    MC_PITCHRATE_MAX: float = _p(6.0, 0.0, 30.0, "pitch rate setpoint limit [rad/s]")
    MC_YAWRATE_MAX: float = _p(2.0, 0.0, 20.0, "yaw rate setpoint limit [rad/s]")
    # -- horizontal position / velocity loops (position.py)
    # 3.0 / 6.0 (were 1.8 / 4.0): the steady error on a curve is the feed-forward's lag over
    # P x VEL_P; tuned by quad-gcs sweep (docs/results.md): 2 m/s on a 1 m circle 0.20 -> 0.09 m
    MPC_XY_P: float = _p(3.0, 0.0, 10.0, "horizontal position P [(m/s)/m]")
    MPC_XY_I: float = _p(0.6, 0.0, 10.0, "horizontal position I [(m/s)/(m s)]")
    MPC_XY_I_ZONE: float = _p(0.15, 0.0, 10.0, "position error within which the position I integrates [m], 0 = always")
    MPC_XY_I_LIM: float = _p(1.0, 0.0, 5.0, "position integrator limit [m/s]")
    MPC_XY_VEL_P: float = _p(6.0, 0.0, 20.0, "horizontal velocity P [(m/s^2)/(m/s)]")
    MPC_XY_VEL_I: float = _p(0.0, 0.0, 20.0, "horizontal velocity I [(m/s^2)/m]")
    MPC_XY_VEL_D: float = _p(0.0, 0.0, 2.0, "horizontal velocity D [(m/s^2)/(m/s^2)]")
    MPC_XY_VEL_I_LIM: float = _p(2.0, 0.0, 10.0, "horizontal velocity integrator limit [m/s^2]")
    MPC_XY_VEL_MAX: float = _p(2.0, 0.0, 10.0, "horizontal velocity setpoint limit (feedback part) [m/s]")
    MPC_ACC_HOR_MAX: float = _p(5.5, 0.0, 20.0, "horizontal acceleration demand limit [m/s^2]")
    # -- altitude loop (altitude.py, eqs. 14-16)
    MPC_Z_P: float = _p(8.0, 0.0, 50.0, "height P [(m/s^2)/m]")
    MPC_Z_I: float = _p(6.0, 0.0, 50.0, "height I [(m/s^2)/(m s)]")
    MPC_Z_D: float = _p(5.0, 0.0, 20.0, "height D (on the climb rate) [(m/s^2)/(m/s)]")
    MPC_Z_I_LIM: float = _p(3.0, 0.0, 9.0, "height integrator limit [m/s^2]")
    MPC_Z_ERR_MAX: float = _p(0.5, 0.01, 5.0, "height error clamp [m] (bounds the demand far from the setpoint)")
    MPC_Z_VEL_MAX_UP: float = _p(0.6, 0.05, 5.0, "height setpoint ramp rate up (take-off) [m/s]")
    MPC_Z_VEL_MAX_DN: float = _p(0.5, 0.05, 5.0, "height setpoint ramp rate down [m/s]")
    MPC_Z_SP_ACC: float = _p(1.0, 0.1, 10.0, "height setpoint ramp acceleration [m/s^2]")
    MPC_LAND_SPEED: float = _p(0.3, 0.05, 2.0, "default descent rate of LAND [m/s]")
    MPC_ACC_UP_MAX: float = _p(4.0, 0.1, 20.0, "upward acceleration demand limit [m/s^2]")
    MPC_ACC_DOWN_MAX: float = _p(3.0, 0.1, 9.0, "downward acceleration demand limit [m/s^2]")
    TRK_Z_VIS_W: float = _p(0.5, 0.0, 1.0, "weight of the target-size height (eq. 16) against the rangefinder when in view [-]")
    TRK_FOCAL_PX: float = _p(160.0, 1.0, 10000.0, "camera focal length [px] (320 px, 90 deg HFOV)")
    TRK_TGT_LEN: float = _p(0.20, 0.01, 10.0, "target length L of eq. 14 [m]")
    # -- thrust / tilt (thrust.py, eqs. 13, 17, 18)
    MPC_THR_HOVER: float = _p(0.5, 0.05, 0.95, "collective command that hovers [0..1]")
    MPC_THR_MIN: float = _p(0.08, 0.0, 0.5, "minimum collective in flight [0..1]")
    MPC_THR_MAX: float = _p(1.0, 0.1, 1.0, "maximum collective [0..1]")
    MPC_TILTMAX_AIR: float = _p(math.radians(30.0), 0.0, math.radians(80.0), "tilt limit [rad] (30 deg)")

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            lo, hi = f.metadata["range"]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"ControlParams.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value) or not (lo <= value <= hi):
                raise ValueError(f"ControlParams.{f.name} = {value!r} is outside its range [{lo}, {hi}]")
        if self.MPC_THR_MIN >= self.MPC_THR_MAX:
            raise ValueError("ControlParams.MPC_THR_MIN must be below MPC_THR_MAX")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], source: str = "<mapping>") -> "ControlParams":
        """Build from a parameter table (e.g. a TOML section); errors name ``source`` and the field."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{source}: unknown control parameter(s) {', '.join(unknown)}")
        try:
            return cls(**{k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                          for k, v in values.items()})
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    def with_values(self, **changes: float) -> "ControlParams":
        """A copy with some parameters changed (validated)."""
        return replace(self, **changes)

    @staticmethod
    def names() -> tuple[str, ...]:
        return tuple(f.name for f in fields(ControlParams))
