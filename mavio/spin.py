"""An adaptive spin-then-block wait for a set of sockets (lockstep hand-offs).

Why: a blocking hand-off on this VM costs a sleep and a cross-CPU wake-up (~20-60 us each
way, BRIEF "What we measured"); a process that polls its socket while its peer computes
picks the datagram up within a few microseconds and keeps its caches warm. Spinning costs a
CPU, though, so it must not turn into a busy loop that starves a third process (a ground
station, the other flight of a sweep) or burns a core for nothing.

:class:`SpinWait` ``.wait(timeout)`` therefore:

* polls the sockets without blocking (one ``poll(0)`` a round) for at most its current
  **budget**, calling ``os.sched_yield()`` between rounds, so any other runnable process on
  this CPU runs first;
* then blocks in ``select`` for the rest of ``timeout`` (never spins when idle);
* learns: the budget follows the recent hand-off times (how long, after ``wait`` began, the
  data took to arrive: a high quantile of the last ``window`` waits, times ``margin``,
  clamped to ``[0, max_spin_s]``), so a peer that answers in 150 us is waited for ~200 us
  and not the full budget;
* backs off to pure blocking when spinning does not pay: when most spins of a window ran
  out before the data came (the peer is slower than the budget), or when more than one spin
  in four had a yield round longer than ``contended_s`` (someone else held this CPU: the
  machine is loaded; one such round in a window is a ground station's packet, not load). The
  back-off lasts ``backoff`` waits, doubling (up to ``max_backoff``) each time it is
  entered again without a good window in between; then it probes spinning again.

``wait(timeout, work=fn)`` first uses the wait for ``fn``: one step of work the caller would
otherwise do later (``fn()`` returns True while more is left; quad-sitl renders its camera
frame this way, docs/sitl.md), a poll of the sockets before each step, so the data is noticed
at most one step late, and a ``sched_yield`` after each, so a process that waits for this CPU
(the peer, when both share it) waits one step at most. A yield that gave the CPU away for
longer than ``shared_s`` (someone ran: this CPU is not idle, the work would only compete with
it) ends the work of that wait and of the next ``work_backoff`` waits (8: a ground station's
packet costs a few frames' work; a peer on the same CPU, which recurs at every working wait,
doubles it up to ``max_backoff``) (``work_yielded``, ``work_skipped``); longer than
``contended_s``, the spin of that wait too. The caller does what is left where it must. Then,
the work done, it spins and blocks as above; the hand-off time it learns still counts from
the call, so the budget does not depend on the work.

Waits and outcomes are counted in ``stats`` (``hit``: data during the spin; ``miss``: the
budget ran out, then blocked; ``block``: no spin tried; ``contended``: a spin abandoned
because the CPU was taken; ``timeout``: nothing within ``timeout``; ``work``: data found
between two steps of work; ``steps``: the steps of work run).
"""
from __future__ import annotations

import os
import select
import time

from mavio.args import number_arg

__all__ = ["SpinWait"]

_sched_yield = getattr(os, "sched_yield", None) or (lambda: None)
CONTENDED_SHARE = 4      # a window whose spins found the CPU taken more than 1 in 4 times backs off


