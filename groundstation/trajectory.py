"""Target trajectories: shapes and waypoint files sampled into a closed polyline, and the
BRIEF's mission for the ground target (system 201).

Everything here is pure (no I/O except reading a waypoint file) and works in the NED frame
of the origin, metres. A path is a tuple of ``(north, east)`` points; it is *closed*: the
SITL moves the target from the last point back to the first (the mission's DO_JUMP), so the
closing segment is sampled like every other one. Consecutive points (including last -> first)
are at most ``MAX_SPACING_M`` apart.

Shapes (``size`` default per shape, ``center`` = (N, E), ``heading`` = main axis, degrees
from north; "u" runs along the heading and "v" to its right):

* ``line``: length ``size`` (3.0 m) centred on ``center``: centre -> front end -> back end
  -> centre (out and back, so the target starts where it rests).
* ``circle``: radius ``size`` (1.0 m) around ``center``, starting on the heading axis in
  front of the centre and turning clockwise seen from above.
* ``figure8``: two lobes of radius ``size`` (0.8 m) touching at ``center``, one in front
  (clockwise) and one behind (counter-clockwise); it starts at the crossing point, which is
  the origin by default, where the target rests.
* ``square``: side ``size`` (2.0 m) centred on ``center``, starting at the middle of the
  front side, clockwise.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass

__all__ = [
    "MAX_SPACING_M", "SHAPES", "DEFAULT_SIZES", "TrajectoryError", "MissionItem",
    "shape_path", "densify", "load_waypoint_file", "mission_items", "path_length",
    "DEFAULT_ORIGIN",
]

MAX_SPACING_M = 0.05
DEFAULT_SIZES = {"line": 3.0, "circle": 1.0, "figure8": 0.8, "square": 2.0}
SHAPES = tuple(DEFAULT_SIZES)
# The SITL's default NED origin (PX4's default position, altitude 0 per the BRIEF): used to
# turn QGC WPL files written in a global frame into local north/east.
DEFAULT_ORIGIN = (47.397742, 8.545594)
_EARTH_RADIUS_M = 6378137.0
_MAX_WAYPOINTS = 20000  # a mission this long is a mistake (the SITL would take minutes to load it)

# MAVLink enums used here (common dialect values; kept numeric so this module is pure).
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_JUMP = 177
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
_GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}  # GLOBAL, *_RELATIVE_ALT, *_INT, *_TERRAIN_ALT


class TrajectoryError(ValueError):
    """A shape argument or a waypoint file that cannot be used (the message names the file and line)."""


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT (fields as in the message; x/y already scaled to int)."""
    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise TrajectoryError(f"{name} must be a finite number, got {value!r}")
    return value


def _place(points_uv, center, heading_deg):
    """Rotate (u along the heading, v to its right) into (north, east) and shift by center."""
    h = math.radians(heading_deg)
    ch, sh = math.cos(h), math.sin(h)
    cn, ce = center
    return [(cn + u * ch - v * sh, ce + u * sh + v * ch) for u, v in points_uv]


def _arc(cu, cv, r, theta0, sweep):
    """Points of an arc around (cu, cv), angle measured from +u toward +v (clockwise seen
    from above when u is north), excluding the end point."""
    n = max(3, math.ceil(abs(sweep) * r / MAX_SPACING_M))
    return [(cu + r * math.cos(theta0 + sweep * k / n), cv + r * math.sin(theta0 + sweep * k / n))
            for k in range(n)]


def densify(points, closed: bool = True, spacing: float = MAX_SPACING_M):
    """Insert points so that no two consecutive points (and, if ``closed``, last -> first)
    are more than ``spacing`` apart. Duplicate consecutive points are dropped."""
    pts = [(float(n), float(e)) for n, e in points]
    if not pts:
        return []
    out = []
    count = len(pts)
    segments = count if closed else count - 1
    for i in range(max(segments, 0)):
        n0, e0 = pts[i]
        n1, e1 = pts[(i + 1) % count]
        d = math.hypot(n1 - n0, e1 - e0)
        if d == 0.0:
            continue
        steps = max(1, math.ceil(d / spacing - 1e-9))
        for k in range(steps):
            f = k / steps
            out.append((n0 + (n1 - n0) * f, e0 + (e1 - e0) * f))
    if not closed:
        out.append(pts[-1])
    return out or [pts[0]]


