"""The onboard camera software: pinhole model, target extractor, LANDING_TARGET fields.

Imports nothing of `sitl` (the SITL imports it to turn its rendered frames into features,
exactly as a real camera node would).
"""
from .extractor import ExtractorConfig, extract_target
from .features import TargetFeatures
from .landing_target import landing_target_fields, line_of_sight
from .pinhole import CameraIntrinsics, body_to_pixel, ground_point, ground_to_image_homography, pixel_to_body_ray

__all__ = ["CameraIntrinsics", "body_to_pixel", "pixel_to_body_ray", "ground_point", "ground_to_image_homography",
           "TargetFeatures", "extract_target", "ExtractorConfig", "landing_target_fields", "line_of_sight"]
