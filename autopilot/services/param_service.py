"""The MAVLink parameter protocol (list, read, set) on an ``autopilot.params.ParamTable``.

Every value is MAV_PARAM_TYPE_REAL32.  A PARAM_SET that is refused (unknown name, NaN,
out of range, not a whole number where one is needed) keeps the old value, answers with a
PARAM_VALUE carrying it, and announces the reason (STATUSTEXT) through ``announce``.
Aliases (MIS_TAKEOFF_ALT) are answered under the name that was asked for, at the index of
their parameter.  Accepted sets are broadcast to every ground station (as PX4 does).
"""
from __future__ import annotations

from typing import Callable

from autopilot.params import ParamError, ParamTable

__all__ = ["ParamService", "MAV_PARAM_TYPE_REAL32"]

MAV_PARAM_TYPE_REAL32 = 9


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


def _shown(name: str) -> str:
    """A name as it may appear in a STATUSTEXT / log line (hostile bytes escaped)."""
    return name if name.isprintable() and name.isascii() else ascii(name)


class ParamService:
    def __init__(self, table: ParamTable, mav_factory, announce: Callable[[int, str], None]):
        """``mav_factory``: a pymavlink MAVLink object used only to encode messages."""
        self.table = table
        self.mav = mav_factory
        self.announce = announce
        self.refused = 0          # requests refused (unknown names, bad values): a rejected-input counter

    def value_msg(self, name: str, index: int | None = None):
        t = self.table
        canon = t.definition(name).name
        idx = t.index(canon) if index is None else index
        return self.mav.param_value_encode(name.encode("ascii"), t[canon], MAV_PARAM_TYPE_REAL32, len(t), idx)

    def handle(self, msg) -> tuple[list, bool]:
        """Answer one PARAM_* message: (messages, broadcast?).  Unknown requests get nothing
        (as PX4: a client times out and retries)."""
        kind = msg.get_type()
        t = self.table
        if kind == "PARAM_REQUEST_LIST":
            return [self.value_msg(d.name, i) for i, d in enumerate(t.defs)], False
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index >= len(t):
                    return [], False
                return [self.value_msg(t.by_index(msg.param_index).name, msg.param_index)], False
            name = _name(msg.param_id)
            if t.resolve(name) is None:
                self.refused += 1
                self.announce(4, f"param {_shown(name)}: unknown")
                return [], False
            return [self.value_msg(name)], False
        if kind == "PARAM_SET":
            name = _name(msg.param_id)
            if t.resolve(name) is None:
                self.refused += 1
                self.announce(4, f"param set refused: unknown parameter {_shown(name)}")
                return [], False
            try:
                t.set(name, float(msg.param_value))
                return [self.value_msg(name)], True
            except ParamError as exc:
                self.refused += 1
                self.announce(4, f"param set refused: {exc}")
                return [self.value_msg(name)], False
        return [], False
