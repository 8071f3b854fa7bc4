"""The autopilot's parameter table: every tunable, as MAVLink REAL32 parameters.

Each parameter has a name of at most 16 characters, a range, a default and a one-line doc.
The table is built from three sources:

* ``EkfParams`` (autopilot.estimation.types): each field's ``metadata`` gives range and doc;
  the name is ``EKF_`` + an abbreviation of the field name (see ``ekf_param_name``).
* ``ControlParams`` (autopilot.control.types): field name = parameter name, except the two
  camera-derived ones (TRK_FOCAL_PX, TRK_TGT_LEN), which are computed from CAM_* and
  TGT_LENGTH so that the camera has one source of truth.
* the autopilot's own (``OWN_PARAMS``): failsafes, take-off, modes, frame, camera, streams,
  origin, input limits.

PX4 names that clients use for our features answer as aliases (``ALIASES``): MAVSDK's
``set_takeoff_altitude`` writes MIS_TAKEOFF_ALT, which is our TKO_HEIGHT.

Values are stored as Python floats rounded to float32 (what REAL32 carries), so a value read
back over MAVLink equals the stored one.  ``--params FILE`` uses MAVProxy's format: one
``NAME VALUE`` per line (a comma also separates), ``#`` starts a comment.  The table type
(checks, listeners, files, atomic save) is ``mavio.params``', shared with the simulator's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Iterable

from autopilot.control.types import ControlParams
from autopilot.estimation.types import EkfParams
from mavio import params as table
from mavio.params import MAX_NAME, ParamError, ParamFileError, to_float32

__all__ = ["ParamDef", "ParamTable", "ParamError", "ParamFileError", "ALIASES", "OWN_PARAMS",
           "ekf_param_name", "all_param_defs", "to_float32", "markdown_table", "DERIVED_CONTROL"]


@dataclass(frozen=True, slots=True)
class ParamDef(table.ParamDef):
    """mavio's definition (name, default, lo, hi, doc, integer) and where it comes from."""
    group: str = "autopilot"          # "ekf" | "control" | "autopilot"
    field: str | None = None          # the dataclass field behind it (ekf / control)


def _own(name, default, lo, hi, doc, integer=False) -> ParamDef:
    return ParamDef(name, float(default), float(lo), float(hi), doc, integer=integer)


