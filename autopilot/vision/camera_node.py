"""quad-camera: the camera node of a companion computer.

    quad-camera --source DEVICE|VIDEO|FRAMES_DIR --out URL [--hfov DEG] [--target-length M]
                [--speed N] [--frames-csv FILE] [--csv FILE] [--system N]

It runs the onboard extractor of ``autopilot.vision`` (the one the SITL runs on its rendered
frames) on real frames and sends, per frame with a detection, the LANDING_TARGET the BRIEF
defines (angles and sizes from the pinhole model, the body-frame position from the known
target length, the arrow's heading as ``q``; MAV_FRAME_BODY_FRD) from system 1, component 100
(MAV_COMP_ID_CAMERA), with a HEARTBEAT (MAV_TYPE_CAMERA) at 1 Hz.  ``quad-autopilot --profile
hardware`` takes it on any ground-station link (by default it serves ``udpin:127.0.0.1:14580``,
so ``--out udpout:127.0.0.1:14580``).

Sources:
* DEVICE: an OpenCV capture device (``0``, ``/dev/video0``): frames as they come, stamped
  with the node's monotonic clock; runs until SIGINT / SIGTERM.
* VIDEO: a video file (lossless codecs such as FFV1 keep the pixels, so the features; a lossy
  one moves them by a fraction of a pixel): frame k at k / fps, unless ``--frames-csv``.
* FRAMES_DIR: a folder ``quad-sitl --save-frames`` wrote (``frame_000123.png`` and
  ``frames.csv``): each frame at its recorded time and with its recorded attitude.

The floor normal (for the extractor's moments on the floor plane, as the onboard one takes
them) comes from the recorded attitude (``frames.csv`` columns ``qw..qz``) or, live, from the
ATTITUDE the autopilot streams back on ``--out`` (it serves every client that sends); without
either, the camera is taken as level (exact when level; up to about 1.5 px at 20 degrees of
tilt).  Files are replayed at ``--speed`` x their recorded rate (0: as fast as possible) and
the program exits 0 at their end.

Exit codes: 0 done or stopped by a signal, 2 a bad argument, source or link.
"""
from __future__ import annotations

import argparse
import csv
import math
import re
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from autopilot.geometry import quat_from_euler
from autopilot.vision.extractor import extract_target
from autopilot.vision.landing_target import landing_target_fields
from autopilot.vision.pinhole import CameraIntrinsics, down_in_body
from mavio.link import LinkError, mavlink, open_link

__all__ = ["main", "build_parser", "Frame", "open_source", "CameraNode", "MAV_COMP_ID_CAMERA"]

MAV_COMP_ID_CAMERA = 100
_FRAME_RE = re.compile(r"frame_(\d+)\.png$")


def _log(text: str) -> None:
    print(f"quad-camera: {text}", file=sys.stderr, flush=True)


class SourceError(ValueError):
    """A source that cannot be read (named in the message)."""


@dataclass(frozen=True, slots=True)
class Frame:
    index: int
    time_usec: int                     # capture time on the source's clock
    image: object                      # (H, W, 3) uint8 BGR
    quaternion: tuple | None = None    # recorded attitude (body -> NED), if known


def _read_frames_csv(path: Path) -> dict[int, tuple[int, tuple | None]]:
    """index -> (time_usec, quaternion or None) from a --save-frames frames.csv."""
    out = {}
    try:
        with open(path, newline="") as f:
            rows = csv.DictReader(f)
            if rows.fieldnames is None or "index" not in rows.fieldnames or "time_s" not in rows.fieldnames:
                raise SourceError(f"{path}: not a frames.csv (needs columns index,time_s)")
            for n, row in enumerate(rows, start=2):
                try:
                    idx = int(row["index"])
                    t_us = int(round(float(row["time_s"]) * 1e6))
                    q = None
                    if row.get("qw"):
                        q = tuple(float(row[k]) for k in ("qw", "qx", "qy", "qz"))
                        if not all(math.isfinite(c) for c in q):
                            q = None
                except (TypeError, ValueError):
                    raise SourceError(f"{path} line {n}: bad index, time_s or qw..qz") from None
                out[idx] = (t_us, q)
    except OSError as exc:
        raise SourceError(f"{path}: {exc.strerror}") from None
    return out