def shape_path(shape: str, size: float | None = None, center=(0.0, 0.0), heading_deg: float = 0.0):
    """Sample a named shape into a closed polyline of (north, east) points <= 5 cm apart."""
    if shape not in DEFAULT_SIZES:
        raise TrajectoryError(f"unknown shape {shape!r} (choose from {', '.join(SHAPES)})")
    size = DEFAULT_SIZES[shape] if size is None else _finite("--size", size)
    if size <= 0.0:
        raise TrajectoryError(f"--size must be > 0 m, got {size}")
    center = (_finite("--center north", center[0]), _finite("--center east", center[1]))
    heading_deg = _finite("--heading", heading_deg)
    if shape == "circle":
        uv = _arc(0.0, 0.0, size, 0.0, 2.0 * math.pi)
    elif shape == "figure8":
        # front lobe: centre at u=+r, the crossing point is at angle pi; clockwise (+sweep).
        # back lobe: centre at u=-r, crossing point at angle 0; counter-clockwise (-sweep).
        # At the crossing both move toward -v, so the path is smooth there.
        uv = _arc(size, 0.0, size, math.pi, 2.0 * math.pi) + _arc(-size, 0.0, size, 0.0, -2.0 * math.pi)
    elif shape == "square":
        h = size / 2.0
        uv = densify([(h, 0.0), (h, h), (-h, h), (-h, -h), (h, -h)], closed=True)
    else:  # line, out and back
        h = size / 2.0
        uv = densify([(0.0, 0.0), (h, 0.0), (-h, 0.0)], closed=True)
    return tuple(_place(uv, center, heading_deg))


def path_length(points, closed: bool = True) -> float:
    total = 0.0
    count = len(points)
    for i in range(count if closed else count - 1):
        n0, e0 = points[i]
        n1, e1 = points[(i + 1) % count]
        total += math.hypot(n1 - n0, e1 - e0)
    return total


def _global_to_ne(lat, lon, origin):
    lat0, lon0 = origin
    north = math.radians(lat - lat0) * _EARTH_RADIUS_M
    east = math.radians(lon - lon0) * _EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east


def _parse_qgc_wpl(path, lines, origin):
    points = []
    for lineno, raw in enumerate(lines[1:], start=2):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        cols = text.split()
        if len(cols) != 12:
            raise TrajectoryError(f"{path}:{lineno}: expected 12 tab-separated columns "
                                  f"(seq current frame command p1 p2 p3 p4 x y z autocontinue), got {len(cols)}")
        try:
            seq, _current, frame, command = (int(c) for c in cols[:4])
            x, y = float(cols[8]), float(cols[9])
        except ValueError as exc:
            raise TrajectoryError(f"{path}:{lineno}: not a number ({exc})") from None
        if command != MAV_CMD_NAV_WAYPOINT:
            continue  # speed changes, jumps etc. are ours to add
        if frame in _GLOBAL_FRAMES:
            if seq == 0:
                continue  # QGC writes the home position as item 0
            if not (math.isfinite(x) and math.isfinite(y) and -90 <= x <= 90 and -180 <= y <= 180):
                raise TrajectoryError(f"{path}:{lineno}: latitude/longitude {x}, {y} out of range")
            points.append(_global_to_ne(x, y, origin))
        elif frame == MAV_FRAME_LOCAL_NED:
            if not (math.isfinite(x) and math.isfinite(y)):
                raise TrajectoryError(f"{path}:{lineno}: x/y must be finite, got {x}, {y}")
            points.append((x, y))
        else:
            raise TrajectoryError(f"{path}:{lineno}: frame {frame} not supported "
                                  "(use 1 = MAV_FRAME_LOCAL_NED metres, or a global frame)")
    return points