# The autopilot's own parameters (times on the flight clock unless the doc says wall clock).
OWN_PARAMS: tuple[ParamDef, ...] = (
    # --- take-off, hold, track, land
    _own("TKO_HEIGHT", 1.0, 0.2, 3.0, "take-off height above the start [m] (NAV_TAKEOFF with NaN altitude; alias MIS_TAKEOFF_ALT)"),
    _own("TKO_ALT_TOL", 0.08, 0.01, 0.5, "take-off is complete (-> HOLD) within this of the take-off height [m]"),
    _own("TKO_TIMEOUT", 15.0, 1.0, 120.0, "take-off not complete after this -> HOLD where it is [s]"),
    _own("TRK_HEIGHT", 1.0, 0.3, 3.0, "height above the target in TRACK [m]"),
    _own("TRK_FRENET", 1.0, 0.0, 1.0, "1: Frenet-Serret attitude references (eqs. 9-12) in TRACK; 0: off", True),
    _own("TRK_FRENET_VMIN", 0.3, 0.05, 5.0, "target speed below which the Frenet frame is undefined (fallback) [m/s]"),
    _own("TRK_LEAD_GAIN", 0.0, 0.0, 2.0, "camera lead: setpoint offset toward the turn = GAIN x height x (|a_ref| / g - tan TRK_LEAD_TILT) [-] (0 off)"),
    _own("TRK_LEAD_TILT", math.radians(15.0), 0.0, 1.2, "camera lead: reference tilt below which the setpoint does not lead [rad] (15 deg)"),
    _own("TRK_FRENET_FC", 2.0, 0.2, 20.0, "cutoff of the low-pass differentiator of the target velocity (the Frenet acceleration) [Hz]; 6 is better for fast targets on a clean (lockstep) link, unstable on a jittery one"),
    _own("HLD_TGT_SPD", 0.3, 0.0, 5.0, "HOLD stays over the target when its speed is below this [m/s]"),
    _own("LND_TD_VZ", 0.15, 0.01, 1.0, "touchdown: climb rate magnitude below this [m/s]"),
    # 0.8 (was 0.7): on the ground LAND's demand bottoms out at MPC_ACC_DOWN_MAX (3 m/s^2), i.e.
    # (g - 3) / g = 0.69 of hover, plus the tilt the position loop asks: 0.7 was missed at times
    _own("LND_TD_THR", 0.8, 0.1, 1.0, "touchdown: collective below this fraction of hover thrust"),
    _own("LND_TD_RNG", 0.08, 0.0, 0.5, "touchdown: rangefinder distance at most this [m] (range minimum)"),
    _own("LND_TD_TIME", 0.5, 0.05, 5.0, "touchdown: all conditions for this long -> disarm [s]"),
    # --- arming and pre-arm
    _own("ARM_IMU_RATE", 200.0, 10.0, 2000.0, "pre-arm: IMU rate (flight clock) at least this [Hz]"),
    _own("ARM_REST_GYRO", 0.1, 0.005, 2.0, "pre-arm at rest: gyro norm below this [rad/s]"),
    _own("ARM_REST_ACC", 0.5, 0.05, 5.0, "pre-arm at rest: |specific force| within this of g [m/s^2]"),
    _own("ARM_BAT_PCT", 30.0, 0.0, 100.0, "pre-arm: battery remaining at least this [%]"),
    _own("ARM_IDLE_THR", 0.05, 0.0, 0.3, "motor command while armed on the ground [0..1]"),
    _own("ARM_AUTO_DISARM", 10.0, 0.0, 120.0, "armed on the ground without take-off for this long -> disarm [s] (0 off)"),
    # --- failsafes
    _own("FS_IMU_TMO", 0.5, 0.05, 5.0, "no IMU sample for this long (wall clock) -> IMU lost, flight termination (sitl profile, airborne: judged when samples resume) [s]"),
    _own("FS_RNG_TMO", 0.5, 0.05, 10.0, "no valid rangefinder reading for this long in flight -> LAND [s]"),
    _own("FS_FLOW_TMO", 0.5, 0.05, 10.0, "no valid optical flow for this long in flight -> LAND [s]"),
    _own("FS_EKF_TMO", 0.5, 0.0, 10.0, "estimator unhealthy for this long in flight -> LAND [s]"),
    _own("FS_BAT_PCT", 15.0, 0.0, 100.0, "battery remaining below this in flight -> LAND [%] (0 off)"),
    _own("FS_BAT_TMO", 2.0, 0.0, 30.0, "battery low for this long before the failsafe acts [s]"),
    _own("FS_TGT_TMO", 1.0, 0.1, 30.0, "target lost this long in TRACK -> HOLD [s] (T)"),
    _own("FS_TGT_LAND_T", 10.0, 0.0, 300.0, "then still lost this long in HOLD -> LAND [s] (T2, 0 = never)"),
    _own("FS_GCS_ENABLE", 0.0, 0.0, 1.0, "1: ground-station link loss failsafe on (off by default)", True),
    _own("FS_GCS_TMO", 5.0, 1.0, 60.0, "no message from a ground station for this long (wall clock) -> HOLD [s]"),
    _own("FS_GCS_LAND_T", 10.0, 0.0, 300.0, "link still lost this long in HOLD -> LAND [s] (0 = never)"),
    _own("FS_LINK_PCT", 20.0, 0.0, 100.0, "sensor link losing this share of IMU samples (per second) in flight -> HOLD [%] (0 off)"),
    _own("FS_LINK_LAND_T", 5.0, 0.0, 300.0, "sensor link still degraded this long in HOLD -> LAND [s] (0 = never)"),
    # --- inputs
    _own("IN_STALE_S", 0.5, 0.01, 10.0, "aiding samples older than this against the flight clock are rejected [s]"),
    _own("IN_MAX_DT", 0.1, 0.005, 2.0, "an IMU gap longer than this (flight clock) re-initialises the estimator [s]"),
    _own("IN_ACC_MAX", 160.0, 20.0, 1000.0, "accelerometer readings beyond this norm are absurd [m/s^2]"),
    _own("IN_GYRO_MAX", 35.0, 5.0, 100.0, "gyro readings beyond this norm are absurd [rad/s]"),
    _own("IN_MAG_MAX", 4.0, 0.5, 20.0, "magnetometer readings beyond this norm are absurd [gauss]"),
    # --- hardware profile: the flight-control board (docs/hardware.md)
    _own("OFFB_MODE", 0.0, 0.0, 1.0, "hardware: 0 the board tracks our attitude setpoint, 1 our body rates", True),
    _own("OFFB_RATE", 100.0, 5.0, 250.0, "hardware: SET_ATTITUDE_TARGET rate (flight clock) [Hz]"),
    _own("OFFB_IMU_RATE", 250.0, 50.0, 1000.0, "hardware: HIGHRES_IMU rate asked of the board [Hz]"),
    _own("OFFB_BOARD_TMO", 1.5, 0.5, 10.0, "hardware: no board HEARTBEAT for this long (wall clock) -> board lost [s]"),
    _own("OFFB_ENGAGE_TMO", 3.0, 0.5, 30.0, "hardware: board not armed in its setpoint mode this long after arming -> disarm [s]"),
    # --- frame and camera
    _own("CA_FRAME", 0.0, 0.0, 1.0, "mixer frame: 0 plus (paper Fig. 2), 1 x (PX4 numbering)", True),
    _own("CA_ARM_LEN", 0.05, 0.01, 1.0, "rotor arm length, centre to hub [m]"),
    _own("CA_YAW_RATIO", 0.0086, 0.0001, 0.1, "rotor reaction torque per thrust k_Q/k_T [m]"),
    _own("CAM_WIDTH", 320.0, 16.0, 4096.0, "camera image width [px]", True),
    _own("CAM_HEIGHT", 240.0, 16.0, 4096.0, "camera image height [px]", True),
    _own("CAM_HFOV", math.radians(90.0), math.radians(10.0), math.radians(170.0), "camera horizontal field of view [rad]"),
    _own("TGT_LENGTH", 0.20, 0.01, 10.0, "target arrow length L (eq. 14) [m]"),
    _own("PLND_LAG", 0.0, 0.0, 0.25, "camera latency: a LANDING_TARGET was captured this long before its stamp (sitl: its time_usec, the IMU's clock) or, unstamped or --profile hardware (the camera's own clock), before the sample it is fused at [s] (ArduPilot's PLND_LAG; at most EKF_TGT_DLY_MAX)"),
    # --- telemetry rates (flight clock) [Hz], 0 = off
    _own("SR_ATTITUDE", 50.0, 0.0, 250.0, "ATTITUDE rate [Hz]"),
    _own("SR_LOCAL_POS", 30.0, 0.0, 250.0, "LOCAL_POSITION_NED rate [Hz]"),
    _own("SR_GLOBAL_POS", 5.0, 0.0, 250.0, "GLOBAL_POSITION_INT rate [Hz]"),
    _own("SR_SYS_STATUS", 1.0, 0.0, 50.0, "SYS_STATUS rate [Hz]"),
    _own("SR_EXT_STATE", 1.0, 0.0, 50.0, "EXTENDED_SYS_STATE rate [Hz]"),
    _own("SR_EST_STATUS", 5.0, 0.0, 50.0, "ESTIMATOR_STATUS rate [Hz]"),
    _own("SR_LAND_TARGET", 30.0, 0.0, 250.0, "LANDING_TARGET rate while the target estimate is valid [Hz]"),
    _own("SR_HOME", 0.2, 0.0, 10.0, "HOME_POSITION and GPS_GLOBAL_ORIGIN rate [Hz]"),
    # --- origin of GLOBAL_POSITION_INT (REAL32: ~0.5 m resolution in latitude via MAVLink)
    _own("ORIGIN_LAT", 47.397742, -90.0, 90.0, "latitude of the NED origin [deg]"),
    _own("ORIGIN_LON", 8.545594, -180.0, 180.0, "longitude of the NED origin [deg]"),
    _own("ORIGIN_ALT", 0.0, -1000.0, 9000.0, "altitude AMSL of the NED origin [m]"),
)

