"""The ground target: an arrow moving along a closed polyline at a set speed.

Model (the BRIEF's "Target trajectory"):

* The path is a closed polyline of waypoints (north, east) in the NED frame of the origin;
  after the last waypoint the target goes straight back to the first and loops forever
  (the mission's DO_JUMP -1).
* The target moves at a constant ground speed along the path (arc length per second =
  speed); speed 0 holds it still where it is.
* A new path does not teleport the target: from where it is, it goes straight to waypoint 1
  and then follows the loop.
* Heading = direction of travel (the arrow points along its motion), radians from north
  toward east; while still it keeps the last heading.
* Position = the arrow's area centroid (the point the renderer centres the arrow on and the
  extractor's moments measure).

Pure floats, no numpy: it is stepped every IMU tick.
"""
from __future__ import annotations

import math
from typing import Sequence

__all__ = ["GroundTarget", "polyline_loop_length"]

# Waypoints closer than this are one point (a zero-length segment has no direction).
_MIN_SEGMENT_M = 1e-9


def polyline_loop_length(waypoints: Sequence[tuple[float, float]]) -> float:
    """Length of the closed loop through the waypoints (last back to first) [m]."""
    n = len(waypoints)
    if n < 2:
        return 0.0
    total = 0.0
    for i in range(n):
        a = waypoints[i]
        b = waypoints[(i + 1) % n]
        total += math.hypot(b[0] - a[0], b[1] - a[1])
    return total


def _check_point(name: str, p) -> tuple[float, float]:
    try:
        n, e = float(p[0]), float(p[1])
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"{name} must be a (north, east) pair of numbers, got {p!r}") from None
    if len(p) != 2 or not (math.isfinite(n) and math.isfinite(e)):
        raise ValueError(f"{name} must be a finite (north, east) pair, got {p!r}")
    return n, e


def _check_speed(speed: float) -> float:
    s = float(speed)
    if not math.isfinite(s) or s < 0.0:
        raise ValueError(f"target speed must be a finite number >= 0 m/s, got {speed!r}")
    return s


class GroundTarget:
    """A ground target at (north, east) with a heading, moving along a closed polyline.

    ``step(dt)`` advances it by ``speed * dt`` of arc length. Attributes read by the
    simulation: ``north``, ``east``, ``heading``, ``velocity`` (north, east m/s of the last
    step), ``speed``, ``waypoints``, ``loop_length``.
    """

    __slots__ = ("north", "east", "heading", "speed", "velocity", "_wps", "_seg_len",
                 "_next", "_approach", "loop_length")

    def __init__(self, north: float = 0.0, east: float = 0.0, heading: float = 0.0, speed: float = 0.0):
        self.north, self.east = _check_point("target position", (north, east))
        h = float(heading)
        if not math.isfinite(h):
            raise ValueError(f"target heading must be finite, got {heading!r}")
        self.heading = h
        self.speed = _check_speed(speed)
        self.velocity = (0.0, 0.0)
        self._wps: tuple[tuple[float, float], ...] = ()
        self._seg_len: tuple[float, ...] = ()
        self._next = 0          # index of the waypoint the target is heading to
        self._approach = False  # True while going straight to waypoint 1 of a new path
        self.loop_length = 0.0

    @property
    def waypoints(self) -> tuple[tuple[float, float], ...]:
        return self._wps

    @property
    def position(self) -> tuple[float, float]:
        return (self.north, self.east)

    def set_speed(self, speed: float) -> None:
        self.speed = _check_speed(speed)

    def set_path(self, waypoints: Sequence[tuple[float, float]], speed: float | None = None) -> None:
        """A new closed path; the target heads straight from where it is to ``waypoints[0]``.

        An empty sequence clears the path: the target stays where it is.
        """
        wps = tuple(_check_point(f"waypoint {i + 1}", p) for i, p in enumerate(waypoints))
        if speed is not None:
            self.set_speed(speed)
        self._wps = wps
        n = len(wps)
        self._seg_len = tuple(
            math.hypot(wps[(i + 1) % n][0] - wps[i][0], wps[(i + 1) % n][1] - wps[i][1]) for i in range(n))
        self.loop_length = sum(self._seg_len) if n >= 2 else 0.0
        self._next = 0
        self._approach = n > 0

    def clear_path(self) -> None:
        self.set_path(())

    def step(self, dt: float) -> None:
        """Move ``speed * dt`` metres along the path (crossing as many corners as needed)."""
        if not dt > 0.0 or self.speed == 0.0 or not self._wps:
            self.velocity = (0.0, 0.0)
            return
        n0, e0 = self.north, self.east
        remaining = self.speed * dt
        wps = self._wps
        count = len(wps)
        if count == 1 or self.loop_length < _MIN_SEGMENT_M:
            # A one-point "loop": go there and stay.
            remaining = self._move_toward(wps[0], remaining)
        else:
            # Each pass either reaches a waypoint or uses up the distance; a full loop's worth
            # is removed first so a huge dt cannot loop for ever.
            if not self._approach and remaining > self.loop_length:
                remaining = math.fmod(remaining, self.loop_length)
            guard = 2 * count + 4
            while remaining > 0.0 and guard > 0:
                guard -= 1
                goal = wps[self._next]
                remaining = self._move_toward(goal, remaining)
                if self.north == goal[0] and self.east == goal[1]:
                    self._approach = False
                    self._next = (self._next + 1) % count
        self.velocity = ((self.north - n0) / dt, (self.east - e0) / dt)

    def _move_toward(self, goal: tuple[float, float], distance: float) -> float:
        """Move up to ``distance`` toward ``goal``; returns the distance left over."""
        dn = goal[0] - self.north
        de = goal[1] - self.east
        gap = math.hypot(dn, de)
        if gap <= _MIN_SEGMENT_M:
            self.north, self.east = goal
            return distance
        self.heading = math.atan2(de, dn)
        if distance >= gap:
            self.north, self.east = goal
            return distance - gap
        k = distance / gap
        self.north += dn * k
        self.east += de * k
        return 0.0
