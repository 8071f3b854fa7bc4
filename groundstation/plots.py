"""Plots of a run, from :class:`groundstation.metrics.RunData` (the tlogs) alone.

* ``top_view.png``: the paper's Fig. 9: target path (black), vehicle path (blue), camera
  footprints (yellow quadrilaterals: the image corners projected onto the ground through the
  pinhole model with the vehicle's true attitude and position) and the target arrow (green)
  every ``footprint_every_s`` seconds of TRACK.
* ``wind_response.png``: the paper's Fig. 10: position error per axis over time (vehicle
  minus target, north and east; height minus the commanded altitude, up), TRACK shaded.
* ``tracking_error.png``: horizontal tracking error over time with the frames where the
  target was not detected marked.
* ``video.mp4`` (``--video``): the SITL's saved camera frames beside a live top view.
"""

from __future__ import annotations

import math
import os

import numpy as np

from . import metrics

__all__ = ["make_plots", "make_video", "camera_footprint", "CameraModel"]


class CameraModel:
    """Pinhole camera looking down body z, image top toward the nose (BRIEF): image x (right)
    = body +y, image y (down) = body -x; f = (W/2)/tan(HFOV/2). Values from the autopilot's
    CAM_* parameters when the tlog has them, else the BRIEF's defaults."""

    def __init__(self, width: float = 320.0, height: float = 240.0, hfov: float = math.radians(90.0)):
        self.width, self.height, self.hfov = float(width), float(height), float(hfov)
        self.f = (self.width / 2.0) / math.tan(self.hfov / 2.0)

    @classmethod
    def from_params(cls, params: dict) -> "CameraModel":
        ap = params.get(metrics.AUTOPILOT, {})
        return cls(ap.get("CAM_WIDTH", 320.0), ap.get("CAM_HEIGHT", 240.0), ap.get("CAM_HFOV", math.radians(90.0)))

    def corner_rays(self):
        cx, cy = self.width / 2.0, self.height / 2.0
        rays = []
        for u, v in ((0.0, 0.0), (self.width, 0.0), (self.width, self.height), (0.0, self.height)):
            rays.append((-(v - cy) / self.f, (u - cx) / self.f, 1.0))  # body FRD
        return rays