def _frames_dir(path: Path):
    files = sorted((int(m.group(1)), p) for p in path.iterdir() if (m := _FRAME_RE.search(p.name)))
    if not files:
        raise SourceError(f"{path}: no frame_NNNNNN.png in the folder")
    meta = _read_frames_csv(path / "frames.csv") if (path / "frames.csv").exists() else {}
    import cv2

    def gen():
        for k, (idx, p) in enumerate(files):
            image = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if image is None:
                _log(f"{p.name}: not an image, skipped")
                continue
            t_us, q = meta.get(idx, (int(round(k / 30.0 * 1e6)), None))
            yield Frame(idx, t_us, image, q)
    return gen(), len(files)


def _capture(cap, name: str, *, live: bool, meta: dict | None):
    import cv2

    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    if not (math.isfinite(fps) and fps > 0):
        fps = 30.0
    t0 = time.monotonic()

    def gen():
        k = 0
        try:
            while True:
                ok, image = cap.read()
                if not ok or image is None:
                    if live:
                        _log(f"{name}: no frame from the device; stopping")
                    return
                if image.ndim == 2:
                    image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
                if meta and k in meta:
                    t_us, q = meta[k]
                elif live:
                    t_us, q = int((time.monotonic() - t0) * 1e6), None
                else:
                    t_us, q = int(round(k / fps * 1e6)), None
                yield Frame(k, t_us, image, q)
                k += 1
        finally:
            cap.release()
    count = None if live else int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0) or None
    return gen(), count


def open_source(source: str, frames_csv: str | None = None):
    """(frame iterator, frame count or None, live?) for DEVICE | VIDEO | FRAMES_DIR."""
    path = Path(source)
    meta = _read_frames_csv(Path(frames_csv)) if frames_csv else None
    if path.is_dir():
        frames, count = _frames_dir(path)
        return frames, count, False
    import cv2

    device = None
    if source.isdigit():
        device = int(source)
    elif source.startswith("/dev/video"):
        device = source
    if device is not None:
        cap = cv2.VideoCapture(device)
        if not cap.isOpened():
            raise SourceError(f"capture device {source}: cannot be opened")
        frames, count = _capture(cap, source, live=True, meta=None)
        return frames, count, True
    if not path.exists():
        raise SourceError(f"{source}: no such file, folder or device")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise SourceError(f"{source}: not a video OpenCV can read")
    if meta is not None:
        # a video made from a frames folder: frame k is the k-th recorded frame
        meta = {k: meta[idx] for k, idx in enumerate(sorted(meta))}
    frames, count = _capture(cap, source, live=False, meta=meta)
    return frames, count, False


class CameraNode:
    """Extractor + LANDING_TARGET on one link; the attitude the autopilot streams back is used
    for the floor normal of frames that carry none."""

    def __init__(self, link, *, hfov: float, target_length: float, csv_path: str | None = None):
        self.link = link
        self.hfov = hfov
        self.target_length = target_length
        self.intr: CameraIntrinsics | None = None
        self.attitude: tuple[float, float] | None = None     # roll, pitch from the autopilot's ATTITUDE
        self.frames = 0
        self.detections = 0
        self._next_hb = 0.0
        self._csv_file = None
        self._csv = None
        if csv_path:
            self._csv_file = open(csv_path, "w", newline="")
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(("index", "time_s", "detected", "u_px", "v_px", "length_px", "heading_rad",
                                "bbox_w_px", "bbox_h_px", "area_px"))

    def service(self) -> None:
        """HEARTBEAT at 1 Hz and whatever came back (the autopilot's ATTITUDE)."""
        now = time.monotonic()
        mav = self.link.mav
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            mav.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        for m in self.link.recv():
            if m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1:
                if math.isfinite(m.roll) and math.isfinite(m.pitch):
                    self.attitude = (m.roll, m.pitch)

    def process(self, frame: Frame) -> dict | None:
        image = frame.image
        h, w = image.shape[:2]
        if self.intr is None or (self.intr.width, self.intr.height) != (w, h):
            self.intr = CameraIntrinsics(w, h, self.hfov)
        if frame.quaternion is not None:
            down = down_in_body(frame.quaternion)
        elif self.attitude is not None:
            down = down_in_body(quat_from_euler(self.attitude[0], self.attitude[1], 0.0))
        else:
            down = None
        features = extract_target(image, intr=self.intr, down_body=down)
        self.frames += 1
        fields = None
        if features is not None:
            self.detections += 1
            fields = landing_target_fields(features, self.intr, self.target_length)
            self.link.mav.landing_target_send(frame.time_usec, **fields)
        if self._csv is not None:
            f = features
            t = f"{frame.time_usec * 1e-6:.6f}"
            self._csv.writerow((frame.index, t, 0, "", "", "", "", "", "", "") if f is None else
                               (frame.index, t, 1, f"{f.u:.3f}", f"{f.v:.3f}", f"{f.length_px:.3f}",
                                f"{f.heading:.5f}", f"{f.bbox_w:g}", f"{f.bbox_h:g}", f"{f.area_px:.2f}"))
        return fields

    def close(self) -> None:
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None


