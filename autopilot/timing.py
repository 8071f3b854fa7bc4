"""Per-sample compute time of the autopilot (receive to send), as a bounded histogram.

The lockstep loop is serial: every microsecond the autopilot spends between reading a
HIL_SENSOR datagram and sending its HIL_ACTUATOR_CONTROLS is a microsecond the simulator
waits. ``quad-autopilot`` records that span for every new sample and prints its p50, p99
and max on exit (``bench/bench_stack.py`` reads the line). The histogram is
``mavio.timing.LatencyHistogram``, the one the simulator uses for its own critical path
(``sitl`` may not import ``autopilot``; both may use ``mavio``).
"""
from __future__ import annotations

from mavio.timing import LatencyHistogram

__all__ = ["LatencyHistogram"]