def _rotate(q, v):
    """v_ned = R(q) v_body for q = (w, x, y, z) body -> NED."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


def camera_footprint(camera: CameraModel, pos_ned, q) -> list[tuple[float, float]] | None:
    """Ground (north, east) of the four image corners, or None if a corner ray misses the ground
    (above the horizon) or the vehicle is on / below the ground."""
    n, e, d = pos_ned
    if d >= 0.0:
        return None
    out = []
    for ray in camera.corner_rays():
        rn, re, rd = _rotate(q, ray)
        if rd <= 1e-6:
            return None
        s = -d / rd
        out.append((n + s * rn, e + s * re))
    return out


def _setup():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax, intervals, label="TRACK"):
    for i, (t0, t1) in enumerate(intervals):
        ax.axvspan(t0, t1, color="0.92", zorder=0, label=label if i == 0 else None)


def _track_intervals(data: metrics.RunData):
    t_end = float(data.truth_pos[-1, 0]) if data.truth_pos.shape[0] else None
    return metrics.phase_intervals(data.modes, "TRACK", t_end)


def make_plots(run_dir: str, data: metrics.RunData, scenario: dict, footprint_every_s: float = 2.0) -> list[str]:
    plt = _setup()
    files = []
    track = _track_intervals(data)
    altitude = float(scenario.get("altitude_m", 1.0))
    camera = CameraModel.from_params(data.params)

    # --- Fig. 9: top view ----------------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(7, 7))
    if data.target_pos.shape[0]:
        ax.plot(data.target_pos[:, 2], data.target_pos[:, 1], "k-", lw=1.5, label="target (truth)")
    if data.truth_pos.shape[0]:
        ax.plot(data.truth_pos[:, 2], data.truth_pos[:, 1], "b-", lw=0.8, alpha=0.8, label="vehicle (truth)")
        sel = data.truth_pos[metrics.in_phase(data.truth_pos[:, 0], track)]
        next_t = -math.inf
        first = True
        for row in sel:
            if row[0] < next_t:
                continue
            next_t = row[0] + footprint_every_s
            idx, ok = metrics._nearest(data.truth_quat, np.array([row[0]]), 0.05)
            if not ok[0]:
                continue
            fp = camera_footprint(camera, (row[1], row[2], row[3]), tuple(data.truth_quat[idx[0], 1:5]))
            if fp:
                xs = [p[1] for p in fp] + [fp[0][1]]
                ys = [p[0] for p in fp] + [fp[0][0]]
                ax.plot(xs, ys, "-", color="gold", lw=1.0, label="camera footprint" if first else None)
                first = False
            _arrow(ax, data, row[0])
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"Top view ({scenario.get('trajectory', '?')}, {scenario.get('speed_mps', '?')} m/s)")
    files.append(_save(fig, run_dir, "top_view.png"))
    plt.close(fig)

    # --- Fig. 10: response per axis ---------------------------------------------------------------
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    if data.truth_pos.shape[0]:
        t = data.truth_pos[:, 0]
        tgt = metrics._interp(data.target_pos, t)
        errs = (data.truth_pos[:, 1] - tgt[:, 0], data.truth_pos[:, 2] - tgt[:, 1], -data.truth_pos[:, 3] - altitude)
        labels = ("north error [m]", "east error [m]", "height error [m]")
        for ax, err, label in zip(axes, errs, labels):
            _shade(ax, track)
            ax.plot(t, err, lw=0.9)
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
        if track:
            axes[0].legend(loc="upper right", fontsize=8)
    wind = scenario.get("wind_ne_mps", [0, 0])
    axes[0].set_title(f"Response with wind {wind[0]} m/s north, {wind[1]} m/s east "
                      f"(gust {scenario.get('gust_mps', 0)} m/s RMS)")
    axes[-1].set_xlabel("simulated time [s]")
    files.append(_save(fig, run_dir, "wind_response.png"))
    plt.close(fig)

    # --- tracking error over time -------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(9, 4))
    whole = [(-math.inf, math.inf)]
    t_err, err = metrics.tracking_error(data.truth_pos, data.target_pos, whole)
    _shade(ax, track)
    if t_err.size:
        ax.plot(t_err, err, lw=0.9, label="horizontal error")
    ft, det = metrics.in_view(data.frames, data.detections, track)
    if ft.size and (~det).any():
        ymax = float(err.max()) if err.size else 1.0
        ax.plot(ft[~det], np.full((~det).sum(), ymax * 1.05), "r|", ms=6, label="frame without detection")
    ax.set_xlabel("simulated time [s]")
    ax.set_ylabel("vehicle - target [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("Tracking error (truth)")
    files.append(_save(fig, run_dir, "tracking_error.png"))
    plt.close(fig)
    return files


def _arrow(ax, data, t):
    if data.target_pos.shape[0] == 0:
        return
    p = metrics._interp(data.target_pos, np.array([t]))[0]
    if not np.isfinite(p).all():
        return
    yaw = 0.0
    if data.target_yaw.shape[0]:
        idx, ok = metrics._nearest(data.target_yaw, np.array([t]), 0.1)
        yaw = float(data.target_yaw[idx[0], 1]) if ok[0] else 0.0
    length = 0.2
    dn, de = math.cos(yaw) * length, math.sin(yaw) * length
    ax.arrow(p[1] - de / 2, p[0] - dn / 2, de, dn, width=0.02, color="green", length_includes_head=True, zorder=3)


def _save(fig, run_dir, name) -> str:
    path = os.path.join(run_dir, name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def make_video(run_dir: str, data: metrics.RunData, scenario: dict, fps: float = 30.0) -> str | None:
    """video.mp4: each saved camera frame (RUN_DIR/frames/frame_NNNNNN.png, its time from the
    CAMERA_IMAGE_CAPTURED of the same index in sim.tlog) beside a top view at that time."""
    import cv2

    frames_dir = os.path.join(run_dir, "frames")
    if not os.path.isdir(frames_dir) or data.frames.shape[0] == 0:
        return None
    camera = CameraModel.from_params(data.params)
    size = 360
    pts = [a[:, 1:3] for a in (data.target_pos, data.truth_pos) if a.shape[0]]
    if not pts:
        return None
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0) - 0.8, allp.max(axis=0) + 0.8
    span = float(max(hi - lo))
    mid = (lo + hi) / 2.0

    def px(n, e):  # north up, east right
        x = (e - mid[1]) / span * (size - 20) + size / 2
        y = size / 2 - (n - mid[0]) / span * (size - 20)
        return int(round(x)), int(round(y))

    background = np.full((size, size, 3), 255, np.uint8)
    if data.target_pos.shape[0]:
        poly = np.array([px(n, e) for n, e in data.target_pos[::5, 1:3]], np.int32)
        cv2.polylines(background, [poly], False, (0, 0, 0), 1, cv2.LINE_AA)
    path = os.path.join(run_dir, "video.mp4")
    writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * size, size))
    if not writer.isOpened():
        return None
    trail = []
    written = 0
    try:
        for t, index in data.frames:
            img = cv2.imread(os.path.join(frames_dir, f"frame_{int(index):06d}.png"))
            if img is None:
                continue
            cam = cv2.resize(img, (size, int(size * img.shape[0] / img.shape[1])), interpolation=cv2.INTER_NEAREST)
            left = np.zeros((size, size, 3), np.uint8)
            y0 = (size - cam.shape[0]) // 2
            left[y0:y0 + cam.shape[0]] = cam[:size]
            right = background.copy()
            veh = metrics._interp(data.truth_pos, np.array([t]))[0]
            tgt = metrics._interp(data.target_pos, np.array([t]))[0]
            if np.isfinite(veh).all():
                trail.append(px(veh[0], veh[1]))
                idx, ok = metrics._nearest(data.truth_quat, np.array([t]), 0.05)
                if ok[0]:
                    fp = camera_footprint(camera, tuple(veh), tuple(data.truth_quat[idx[0], 1:5]))
                    if fp:
                        cv2.polylines(right, [np.array([px(n, e) for n, e in fp], np.int32)], True, (0, 200, 255), 1)
            if len(trail) > 1:
                cv2.polylines(right, [np.array(trail[-600:], np.int32)], False, (200, 80, 0), 1)
            if np.isfinite(tgt).all():
                cv2.circle(right, px(tgt[0], tgt[1]), 4, (0, 160, 0), -1)
            if trail:
                cv2.circle(right, trail[-1], 3, (200, 0, 0), -1)
            cv2.putText(right, f"t = {t:6.2f} s", (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
            writer.write(np.hstack([left, right]))
            written += 1
    finally:
        writer.release()
    return path if written else None
