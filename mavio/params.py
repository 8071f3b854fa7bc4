"""A table of MAVLink REAL32 parameters: the one type behind the autopilot's table
(``autopilot.params``) and the simulator's ``SIM_*`` table (``sitl.params``).

Each parameter has a name of at most 16 characters, a range, a default and a one-line doc
(BRIEF), and may be held to whole numbers. Values are stored as Python floats rounded to
float32 (what REAL32 carries), so a value read back over MAVLink equals the stored one, and
bounds are compared in float32 too, so a bound a ground station sends back (0.001 rounded to
float32) is not refused. A refused value (not a number, NaN or infinite, out of range, not
whole where it must be) raises :class:`ParamError` and leaves the old value. Listeners hear
every accepted change as ``(name, value)``.

Files use MAVProxy's format: one ``NAME VALUE`` per line (a comma also separates), ``#``
starts a comment; a file is checked whole before anything is applied and saved atomically.
"""
from __future__ import annotations

import math
import numbers
import struct
from dataclasses import dataclass
from typing import Callable, Iterable

from mavio.files import write_text_atomic

__all__ = ["MAX_NAME", "ParamDef", "ParamTable", "ParamError", "ParamFileError", "to_float32", "check_value"]

MAX_NAME = 16

_F32 = struct.Struct("<f")


class ParamError(ValueError):
    """A parameter set that is refused (unknown name, NaN, out of range, not an integer)."""


class ParamFileError(ValueError):
    """A parameter file that cannot be used; the message names the file and the line."""


def to_float32(value: float) -> float:
    """Round to the nearest IEEE single (what a MAVLink REAL32 parameter carries);
    OverflowError beyond its range."""
    return _F32.unpack(_F32.pack(value))[0]


@dataclass(frozen=True, slots=True)
class ParamDef:
    name: str
    default: float
    lo: float
    hi: float
    doc: str
    integer: bool = False             # only whole numbers (switches, enums, counts, seeds)


