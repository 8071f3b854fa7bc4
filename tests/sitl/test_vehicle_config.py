"""Vehicle files and the typed TOML loader (sitl.vehicle, sitl.config)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from sitl.config import ConfigError, load_section, load_toml
from sitl.dynamics import hover_omega
from sitl.vehicle import DEFAULT_VEHICLE, VEHICLES_DIR, load_vehicle

DEFAULT_TEXT = DEFAULT_VEHICLE.read_text(encoding="utf-8")


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "vehicle.toml"
    path.write_text(text, encoding="utf-8")
    return path


def edited(tmp_path: Path, pattern: str, replacement: str) -> Path:
    text, count = re.subn(pattern, replacement, DEFAULT_TEXT, count=1, flags=re.M)
    assert count == 1, pattern
    return write(tmp_path, text)


def assert_names(exc: pytest.ExceptionInfo, path: Path, dotted: str | None) -> None:
    message = str(exc.value)
    assert str(path) in message
    if dotted is not None:
        assert f"'{dotted}'" in message, message


# ----------------------------------------------------------------------------- the files
def test_default_vehicle_is_the_papers_plus_quad():
    vehicle = load_vehicle()
    af = vehicle.airframe
    assert vehicle.path == str(DEFAULT_VEHICLE)
    assert af.frame == "plus" and af.mass == pytest.approx(0.100)
    positions = [(r.x, r.y) for r in af.rotors]
    assert positions == [(-0.05, 0.0), (0.0, 0.05), (0.05, 0.0), (0.0, -0.05)]  # back right front left
    assert [r.spin for r in af.rotors] == [1, -1, 1, -1]                        # 1, 3 CW
    # 10 cm motor-to-motor diagonal; thrust-to-weight about 2; motor lag 20-50 ms.
    assert math.dist(positions[0], positions[2]) == pytest.approx(0.10)
    assert af.max_thrust / (af.mass * 9.80665) == pytest.approx(2.0, abs=0.1)
    assert 0.02 <= af.motor_tau <= 0.05
    assert af.omega_min < hover_omega(af) < af.omega_max
    assert vehicle.battery.cells == 1 and 300 <= vehicle.battery.capacity_mah <= 450
    assert vehicle.raw["rotors"]["frame"] == "plus"


def test_quadx_uses_px4_numbering():
    af = load_vehicle(VEHICLES_DIR / "quadx100g.toml").airframe
    assert af.frame == "x"
    quadrant = [(math.copysign(1, r.x), math.copysign(1, r.y)) for r in af.rotors]
    assert quadrant == [(1, 1), (-1, -1), (1, -1), (-1, 1)]    # FR, RL, FL, RR
    assert [r.spin for r in af.rotors] == [-1, -1, 1, 1]       # CCW, CCW, CW, CW
    assert all(math.hypot(r.x, r.y) == pytest.approx(0.05) for r in af.rotors)


def test_sections_owned_by_others_are_ignored(tmp_path):
    path = write(tmp_path, DEFAULT_TEXT + '\n[lidar]\nrate_hz = 250.0\nwhatever = "x"\n')
    vehicle = load_vehicle(path)
    assert vehicle.raw["lidar"]["rate_hz"] == 250.0


def test_custom_frame_with_positions(tmp_path):
    text = DEFAULT_TEXT.replace('frame = "plus"', 'frame = "custom"').replace(
        "spins = [1, -1, 1, -1]",
        "spins = [1, -1, 1, -1]\npositions = [[-0.04, 0.0], [0.0, 0.06], [0.04, 0.0], [0.0, -0.06]]")
    af = load_vehicle(write(tmp_path, text)).airframe
    assert [(r.x, r.y) for r in af.rotors][1] == (0.0, 0.06)


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("pattern,replacement,dotted,words", [
    (r"^tau = .*$", "", "motor.tau", "missing"),
    (r"^tau = .*$", "tau = 'abc'", "motor.tau", "number in [0.005, 0.2], got 'abc'"),
    (r"^tau = .*$", "tau = 0.9", "motor.tau", "number in [0.005, 0.2], got 0.9"),
    (r"^tau = .*$", "tau = nan", "motor.tau", "finite"),
    (r"^mass = .*$", "mass = true", "body.mass", "number"),
    (r"^cells = .*$", "cells = 1.5", "battery.cells", "integer"),
    (r"^frame = .*$", 'frame = "hexa"', "rotors.frame", "one of"),
    (r"^spins = .*$", "spins = [1, -1, 2, -1]", "rotors.spins[2]", "one of"),
    (r"^spins = .*$", "spins = [1, -1, 1]", "rotors.spins", "4 entries"),
    (r"^linear = .*$", "linear = [0.0, 0.0]", "drag.linear", "exactly 3"),
    (r"^linear = .*$", "linear = [0.0, -1.0, 0.0]", "drag.linear[1]", "in [0.0, 10.0]"),
    (r"^tau = .*$", "tau = 0.03\ntua = 0.03", "motor.tua", "unknown"),
    (r"^omega_min = .*$", "omega_min = 5000.0", "motor.omega_min", "below"),
    (r"^spins = .*$", "spins = [1, -1, 1, -1]\npositions = [[0.0, 0.0]]", "rotors.positions",
     "custom"),
])
def test_bad_field_names_file_and_field(tmp_path, pattern, replacement, dotted, words):
    path = edited(tmp_path, pattern, replacement)
    with pytest.raises(ConfigError) as exc:
        load_vehicle(path)
    assert_names(exc, path, dotted)
    assert words in str(exc.value)
    assert str(exc.value).startswith(f"vehicle file {path}: ")


def test_missing_section(tmp_path):
    path = write(tmp_path, DEFAULT_TEXT.replace("[drag]", "[dragg]"))
    with pytest.raises(ConfigError, match=r"missing section \[drag\]") as exc:
        load_vehicle(path)
    assert_names(exc, path, None)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match="not found") as exc:
        load_vehicle(path)
    assert_names(exc, path, None)


def test_toml_syntax_error(tmp_path):
    path = write(tmp_path, DEFAULT_TEXT.replace("mass = 0.100", "mass = = 0.100"))
    with pytest.raises(ConfigError, match="TOML syntax error") as exc:
        load_vehicle(path)
    assert_names(exc, path, None)


def test_bad_ocv_curve_is_a_config_error(tmp_path):
    path = edited(tmp_path, r"^ocv_curve = \[3\.27", "ocv_curve = [3.97")
    with pytest.raises(ConfigError, match="must not decrease") as exc:
        load_vehicle(path)
    assert_names(exc, path, "battery.ocv_curve")


def test_impossible_inertia_is_a_config_error(tmp_path):
    path = edited(tmp_path, r"^izz = .*$", "izz = 5.0e-4")
    with pytest.raises(ConfigError, match="triangle") as exc:
        load_vehicle(path)
    assert_names(exc, path, "body.izz")


# ----------------------------------------------------------------------------- generic loader
@dataclass(frozen=True, slots=True)
class Example:
    name: str = field(metadata={"choices": ("a", "b")})
    count: int = field(metadata={"range": (1, 10)})
    enabled: bool
    gains: tuple[float, ...] = field(metadata={"range": (0.0, 5.0), "length": (1, 3)})
    offset: float = field(default=0.5, metadata={"range": (0.0, 1.0)})


def test_load_section_is_generic(tmp_path):
    path = write(tmp_path, '[sensors.example]\nname = "b"\ncount = 3\nenabled = false\n'
                           'gains = [1, 2.5]\n')
    table = load_toml(path)
    value = load_section(table, path, "sensors.example", Example)
    assert value == Example(name="b", count=3, enabled=False, gains=(1.0, 2.5), offset=0.5)
    assert isinstance(value.gains[0], float)


@pytest.mark.parametrize("body,dotted", [
    ('name = "b"\ncount = 3\nenabled = 1\ngains = [1.0]\n', "ex.enabled"),
    ('name = "b"\ncount = 0\nenabled = true\ngains = [1.0]\n', "ex.count"),
    ('name = "b"\ncount = 3\nenabled = true\ngains = []\n', "ex.gains"),
    ('name = "b"\ncount = 3\nenabled = true\ngains = 1.0\n', "ex.gains"),
    ('name = "b"\ncount = 3\nenabled = true\ngains = [1.0]\noffset = inf\n', "ex.offset"),
    ('name = 3\ncount = 3\nenabled = true\ngains = [1.0]\n', "ex.name"),
])
def test_load_section_type_errors(tmp_path, body, dotted):
    path = write(tmp_path, "[ex]\n" + body)
    with pytest.raises(ConfigError) as exc:
        load_section(load_toml(path, kind="world file"), path, "ex", Example, kind="world file")
    assert_names(exc, path, dotted)
    assert str(exc.value).startswith("world file ")
