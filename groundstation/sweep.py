"""``quad-gcs sweep``: many scripted flights, one row each, in parallel or on a Dask cluster.

Every combination of trajectory x speed x wind x Frenet x seed is one independent flight,
flown by the same code path as ``quad-gcs run`` (``groundstation.runner.run_flight``): each
flight is a ``quad-gcs run`` child with its own quad-sitl and quad-autopilot on free ports,
writing its run directory under ``DIR/flights/``. Flights run

* locally, ``--workers`` at a time (default: one per core; a lockstep flight keeps about one
  core busy, its two programs taking turns), or
* on a Dask distributed cluster (``--scheduler tcp://HOST:PORT``, the optional extra
  ``quadtrack[cluster]``): each flight is one task; the workers need quadtrack installed and
  run the flight on their own machine (its run directory goes to the same path if the workers
  can write it, e.g. a shared file system, else to their temporary folder). The client gets
  the flight's row back, so ``results.csv`` is written where the command runs.

``DIR/results.csv`` has one row per flight: the scenario's fields, ``status`` and ``error``,
and every figure of the flight's report.json flattened with dots (``tracking.rms_m``). It is
rewritten atomically after every flight, so an interrupted sweep loses only the flights in
progress. A failed flight is a row with ``status`` = ``error`` and the reason, never dropped.
Re-running into the same DIR skips the flights that have a row (a flight's identity is its
whole scenario: ``flight_id``) and flies the missing ones; ``--retry-failed`` flies the failed
ones again too (a flight that lost the target fails the same way again, so that is not the
default: a campaign does not pay for its known failures twice).

``DIR/summary.json``: the counts, the sweep's settings, per-group statistics over the seeds,
the incremental tracking error percentage (below), Frenet on against off, and the quality
targets of issue 5 checked against the rows. The plots (``groundstation.sweep_plots``) go
beside it.

Incremental tracking error percentage (the paper's Fig. 11 does not define it; our reading,
also in docs/results.md): for a trajectory and a wind, e0 = the mean RMS tracking error of the
Frenet-off flights at the slowest target speed > 0 of the sweep; then for every speed v and
Frenet setting, ITE%(v) = 100 * (mean RMS(v) - e0) / e0: how much, in percent, the tracking
error grows over the slow-target baseline. Both Frenet settings share e0, so their curves
compare directly.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import datetime
import hashlib
import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field

from . import trajectory
from .client import GcsError
from .commands import Result

__all__ = ["Scenario", "plan", "fly", "tracked", "row_from_report", "error_row", "flatten", "read_results",
           "write_results", "aggregate", "incremental_error", "frenet_comparison", "check_targets",
           "paper_claim", "summarize", "run_sweep", "cmd_sweep", "TARGETS"]

RESULTS = "results.csv"
SUMMARY = "summary.json"
FLIGHTS = "flights"

SCENARIO_COLUMNS = ("trajectory", "speed_mps", "wind_mps", "wind_dir_deg", "wind_n_mps", "wind_e_mps",
                    "gust_mps", "frenet", "seed", "duration_s", "altitude_m", "size_m", "center_n_m",
                    "center_e_m", "target_accel_mps2", "params")
LEAD_COLUMNS = ("flight_id",) + SCENARIO_COLUMNS + ("status", "error", "track_complete")
TAIL_COLUMNS = ("notes", "host", "run_dir", "flight_wall_s")
# Set on every flight of a sweep (not part of a scenario): the IMU-loss failsafe runs on the wall
# clock (0.5 s), but in lockstep the simulated clock stops with the IMU, so a busy host (parallel
# flights on shared cores) would end a flight although no simulated time passed. 5 s = its maximum.
HARNESS_PARAMS = (("FS_IMU_TMO", 5.0),)
# report.json sections that are not figures (the scenario is in the row's own columns)
NOT_FIGURES = ("scenario", "params", "version", "phases", "status", "error", "notes")


# --- the plan ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    """One flight. Wind ``wind_mps`` blows toward ``wind_dir_deg`` (degrees from north)."""
    trajectory: str
    speed_mps: float
    wind_mps: float
    frenet: str
    seed: int
    duration_s: float = 40.0
    wind_dir_deg: float = 45.0
    gust_mps: float = 0.0
    altitude_m: float = 1.0
    size_m: float | None = None
    target_accel_mps2: float = 1.0
    params: tuple = ()              # ((NAME, value), ...) autopilot parameters set before take-off

    @property
    def wind_ne(self) -> tuple[float, float]:
        d = math.radians(self.wind_dir_deg)
        # round away float noise (cos 90 deg = 6e-17) so the SIM_WIND_* values read back clean
        return round(self.wind_mps * math.cos(d), 6) + 0.0, round(self.wind_mps * math.sin(d), 6) + 0.0

    @property
    def size(self) -> float:
        return self.size_m if self.size_m is not None else trajectory.DEFAULT_SIZES[self.trajectory]

    @property
    def center_ne(self) -> tuple[float, float]:
        """The path's centre that puts its first point at the origin, where the target waits
        during the take-off: a circle or square then starts without a dash and a corner."""
        first = trajectory.shape_path(self.trajectory, self.size)[0]
        return round(-first[0], 6) + 0.0, round(-first[1], 6) + 0.0

    def fields(self) -> dict:
        d = asdict(self)
        d["params"] = [list(p) for p in self.params]
        return d

    @classmethod
    def from_fields(cls, d: dict) -> "Scenario":
        d = dict(d)
        d["params"] = tuple((str(n), float(v)) for n, v in d.get("params", ()))
        return cls(**d)

    @property
    def flight_id(self) -> str:
        """Readable, and unique for the whole scenario (a hash of every field)."""
        digest = hashlib.sha1(json.dumps(self.fields(), sort_keys=True).encode()).hexdigest()[:8]
        text = f"{self.trajectory}-v{self.speed_mps:g}-w{self.wind_mps:g}-d{self.wind_dir_deg:g}"
        if self.gust_mps:
            text += f"-g{self.gust_mps:g}"
        return f"{text}-{self.frenet}-s{self.seed}-{digest}"

    def run_argv(self, out_dir: str) -> list[str]:
        """The ``quad-gcs run`` arguments of this flight."""
        n, e = self.wind_ne
        cn, ce = self.center_ne
        argv = ["--json", "run", "--trajectory", self.trajectory, "--speed", repr(self.speed_mps),
                "--size", repr(self.size), f"--center={cn!r},{ce!r}", f"--wind={n!r},{e!r}",
                "--gust", repr(self.gust_mps), "--altitude", repr(self.altitude_m),
                "--duration", repr(self.duration_s), "--seed", str(self.seed), "--frenet", self.frenet,
                "--target-accel", repr(self.target_accel_mps2), "--out", out_dir, "--no-plots",
                "--no-progress"]
        for name, value in HARNESS_PARAMS + tuple(self.params):
            argv += ["--param", f"{name}={value!r}"]
        return argv

    def columns(self) -> dict:
        n, e = self.wind_ne
        cn, ce = self.center_ne
        return {"trajectory": self.trajectory, "speed_mps": self.speed_mps, "wind_mps": self.wind_mps,
                "wind_dir_deg": self.wind_dir_deg, "wind_n_mps": n, "wind_e_mps": e, "gust_mps": self.gust_mps,
                "frenet": self.frenet, "seed": self.seed, "duration_s": self.duration_s,
                "altitude_m": self.altitude_m, "size_m": self.size, "center_n_m": cn, "center_e_m": ce,
                "target_accel_mps2": self.target_accel_mps2,
                "params": ";".join(f"{k}={v:g}" for k, v in self.params)}


def plan(trajectories, speeds, winds, frenets, seeds, **common) -> list[Scenario]:
    """Every combination, in a stable order (trajectory, speed, wind, Frenet, seed)."""
    out = []
    for traj in trajectories:
        for v in speeds:
            for w in winds:
                for f in frenets:
                    for s in seeds:
                        out.append(Scenario(traj, float(v), float(w), f, int(s), **common))
    return out


# --- one flight (runs on a worker) ----------------------------------------------------------------

def flatten(obj: dict, prefix: str = "") -> dict:
    """Nested dicts -> one level with dotted keys; lists are left out (they are not figures)."""
    out = {}
    for key, value in obj.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        elif not isinstance(value, (list, tuple)):
            out[name] = value
    return out


def row_from_report(scn: Scenario, report: dict, run_dir: str) -> dict:
    row = {"flight_id": scn.flight_id, **scn.columns(),
           "status": report.get("status", "error"), "error": report.get("error") or "",
           "track_complete": int(_track_complete(report, scn.duration_s))}
    row.update(flatten({k: v for k, v in report.items() if k not in NOT_FIGURES}))
    row["notes"] = " | ".join(str(n) for n in report.get("notes") or ())
    row["host"] = socket.gethostname()
    row["run_dir"] = run_dir
    return row


def _track_complete(report: dict, duration_s: float) -> bool:
    """The flight flew its whole TRACK phase: TRACK for the scenario's duration, ended by the
    ground station's LAND (TRACK -> LAND), not by a lost target (TRACK -> HOLD) or an error
    during it (no LAND: e.g. a target speed refused while it ramped up)."""
    phases = [p.get("mode") for p in report.get("phases") or () if isinstance(p, dict)]
    ended_by_land = any(a == "TRACK" and b == "LAND" for a, b in zip(phases, phases[1:]))
    track_s = (report.get("timing") or {}).get("track_s")
    return ended_by_land and isinstance(track_s, (int, float)) and track_s >= duration_s - 0.5


def error_row(scn: Scenario, error: str, run_dir: str = "") -> dict:
    return {"flight_id": scn.flight_id, **scn.columns(), "status": "error", "error": error, "track_complete": 0,
            "notes": "", "host": socket.gethostname(), "run_dir": run_dir}


def _writable_flights_dir(flights_dir: str) -> str:
    try:
        os.makedirs(flights_dir, exist_ok=True)
        if os.access(flights_dir, os.W_OK):
            return flights_dir
    except OSError:
        pass
    fallback = os.path.join(tempfile.gettempdir(), "quadtrack-sweep", os.path.basename(os.path.dirname(
        os.path.abspath(flights_dir))) or "flights")
    os.makedirs(fallback, exist_ok=True)
    return fallback


def _tail(text: str, lines: int = 3) -> str:
    return " | ".join(line for line in text.strip().splitlines()[-lines:])


def fly(fields: dict, flights_dir: str, timeout_s: float | None = None, _running: dict | None = None) -> dict:
    """Fly one scenario as a ``quad-gcs run`` child and return its results.csv row.

    Never raises for a failed flight: a child that fails, times out or leaves no report gives
    an ``error`` row with the reason. ``_running`` (local sweeps) maps flight_id -> Popen so
    an interrupted sweep can stop the children it started.
    """
    scn = Scenario.from_fields(fields)
    base = _writable_flights_dir(flights_dir)
    run_dir = os.path.join(base, scn.flight_id)
    timeout_s = timeout_s if timeout_s is not None else 300.0 + 30.0 * scn.duration_s
    cmd = [sys.executable, "-m", "groundstation.cli", *scn.run_argv(run_dir)]
    with contextlib.suppress(FileNotFoundError):
        os.remove(os.path.join(run_dir, "report.json"))  # a re-flown flight must not read the old one
    t0 = time.monotonic()
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    except OSError as exc:
        return error_row(scn, f"could not start quad-gcs run: {exc}", run_dir)
    if _running is not None:
        _running[scn.flight_id] = proc
    try:
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGTERM)      # the runner stops its children and writes its report
            try:
                out, err = proc.communicate(timeout=20.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
            row = _row_from_dir(scn, run_dir) or error_row(scn, "", run_dir)
            row["status"] = "error"
            row["error"] = f"flight exceeded the sweep's {timeout_s:g} s wall-clock limit and was stopped"
            return _timed(row, t0)
    finally:
        if _running is not None:
            _running.pop(scn.flight_id, None)
    row = _row_from_dir(scn, run_dir)
    if row is None:
        reason = _tail(err) or _tail(out) or "no output"
        row = error_row(scn, f"quad-gcs run exited {proc.returncode} without a report: {reason}", run_dir)
    elif proc.returncode != 0 and row["status"] == "ok":
        row["status"] = "error"
        row["error"] = f"quad-gcs run exited {proc.returncode}: {_tail(err) or _tail(out)}"
    return _timed(row, t0)


def _timed(row: dict, t0: float) -> dict:
    row["flight_wall_s"] = round(time.monotonic() - t0, 2)
    return row


def _row_from_dir(scn: Scenario, run_dir: str) -> dict | None:
    try:
        with open(os.path.join(run_dir, "report.json"), encoding="utf-8") as fh:
            report = json.load(fh)
    except (OSError, ValueError):
        return None
    return row_from_report(scn, report, run_dir)


# --- results.csv ---------------------------------------------------------------------------------

def _columns(rows) -> list[str]:
    figures = sorted({k for r in rows for k in r} - set(LEAD_COLUMNS) - set(TAIL_COLUMNS))
    return list(LEAD_COLUMNS) + figures + list(TAIL_COLUMNS)


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else repr(value)
    return str(value)


def write_results(path: str, rows) -> None:
    """All rows, atomically (temporary file, fsync, rename): never half a file."""
    rows = list(rows)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=_columns(rows), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: _cell(v) for k, v in r.items()})
    _atomic_write(path, buf.getvalue())


def _atomic_write(path: str, text: str) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + "-", suffix=".tmp", dir=folder)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)     # mkstemp's 0600 would hide the results from others
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


_TEXT_COLUMNS = {"flight_id", "trajectory", "frenet", "params", "status", "error", "notes", "host", "run_dir"}


def _parse(name: str, text: str):
    if name in _TEXT_COLUMNS:
        return text
    if text == "":
        return None
    try:
        number = float(text)
    except ValueError:
        return text
    if text.lstrip("-").isdigit():
        return int(text)
    return number


def read_results(path: str) -> list[dict]:
    """The rows of a results.csv with numbers as numbers ('' -> None); [] if there is none."""
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            return [{k: _parse(k, v or "") for k, v in r.items()} for r in csv.DictReader(fh)]
    except FileNotFoundError:
        return []
    except (OSError, csv.Error, UnicodeDecodeError) as exc:
        raise GcsError(f"{path}: unreadable results file ({exc}); move it away to start afresh") from None


# --- statistics ----------------------------------------------------------------------------------

GROUP_KEYS = ("trajectory", "speed_mps", "wind_mps", "wind_dir_deg", "gust_mps", "frenet", "duration_s",
              "altitude_m", "size_m", "target_accel_mps2", "params")


def _mean(xs):
    xs = [x for x in xs if isinstance(x, (int, float)) and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def _std(xs):
    xs = [x for x in xs if isinstance(x, (int, float)) and math.isfinite(x)]
    if len(xs) < 2:
        return 0.0 if xs else None
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def _r(x, nd=4):
    return None if x is None else round(float(x), nd)


def tracked(row) -> bool:
    """The flight flew its whole TRACK phase and has figures: an ok flight, or one that failed
    only afterwards (e.g. while landing). A flight that lost the target left TRACK early.
    ``track_complete`` (from the report's mode timeline) decides; rows without it fall back
    on the TRACK phase's length."""
    if row.get("track_complete") is not None:
        return bool(row["track_complete"]) and row.get("tracking.rms_m") is not None
    track_s, duration = row.get("timing.track_s"), row.get("duration_s")
    return (row.get("tracking.rms_m") is not None and isinstance(track_s, (int, float))
            and isinstance(duration, (int, float)) and track_s >= duration - 0.5)


def aggregate(rows) -> list[dict]:
    """Per scenario without the seed: flights, failures (``failed``: status not ok; ``lost``:
    did not fly the whole TRACK phase) and the figures over the tracked flights (mean,
    sample std, worst)."""
    groups: dict = {}
    for r in rows:
        key = tuple(r.get(k) for k in GROUP_KEYS)
        groups.setdefault(key, []).append(r)
    out = []
    for key, rs in groups.items():
        ok = [r for r in rs if tracked(r)]
        rms = [r.get("tracking.rms_m") for r in ok]
        view = [r.get("tracking.in_view_pct") for r in ok]
        worst_view = [v for v in view if v is not None]
        g = dict(zip(GROUP_KEYS, key))
        g.update({
            "flights": len(rs), "failed": sum(1 for r in rs if r.get("status") != "ok"),
            "lost": len(rs) - len(ok),
            "errors": sorted({r.get("error") or "" for r in rs if r.get("status") != "ok"}),
            "rms_m_mean": _r(_mean(rms)), "rms_m_std": _r(_std(rms)),
            "rms_m_worst": _r(max((x for x in rms if x is not None), default=None)),
            "max_m_worst": _r(max((r.get("tracking.max_m") for r in ok if r.get("tracking.max_m") is not None),
                                  default=None)),
            "in_view_pct_mean": _r(_mean(view), 3), "in_view_pct_worst": _r(min(worst_view), 3) if worst_view else None,
            "loss_events": sum(int(r.get("tracking.loss_events") or 0) for r in ok),
            "altitude_rms_m_mean": _r(_mean([r.get("altitude.rms_err_m") for r in ok])),
            "rtf_mean": _r(_mean([r.get("timing.rtf") for r in ok]), 2),
        })
        out.append(g)
    out.sort(key=lambda g: tuple((str(g[k]) if isinstance(g[k], str) else (0, g[k]) if g[k] is not None else (1, 0))
                                 for k in GROUP_KEYS))
    incremental_error(out)
    return out


def incremental_error(groups) -> None:
    """Add ``ite_pct`` (the module doc's definition) and ``ite_base_m`` to each group, in place."""
    base: dict = {}
    for g in groups:
        if g["speed_mps"] and g["speed_mps"] > 0 and g["frenet"] == "off" and g["rms_m_mean"] is not None:
            k = _ite_key(g)
            if k not in base or g["speed_mps"] < base[k][0]:
                base[k] = (g["speed_mps"], g["rms_m_mean"])
    for g in groups:
        b = base.get(_ite_key(g))
        if b is None or not g["speed_mps"] or g["rms_m_mean"] is None or b[1] <= 0:
            g["ite_pct"], g["ite_base_m"] = None, (b[1] if b else None)
        else:
            g["ite_pct"] = round(100.0 * (g["rms_m_mean"] - b[1]) / b[1], 1)
            g["ite_base_m"] = b[1]


def _ite_key(g) -> tuple:
    return tuple(g[k] for k in GROUP_KEYS if k not in ("speed_mps", "frenet"))


def frenet_comparison(groups) -> list[dict]:
    """Frenet on against off for every scenario that has both: the change of the mean RMS."""
    by = {tuple(g[k] for k in GROUP_KEYS): g for g in groups}
    out = []
    for g in groups:
        if g["frenet"] != "on":
            continue
        key = tuple("off" if k == "frenet" else g[k] for k in GROUP_KEYS)
        off = by.get(key)
        if off is None:
            continue
        on_rms, off_rms = g["rms_m_mean"], off["rms_m_mean"]
        change = (None if on_rms is None or off_rms is None or off_rms == 0
                  else round(100.0 * (on_rms - off_rms) / off_rms, 1))
        verdict = _verdict(g, off)
        out.append({"trajectory": g["trajectory"], "speed_mps": g["speed_mps"], "wind_mps": g["wind_mps"],
                    "gust_mps": g["gust_mps"], "rms_on_m": on_rms, "rms_off_m": off_rms,
                    "in_view_on_pct": g["in_view_pct_mean"], "in_view_off_pct": off["in_view_pct_mean"],
                    "failed_on": g["failed"], "failed_off": off["failed"], "lost_on": g["lost"],
                    "lost_off": off["lost"], "rms_change_pct": change,
                    "frenet_better": (None if change is None else change < 0), "verdict": verdict})
    return out


CLEAR_DIFFERENCE = 0.05   # a difference of the mean RMS below 5 % is no difference in practice


def _verdict(on: dict, off: dict) -> str:
    """'better' / 'worse' (Frenet on against off) when the means differ by more than twice
    their standard error over the seeds and by more than CLEAR_DIFFERENCE; 'no clear
    difference' otherwise. A side whose flights lost the target counts as the worse one."""
    if on["rms_m_mean"] is None or off["rms_m_mean"] is None:
        if on["lost"] != off["lost"]:
            return "better" if on["lost"] < off["lost"] else "worse"
        return "no data"
    n_on, n_off = on["flights"] - on["lost"], off["flights"] - off["lost"]
    se = math.sqrt((on["rms_m_std"] or 0.0) ** 2 / max(1, n_on) + (off["rms_m_std"] or 0.0) ** 2 / max(1, n_off))
    diff = on["rms_m_mean"] - off["rms_m_mean"]
    if abs(diff) <= max(2.0 * se, CLEAR_DIFFERENCE * off["rms_m_mean"]):
        return "no clear difference"
    return "better" if diff < 0 else "worse"


@dataclass(frozen=True)
class Target:
    name: str
    speed_mps: float
    wind_mps: float
    gust_mps: float
    rms_max_m: float
    in_view_min_pct: float | None = None
    no_loss: bool = False
    frenet: str = "on"
    text: str = field(default="")


TARGETS = (
    Target("paper conditions", 1.0, 0.55, 0.0, 0.10, 100.0, True,
           text="target 1 m/s, wind 0.55 m/s: RMS <= 0.10 m, in view 100 %, no loss events"),
    Target("twice the paper's speed", 2.0, 0.55, 0.0, 0.25, 95.0, False,
           text="target 2 m/s, wind 0.55 m/s: RMS <= 0.25 m, in view >= 95 %"),
    Target("hover in gusty wind", 0.0, 1.0, 0.3, 0.05, None, False,
           text="static target, wind 1.0 m/s with 0.3 m/s gusts: RMS <= 0.05 m"),
)


def check_targets(rows, targets=TARGETS) -> list[dict]:
    """Each quality target per trajectory that has matching flights; every flight (seed) must
    meet it: the worst flight is what is compared, and a flight that did not fly its whole
    TRACK phase (lost the target) fails the target. A failure after TRACK (landing) is
    counted in ``failed`` but does not change the tracking figures."""
    out = []
    for t in targets:
        trajs = sorted({r["trajectory"] for r in rows if _matches(r, t)})
        for traj in trajs:
            rs = [r for r in rows if r["trajectory"] == traj and _matches(r, t)]
            ok = [r for r in rs if tracked(r)]
            rms = [r.get("tracking.rms_m") for r in ok if r.get("tracking.rms_m") is not None]
            view = [r.get("tracking.in_view_pct") for r in ok if r.get("tracking.in_view_pct") is not None]
            loss = sum(int(r.get("tracking.loss_events") or 0) for r in ok)
            worst_rms = max(rms) if rms else None
            worst_view = min(view) if view else None
            passed = (len(ok) == len(rs) and worst_rms is not None and worst_rms <= t.rms_max_m
                      and (t.in_view_min_pct is None or (worst_view is not None and worst_view >= t.in_view_min_pct))
                      and (not t.no_loss or loss == 0))
            out.append({"target": t.name, "requirement": t.text, "trajectory": traj, "frenet": t.frenet,
                        "flights": len(rs), "lost": len(rs) - len(ok),
                        "failed": sum(1 for r in rs if r.get("status") != "ok"),
                        "rms_m_worst": _r(worst_rms), "rms_m_mean": _r(_mean(rms)),
                        "in_view_pct_worst": _r(worst_view, 3), "loss_events": loss, "passed": bool(passed)})
    return out


def _matches(r, t: Target) -> bool:
    return (r.get("speed_mps") == t.speed_mps and _close(r.get("wind_mps"), t.wind_mps)
            and _close(r.get("gust_mps"), t.gust_mps) and (t.speed_mps == 0 or r.get("frenet") == t.frenet)
            and not r.get("params"))


def _close(a, b, tol=1e-9) -> bool:
    return isinstance(a, (int, float)) and abs(a - b) <= tol


def paper_claim(comparison, speeds=(0.5, 0.75, 1.0)) -> list[dict]:
    """The paper's claim that Frenet improves tracking from 0.5 to 1 m/s, per trajectory and
    wind (steady wind, no gust): ``holds`` where Frenet on is clearly better (``_verdict``) at
    every one of those speeds that was flown; ``partly`` where it is better at some and worse
    at none; ``no`` otherwise."""
    out = []
    keys = sorted({(c["trajectory"], c["wind_mps"]) for c in comparison if not c["gust_mps"]})
    for traj, wind in keys:
        cs = [c for c in comparison if c["trajectory"] == traj and c["wind_mps"] == wind and not c["gust_mps"]
              and any(_close(c["speed_mps"], s) for s in speeds)]
        if not cs:
            continue
        verdicts = [c["verdict"] for c in cs]
        holds = ("holds" if all(v == "better" for v in verdicts)
                 else "partly" if "better" in verdicts and "worse" not in verdicts else "no")
        out.append({"trajectory": traj, "wind_mps": wind, "holds": holds,
                    "speeds": [{"speed_mps": c["speed_mps"], "rms_on_m": c["rms_on_m"], "rms_off_m": c["rms_off_m"],
                                "rms_change_pct": c["rms_change_pct"], "verdict": c["verdict"]}
                               for c in sorted(cs, key=lambda c: c["speed_mps"])]})
    return out


def summarize(rows, settings: dict, counts: dict) -> dict:
    groups = aggregate(rows)
    comparison = frenet_comparison(groups)
    return {
        "settings": settings,
        "counts": counts,
        "definitions": {
            "ite_pct": "incremental tracking error percentage: for a trajectory and a wind, e0 = mean RMS "
                       "tracking error of the Frenet-off flights at the slowest speed > 0; "
                       "ITE%(v) = 100 * (mean RMS(v) - e0) / e0, for both Frenet settings",
            "statistics": "over the seeds of a scenario; mean, sample std and worst of the flights that flew "
                          "their whole TRACK phase; 'failed' counts flights whose status is not ok, 'lost' "
                          "those that left TRACK early or have no figures (left out of the figures)",
        },
        "groups": groups,
        "frenet_comparison": comparison,
        "paper_claim_frenet_0.5_to_1": paper_claim(comparison),
        "targets": check_targets(rows),
    }


# --- running the sweep ---------------------------------------------------------------------------

class _Local:
    """``workers`` flights at a time, each a child process (threads only wait on them)."""

    def __init__(self, workers: int):
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="flight")
        self.running: dict = {}
        self.stopping = threading.Event()

    def submit(self, scn: Scenario, flights_dir: str):
        return self.pool.submit(self._fly, scn.fields(), flights_dir)

    def _fly(self, fields, flights_dir):
        if self.stopping.is_set():
            raise concurrent.futures.CancelledError()
        return fly(fields, flights_dir, _running=self.running)

    def as_completed(self, futures):
        return concurrent.futures.as_completed(futures)

    def stop(self) -> None:
        """SIGTERM to the quad-gcs run children we started (each stops its own children and
        writes its report), then wait for them."""
        self.stopping.set()
        for proc in list(self.running.values()):
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 30.0
        for proc in list(self.running.values()):
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(max(0.1, deadline - time.monotonic()))
        self.pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        self.pool.shutdown(wait=True)


