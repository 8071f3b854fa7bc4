"""Lockstep and free-running pacing of the simulator, as state machines without sockets.

Lockstep (BRIEF "Lockstep handshake", docs/mavlink.md "SITL -> autopilot"):

* the SITL sends a sample (HIL_SENSOR with ``time_usec``) and waits;
* only the HIL_ACTUATOR_CONTROLS whose ``time_usec`` equals the latest sample's advances the
  simulation, once: a duplicate of that echo or an echo of an older sample is ignored;
* with no echo within ``timeout`` seconds of wall time the same sample is sent again
  (same ``time_usec``): never a hang, never a double step;
* with no echo for ``stall_after`` seconds the actuator stream is declared stopped (the app
  announces it) and resends slow down to every ``slow_resend`` seconds, so a restarted
  autopilot picks the stream up again without being flooded.

Free-running (``--speed N``): :class:`FreeRunPacer` says when (wall clock) the sample of a
simulated time is due; the step uses whatever command arrived last.
"""
from __future__ import annotations

__all__ = ["Lockstep", "FreeRunPacer"]


class Lockstep:
    __slots__ = ("timeout", "stall_after", "slow_resend", "pending", "_first_sent", "_last_sent",
                 "stalled", "resends", "ignored", "steps")

    def __init__(self, timeout: float = 0.05, stall_after: float = 1.0, slow_resend: float = 0.5):
        if not timeout > 0.0:
            raise ValueError(f"lockstep timeout must be > 0 s, got {timeout!r}")
        self.timeout = float(timeout)
        self.stall_after = float(stall_after)
        self.slow_resend = float(slow_resend)
        self.pending: int | None = None   # time_usec of the sample waiting for its echo
        self._first_sent = 0.0
        self._last_sent = 0.0
        self.stalled = False
        self.resends = 0
        self.ignored = 0
        self.steps = 0

    def sent(self, time_usec: int, now: float) -> None:
        """A new sample went out at wall time ``now``."""
        self.pending = time_usec
        self._first_sent = now
        self._last_sent = now

    def echo(self, time_usec: int) -> bool:
        """An actuator message echoing ``time_usec`` arrived: True if it advances the sim."""
        if self.pending is not None and time_usec == self.pending:
            self.pending = None
            self.steps += 1
            return True
        self.ignored += 1
        return False

    def recovered(self) -> bool:
        """After an echo: True once if the stream had been declared stopped."""
        if self.stalled:
            self.stalled = False
            return True
        return False

    def resend_interval(self) -> float:
        return self.slow_resend if self.stalled else self.timeout

    def time_to_resend(self, now: float) -> float:
        """Seconds until the pending sample should be sent again (<= 0: now); inf if none."""
        if self.pending is None:
            return float("inf")
        return self._last_sent + self.resend_interval() - now

    def resent(self, now: float) -> None:
        self._last_sent = now
        self.resends += 1

    def check_stall(self, now: float) -> bool:
        """True once, when the pending sample has waited ``stall_after`` s for an echo."""
        if self.pending is not None and not self.stalled and now - self._first_sent >= self.stall_after:
            self.stalled = True
            return True
        return False


class FreeRunPacer:
    """Maps simulated time to wall time at ``speed`` x real time.

    If the loop falls behind (a slow machine, a descheduled process), it catches up by at most
    ``max_catch_up`` s of *simulated* time (20 ms, five 250 Hz samples, by default); further
    behind, the schedule is re-based at now: simulated time slips instead of bursting.  Why:
    the autopilot closes its loops over a link with wall-clock latency; in a burst the
    simulated vehicle would fly many samples on a stale command (a 136 ms host stall replayed in
    ~30 ms of wall time flipped the vehicle over a 20 ms-jitter link; docs/reliability.md).
    Gazebo and ArduPilot's SITL slip the same way (a real-time factor below 1), never burst.
    """

    __slots__ = ("speed", "max_lag", "_wall0", "_sim0", "slips", "slipped_s")

    def __init__(self, speed: float, wall_start: float, sim_start: float = 0.0, max_catch_up: float = 0.02):
        if not speed > 0.0:
            raise ValueError(f"--speed must be > 0, got {speed!r}")
        if not max_catch_up >= 0.0:
            raise ValueError(f"max_catch_up must be >= 0 s, got {max_catch_up!r}")
        self.speed = float(speed)
        self.max_lag = float(max_catch_up) / self.speed      # in wall seconds
        self._wall0 = wall_start
        self._sim0 = sim_start
        self.slips = 0            # re-basings, and the wall seconds they gave up (the clock's lost time)
        self.slipped_s = 0.0

    def due(self, sim_time: float) -> float:
        """Wall time at which simulated time ``sim_time`` [s] is due."""
        return self._wall0 + (sim_time - self._sim0) / self.speed

    def wait_time(self, sim_time: float, now: float) -> float:
        """Seconds to wait before ``sim_time`` is due (re-basing when too far behind)."""
        wait = self.due(sim_time) - now
        if wait < -self.max_lag:
            self._wall0, self._sim0 = now, sim_time
            self.slips += 1
            self.slipped_s -= wait
            return 0.0
        return wait
