"""COMMAND_LONG / COMMAND_INT: normalisation, dispatch, COMMAND_ACK.

Both kinds are normalised into one ``Command`` with seven float parameters, NaN meaning
"unset" (BRIEF: in COMMAND_LONG NaN; in COMMAND_INT x and y of INT32_MAX and NaN floats).
COMMAND_INT's x, y are the integers as floats (degE7 or local metres x 1e4, as the frame
says); z is param7.  A handler returns ``(MAV_RESULT, reason)``; an unknown command is
UNSUPPORTED, an infinite parameter is DENIED before the handler runs, and a handler that
raises is FAILED, so every command gets exactly one ACK.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

__all__ = ["Command", "from_long", "from_int", "dispatch", "Handler", "RESULT_ACCEPTED", "RESULT_DENIED",
           "RESULT_UNSUPPORTED", "RESULT_FAILED", "RESULT_TEMPORARILY_REJECTED", "INT32_MAX", "is_unset"]

RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_UNSUPPORTED = 3
RESULT_FAILED = 4
INT32_MAX = 2**31 - 1


@dataclass(frozen=True, slots=True)
class Command:
    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    is_int: bool = False
    frame: int = 0

    def p(self, i: int) -> float:
        """Parameter 1..7 (NaN when unset)."""
        return self.params[i - 1]


Handler = Callable[[Command], tuple[int, str]]


def is_unset(value: float) -> bool:
    return isinstance(value, float) and math.isnan(value)


def from_long(msg) -> Command:
    return Command(msg.command, (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                                 float(msg.param5), float(msg.param6), float(msg.param7)),
                   msg.get_srcSystem(), msg.get_srcComponent())


def from_int(msg) -> Command:
    x = math.nan if msg.x == INT32_MAX else float(msg.x)
    y = math.nan if msg.y == INT32_MAX else float(msg.y)
    return Command(msg.command, (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                                 x, y, float(msg.z)),
                   msg.get_srcSystem(), msg.get_srcComponent(), True, msg.frame)


def dispatch(cmd: Command, handlers: dict[int, Handler]) -> tuple[int, str]:
    handler = handlers.get(cmd.command)
    if handler is None:
        return RESULT_UNSUPPORTED, f"command {cmd.command} not supported"
    # NaN means "unset" (BRIEF); an infinity means nothing: refused before any handler sees it
    for i, v in enumerate(cmd.params, 1):
        if math.isinf(v):
            return RESULT_DENIED, f"command {cmd.command}: param{i} is {v}"
    try:
        return handler(cmd)
    except Exception as exc:  # a bug in one handler must not kill the autopilot; say so
        return RESULT_FAILED, f"command {cmd.command} failed: {type(exc).__name__}: {exc}"