class _Dask:
    """Each flight one task on a dask.distributed cluster."""

    def __init__(self, address: str):
        try:
            import distributed
        except ImportError:
            raise GcsError("--scheduler needs dask.distributed: pip install 'quadtrack[cluster]'") from None
        self.distributed = distributed
        self.futures: list = []
        try:
            self.client = distributed.Client(address, timeout=20)
        except (OSError, TimeoutError, ValueError) as exc:
            raise GcsError(f"cannot connect to the Dask scheduler at {address}: {exc}") from None

    def submit(self, scn: Scenario, flights_dir: str):
        # pure=False: two flights of one scenario are still two flights; the key names it
        fut = self.client.submit(fly, scn.fields(), flights_dir, pure=False,
                                 key=f"flight-{scn.flight_id}-{os.urandom(4).hex()}")
        self.futures.append(fut)
        return fut

    def as_completed(self, futures):
        return self.distributed.as_completed(futures)

    def stop(self) -> None:
        """Cancel the flights not started; a running one finishes on its worker (its child
        processes are the worker's), and is flown again on the next run into DIR."""
        with contextlib.suppress(Exception):
            self.client.cancel(self.futures)
        self.close()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.close()


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def run_sweep(scenarios: list[Scenario], out_dir: str, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, settings: dict | None = None, plots: bool = True,
              retry_failed: bool = False) -> dict:
    """Fly what is not done yet, keep results.csv current, then write summary.json and the
    plots. Returns {"counts", "summary", "files", "interrupted"}."""
    os.makedirs(out_dir, exist_ok=True)
    results_path = os.path.join(out_dir, RESULTS)
    flights_dir = os.path.abspath(os.path.join(out_dir, FLIGHTS))
    rows = {r["flight_id"]: r for r in read_results(results_path) if r.get("flight_id")}
    planned_ids = [s.flight_id for s in scenarios]
    if len(set(planned_ids)) != len(planned_ids):
        raise GcsError("the sweep lists the same flight twice (repeated values in a list?)")
    todo = [s for s in scenarios
            if s.flight_id not in rows or (retry_failed and rows[s.flight_id].get("status") != "ok")]
    skipped = len(scenarios) - len(todo)
    order = {fid: i for i, fid in enumerate(planned_ids)}

    def ordered():
        return sorted(rows.values(), key=lambda r: (order.get(r["flight_id"], len(order)), r["flight_id"]))

    counts = {"planned": len(scenarios), "skipped_done": skipped,
              "skipped_failed": sum(1 for s in scenarios if s not in todo
                                    and rows[s.flight_id].get("status") != "ok"),
              "flown": 0, "ok": 0, "failed": 0}
    bar = None
    if progress and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="flight", desc="sweep", mininterval=0.5, file=sys.stderr,
                   bar_format="{l_bar}{bar}| {n}/{total} flights{postfix} [{elapsed}<{remaining}]")
        bar.set_postfix_str(f"failed 0, skipped {skipped}")
    interrupted = False
    executor = None
    in_main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt) if in_main else None
    t0 = time.monotonic()
    try:
        executor = _Dask(scheduler) if scheduler else _Local(workers or os.cpu_count() or 1)
        futures = {executor.submit(s, flights_dir): s for s in todo}
        for fut in executor.as_completed(list(futures)):
            scn = futures[fut]
            try:
                row = fut.result()
            except concurrent.futures.CancelledError:
                continue
            except Exception as exc:  # a worker that died, a task that could not run: still a row
                row = error_row(scn, f"{type(exc).__name__}: {exc}")
            rows[scn.flight_id] = row
            counts["flown"] += 1
            counts["ok" if row.get("status") == "ok" else "failed"] += 1
            write_results(results_path, ordered())
            if bar is not None:
                bar.set_postfix_str(f"failed {counts['failed']}, skipped {skipped}", refresh=False)
                bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
        if executor is not None:
            executor.stop()
    finally:
        if bar is not None:
            bar.close()
        if executor is not None and not interrupted:
            executor.close()
        if in_main and old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    counts["wall_s"] = round(time.monotonic() - t0, 1)
    all_rows = ordered()
    if rows:
        write_results(results_path, all_rows)
    counts["rows"] = len(all_rows)
    counts["rows_ok"] = sum(1 for r in all_rows if r.get("status") == "ok")
    summary = summarize(all_rows, settings or {}, counts)
    summary["finished"] = datetime.datetime.now().isoformat(timespec="seconds")
    summary["interrupted"] = interrupted
    _atomic_write(os.path.join(out_dir, SUMMARY), json.dumps(summary, indent=2, allow_nan=False, default=str) + "\n")
    files = [results_path, os.path.join(out_dir, SUMMARY)]
    if plots and not interrupted and all_rows:
        try:
            from . import sweep_plots
            files += sweep_plots.make_sweep_plots(out_dir, all_rows, summary["groups"])
        except Exception as exc:  # a plot must never hide the results
            summary.setdefault("notes", []).append(f"plots failed: {exc}")
    return {"counts": counts, "summary": summary, "files": files, "interrupted": interrupted}


