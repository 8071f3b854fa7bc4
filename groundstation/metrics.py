"""Figures of a tracking flight, computed from the two tlogs alone.

:func:`extract` turns the parsed messages of ``autopilot.tlog`` and ``sim.tlog`` (iterables
of ``(t_unix, message)``, as :func:`mavio.tlog.read_tlog` yields them) into time series on
the simulated clock (:class:`RunData`); the other functions are pure computations over those
series, testable with synthetic data. Definitions (also in docs/groundstation.md):

* TRACK phase: from the autopilot's mode timeline (HEARTBEAT custom_mode, refined by the
  accepted COMMAND_ACK of our mode commands, each mapped onto the simulated clock by the
  latest ``time_boot_ms`` the autopilot sent before it).
* tracking error: horizontal distance between vehicle truth (LOCAL_POSITION_NED of 200) and
  target truth (LOCAL_POSITION_NED of 201, linearly interpolated) at the vehicle's sample times.
* in view: a CAMERA_IMAGE_CAPTURED frame counts as detected when a LANDING_TARGET copy of the
  same capture time (within 5 ms) arrived; in_view_pct = 100 * detected / frames in TRACK.
* loss event: a run of undetected frames such that the time from the last detected frame
  before it (or the TRACK start) to the next detected frame (or the TRACK end) exceeds 0.5 s.
* altitude error: vehicle truth height (-down) minus the commanded altitude.
* estimation: attitude = rotation angle between the autopilot's ATTITUDE (Z-Y-X Euler) and
  the truth quaternion (HIL_STATE_QUATERNION, nearest sample); rel_pos = 3-D norm of the
  autopilot's LANDING_TARGET (target minus vehicle, LOCAL_OFFSET_NED) minus the truth
  difference; height = the autopilot's -z minus the truth -z. All as RMS over TRACK samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["RunData", "extract", "mode_timeline", "phase_intervals", "in_phase", "tracking_error",
           "in_view", "loss_events", "attitude_errors_deg", "rel_pos_errors", "height_errors",
           "rms", "compute_report", "euler_to_quat", "quat_angle", "params_from_messages"]

AUTOPILOT, SIM, TARGET, GCS = 1, 200, 201, 255
LOSS_THRESHOLD_S = 0.5
FRAME_MATCH_TOL_S = 0.005

_AUTO_SUB = {1: "STANDBY", 2: "TAKEOFF", 3: "HOLD", 6: "LAND", 8: "TRACK"}
# MAV_CMD values of the mode-changing commands
_CMD_TAKEOFF, _CMD_LAND, _CMD_LOITER, _CMD_FOLLOW, _CMD_SET_MODE = 22, 21, 17, 32, 176


def _mode(custom_mode: int) -> str:
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main == 4 and custom_mode & 0xFFFF == 0 and sub in _AUTO_SUB:
        return _AUTO_SUB[sub]
    return f"UNKNOWN({custom_mode})"


@dataclass
class RunData:
    """Time series on the simulated clock [s]; positions NED [m]. Arrays have one row per sample."""
    truth_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))     # t, n, e, d (200)
    truth_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))    # t, w, x, y, z (200)
    target_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))    # t, n, e, d (201)
    target_yaw: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))    # t, yaw (201)
    frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))        # t, image_index
    detections: np.ndarray = field(default_factory=lambda: np.zeros((0,)))      # t of LANDING_TARGET copies
    est_att: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))       # t, roll, pitch, yaw (1)
    est_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))       # t, n, e, d (1)
    est_target: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))    # t, x, y, z rel (1)
    modes: list = field(default_factory=list)                                    # (t, mode, armed)
    wall_sim: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))      # t_unix, t_sim of truth
    params: dict = field(default_factory=dict)                                   # {system: {name: value}}
    counts: dict = field(default_factory=dict)                                   # message counts per (sys, type)


def _arr(rows, width):
    return np.asarray(rows, dtype=float).reshape(-1, width) if rows else np.zeros((0, width))


def params_from_messages(messages) -> dict:
    """The last PARAM_VALUE of each name per system."""
    out: dict = {}
    for _, m in messages:
        if m.get_type() == "PARAM_VALUE":
            pid = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else m.param_id
            out.setdefault(m.get_srcSystem(), {})[pid.rstrip("\x00")] = float(m.param_value)
    return out


def extract(autopilot_messages, sim_messages) -> RunData:
    """Series from the parsed tlogs (frames we sent, from system 255, are used only to name
    the mode our accepted commands asked for)."""
    d = RunData()
    counts: dict = {}
    params: dict = {}
    truth_pos, truth_quat, target_pos, target_yaw, frames, dets, wall_sim = [], [], [], [], [], [], []
    for t_unix, m in sim_messages:
        mtype = m.get_type()
        sysid = m.get_srcSystem()
        counts[f"{sysid}:{mtype}"] = counts.get(f"{sysid}:{mtype}", 0) + 1
        if sysid == SIM:
            if mtype == "LOCAL_POSITION_NED":
                t = m.time_boot_ms / 1000.0
                truth_pos.append((t, m.x, m.y, m.z))
                wall_sim.append((t_unix, t))
            elif mtype == "HIL_STATE_QUATERNION":
                q = m.attitude_quaternion
                truth_quat.append((m.time_usec / 1e6, q[0], q[1], q[2], q[3]))
            elif mtype == "CAMERA_IMAGE_CAPTURED":
                frames.append((m.time_boot_ms / 1000.0, m.image_index))
            elif mtype == "LANDING_TARGET":
                dets.append(m.time_usec / 1e6)
        elif sysid == TARGET:
            if mtype == "LOCAL_POSITION_NED":
                target_pos.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z))
            elif mtype == "ATTITUDE":
                target_yaw.append((m.time_boot_ms / 1000.0, m.yaw))
        if mtype == "PARAM_VALUE" and sysid in (SIM, TARGET):
            pid = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else m.param_id
            params.setdefault(sysid, {})[pid.rstrip("\x00")] = float(m.param_value)
    est_att, est_pos, est_tgt, modes = [], [], [], []
    latest_t = None
    pending: dict = {}  # command -> the mode our last COMMAND_LONG of it asks for
    for _, m in autopilot_messages:
        mtype = m.get_type()
        sysid = m.get_srcSystem()
        counts[f"{sysid}:{mtype}"] = counts.get(f"{sysid}:{mtype}", 0) + 1
        if sysid == GCS and mtype == "COMMAND_LONG":
            pending[m.command] = _commanded_mode(m)
            continue
        if sysid != AUTOPILOT:
            continue
        if hasattr(m, "time_boot_ms") and mtype != "HEARTBEAT":
            latest_t = m.time_boot_ms / 1000.0
        if mtype == "ATTITUDE":
            est_att.append((latest_t, m.roll, m.pitch, m.yaw))
        elif mtype == "LOCAL_POSITION_NED":
            est_pos.append((latest_t, m.x, m.y, m.z))
        elif mtype == "LANDING_TARGET":
            est_tgt.append((m.time_usec / 1e6, m.x, m.y, m.z))
        elif mtype == "HEARTBEAT" and latest_t is not None:
            modes.append((latest_t, _mode(m.custom_mode), bool(m.base_mode & 128)))
        elif mtype == "COMMAND_ACK" and m.result == 0 and latest_t is not None:
            want = pending.get(m.command)
            if want:
                armed = modes[-1][2] if modes else False
                modes.append((latest_t, want, armed))
        elif mtype == "PARAM_VALUE":
            pid = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else m.param_id
            params.setdefault(AUTOPILOT, {})[pid.rstrip("\x00")] = float(m.param_value)
    d.truth_pos, d.truth_quat = _arr(truth_pos, 4), _arr(truth_quat, 5)
    d.target_pos, d.target_yaw = _arr(target_pos, 4), _arr(target_yaw, 2)
    d.frames, d.detections = _arr(frames, 2), np.asarray(dets, dtype=float)
    d.est_att, d.est_pos, d.est_target = _arr(est_att, 4), _arr(est_pos, 4), _arr(est_tgt, 4)
    d.modes, d.wall_sim, d.params, d.counts = modes, _arr(wall_sim, 2), params, counts
    return d


def _commanded_mode(m) -> str | None:
    if m.command == _CMD_TAKEOFF:
        return "TAKEOFF"
    if m.command == _CMD_LAND:
        return "LAND"
    if m.command == _CMD_LOITER:
        return "HOLD"
    if m.command == _CMD_FOLLOW:
        return "HOLD" if m.param1 == 0 else "TRACK"
    if m.command == _CMD_SET_MODE and m.param2 == 4:
        return _AUTO_SUB.get(int(m.param3))
    return None


def mode_timeline(modes) -> list[tuple[float, str]]:
    """Collapse (t, mode, armed) samples into (t_start, mode) changes, in time order."""
    out: list[tuple[float, str]] = []
    for t, mode, _armed in sorted(modes, key=lambda r: r[0]):
        if not out or out[-1][1] != mode:
            out.append((t, mode))
    return out


def phase_intervals(modes, name: str = "TRACK", t_end: float | None = None) -> list[tuple[float, float]]:
    """[t0, t1) intervals in which the mode was ``name``; an open one ends at ``t_end``."""
    timeline = mode_timeline(modes)
    out = []
    for i, (t, mode) in enumerate(timeline):
        if mode != name:
            continue
        t1 = timeline[i + 1][0] if i + 1 < len(timeline) else (t_end if t_end is not None else t)
        if t1 > t:
            out.append((t, t1))
    return out


def in_phase(t, intervals) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    mask = np.zeros(t.shape, dtype=bool)
    for t0, t1 in intervals:
        mask |= (t >= t0) & (t < t1)
    return mask


def rms(values) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(math.sqrt(np.mean(v * v))) if v.size else None


def _interp(series: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of every column of ``series`` (col 0 = time) at times ``t``; NaN
    outside the series' span."""
    out = np.full((t.size, series.shape[1] - 1), np.nan)
    if series.shape[0] == 0:
        return out
    order = np.argsort(series[:, 0], kind="stable")
    s = series[order]
    inside = (t >= s[0, 0]) & (t <= s[-1, 0])
    for c in range(1, s.shape[1]):
        out[inside, c - 1] = np.interp(t[inside], s[:, 0], s[:, c])
    return out


