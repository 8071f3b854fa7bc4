"""Image features of the ground target, and the target's known shape.

The target is a flat green arrow of known length L (tail to tip).  Its shape is shared by
the renderer (which draws it) and the extractor (which uses the shape's moment ratios to
turn image moments into a length and to tell the head from the tail), as a real target
would be built to a drawing.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TargetFeatures:
    """The arrow as seen in one image (continuous pixel convention of `pinhole`)."""

    u: float              # area centroid, image x [px]
    v: float              # area centroid, image y [px]
    length_px: float      # arrow length along its axis [px] (epsilon of eq. 14)
    heading: float        # direction the arrow points in the image [rad]: 0 = image top (body nose),
    #                       +pi/2 = image right (body +y); in (-pi, pi]
    bbox_w: float         # bounding box [px]
    bbox_h: float
    area_px: float        # area [px^2]
    bbox_left: float = float("nan")   # bounding box's left and top edges [px] (NaN: unknown,
    bbox_top: float = float("nan")    # the box is then taken as centred on (u, v))


# Arrow outline for L = 1, in the arrow's own frame (x along the arrow toward the tip,
# y to its right), counter-clockwise in (x, y) with x up / y right is irrelevant: the
# moment formulas below take the signed area.  Tail at x = 0, tip at x = 1.
_ARROW_RAW = ((0.0, -0.08), (0.62, -0.08), (0.62, -0.22), (1.0, 0.0), (0.62, 0.22), (0.62, 0.08), (0.0, 0.08))


def _polygon_x_moment(poly, n: int) -> float:
    """Integral of x^n over a simple polygon (Green's theorem), signed by its orientation."""
    total = 0.0
    for i in range(len(poly)):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % len(poly)]
        cross = x0 * y1 - x1 * y0
        total += cross * sum(x0 ** k * x1 ** (n - k) for k in range(n + 1))
    return total / ((n + 1) * (n + 2))


def _polygon_y_moment(poly, n: int) -> float:
    return _polygon_x_moment([(y, x) for x, y in poly], n) * -1.0   # swapping axes flips orientation


_A = _polygon_x_moment(_ARROW_RAW, 0)
_XC = _polygon_x_moment(_ARROW_RAW, 1) / _A

#: Arrow outline for L = 1 with its area centroid at the origin, x toward the tip.
ARROW_POLYGON: tuple[tuple[float, float], ...] = tuple((x - _XC, y) for x, y in _ARROW_RAW)
#: Area of the unit arrow [L^2].
ARROW_AREA: float = abs(_A)
#: Distance from the area centroid back to the tail and on to the tip [L].
ARROW_TAIL: float = _XC
ARROW_TIP: float = 1.0 - _XC
#: Variance of the area along the arrow axis / L^2 (turns the image moment into a length).
ARROW_K2: float = _polygon_x_moment(ARROW_POLYGON, 2) / _polygon_x_moment(ARROW_POLYGON, 0)
#: Third central moment along the axis / L^3: its sign tells the head from the tail.
ARROW_K3: float = _polygon_x_moment(ARROW_POLYGON, 3) / _polygon_x_moment(ARROW_POLYGON, 0)
#: Variance across the axis / L^2.
ARROW_K2_CROSS: float = _polygon_y_moment(ARROW_POLYGON, 2) / _polygon_y_moment(ARROW_POLYGON, 0)
