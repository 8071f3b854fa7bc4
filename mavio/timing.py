"""A latency histogram for the lockstep hand-offs (bounded memory, cheap to add to).

The lockstep loop is serial: every microsecond a program spends between reading the peer's
datagram and sending its own answer is a microsecond the peer waits. ``quad-sitl`` records
its critical path (the echo HIL_ACTUATOR_CONTROLS read -> the next HIL_SENSOR sent) per tick
and prints p50, p99 and max on exit (``bench/bench_stack.py`` reads the line). Fixed memory
(1 us bins up to 50 ms, plus an overflow count), so a 10-minute flight costs no more than a
1-minute one, and ``add`` is a few hundred nanoseconds. Both programs use
it (``autopilot.timing`` names it for the autopilot).
"""
from __future__ import annotations

from array import array

__all__ = ["LatencyHistogram"]


class LatencyHistogram:
    __slots__ = ("bins", "count", "max_ns", "total_ns", "_limit_us")

    def __init__(self, limit_us: int = 50_000):
        self._limit_us = int(limit_us)
        self.bins = array("q", bytes(8 * (self._limit_us + 1)))  # the last bin: overflow
        self.count = 0
        self.max_ns = 0
        self.total_ns = 0

    def add(self, ns: int) -> None:
        if ns < 0:
            return
        us = ns // 1000
        self.bins[us if us < self._limit_us else self._limit_us] += 1
        self.count += 1
        self.total_ns += ns
        if ns > self.max_ns:
            self.max_ns = ns

    def percentile(self, p: float) -> float:
        """The p-th percentile in microseconds (bin resolution 1 us); nan when empty."""
        if self.count == 0:
            return float("nan")
        rank = max(1, int(round(p / 100.0 * self.count)))
        seen = 0
        for us, n in enumerate(self.bins):
            seen += n
            if seen >= rank:
                return float(us) + 0.5 if us < self._limit_us else self.max_ns / 1000.0
        return self.max_ns / 1000.0

    def summary(self) -> str:
        if self.count == 0:
            return "no samples"
        return (f"p50 {self.percentile(50):.0f} us, p99 {self.percentile(99):.0f} us, "
                f"max {self.max_ns / 1000.0:.0f} us, mean {self.total_ns / self.count / 1000.0:.0f} us "
                f"over {self.count} samples")