def tracking_error(truth_pos: np.ndarray, target_pos: np.ndarray, intervals) -> tuple[np.ndarray, np.ndarray]:
    """(times, horizontal distance vehicle - target) at the vehicle samples inside ``intervals``."""
    sel = truth_pos[in_phase(truth_pos[:, 0], intervals)] if truth_pos.size else truth_pos
    if sel.shape[0] == 0:
        return np.zeros(0), np.zeros(0)
    tgt = _interp(target_pos, sel[:, 0])
    err = np.hypot(sel[:, 1] - tgt[:, 0], sel[:, 2] - tgt[:, 1])
    ok = np.isfinite(err)
    return sel[ok, 0], err[ok]


def in_view(frames: np.ndarray, detections: np.ndarray, intervals, tol: float = FRAME_MATCH_TOL_S):
    """(frame times in the phase, detected flags): a frame is detected when a LANDING_TARGET copy
    has the same capture time within ``tol``."""
    if frames.shape[0] == 0:
        return np.zeros(0), np.zeros(0, dtype=bool)
    ft = frames[in_phase(frames[:, 0], intervals), 0]
    ft = np.sort(ft)
    if detections.size == 0 or ft.size == 0:
        return ft, np.zeros(ft.size, dtype=bool)
    det = np.sort(detections)
    idx = np.clip(np.searchsorted(det, ft), 1, det.size - 1) if det.size > 1 else np.zeros(ft.size, dtype=int)
    nearest = np.minimum(np.abs(det[idx] - ft), np.abs(det[np.maximum(idx - 1, 0)] - ft))
    return ft, nearest <= tol


