"""The world file: NED origin, gravity, magnetic field, the ground target, the floor, rates.

``load_world(path=None)`` reads a TOML file (default: the packaged ``worlds/default.toml``)
with :func:`sitl.config.load_section`, so every error is a ``ConfigError`` naming the file
and the dotted field. See ``docs/sitl.md`` for the fields.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from sitl.config import ConfigError, load_section, load_toml

__all__ = ["OriginConfig", "EnvironmentConfig", "TargetConfig", "FloorConfig", "RatesConfig", "WorldConfig",
           "load_world", "DEFAULT_WORLD"]

DEFAULT_WORLD = Path(__file__).resolve().parent / "worlds" / "default.toml"
_KIND = "world file"


def _f(lo, hi, doc):
    return field(metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True, slots=True)
class OriginConfig:
    lat_deg: float = _f(-90.0, 90.0, "latitude of the NED origin [deg]")
    lon_deg: float = _f(-180.0, 180.0, "longitude of the NED origin [deg]")
    alt_m: float = _f(-500.0, 9000.0, "altitude (AMSL) of the NED origin [m]")


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    gravity: float = _f(0.0, 30.0, "gravitational acceleration [m/s^2]")
    magnetic_field: tuple[float, float, float] = _f(-2.0, 2.0, "Earth field in NED [gauss]")


@dataclass(frozen=True, slots=True)
class TargetConfig:
    length_m: float = _f(0.01, 5.0, "arrow length [m]")
    north_m: float = _f(-1000.0, 1000.0, "start position of the arrow's area centroid, north [m]")
    east_m: float = _f(-1000.0, 1000.0, "start position, east [m]")
    heading_deg: float = _f(-360.0, 360.0, "start heading, from north toward east [deg]")
    speed_mps: float = _f(0.0, 5.0, "start speed [m/s] (SIM_TGT_SPEED)")


@dataclass(frozen=True, slots=True)
class FloorConfig:
    textured: bool = field(metadata={"doc": "textured floor (false: optical flow invalid)"})


@dataclass(frozen=True, slots=True)
class RatesConfig:
    physics_hz: float = _f(100.0, 20000.0, "rigid-body integration rate [Hz]")
    imu_hz: float = _f(10.0, 4000.0, "HIL_SENSOR rate [Hz]")
    flow_hz: float = _f(1.0, 1000.0, "HIL_OPTICAL_FLOW rate [Hz]")
    rangefinder_hz: float = _f(1.0, 1000.0, "DISTANCE_SENSOR rate [Hz]")
    battery_hz: float = _f(0.1, 100.0, "BATTERY_STATUS rate [Hz]")
    camera_hz: float = _f(1.0, 200.0, "camera frame rate [Hz]")
    truth_hz: float = _f(1.0, 1000.0, "ground-truth rate to the control link [Hz]")


@dataclass(frozen=True, slots=True)
class WorldConfig:
    path: str
    origin: OriginConfig
    environment: EnvironmentConfig
    target: TargetConfig
    floor: FloorConfig
    rates: RatesConfig

    # Flat views that the renderer and the simulation read often.
    @property
    def gravity(self) -> float:
        return self.environment.gravity

    @property
    def magnetic_field_ned(self) -> tuple[float, float, float]:
        return self.environment.magnetic_field

    @property
    def target_length(self) -> float:
        return self.target.length_m

    @property
    def floor_textured(self) -> bool:
        return self.floor.textured

    @property
    def physics_steps_per_imu(self) -> int:
        return int(round(self.rates.physics_hz / self.rates.imu_hz))

    def with_physics_rate(self, hz: float) -> "WorldConfig":
        """A copy with another physics rate (``--physics-rate``), checked like the file's."""
        return _checked(replace(self, rates=replace(self.rates, physics_hz=float(hz))), "--physics-rate")


def _checked(world: WorldConfig, where: str) -> WorldConfig:
    r = world.rates
    ratio = r.physics_hz / r.imu_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(f"{_KIND} {world.path}: {where}: physics rate {r.physics_hz:g} Hz must be a whole "
                          f"multiple of rates.imu_hz {r.imu_hz:g} Hz")
    period_us = 1e6 / r.imu_hz
    if abs(period_us - round(period_us)) > 1e-6:
        raise ConfigError(f"{_KIND} {world.path}: field 'rates.imu_hz' = {r.imu_hz:g} Hz must give a whole "
                          f"number of microseconds per sample")
    for name in ("flow_hz", "rangefinder_hz", "battery_hz", "camera_hz", "truth_hz"):
        if getattr(r, name) > r.imu_hz:
            raise ConfigError(f"{_KIND} {world.path}: field 'rates.{name}' = {getattr(r, name):g} Hz exceeds "
                              f"rates.imu_hz {r.imu_hz:g} Hz (messages go out on IMU ticks)")
    if not math.isfinite(world.target.heading_deg):
        raise ConfigError(f"{_KIND} {world.path}: field 'target.heading_deg' must be finite")
    return world


def load_world(path: str | Path | None = None) -> WorldConfig:
    """Load and check a world file; ``None`` loads the packaged default."""
    p = Path(path) if path is not None else DEFAULT_WORLD
    table = load_toml(p, kind=_KIND)
    world = WorldConfig(
        path=str(p),
        origin=load_section(table, p, "origin", OriginConfig, kind=_KIND),
        environment=load_section(table, p, "environment", EnvironmentConfig, kind=_KIND),
        target=load_section(table, p, "target", TargetConfig, kind=_KIND),
        floor=load_section(table, p, "floor", FloorConfig, kind=_KIND),
        rates=load_section(table, p, "rates", RatesConfig, kind=_KIND),
    )
    unknown = sorted(set(table) - {"origin", "environment", "target", "floor", "rates"})
    if unknown:
        raise ConfigError(f"{_KIND} {p}: unknown section [{unknown[0]}]")
    return _checked(world, "rates")