# PX4 names clients use for our features -> our parameter.
ALIASES: dict[str, str] = {"MIS_TAKEOFF_ALT": "TKO_HEIGHT"}

# ControlParams fields that are derived from other parameters, not exposed themselves.
DERIVED_CONTROL: dict[str, str] = {"TRK_FOCAL_PX": "(CAM_WIDTH / 2) / tan(CAM_HFOV / 2)",
                                   "TRK_TGT_LEN": "TGT_LENGTH"}

_WORD_ABBREV = {
    "accel": "ACC", "after": "", "aid": "AID", "align": "ALN", "angle": "ANG", "bias": "B",
    "conv": "C", "declination": "DECL", "delay": "DLY", "depth": "DPT", "fake": "FK", "flow": "FLW", "gate": "GT",
    "gravity": "GRAV", "gyro": "GYR", "health": "H", "heading": "HDG", "height": "HGT", "init": "I",
    "interval": "INT", "limit": "LIM", "mag": "MAG", "max": "MAX", "min": "MIN", "no": "NO",
    "noise": "N", "pos": "POS", "quality": "Q", "range": "RNG", "reinit": "REI", "reject": "REJ",
    "rel": "R", "reset": "RST", "rw": "RW", "s": "", "speed": "SPD", "std": "SD", "target": "TGT",
    "tilt": "TLT", "time": "T", "timeout": "TMO", "vel": "VEL", "yaw": "YAW",
}