def _parse_csv(path, lines):
    points = []
    for lineno, row in enumerate(csv.reader(lines), start=1):
        if not row or not "".join(row).strip() or row[0].strip().startswith("#"):
            continue
        if len(row) < 2:
            raise TrajectoryError(f"{path}:{lineno}: expected two columns x_m,y_m, got {row!r}")
        try:
            x, y = float(row[0]), float(row[1])
        except ValueError:
            if lineno == 1 or not points and row[0].strip().lower().startswith(("x", "n")):
                continue  # a header line such as "x_m,y_m"
            raise TrajectoryError(f"{path}:{lineno}: x_m,y_m must be numbers, got {row[:2]!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise TrajectoryError(f"{path}:{lineno}: x_m,y_m must be finite, got {x}, {y}")
        points.append((x, y))
    return points


def read_text_lines(path: str, what: str, error: type[Exception] = TrajectoryError) -> list[str]:
    """The lines of the UTF-8 text file ``path`` (a ``what``: "waypoint file"), or ``error``
    saying why it cannot be used: unreadable (with the system's reason) or not text."""
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read().splitlines()
    except OSError as exc:
        raise error(f"{path}: cannot read {what} ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file") from None


def load_waypoint_file(path: str, origin=DEFAULT_ORIGIN, center=(0.0, 0.0), heading_deg: float = 0.0):
    """Read a QGC WPL 110 file or a CSV of ``x_m,y_m`` (north, east) into a closed, densified
    path. ``center`` and ``heading_deg`` move and rotate the file's points about the origin."""
    lines = read_text_lines(path, "waypoint file")
    first = next((ln.strip() for ln in lines if ln.strip()), "")
    if first.startswith("QGC WPL"):
        if first.split()[-1] != "110":
            raise TrajectoryError(f"{path}:1: unsupported version {first!r} (QGC WPL 110 expected)")
        points = _parse_qgc_wpl(path, lines, origin)
    else:
        points = _parse_csv(path, lines)
    if len(points) < 2:
        raise TrajectoryError(f"{path}: needs at least 2 waypoints, found {len(points)}")
    placed = _place(points, (_finite("--center north", center[0]), _finite("--center east", center[1])),
                    _finite("--heading", heading_deg))
    dense = densify(placed, closed=True)
    if len(dense) > _MAX_WAYPOINTS:
        raise TrajectoryError(f"{path}: path of {path_length(placed):.0f} m needs {len(dense)} waypoints "
                              f"at {MAX_SPACING_M} m spacing (limit {_MAX_WAYPOINTS})")
    return tuple(dense)


def mission_items(points, speed: float):
    """The BRIEF's target mission: seq 0 DO_CHANGE_SPEED (param1 1 = ground speed, param2 m/s),
    seq 1..N NAV_WAYPOINT in MAV_FRAME_LOCAL_NED (x, y = metres x 1e4), seq N+1 DO_JUMP to 1
    repeated forever (param2 -1)."""
    speed = _finite("--speed", speed)
    if speed < 0.0:
        raise TrajectoryError(f"--speed must be >= 0 m/s, got {speed}")
    if not points:
        raise TrajectoryError("a trajectory needs at least one waypoint")
    items = [MissionItem(0, MAV_FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=speed,
                         param3=-1.0, current=1)]
    for i, (n, e) in enumerate(points, start=1):
        xi, yi = round(n * 1e4), round(e * 1e4)
        if not (-2**31 <= xi < 2**31 and -2**31 <= yi < 2**31):
            raise TrajectoryError(f"waypoint {i} ({n:.1f}, {e:.1f}) m is out of the int32 range of x/y * 1e4")
        items.append(MissionItem(i, MAV_FRAME_LOCAL_NED, MAV_CMD_NAV_WAYPOINT, x=xi, y=yi, z=0.0))
    items.append(MissionItem(len(points) + 1, MAV_FRAME_MISSION, MAV_CMD_DO_JUMP, param1=1.0, param2=-1.0))
    return items


def parse_pair(text: str, what: str) -> tuple[float, float]:
    """Parse ``"N,E"`` (as --center and --wind take it)."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise TrajectoryError(f"{what} must be two numbers N,E, got {text!r}")
    try:
        a, b = float(parts[0]), float(parts[1])
    except ValueError:
        raise TrajectoryError(f"{what} must be two numbers N,E, got {text!r}") from None
    return _finite(what, a), _finite(what, b)


def describe(points) -> str:
    return f"{len(points)} waypoints, {path_length(points):.2f} m loop"


def is_waypoint_file(arg: str) -> bool:
    return os.path.splitext(arg)[1].lower() in (".txt", ".waypoints", ".csv", ".plan", ".wpl")
