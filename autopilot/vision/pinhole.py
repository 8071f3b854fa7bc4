"""Pinhole model of the downward camera (plain floats; onboard code, imports nothing of sitl).

Mounting (BRIEF): the optical axis is body +z; image x (right) is body +y, image y (down)
is body -x, so the top of the image looks toward the nose.  A body-frame point
(x_b, y_b, z_b), z_b > 0, projects to

    u = cx + f * y_b / z_b,     v = cy - f * x_b / z_b,     f = (W/2) / tan(hfov/2)

Pixel convention (continuous): pixel column i, row j covers [i, i+1) x [j, j+1), so its
centre is (i + 0.5, j + 0.5) and the principal point cx = W/2, cy = H/2 is the centre of
the image.  OpenCV's drawing and warping functions put pixel centres on integers; the
renderer subtracts 0.5 when it hands coordinates to OpenCV and the extractor adds 0.5 to
the moments it gets back, so both sides speak this convention.

Eq. 7 of the paper (P_x = -P_z tan(theta - eps_y eta / M_y), ...) is the small-angle,
angle-per-pixel form of `ground_point`: there the pixel's ray is rotated by the full
attitude quaternion and intersected with the floor plane, which is exact.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from autopilot.geometry import Mat3 as Matrix3
from autopilot.geometry import Quaternion, ray_to_floor, rotate, rotate_t, rotation_matrix

__all__ = ["CameraIntrinsics", "rotation_matrix", "body_to_ned", "ned_to_body", "down_in_body", "body_to_pixel",
           "pixel_to_body_ray", "ground_point", "ground_to_image_homography"]


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Image size [px] and horizontal field of view [rad]; square pixels, no distortion."""

    width: int
    height: int
    hfov: float
    # f, computed once (a camera frame asks for it a dozen times); not an argument, not compared
    _f: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if isinstance(self.width, bool) or not isinstance(self.width, int) or self.width < 2:
            raise ValueError(f"CameraIntrinsics.width must be an integer >= 2, got {self.width!r}")
        if isinstance(self.height, bool) or not isinstance(self.height, int) or self.height < 2:
            raise ValueError(f"CameraIntrinsics.height must be an integer >= 2, got {self.height!r}")
        if not (isinstance(self.hfov, (int, float)) and math.isfinite(self.hfov) and 0.0 < self.hfov < math.pi):
            raise ValueError(f"CameraIntrinsics.hfov must be in (0, pi) rad, got {self.hfov!r}")
        object.__setattr__(self, "_f", (self.width / 2.0) / math.tan(self.hfov / 2.0))

    @property
    def f(self) -> float:
        """Focal length [px]: (W/2) / tan(hfov/2); 160 px for 320 px and 90 degrees."""
        return self._f

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.height / 2.0

    @property
    def vfov(self) -> float:
        return 2.0 * math.atan((self.height / 2.0) / self.f)


# rotation_matrix(q): R(q), body to NED, for q = (w, x, y, z) Hamilton (need not be exactly
# unit): autopilot.geometry's, named here for the camera's users.

def body_to_ned(q: Quaternion, v) -> tuple[float, float, float]:
    return rotate(rotation_matrix(q), *v)


def ned_to_body(q: Quaternion, v) -> tuple[float, float, float]:
    return rotate_t(rotation_matrix(q), *v)


def down_in_body(q: Quaternion) -> tuple[float, float, float]:
    """NED down expressed in the body frame, R(q)^T (0, 0, 1): the floor's normal for the extractor."""
    r = rotation_matrix(q)
    return (r[2][0], r[2][1], r[2][2])


def body_to_pixel(intr: CameraIntrinsics, x_b: float, y_b: float, z_b: float) -> tuple[float, float] | None:
    """Project a body-frame point; None when it is not in front of the camera (z_b <= 0)."""
    if not z_b > 0.0:
        return None
    f = intr.f
    return (intr.cx + f * y_b / z_b, intr.cy - f * x_b / z_b)


def pixel_to_body_ray(intr: CameraIntrinsics, u: float, v: float) -> tuple[float, float, float]:
    """The body-frame ray through pixel (u, v), scaled to z_b = 1."""
    f = intr.f
    return (-(v - intr.cy) / f, (u - intr.cx) / f, 1.0)


def ground_point(ray_body, quaternion: Quaternion, height_agl: float) -> tuple[float, float] | None:
    """Eq. 7, exact form: north/east offset [m] from the vehicle to where the body ray meets
    the flat floor `height_agl` below the camera; None if the ray does not reach it."""
    if not (math.isfinite(height_agl) and height_agl >= 0.0):
        raise ValueError(f"ground_point height_agl must be finite and >= 0, got {height_agl!r}")
    return ray_to_floor(rotation_matrix(quaternion), ray_body, height_agl, 1e-9)   # eq. 7, exact


def ground_to_image_homography(intr: CameraIntrinsics, quaternion: Quaternion, vehicle_pos_ned,
                               ground_down: float = 0.0, *, rotation=None) -> Matrix3:
    """H with (u, v, 1) ~ H (n, e, 1) for points (n, e, ground_down) of the floor plane
    (continuous pixel convention).  H = K P R^T T, T moving the vehicle to the origin.
    ``rotation``: rotation_matrix(quaternion) when the caller has it already."""
    pn, pe, pd = vehicle_pos_ned
    r = rotation_matrix(quaternion) if rotation is None else rotation
    f, cx, cy = intr.f, intr.cx, intr.cy
    h = ground_down - pd   # depth of the floor below the camera, along NED down
    # Columns of R^T T: the body-frame images of (1,0,0), (0,1,0) and the offset (-pn, -pe, h).
    c_n = (r[0][0], r[0][1], r[0][2])
    c_e = (r[1][0], r[1][1], r[1][2])
    c_o = (-pn * r[0][0] - pe * r[1][0] + h * r[2][0],
           -pn * r[0][1] - pe * r[1][1] + h * r[2][1],
           -pn * r[0][2] - pe * r[1][2] + h * r[2][2])
    rows = []
    # camera x = body y, camera y = -body x, camera z = body z; then K.
    for sel in (lambda c: f * c[1] + cx * c[2], lambda c: -f * c[0] + cy * c[2], lambda c: c[2]):
        rows.append((sel(c_n), sel(c_e), sel(c_o)))
    return (rows[0], rows[1], rows[2])