def ekf_param_name(field_name: str) -> str:
    """``EKF_`` + an abbreviation of an EkfParams field name, at most 16 characters.

    Words are abbreviated by a fixed table (unknown words keep their first 3 letters) and
    joined with ``_``; if that is too long the underscores after the prefix are dropped.
    """
    words = [w for w in field_name.split("_") if w]
    parts = [_WORD_ABBREV.get(w, w[:3].upper()) for w in words]
    parts = [p for p in parts if p]
    name = "EKF_" + "_".join(parts)
    if len(name) > MAX_NAME:
        name = "EKF_" + "".join(parts)
    if len(name) > MAX_NAME:
        raise ValueError(f"EkfParams.{field_name}: no parameter name of at most {MAX_NAME} characters ({name})")
    return name


def _is_integer_default(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


# The defaults that differ by input profile. --profile hardware closes only the outer loops, through
# a board's own attitude and rate loops (docs/hardware.md): the sitl profile's horizontal gains
# (3 / 6, tuned by quad-gcs sweep in lockstep) limit-cycle there at +-20-30 deg of tilt (tracking
# RMS 0.06-0.35 m on the board test's 0.5 m/s circle, 6 flights); the earlier 1.8 / 4 fly it at
# 0.009-0.012 m (6 flights). A --params file or PARAM_SET still sets either.
PROFILE_DEFAULTS: dict[str, dict[str, float]] = {
    "sitl": {},
    "hardware": {"MPC_XY_P": 1.8, "MPC_XY_VEL_P": 4.0},
}


def all_param_defs() -> tuple[ParamDef, ...]:
    """Every parameter, in a stable order: the autopilot's own, then control, then EKF."""
    defs: list[ParamDef] = list(OWN_PARAMS)
    for f in fields(ControlParams):
        if f.name in DERIVED_CONTROL:
            continue
        lo, hi = f.metadata["range"]
        defs.append(ParamDef(f.name, float(f.default), float(lo), float(hi), f.metadata["doc"],
                             group="control", field=f.name, integer=_is_integer_default(f.default)))
    for f in fields(EkfParams):
        lo, hi = f.metadata["range"]
        defs.append(ParamDef(ekf_param_name(f.name), float(f.default), float(lo), float(hi),
                             f.metadata["doc"], group="ekf", field=f.name, integer=_is_integer_default(f.default)))
    seen: set[str] = set()
    for d in defs:
        if len(d.name) > MAX_NAME:
            raise ValueError(f"parameter name {d.name!r} is longer than {MAX_NAME} characters")
        if d.name in seen or d.name in ALIASES:
            raise ValueError(f"parameter name {d.name!r} is defined twice")
        seen.add(d.name)
    for alias, target in ALIASES.items():
        if target not in seen:
            raise ValueError(f"alias {alias} points to unknown parameter {target}")
    return tuple(defs)


class ParamTable(table.ParamTable):
    """The live values (mavio.params.ParamTable: ``set`` validates, listeners hear every
    accepted change, MAVProxy files, atomic save), with the PX4 aliases and the owners'
    cross-field rules."""

    FILE_HEADER = "# quad-autopilot parameters (NAME VALUE; MAVProxy's format)"

    def __init__(self, defs: Iterable[ParamDef] | None = None, *, profile: str = "sitl"):
        if profile not in PROFILE_DEFAULTS:
            raise ValueError(f"unknown profile {profile!r} (one of {', '.join(PROFILE_DEFAULTS)})")
        defs = tuple(defs if defs is not None else all_param_defs())
        own = PROFILE_DEFAULTS[profile]
        if own:
            defs = tuple(replace(d, default=own[d.name]) if d.name in own else d for d in defs)
        self.profile = profile
        super().__init__(defs, ALIASES)

    def check_consistent(self, changed: ParamDef) -> None:
        # cross-field rules of the owners' dataclasses (e.g. MPC_THR_MIN < MPC_THR_MAX)
        if changed.group == "ekf":
            self.ekf_params()
        elif changed.group == "control":
            self.control_params()

    # --- the objects the estimator and the cascade take
    def ekf_params(self) -> EkfParams:
        values = {d.field: self._clamped(d) for d in self.defs if d.group == "ekf"}
        return EkfParams(**values)

    def _clamped(self, d: ParamDef) -> float:
        # a float32 boundary value may lie a rounding step outside the float64 range
        return min(d.hi, max(d.lo, self._values[d.name]))

    def camera_focal_px(self) -> float:
        return (self["CAM_WIDTH"] / 2.0) / math.tan(self["CAM_HFOV"] / 2.0)

    def control_params(self) -> ControlParams:
        values = {d.field: self._clamped(d) for d in self.defs if d.group == "control"}
        values["TRK_FOCAL_PX"] = self.camera_focal_px()
        values["TRK_TGT_LEN"] = self["TGT_LENGTH"]
        return ControlParams(**values)


def markdown_table(table: ParamTable | None = None) -> str:
    """The parameter table of docs/autopilot.md (generated from the code)."""
    table = table or ParamTable()
    rows = ["| name | default | range | group | description |", "|---|---|---|---|---|"]
    for d in table.defs:
        rows.append(f"| `{d.name}` | {d.default:.6g} | {d.lo:.6g} .. {d.hi:.6g} | {d.group}"
                    f"{' (' + d.field + ')' if d.group == 'ekf' else ''} | {d.doc.replace('|', '/')} |")
    return "\n".join(rows) + "\n"


DOC_BEGIN = "<!-- parameter table: generated by `python -m autopilot.params --doc docs/autopilot.md` -->"
DOC_END = "<!-- end of the generated parameter table -->"


def update_doc(path: str) -> bool:
    """Replace the generated table between DOC_BEGIN and DOC_END in ``path``; True if it changed."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    head, sep, rest = text.partition(DOC_BEGIN)
    _, sep2, tail = rest.partition(DOC_END)
    if not sep or not sep2:
        raise ValueError(f"{path}: the markers of the generated parameter table are missing")
    new = head + DOC_BEGIN + "\n\n" + markdown_table() + "\n" + DOC_END + tail
    if new != text:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(new)
        return True
    return False


if __name__ == "__main__":  # python -m autopilot.params [--doc docs/autopilot.md]
    import sys

    if len(sys.argv) == 3 and sys.argv[1] == "--doc":
        print("updated" if update_doc(sys.argv[2]) else "up to date")
    else:
        print(markdown_table(), end="")