# --- the command ---------------------------------------------------------------------------------

def _csv_list(text: str, conv, what: str) -> list:
    items = [t.strip() for t in str(text).split(",") if t.strip()]
    if not items:
        raise GcsError(f"{what}: empty list")
    try:
        return [conv(t) for t in items]
    except ValueError as exc:
        raise GcsError(f"{what}: {exc}") from None


def _nonneg_float(t: str) -> float:
    v = float(t)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{t!r} must be a finite number >= 0")
    return v


def _seeds(text: str) -> list[int]:
    text = str(text).strip()
    if "," in text:
        return _csv_list(text, int, "--seeds")
    try:
        n = int(text)
    except ValueError:
        raise GcsError(f"--seeds: expected a count N (seeds 1..N) or a list, got {text!r}") from None
    if n < 1:
        raise GcsError(f"--seeds: must be >= 1, got {n}")
    return list(range(1, n + 1))


def scenarios_from_args(args) -> list[Scenario]:
    trajs = _csv_list(args.trajectories, str, "--trajectories")
    for t in trajs:
        if t not in trajectory.SHAPES:
            raise GcsError(f"--trajectories: unknown shape {t!r} (choose from {', '.join(trajectory.SHAPES)})")
    frenets = _csv_list(args.frenet, str, "--frenet")
    for f in frenets:
        if f not in ("on", "off"):
            raise GcsError(f"--frenet: expected on and/or off, got {f!r}")
    return plan(trajs, _csv_list(args.speeds, _nonneg_float, "--speeds"),
                _csv_list(args.wind, _nonneg_float, "--wind"), frenets, _seeds(args.seeds),
                duration_s=args.duration, wind_dir_deg=args.wind_dir, gust_mps=args.gust,
                altitude_m=args.altitude, size_m=args.size, target_accel_mps2=args.target_accel,
                params=tuple(args.param or ()))


