"""The simulator's ``SIM_*`` parameters and the MAVLink parameter protocol that serves them.

Every parameter is MAVLink REAL32 (BRIEF), its name at most 16 characters, with a range, a
default and a one-line description. Integer-valued ones (failure modes, flags, the seed)
must hold a whole number. A change takes effect while running: :class:`SimParams` calls its
listeners with ``(name, value)`` and the simulation re-reads what it needs.

Protocol (:class:`ParamServer`): PARAM_REQUEST_LIST -> every PARAM_VALUE;
PARAM_REQUEST_READ (by name or index) -> one PARAM_VALUE; PARAM_SET -> the value set and a
PARAM_VALUE with it; an unknown name is answered with a STATUSTEXT only (there is no value
to send); an out-of-range, NaN or non-integral value leaves the parameter unchanged and is
answered with its unchanged PARAM_VALUE and a STATUSTEXT saying why.
"""
from __future__ import annotations

from typing import Callable, Iterable

from mavio.link import mavlink
from mavio.params import ParamDef as ParamSpec
from mavio.params import ParamError, ParamTable
from mavio.params import to_float32 as real32

__all__ = ["ParamSpec", "PARAM_TABLE", "ParamError", "SimParams", "ParamServer", "param_table_markdown", "real32"]

# The table type, the checks (range, whole numbers, NaN refused, compared in REAL32) and
# ParamError are mavio.params', shared with the autopilot's table.


def _p(name, default, lo, hi, doc, integer=False) -> ParamSpec:
    return ParamSpec(name, float(default), float(lo), float(hi), doc, integer)


_FAIL_DOC = "failure of the {}: 0 none, 1 stop, 2 freeze, 3 bias"

PARAM_TABLE: tuple[ParamSpec, ...] = (
    _p("SIM_WIND_N", 0.0, -15.0, 15.0, "steady wind, air velocity toward north [m/s]"),
    _p("SIM_WIND_E", 0.0, -15.0, 15.0, "steady wind, air velocity toward east [m/s]"),
    _p("SIM_WIND_D", 0.0, -5.0, 5.0, "steady wind, air velocity downward [m/s]"),
    _p("SIM_GUST", 0.0, 0.0, 5.0, "turbulence intensity, RMS speed per axis (Dryden) [m/s]"),
    _p("SIM_NOISE_SCALE", 1.0, 0.0, 10.0, "scale of all sensor noise (0 = noiseless sensors)"),
    _p("SIM_IMU_FAIL", 0, 0, 3, _FAIL_DOC.format("IMU (accelerometer + gyro)"), True),
    _p("SIM_MAG_FAIL", 0, 0, 3, _FAIL_DOC.format("magnetometer"), True),
    _p("SIM_RNG_FAIL", 0, 0, 3, _FAIL_DOC.format("rangefinder"), True),
    _p("SIM_FLOW_FAIL", 0, 0, 3, _FAIL_DOC.format("optical flow"), True),
    _p("SIM_CAM_FAIL", 0, 0, 3, "failure of the camera: 0 none, 1 stop, 2 freeze, 3 bias (SIM_FAIL_BIAS px)", True),
    _p("SIM_CAM_LAT_MS", -1.0, -1.0, 200.0, "camera latency, capture to LANDING_TARGET [ms]; -1: the vehicle file's"),
    _p("SIM_SERVO_DELAY", -1.0, -1.0, 0.1,
       "actuator latency: a command drives the motors this much later [s], whole IMU periods; -1: the vehicle file's"),
    _p("SIM_FAIL_BIAS", 0.0, -100.0, 100.0,
       "bias of failure mode 3: magnetometer [gauss, each axis], rangefinder [m], flow [rad/s, each axis], camera [px, each axis]"),
    _p("SIM_IMU_BIAS_X", 0.0, -50.0, 50.0, "accelerometer fault bias x when SIM_IMU_FAIL = 3 [m/s^2]"),
    _p("SIM_IMU_BIAS_Y", 0.0, -50.0, 50.0, "accelerometer fault bias y when SIM_IMU_FAIL = 3 [m/s^2]"),
    _p("SIM_IMU_BIAS_Z", 0.0, -50.0, 50.0, "accelerometer fault bias z when SIM_IMU_FAIL = 3 [m/s^2]"),
    _p("SIM_GYR_BIAS_X", 0.0, -10.0, 10.0, "gyro fault bias x when SIM_IMU_FAIL = 3 [rad/s]"),
    _p("SIM_GYR_BIAS_Y", 0.0, -10.0, 10.0, "gyro fault bias y when SIM_IMU_FAIL = 3 [rad/s]"),
    _p("SIM_GYR_BIAS_Z", 0.0, -10.0, 10.0, "gyro fault bias z when SIM_IMU_FAIL = 3 [rad/s]"),
    _p("SIM_MAG_DIST_N", 0.0, -2.0, 2.0, "magnetic disturbance added to the field, north [gauss]"),
    _p("SIM_MAG_DIST_E", 0.0, -2.0, 2.0, "magnetic disturbance added to the field, east [gauss]"),
    _p("SIM_MAG_DIST_D", 0.0, -2.0, 2.0, "magnetic disturbance added to the field, down [gauss]"),
    _p("SIM_MOT1_EFF", 1.0, 0.0, 1.0, "thrust scale of motor 1 (0 = failed, 1 = healthy)"),
    _p("SIM_MOT2_EFF", 1.0, 0.0, 1.0, "thrust scale of motor 2 (0 = failed, 1 = healthy)"),
    _p("SIM_MOT3_EFF", 1.0, 0.0, 1.0, "thrust scale of motor 3 (0 = failed, 1 = healthy)"),
    _p("SIM_MOT4_EFF", 1.0, 0.0, 1.0, "thrust scale of motor 4 (0 = failed, 1 = healthy)"),
    _p("SIM_TGT_SPEED", 0.0, 0.0, 5.0, "ground target speed along its path [m/s] (the mission's DO_CHANGE_SPEED)"),
    _p("SIM_FLOOR_TEX", 1, 0, 1, "1 textured floor, 0 texture-less floor (optical flow invalid)", True),
    _p("SIM_LOCKSTEP_TMO", 0.05, 0.001, 5.0, "lockstep: resend a sample after this much wall time without echo [s]"),
    _p("SIM_SEED", 0, 0, 16777216, "seed of every noise generator (read at start; --seed overrides)", True),
)