class SpinWait:
    """Spin-then-block wait for readability of ``fds`` (see the module docstring)."""

    __slots__ = ("fds", "max_spin_s", "margin", "quantile", "window", "contended_s", "min_backoff",
                 "max_backoff", "budget_s", "stats", "ready", "_poll", "_clock", "_yield", "_samples", "_misses",
                 "_spins", "_backoff_left", "_backoff", "_contended", "shared_s", "min_work_backoff",
                 "_work_backoff_left", "_work_backoff")

    def __init__(self, fds, *, max_spin_s: float = 0.0005, margin: float = 1.3, quantile: float = 0.97,
                 window: int = 32, contended_s: float = 0.0002, backoff: int = 64, max_backoff: int = 4096,
                 shared_s: float = 0.00003, work_backoff: int = 8, clock=time.perf_counter,
                 yield_=_sched_yield):
        if not 0.0 <= max_spin_s <= 0.01:
            raise ValueError(f"max_spin_s must be in [0, 0.01] s, got {max_spin_s!r}")
        if window < 4:
            raise ValueError(f"window must be >= 4 waits, got {window!r}")
        self.fds = [int(fd) for fd in fds]
        self.max_spin_s = float(max_spin_s)
        self.margin = float(margin)
        self.quantile = float(quantile)
        self.window = int(window)
        self.contended_s = float(contended_s)
        self.shared_s = float(shared_s)
        self.min_work_backoff = int(work_backoff)
        self.min_backoff = int(backoff)
        self.max_backoff = int(max_backoff)
        self.budget_s = self.max_spin_s          # before anything is learnt: the whole budget
        self.ready: list[int] = []               # the sockets found readable by the last wait
        self.stats = {"hit": 0, "miss": 0, "block": 0, "contended": 0, "timeout": 0, "backoffs": 0, "work": 0,
                      "steps": 0, "work_yielded": 0, "work_skipped": 0}
        self._poll = select.poll()
        for fd in self.fds:
            self._poll.register(fd, select.POLLIN)
        self._clock = clock
        self._yield = yield_
        self._samples: list[float] = []          # hand-off times of this window [s]
        self._misses = 0                          # spins of this window that ran out
        self._spins = 0                           # spins tried in this window
        self._contended = 0                       # contended spins in this window
        self._backoff_left = 0                    # waits left to block without spinning
        self._backoff = self.min_backoff
        self._work_backoff_left = 0               # waits left without work (the CPU was shared)
        self._work_backoff = self.min_work_backoff

    @property
    def spinning(self) -> bool:
        """True if the next wait will spin (not backed off, a budget > 0)."""
        return self._backoff_left == 0 and self.budget_s > 0.0

    def wait(self, timeout: float, work=None) -> bool:
        """Wait up to ``timeout`` s until one of the sockets is readable; True if one is.
        ``ready`` then lists the readable ones (the caller needs no second select).
        ``work``: a step of work to run while nothing is readable, until it returns False
        (module docstring); it runs whatever the budget or a back-off (it is no spin)."""
        clock = self._clock
        t0 = clock()
        if timeout <= 0.0:
            self.ready = [fd for fd, _ in self._poll.poll(0)]
            return bool(self.ready)
        taken = False
        if work is not None and self._work_backoff_left > 0:
            self._work_backoff_left -= 1
            self.stats["work_skipped"] += 1
            work = None
        if work is not None:
            shared = False
            poll = self._poll.poll
            yield_ = self._yield
            steps = 0
            while True:
                events = poll(0)
                if events:
                    self.ready = [fd for fd, _ in events]
                    self.stats["work"] += 1
                    self.stats["steps"] += steps
                    self._work_backoff = self.min_work_backoff    # a working wait that went well
                    # a hand-off time like any other (not a spin: no hit or miss to count)
                    self._learn(clock() - t0, spun=False, missed=False)
                    return True
                steps += 1
                if not work():
                    break
                # a process waiting for this CPU (the peer itself, when the scheduler put both on
                # one CPU) runs now: it waits for one step at most, not for all of them. If one
                # ran at all (the yield took longer than shared_s), this CPU is not idle: the work
                # would only compete with it, so it stops, and the next waits do none (a back-off
                # as the spin's); longer than contended_s, the spin is skipped too
                t_yield = clock()
                yield_()
                held = clock() - t_yield
                if held > self.shared_s:
                    self.stats["work_yielded"] += 1
                    shared = True
                    taken = held > self.contended_s
                    break
            self.stats["steps"] += steps
            if shared:
                self._work_backoff_left = self._work_backoff
                self._work_backoff = min(self.max_backoff, self._work_backoff * 2)
            else:
                self._work_backoff = self.min_work_backoff
        budget = min(self.budget_s, timeout)
        spun = False
        if self._backoff_left > 0:
            self._backoff_left -= 1
        elif budget > 0.0 and not taken:
            spun = True
            poll = self._poll.poll
            yield_ = self._yield
            deadline = t0 + budget
            prev = t0
            while True:
                events = poll(0)
                if events:
                    self.ready = [fd for fd, _ in events]
                    self.stats["hit"] += 1
                    self._learn(clock() - t0, spun=True, missed=False)
                    return True
                yield_()
                now = clock()
                if now - prev > self.contended_s:
                    # the yield gave the CPU to someone for that long: this CPU is wanted
                    self.stats["contended"] += 1
                    self._contended += 1
                    break
                if now >= deadline:
                    break
                prev = now
        # block for the rest of the timeout
        remaining = timeout - (clock() - t0)
        found = []
        if remaining > 0.0:
            try:
                found = select.select(self.fds, [], [], remaining)[0]
            except (OSError, ValueError, InterruptedError):
                found = []
        else:
            found = [fd for fd, _ in self._poll.poll(0)]
        self.ready = found
        ready = bool(found)
        if ready:
            self.stats["miss" if spun else "block"] += 1
            self._learn(clock() - t0, spun=spun, missed=spun)
        else:
            self.stats["timeout"] += 1
            if spun:
                self._learn(None, spun=True, missed=True)
        return ready

    def _learn(self, handoff: float | None, *, spun: bool, missed: bool) -> None:
        if handoff is not None:
            self._samples.append(handoff)
        if spun:
            self._spins += 1
            self._misses += missed
        if len(self._samples) < self.window and self._spins < self.window:
            return
        self._end_window()

    def _end_window(self) -> None:
        samples = sorted(self._samples)
        if samples:
            q = samples[min(len(samples) - 1, int(self.quantile * len(samples)))]
            self.budget_s = min(self.max_spin_s, q * self.margin)
        # back off when most spins ran out, or when more than one in CONTENDED_SHARE found the CPU
        # taken (one ground-station packet or log flush in a window is no loaded machine)
        failing = self._spins > 0 and (self._misses * 2 > self._spins
                                       or self._contended * CONTENDED_SHARE > self._spins)
        if failing:
            self._backoff_left = self._backoff
            self._backoff = min(self.max_backoff, self._backoff * 2)
            self.stats["backoffs"] += 1
        elif self._spins > 0:
            self._backoff = self.min_backoff       # a good spinning window: back-off starts small again
        self._samples = []
        self._spins = self._misses = 0
        self._contended = 0


# argparse type of both programs' ``--spin-us``: a cap in microseconds, 0..10000 (0: block)
parse_spin_us = number_arg("--spin-us", 0.0, 10000.0, unit="us")