def check_value(d: ParamDef, value) -> float:
    """The float32 value ``d`` would store for ``value``, or ParamError with the reason."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParamError(f"{d.name}: {value!r} is not a number")
    value = float(value)
    if not math.isfinite(value):
        raise ParamError(f"{d.name}: {value} is not a finite number")
    try:
        v32 = to_float32(value)
    except OverflowError:          # beyond float32: beyond every range too
        raise ParamError(f"{d.name}: {value:g} is outside its range [{d.lo:g}, {d.hi:g}]") from None
    # compare in float32 so a boundary value that went through REAL32 is still in range
    if not to_float32(d.lo) <= v32 <= to_float32(d.hi):
        raise ParamError(f"{d.name}: {value:g} is outside its range [{d.lo:g}, {d.hi:g}]")
    if d.integer and v32 != round(v32):
        raise ParamError(f"{d.name}: {value:g} must be a whole number")
    return v32


class ParamTable:
    """The live values of a table of definitions; ``aliases`` maps other names (e.g. PX4's)
    to ours. ``set`` validates; listeners hear every accepted change."""

    FILE_HEADER = "# parameters (NAME VALUE; MAVProxy's format)"

    def __init__(self, defs: Iterable[ParamDef], aliases: dict[str, str] | None = None):
        self.defs: tuple[ParamDef, ...] = tuple(defs)
        self.aliases: dict[str, str] = dict(aliases or {})
        self._by_name = {d.name: d for d in self.defs}
        self._index = {d.name: i for i, d in enumerate(self.defs)}
        self._values = {d.name: to_float32(d.default) for d in self.defs}
        self._listeners: list[Callable[[str, float], None]] = []
        self.version = 0   # bumped on every accepted change (cheap "did anything change?")

    # --- lookup
    def __len__(self) -> int:
        return len(self.defs)

    def __contains__(self, name: str) -> bool:
        return self.resolve(name) is not None

    def resolve(self, name: str) -> str | None:
        """Canonical name for a name or alias (case-sensitive, as MAVLink), None if unknown."""
        if name in self._by_name:
            return name
        return self.aliases.get(name)

    def definition(self, name: str) -> ParamDef:
        canon = self.resolve(name)
        if canon is None:
            raise ParamError(f"unknown parameter {name!r}")
        return self._by_name[canon]

    def index(self, name: str) -> int:
        return self._index[self.definition(name).name]

    def by_index(self, i: int) -> ParamDef:
        if not 0 <= i < len(self.defs):
            raise ParamError(f"parameter index {i} out of range 0..{len(self.defs) - 1}")
        return self.defs[i]

    def get(self, name: str) -> float:
        return self[name]

    def __getitem__(self, name: str) -> float:
        try:
            return self._values[name]
        except KeyError:           # an alias, or unknown (ParamError)
            return self._values[self.definition(name).name]

    def items(self):
        return ((d.name, self._values[d.name]) for d in self.defs)

    # --- changing
    def check(self, name: str, value) -> float:
        """The float32 value that ``set`` would store, or ParamError with the reason."""
        return check_value(self.definition(name), value)

    def set(self, name: str, value) -> float:
        """Set a parameter (or alias); returns the stored value.  Refusal raises ParamError
        and keeps the old value."""
        d = self.definition(name)
        v32 = self.check(d.name, value)
        old = self._values[d.name]
        if old != v32:
            self._values[d.name] = v32
            try:
                self.check_consistent(d)
            except ValueError as exc:
                self._values[d.name] = old
                raise ParamError(f"{d.name}: {value:g} refused: {exc}") from None
            self.version += 1
            for listener in self._listeners:
                listener(d.name, v32)
        return v32

    def check_consistent(self, changed: ParamDef) -> None:
        """Rules across parameters, after ``changed`` took its new value: raise ValueError
        to refuse it (the table has none of its own)."""

    def on_change(self, listener: Callable[[str, float], None]) -> None:
        self._listeners.append(listener)

    def reset_defaults(self) -> None:
        for d in self.defs:
            self.set(d.name, d.default)

    # --- files
    def load_file(self, path: str) -> int:
        """Apply a MAVProxy-format parameter file; returns how many values were set.

        The whole file is checked first: any bad line raises ParamFileError naming the file
        and the line, and then nothing is applied.
        """
        try:
            with open(path, encoding="utf-8") as fh:
                lines = fh.readlines()
        except UnicodeDecodeError as exc:
            raise ParamFileError(f"{path}: not a text parameter file ({exc.reason})") from None
        except OSError as exc:
            raise ParamFileError(f"{path}: cannot read parameter file: {exc.strerror or exc}") from None
        staged: list[tuple[int, str, float]] = []
        for lineno, raw in enumerate(lines, 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            parts = line.replace(",", " ").replace("\t", " ").split()
            if len(parts) != 2:
                raise ParamFileError(f"{path}:{lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
            name, text = parts
            try:
                value = float(text)
            except ValueError:
                raise ParamFileError(f"{path}:{lineno}: {name}: value {text!r} is not a number") from None
            try:
                canon = self.definition(name).name
                staged.append((lineno, canon, self.check(canon, value)))
            except ParamError as exc:
                raise ParamFileError(f"{path}:{lineno}: {exc}") from None
        for lineno, name, value in staged:
            try:
                self.set(name, value)
            except ParamError as exc:
                raise ParamFileError(f"{path}:{lineno}: {exc}") from None
        return len(staged)

    def format_file(self) -> str:
        out = [self.FILE_HEADER]
        for d in self.defs:
            out.append(f"{d.name:<16} {self._values[d.name]!r}")
        return "\n".join(out) + "\n"

    def save_file(self, path: str) -> None:
        """Write every parameter atomically (mavio.files.write_text_atomic: the old file or
        the new one, never half)."""
        write_text_atomic(path, self.format_file(), prefix=".params-")