assert all(len(p.name) <= 16 for p in PARAM_TABLE)


class SimParams(ParamTable):
    """The live values of the ``SIM_*`` table. ``params["SIM_WIND_N"]`` reads a value;
    ``set`` checks and tells the listeners of a change (mavio.params.ParamTable)."""

    def __init__(self, overrides: dict[str, float] | None = None, table: Iterable[ParamSpec] = PARAM_TABLE):
        super().__init__(table)
        for name, value in (overrides or {}).items():
            self.set(name, value)

    @property
    def specs(self) -> tuple[ParamSpec, ...]:
        return self.defs

    def spec(self, name: str) -> ParamSpec:
        return self.definition(name)

    def add_listener(self, fn: Callable[[str, float], None]) -> None:
        self.on_change(fn)


class ParamServer:
    """Answers the parameter protocol for ``params`` through the encoder ``mav``.

    ``statustext(severity, text)`` reports refusals. ``handle(msg)`` returns True when the
    message was a parameter message addressed to us (system ``system_id`` or broadcast 0).
    """

    def __init__(self, params: SimParams, mav, statustext: Callable[[int, str], None], system_id: int = 200):
        self.params = params
        self.mav = mav
        self.statustext = statustext
        self.system_id = system_id

    def _for_us(self, msg) -> bool:
        return msg.target_system in (0, self.system_id)

    def send_value(self, name: str) -> None:
        self.mav.param_value_send(name.encode("ascii"), self.params[name], mavlink.MAV_PARAM_TYPE_REAL32,
                                  len(self.params), self.params.index(name))

    def handle(self, msg) -> bool:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            if not self._for_us(msg):
                return False
            for name, _ in self.params.items():
                self.send_value(name)
            return True
        if kind == "PARAM_REQUEST_READ":
            if not self._for_us(msg):
                return False
            name = _param_id(msg.param_id)
            if msg.param_index >= 0:
                if msg.param_index >= len(self.params):
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, f"param index {msg.param_index} out of range")
                    return True
                name = self.params.specs[msg.param_index].name
            if name not in self.params:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
                return True
            self.send_value(name)
            return True
        if kind == "PARAM_SET":
            if not self._for_us(msg):
                return False
            name = _param_id(msg.param_id)
            if name not in self.params:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
                return True
            try:
                self.params.set(name, msg.param_value)
            except ParamError as exc:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"refused: {exc}")
            self.send_value(name)
            return True
        return False


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()


def param_table_markdown() -> str:
    """The table as Markdown (docs/sitl.md is generated from it)."""
    lines = ["| name | default | range | meaning |", "|---|---|---|---|"]
    for s in PARAM_TABLE:
        lines.append(f"| `{s.name}` | {s.default:.10g} | {s.lo:.10g} .. {s.hi:.10g} | {s.doc} |")
    return "\n".join(lines)