def _positive(name):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} needs a number, got {text!r}") from None
        if not (math.isfinite(v) and v > 0.0):
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {text!r}")
        return v
    return parse


def _speed(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed needs a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise argparse.ArgumentTypeError(f"--speed must be >= 0 (0: as fast as possible), got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="quad-camera",
                                 description="camera node: the onboard target extractor on real frames, "
                                             "LANDING_TARGET out (docs/hardware.md)")
    ap.add_argument("--source", required=True, metavar="DEVICE|VIDEO|FRAMES_DIR",
                    help="an OpenCV capture device (0, /dev/video0), a video file, or a quad-sitl --save-frames folder")
    ap.add_argument("--out", required=True, metavar="URL",
                    help="where LANDING_TARGET goes, e.g. udpout:127.0.0.1:14580 (quad-autopilot's client port)")
    ap.add_argument("--hfov", type=_positive("--hfov"), default=90.0, metavar="DEG",
                    help="horizontal field of view (default 90, the BRIEF's camera)")
    ap.add_argument("--target-length", type=_positive("--target-length"), default=0.20, metavar="M",
                    help="the target arrow's length (default 0.20 m)")
    ap.add_argument("--speed", type=_speed, default=1.0, metavar="N",
                    help="files: replay at N x the recorded rate, 0 as fast as possible (default 1)")
    ap.add_argument("--frames-csv", metavar="FILE",
                    help="VIDEO made from a frames folder: its frames.csv (times and attitudes by frame order)")
    ap.add_argument("--csv", metavar="FILE", help="also write the features of every frame (frames.csv columns)")
    ap.add_argument("--system", type=int, default=1, metavar="N", help="MAVLink system id (default 1, the vehicle's)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not 1 <= args.system <= 255:
        _log(f"--system must be 1..255, got {args.system}")
        return 2
    try:
        frames, count, live = open_source(args.source, args.frames_csv)
    except SourceError as exc:
        _log(str(exc))
        return 2
    try:
        link = open_link(args.out, system=args.system, component=MAV_COMP_ID_CAMERA)
    except LinkError as exc:
        _log(f"--out: {exc}")
        return 2
    try:
        node = CameraNode(link, hfov=math.radians(args.hfov), target_length=args.target_length, csv_path=args.csv)
    except OSError as exc:
        link.close()
        _log(f"--csv {args.csv}: {exc.strerror}")
        return 2
    stop = {"flag": False}

    def on_signal(signum, frame_):
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    what = "live" if live else f"{count if count else 'unknown number of'} frames"
    _log(f"source {args.source} ({what}), LANDING_TARGET to {args.out}")
    wall0 = time.monotonic()
    t_first = None
    try:
        for frame in frames:
            if stop["flag"]:
                break
            node.service()
            if not live and args.speed > 0.0:
                if t_first is None:
                    t_first = frame.time_usec
                due = wall0 + (frame.time_usec - t_first) * 1e-6 / args.speed
                while not stop["flag"] and time.monotonic() < due:
                    time.sleep(min(0.01, due - time.monotonic()))
                    node.service()
            node.process(frame)
        node.service()
    finally:
        node.close()
        link.close()
    wall = max(time.monotonic() - wall0, 1e-9)
    _log(f"{node.frames} frames, {node.detections} with the target, {node.frames / wall:.0f} frames/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
