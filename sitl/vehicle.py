"""The vehicle file: one TOML file per simulated vehicle.

This module owns the sections ``[body]``, ``[rotors]``, ``[motor]``, ``[drag]`` and
``[battery]`` and turns them into :class:`sitl.dynamics.AirframeConfig` and
:class:`sitl.battery.BatteryConfig`. Other modules own other sections of the same file
(``[imu]``, ``[mag]``, ``[rangefinder]``, ``[flow]``, ``[camera]``) and read them from
``VehicleConfig.raw`` with ``sitl.config.load_section(cfg.raw, cfg.path, "imu", ImuConfig,
kind="vehicle file")``; this loader ignores sections it does not own.

Frames (body FRD, arm length ``a``; docs/vehicle-model.md has the drawings):

* ``plus`` (the paper's Fig. 2): motor 1 back ``(-a, 0)``, 2 right ``(0, a)``, 3 front
  ``(a, 0)``, 4 left ``(0, -a)``;
* ``x`` (PX4 Quad-X numbering): 1 front-right, 2 rear-left, 3 front-left, 4 rear-right at
  ``(+-a/sqrt 2, +-a/sqrt 2)``;
* ``custom``: ``positions = [[x, y], ...]`` in metres.

The spin of each motor is given in the file (``spins``, +1 CW / -1 CCW seen from above).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl.battery import BatteryConfig
from sitl.config import ConfigError, load_section, load_toml
from sitl.dynamics import AirframeConfig, RotorConfig

__all__ = ["VehicleConfig", "load_vehicle", "DEFAULT_VEHICLE", "VEHICLES_DIR",
           "BodySection", "RotorsSection", "MotorSection", "DragSection", "frame_positions"]

VEHICLES_DIR = Path(__file__).resolve().parent / "vehicles"
DEFAULT_VEHICLE = VEHICLES_DIR / "plus100g.toml"
KIND = "vehicle file"


@dataclass(frozen=True, slots=True)
class BodySection:
    mass: float = field(metadata={"range": (0.005, 50.0), "doc": "take-off mass [kg]"})
    ixx: float = field(metadata={"range": (1e-8, 10.0), "doc": "roll inertia [kg m^2]"})
    iyy: float = field(metadata={"range": (1e-8, 10.0), "doc": "pitch inertia [kg m^2]"})
    izz: float = field(metadata={"range": (1e-8, 10.0), "doc": "yaw inertia [kg m^2]"})
    avionics_current: float = field(metadata={
        "range": (0.0, 20.0), "doc": "constant draw of the electronics [A]"})


@dataclass(frozen=True, slots=True)
class RotorsSection:
    frame: str = field(metadata={"choices": ("plus", "x", "custom"), "doc": "geometry"})
    arm_length: float = field(metadata={"range": (0.01, 2.0),
                                        "doc": "centre of mass to rotor hub [m]"})
    spins: tuple[int, ...] = field(metadata={"choices": (1, -1), "length": (3, 12),
                                             "doc": "+1 CW / -1 CCW seen from above"})
    positions: tuple[tuple[float, float], ...] = field(default=(), metadata={
        "range": (-2.0, 2.0), "doc": "hub (x, y) body FRD [m], frame = 'custom' only"})


@dataclass(frozen=True, slots=True)
class MotorSection:
    k_thrust: float = field(metadata={"range": (1e-12, 1e-2), "doc": "T = k w^2 [N/(rad/s)^2]"})
    k_torque: float = field(metadata={"range": (1e-14, 1e-3),
                                      "doc": "Q = k w^2 [N m/(rad/s)^2]"})
    tau: float = field(metadata={"range": (0.005, 0.2), "doc": "motor time constant [s]"})
    omega_min: float = field(metadata={"range": (0.0, 20000.0), "doc": "ESC idle [rad/s]"})
    omega_max: float = field(metadata={"range": (10.0, 20000.0),
                                       "doc": "speed at cmd 1, voltage_ref [rad/s]"})
    voltage_ref: float = field(metadata={"range": (0.5, 60.0),
                                         "doc": "supply voltage of omega_max [V]"})
    efficiency: float = field(metadata={"range": (0.05, 1.0),
                                        "doc": "shaft / electrical power"})


@dataclass(frozen=True, slots=True)
class DragSection:
    linear: tuple[float, float, float] = field(metadata={
        "range": (0.0, 10.0), "doc": "constant linear drag, body x y z [N/(m/s)]"})
    rotor: tuple[float, float, float] = field(metadata={
        "range": (0.0, 1e-2), "doc": "rotor drag per rad/s of sum w [N/(m/s)/(rad/s)]"})
    quadratic: tuple[float, float, float] = field(metadata={
        "range": (0.0, 10.0), "doc": "parasitic drag [N/(m/s)^2]"})


@dataclass(frozen=True, slots=True, eq=False)
class VehicleConfig:
    path: str                       # the file it came from (for error messages)
    airframe: AirframeConfig
    battery: BatteryConfig
    raw: dict[str, Any]             # the whole parsed TOML, for the other sections


def frame_positions(frame: str, arm: float) -> tuple[tuple[float, float], ...]:
    """Rotor hub positions (x, y) [m], body FRD, in motor order, of a named frame."""
    if frame == "plus":
        return ((-arm, 0.0), (0.0, arm), (arm, 0.0), (0.0, -arm))
    if frame == "x":
        d = arm / math.sqrt(2.0)
        return ((d, d), (-d, -d), (d, -d), (-d, d))
    raise ValueError(f"no built-in positions for frame {frame!r}")


def load_vehicle(path: str | Path | None = None) -> VehicleConfig:
    """Load a vehicle file (``None``: the packaged ``plus100g.toml``)."""
    path = DEFAULT_VEHICLE if path is None else Path(path)
    shown = str(path)
    raw = load_toml(path, kind=KIND)
    body = load_section(raw, shown, "body", BodySection, kind=KIND)
    rotors = load_section(raw, shown, "rotors", RotorsSection, kind=KIND)
    motor = load_section(raw, shown, "motor", MotorSection, kind=KIND)
    drag = load_section(raw, shown, "drag", DragSection, kind=KIND)
    battery = load_section(raw, shown, "battery", BatteryConfig, kind=KIND)

    where = f"{KIND} {shown}"
    if rotors.frame == "custom":
        if len(rotors.positions) != len(rotors.spins):
            raise ConfigError(f"{where}: field 'rotors.positions' must have one entry per "
                              f"spin ({len(rotors.spins)}), got {len(rotors.positions)}")
        positions = rotors.positions
    else:
        if rotors.positions:
            raise ConfigError(f"{where}: field 'rotors.positions' is only allowed with "
                              f"frame = 'custom' (frame is {rotors.frame!r})")
        if len(rotors.spins) != 4:
            raise ConfigError(f"{where}: field 'rotors.spins' must have 4 entries for "
                              f"frame {rotors.frame!r}, got {len(rotors.spins)}")
        positions = frame_positions(rotors.frame, rotors.arm_length)
    if motor.omega_min >= motor.omega_max:
        raise ConfigError(f"{where}: field 'motor.omega_min' must be below motor.omega_max "
                          f"({motor.omega_max}), got {motor.omega_min}")
    ixx, iyy, izz = body.ixx, body.iyy, body.izz
    if ixx > iyy + izz or iyy > ixx + izz or izz > ixx + iyy:
        raise ConfigError(f"{where}: fields 'body.ixx', 'body.iyy', 'body.izz' = "
                          f"({ixx}, {iyy}, {izz}) violate the triangle inequality of an "
                          f"inertia tensor (each must not exceed the sum of the others)")
    try:
        airframe = AirframeConfig(
            mass=body.mass, ixx=body.ixx, iyy=body.iyy, izz=body.izz,
            rotors=tuple(RotorConfig(x=x, y=y, spin=s)
                         for (x, y), s in zip(positions, rotors.spins)),
            k_thrust=motor.k_thrust, k_torque=motor.k_torque, motor_tau=motor.tau,
            omega_min=motor.omega_min, omega_max=motor.omega_max,
            drag_linear=drag.linear, frame=rotors.frame,
            drag_rotor=drag.rotor, drag_quadratic=drag.quadratic,
            voltage_ref=motor.voltage_ref, motor_efficiency=motor.efficiency,
            avionics_current=body.avionics_current)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return VehicleConfig(path=shown, airframe=airframe, battery=battery, raw=raw)