def loss_events(frame_t: np.ndarray, detected: np.ndarray, intervals, threshold: float = LOSS_THRESHOLD_S) -> int:
    """Number of gaps without detection longer than ``threshold`` (see module doc)."""
    count = 0
    for t0, t1 in intervals:
        sel = (frame_t >= t0) & (frame_t < t1)
        ts, ds = frame_t[sel], detected[sel]
        if ts.size == 0:
            continue
        last_seen = t0
        in_gap = False
        for t, seen in zip(ts, ds):
            if seen:
                if in_gap and t - last_seen > threshold:
                    count += 1
                in_gap = False
                last_seen = t
            else:
                in_gap = True
        if in_gap and t1 - last_seen > threshold:
            count += 1
    return count


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Z-Y-X Euler angles (eq. 1) to a body->NED quaternion (w, x, y, z)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_angle(q1, q2) -> float:
    """Angle [rad] of the rotation taking q1 to q2 (sign of the quaternions does not matter)."""
    dot = abs(sum(a * b for a, b in zip(q1, q2)))
    n = math.sqrt(sum(a * a for a in q1) * sum(b * b for b in q2))
    return 2.0 * math.acos(min(1.0, dot / n)) if n > 0 else math.nan


def _nearest(series: np.ndarray, t: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest sample of ``series`` to each t and whether it is within tol."""
    if series.shape[0] == 0:
        return np.zeros(t.size, dtype=int), np.zeros(t.size, dtype=bool)
    order = np.argsort(series[:, 0], kind="stable")
    st = series[order, 0]
    idx = np.clip(np.searchsorted(st, t), 0, st.size - 1)
    prev = np.maximum(idx - 1, 0)
    better = np.abs(st[prev] - t) < np.abs(st[idx] - t)
    idx = np.where(better, prev, idx)
    return order[idx], np.abs(st[idx] - t) <= tol


def attitude_errors_deg(est_att: np.ndarray, truth_quat: np.ndarray, intervals, tol: float = 0.011) -> np.ndarray:
    sel = est_att[in_phase(est_att[:, 0], intervals)] if est_att.size else est_att
    if sel.shape[0] == 0:
        return np.zeros(0)
    idx, ok = _nearest(truth_quat, sel[:, 0], tol)
    out = []
    for row, i, good in zip(sel, idx, ok):
        if good:
            out.append(math.degrees(quat_angle(euler_to_quat(row[1], row[2], row[3]), truth_quat[i, 1:5])))
    return np.asarray(out)


def rel_pos_errors(est_target: np.ndarray, truth_pos: np.ndarray, target_pos: np.ndarray, intervals) -> np.ndarray:
    sel = est_target[in_phase(est_target[:, 0], intervals)] if est_target.size else est_target
    if sel.shape[0] == 0:
        return np.zeros(0)
    veh = _interp(truth_pos, sel[:, 0])
    tgt = _interp(target_pos, sel[:, 0])
    err = np.linalg.norm(sel[:, 1:4] - (tgt - veh), axis=1)
    return err[np.isfinite(err)]


def height_errors(est_pos: np.ndarray, truth_pos: np.ndarray, intervals) -> np.ndarray:
    sel = est_pos[in_phase(est_pos[:, 0], intervals)] if est_pos.size else est_pos
    if sel.shape[0] == 0:
        return np.zeros(0)
    truth = _interp(truth_pos, sel[:, 0])
    err = (-sel[:, 3]) - (-truth[:, 2])
    return err[np.isfinite(err)]


def track_rtf(wall_sim: np.ndarray, intervals) -> float | None:
    """The real-time factor over the ``intervals`` of simulated time (TRACK's): their simulated
    seconds over the wall seconds they took, the wall time of an instant interpolated between
    the truth samples' arrival times (``wall_sim``: rows of (t_unix, t_sim)). The whole run's
    factor also counts the set-up (parameters, the mission upload, the pre-arm wait), whose
    simulated length depends on how fast the ground station's round trips are; this one is
    the tracking flight's alone. None without two samples in them."""
    if wall_sim.shape[0] < 2 or not intervals:
        return None
    t_sim, t_wall = wall_sim[:, 1], wall_sim[:, 0]
    if np.any(np.diff(t_sim) <= 0.0):    # a simulator restarted in the run: keep the last clock
        start = int(np.flatnonzero(np.diff(t_sim) <= 0.0)[-1]) + 1
        t_sim, t_wall = t_sim[start:], t_wall[start:]
    sim_s = wall_s = 0.0
    for t0, t1 in intervals:
        a, b = max(t0, float(t_sim[0])), min(t1, float(t_sim[-1]))
        if b > a:
            sim_s += b - a
            wall_s += float(np.interp(b, t_sim, t_wall) - np.interp(a, t_sim, t_wall))
    return sim_s / wall_s if wall_s > 0.0 else None


def _round(x, nd=4):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else round(float(x), nd)


def compute_report(d: RunData, altitude_sp: float) -> dict:
    """The figures of report.json (``tracking``, ``altitude``, ``estimation``, ``timing``,
    ``phases``) from a RunData."""
    t_end = float(d.truth_pos[-1, 0]) if d.truth_pos.shape[0] else None
    track = phase_intervals(d.modes, "TRACK", t_end)
    t_err_t, err = tracking_error(d.truth_pos, d.target_pos, track)
    ft, detected = in_view(d.frames, d.detections, track)
    heights = d.truth_pos[in_phase(d.truth_pos[:, 0], track)] if d.truth_pos.size else d.truth_pos
    alt_err = (-heights[:, 3] - altitude_sp) if heights.size else np.zeros(0)
    att = attitude_errors_deg(d.est_att, d.truth_quat, track)
    rel = rel_pos_errors(d.est_target, d.truth_pos, d.target_pos, track)
    hgt = height_errors(d.est_pos, d.truth_pos, track)
    if d.wall_sim.shape[0] >= 2:
        wall_s = float(d.wall_sim[-1, 0] - d.wall_sim[0, 0])
        sim_s = float(d.wall_sim[-1, 1] - d.wall_sim[0, 1])
    else:
        wall_s = sim_s = 0.0
    track_s = sum(t1 - t0 for t0, t1 in track)
    return {
        "tracking": {
            "rms_m": _round(rms(err)),
            "max_m": _round(float(err.max()) if err.size else None),
            "in_view_pct": _round(100.0 * detected.sum() / detected.size if detected.size else None, 2),
            "loss_events": int(loss_events(ft, detected, track)),
            "frames": int(ft.size),
            "frames_detected": int(detected.sum()),
            "samples": int(err.size),
        },
        "altitude": {"rms_err_m": _round(rms(alt_err)), "setpoint_m": altitude_sp},
        "estimation": {
            "attitude_rms_deg": _round(rms(att), 3),
            "rel_pos_rms_m": _round(rms(rel)),
            "height_rms_m": _round(rms(hgt)),
            "target_estimate_samples": int(rel.size),
        },
        "timing": {"sim_s": _round(sim_s, 3), "wall_s": _round(wall_s, 3),
                   "rtf": _round(sim_s / wall_s if wall_s > 0 else None, 2),
                   "track_s": _round(track_s, 3), "track_rtf": _round(track_rtf(d.wall_sim, track), 2)},
        "phases": [{"mode": mode, "t_s": round(t, 3)} for t, mode in mode_timeline(d.modes)],
    }
