"""The cyclic garbage collector's books: its collections and their wall time from a moment on.

A lockstep program imports numba, llvmlite, OpenCV and pymavlink's dialect before its first
sample: some hundred thousand long-lived objects, which CPython's cyclic collector walks on
every full collection. Whether that costs the lockstep loop anything is a measurement, not a
guess: ``GcBooks`` counts the collections (``gc.callbacks``) from ``start()`` on, and
quad-sitl and quad-autopilot say them in their exit lines ("garbage collector since ...").
In the headline flight (60 s of TRACK) they were 1 collection (0.2-0.3 ms) in quad-sitl and
4 (0.2-1.3 ms) in the autopilot while streaming: the hundreds of collections such a process
makes, full ones of 40-130 ms among them, all fall in the imports and the warm-up, before
the first sample (docs/performance.md "The garbage collector"). So the heap is left as it
is (``gc.freeze`` after the warm-up was measured to save about a millisecond a flight).
"""
from __future__ import annotations

import gc
import time

__all__ = ["GcBooks"]


class GcBooks:
    """The cyclic collector's collections and their wall time, by generation, from ``start()``
    on (a ``gc.callbacks`` entry: two calls of a few hundred nanoseconds a collection)."""

    def __init__(self):
        self.count = [0, 0, 0]
        self.seconds = [0.0, 0.0, 0.0]
        self.longest_s = 0.0
        self._t0 = 0.0
        self._on = False

    def start(self) -> None:
        if not self._on:
            self._on = True
            gc.callbacks.append(self._callback)

    def stop(self) -> None:
        if self._on:
            self._on = False
            try:
                gc.callbacks.remove(self._callback)
            except ValueError:
                pass

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        dt = time.perf_counter() - self._t0
        g = min(int(info.get("generation", 0)), 2)
        self.count[g] += 1
        self.seconds[g] += dt
        if dt > self.longest_s:
            self.longest_s = dt

    def summary(self) -> str:
        total = sum(self.seconds)
        parts = ", ".join(f"gen{g} {n} ({s * 1e3:.1f} ms)" for g, (n, s) in enumerate(zip(self.count, self.seconds)))
        return f"{sum(self.count)} collections, {total * 1e3:.1f} ms, the longest {self.longest_s * 1e3:.1f} ms ({parts})"
