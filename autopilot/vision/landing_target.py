"""LANDING_TARGET fields from the image features (the BRIEF's definitions).

* angle_x, angle_y = atan((u - cx) / f), atan((v - cy) / f): along image x and image y,
  not attitude-compensated (a real camera node can send the same);
* size_x, size_y = the angles the bounding box subtends along image x and y;
* x, y, z: the target in body FRD from the pinhole model and the known length: depth along
  the optical axis Z = f L / eps (eq. 14, first line, in the BRIEF's reading), position =
  Z * (-tan angle_y, tan angle_x, 1); exact for an arrow parallel to the image plane,
  approximate (first order in the tilt times L / Z) otherwise;
* distance = |(x, y, z)|; q = the arrow's image heading as a rotation about body z
  (identity: the arrow points to the nose);
* frame MAV_FRAME_BODY_FRD, type LANDING_TARGET_TYPE_VISION_OTHER, position_valid 1.
"""
from __future__ import annotations

import math

from autopilot.geometry import line_of_sight

from .features import TargetFeatures
from .pinhole import CameraIntrinsics

MAV_FRAME_BODY_FRD = 12
LANDING_TARGET_TYPE_VISION_OTHER = 3

__all__ = ["line_of_sight", "depth_from_size", "landing_target_fields"]


def depth_from_size(intr: CameraIntrinsics, length_px: float, target_length_m: float) -> float:
    """Eq. 14 (first line): Z = f L / eps, the depth along the optical axis [m]."""
    if not (math.isfinite(length_px) and length_px > 0.0):
        raise ValueError(f"target length in the image must be > 0 px, got {length_px!r}")
    if not (math.isfinite(target_length_m) and target_length_m > 0.0):
        raise ValueError(f"target_length_m must be > 0, got {target_length_m!r}")
    return intr.f * target_length_m / length_px   # eq. 14, first line


def landing_target_fields(features: TargetFeatures, intr: CameraIntrinsics, target_length_m: float) -> dict:
    """The LANDING_TARGET message fields (without time_usec), as keyword arguments for
    pymavlink's `landing_target_send`."""
    f, cx, cy = intr.f, intr.cx, intr.cy
    angle_x = math.atan((features.u - cx) / f)
    angle_y = math.atan((features.v - cy) / f)
    left, top = features.bbox_left, features.bbox_top
    if math.isnan(left) or math.isnan(top):
        left, top = features.u - features.bbox_w / 2.0, features.v - features.bbox_h / 2.0
    size_x = math.atan((left + features.bbox_w - cx) / f) - math.atan((left - cx) / f)
    size_y = math.atan((top + features.bbox_h - cy) / f) - math.atan((top - cy) / f)
    z = depth_from_size(intr, features.length_px, target_length_m)
    lx, ly, _ = line_of_sight(angle_x, angle_y)
    x, y = z * lx, z * ly
    h = features.heading
    return {
        "target_num": 0,
        "frame": MAV_FRAME_BODY_FRD,
        "angle_x": angle_x,
        "angle_y": angle_y,
        "distance": math.sqrt(x * x + y * y + z * z),
        "size_x": size_x,
        "size_y": size_y,
        "x": x,
        "y": y,
        "z": z,
        "q": [math.cos(h / 2.0), 0.0, 0.0, math.sin(h / 2.0)],
        "type": LANDING_TARGET_TYPE_VISION_OTHER,
        "position_valid": 1,
    }
