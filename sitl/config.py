"""Typed TOML loading for every SITL configuration file (vehicle, world, ...).

One error type, :class:`ConfigError`, whose message always names the file and the dotted
field, e.g.::

    vehicle file sitl/vehicles/plus100g.toml: field 'motor.tau' must be a number in
    [0.005, 0.2], got 'abc'

Usage (any module can describe its own section with a frozen dataclass)::

    @dataclass(frozen=True, slots=True)
    class ImuConfig:
        rate_hz: float = field(metadata={"range": (50.0, 2000.0), "doc": "sample rate [Hz]"})
        axes: tuple[float, float, float] = field(metadata={"doc": "scale per axis"})
        model: str = field(metadata={"choices": ("icm20602", "bmi088")})

    table = load_toml(path, kind="vehicle file")
    imu = load_section(table, path, "imu", ImuConfig, kind="vehicle file")

Rules applied by :func:`load_section`:

* every dataclass field without a default must be present; a field with a default may be
  left out (the default is then used unchecked, it is the code's own value);
* a key in the section that is not a field of the dataclass is an error (catches typos);
* types: ``float`` accepts TOML integers and floats (not booleans); ``int`` only integers;
  ``bool`` only booleans; ``str`` only strings; ``tuple[T, ...]`` a TOML array of any length;
  ``tuple[T1, T2, T3]`` an array of exactly that length; tuples nest
  (``tuple[tuple[float, float], ...]`` is an array of pairs);
* NaN and infinities are refused for every number;
* a ``__post_init__`` of the dataclass may raise ValueError for cross-field checks; it
  becomes a ConfigError, and "field 'x'" in its message is rewritten "field 'section.x'";
* ``metadata={"range": (lo, hi)}`` bounds a number (inclusive), and every element of a tuple
  of numbers; ``metadata={"choices": (...)}`` restricts a value (or each element) to a set;
  ``metadata={"length": (lo, hi)}`` bounds the length of a variable-length tuple;
  ``metadata={"doc": "..."}`` is free text for documentation.

Only the sections that a module asks for are checked: a file may hold sections owned by
other modules, and :func:`load_section` never looks at them.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["ConfigError", "load_toml", "load_section", "get_table"]


class ConfigError(ValueError):
    """A configuration file is missing, malformed or holds a bad value.

    The message names the file and, where there is one, the dotted field.
    """


def _where(path: str | Path, kind: str) -> str:
    return f"{kind} {path}"


def load_toml(path: str | Path, *, kind: str = "config file") -> dict[str, Any]:
    """Parse a TOML file; a missing/unreadable file or a syntax error is a ConfigError."""
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"{_where(path, kind)}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{_where(path, kind)}: is a directory, not a file") from None
    except OSError as exc:
        raise ConfigError(f"{_where(path, kind)}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{_where(path, kind)}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{_where(path, kind)}: not UTF-8 text: {exc}") from None


def get_table(table: dict[str, Any], path: str | Path, section: str, *,
              kind: str = "config file") -> dict[str, Any]:
    """The sub-table at dotted ``section`` ("imu" or "sensors.imu"); missing -> ConfigError."""
    node: Any = table
    walked: list[str] = []
    for part in section.split("."):
        walked.append(part)
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{_where(path, kind)}: missing section [{'.'.join(walked)}]")
        node = node[part]
    if not isinstance(node, dict):
        raise ConfigError(f"{_where(path, kind)}: [{section}] must be a table, got {node!r}")
    return node


def load_section(table: dict[str, Any], path: str | Path, section: str, cls: type[T], *,
                 kind: str = "config file") -> T:
    """Build the frozen dataclass ``cls`` from the TOML table at dotted ``section``.

    ``table`` is the whole parsed file (from :func:`load_toml`), ``path`` is only used in
    error messages. See the module docstring for the checks made.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"load_section needs a dataclass type, got {cls!r}")
    data = get_table(table, path, section, kind=kind)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    where = _where(path, kind)

    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown field '{section}.{unknown[0]}' "
            f"(known fields: {', '.join(sorted(fields))})")

    values: dict[str, Any] = {}
    for name, fld in fields.items():
        dotted = f"{section}.{name}"
        if name not in data:
            has_default = (fld.default is not dataclasses.MISSING
                           or fld.default_factory is not dataclasses.MISSING)
            if has_default:
                continue
            raise ConfigError(f"{where}: missing field '{dotted}'")
        values[name] = _convert(data[name], hints[name], fld.metadata, dotted, where)
    try:
        return cls(**values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:   # a __post_init__ check of the dataclass
        # Its message may say "field 'name'": make that the dotted name in this file.
        message = re.sub(r"field '(\w+)'", lambda m: f"field '{section}.{m.group(1)}'", str(exc))
        raise ConfigError(f"{where}: {message}") from None


def _range_text(meta: typing.Mapping[str, Any]) -> str:
    rng = meta.get("range")
    return f" in [{rng[0]}, {rng[1]}]" if rng else ""


def _convert(value: Any, hint: Any, meta: typing.Mapping[str, Any], dotted: str,
             where: str) -> Any:
    """Check ``value`` against the type ``hint`` and the field metadata; return it typed."""
    origin = typing.get_origin(hint)
    if origin is tuple:
        return _convert_tuple(value, hint, meta, dotted, where)
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"{dotted}: union types are not supported by load_section")

    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: field '{dotted}' must be a number"
                              f"{_range_text(meta)}, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: field '{dotted}' must be a finite number"
                              f"{_range_text(meta)}, got {value!r}")
    elif hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: field '{dotted}' must be an integer"
                              f"{_range_text(meta)}, got {value!r}")
    elif hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: field '{dotted}' must be true or false, got {value!r}")
    elif hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: field '{dotted}' must be a string, got {value!r}")
    else:
        raise TypeError(f"{dotted}: type {hint!r} is not supported by load_section")

    rng = meta.get("range")
    if rng is not None and hint in (int, float):
        lo, hi = rng
        if not lo <= value <= hi:
            raise ConfigError(f"{where}: field '{dotted}' must be a number in "
                              f"[{lo}, {hi}], got {value!r}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: field '{dotted}' must be one of "
                          f"{', '.join(repr(c) for c in choices)}, got {value!r}")
    return value


def _convert_tuple(value: Any, hint: Any, meta: typing.Mapping[str, Any], dotted: str,
                   where: str) -> tuple:
    args = typing.get_args(hint)
    if not isinstance(value, list):
        raise ConfigError(f"{where}: field '{dotted}' must be an array, got {value!r}")
    variable = len(args) == 2 and args[1] is Ellipsis
    if variable:
        element_hints = [args[0]] * len(value)
        length = meta.get("length")
        if length is not None and not length[0] <= len(value) <= length[1]:
            raise ConfigError(f"{where}: field '{dotted}' must have {length[0]} to "
                              f"{length[1]} elements, got {len(value)}")
    else:
        element_hints = list(args)
        if len(value) != len(args):
            raise ConfigError(f"{where}: field '{dotted}' must have exactly {len(args)} "
                              f"elements, got {len(value)}")
    # Element checks use the same range/choices metadata, but not the tuple's length.
    element_meta = {k: v for k, v in meta.items() if k != "length"}
    return tuple(_convert(item, h, element_meta, f"{dotted}[{i}]", where)
                 for i, (item, h) in enumerate(zip(value, element_hints)))