def cmd_sweep(args) -> Result:
    scenarios = scenarios_from_args(args)
    if args.workers is not None and args.workers < 1:
        raise GcsError(f"--workers must be >= 1, got {args.workers}")
    settings = {"argv": sys.argv[1:], "trajectories": args.trajectories, "speeds": args.speeds, "wind": args.wind,
                "wind_dir_deg": args.wind_dir, "frenet": args.frenet, "seeds": args.seeds,
                "duration_s": args.duration, "gust_mps": args.gust, "altitude_m": args.altitude,
                "size_m": args.size, "target_accel_mps2": args.target_accel,
                "params": dict(args.param or ()), "harness_params": dict(HARNESS_PARAMS),
                "workers": args.workers or os.cpu_count(),
                "scheduler": args.scheduler}
    with contextlib.suppress(Exception):
        from .runner import _version
        settings["version"] = _version()
    where = f"Dask scheduler {args.scheduler}" if args.scheduler else f"{args.workers or os.cpu_count()} local workers"
    if not args.json:
        print(f"quad-gcs sweep: {len(scenarios)} flights of {args.duration:g} s on {where}; results in {args.out}",
              file=sys.stderr, flush=True)
    out = run_sweep(scenarios, args.out, workers=args.workers, scheduler=args.scheduler,
                    progress=not args.no_progress and not args.json, settings=settings, plots=not args.no_plots,
                    retry_failed=args.retry_failed)
    c = out["counts"]
    lines = [f"flights planned {c['planned']}: skipped (done before) {c['skipped_done']}"
             + (f" of which failed {c['skipped_failed']} (--retry-failed flies them again)" if c["skipped_failed"] else "")
             + f", flown {c['flown']} (ok {c['ok']}, failed {c['failed']}) in {c['wall_s']:g} s"]
    for t in out["summary"]["targets"]:
        lines.append(f"target {t['target']} ({t['trajectory']}): {'PASS' if t['passed'] else 'FAIL'} "
                     f"worst RMS {t['rms_m_worst']} m, worst in view {t['in_view_pct_worst']} %, "
                     f"loss events {t['loss_events']}, failed {t['failed']}/{t['flights']}")
    lines.append("files:  " + "\n        ".join(out["files"]))
    data = {"counts": c, "files": out["files"], "targets": out["summary"]["targets"]}
    if out["interrupted"]:
        data["exit_code"] = 130
        return Result(False, "interrupted; finished flights are in " + os.path.join(args.out, RESULTS), data)
    failed = [r for r in read_results(os.path.join(args.out, RESULTS))
              if r.get("status") != "ok" and r["flight_id"] in {s.flight_id for s in scenarios}]
    if failed:
        return Result(False, f"{len(failed)} of {len(scenarios)} flights failed (rows with their error in "
                             f"results.csv)\n" + "\n".join(lines), data)
    return Result(True, "\n".join(lines), data)
