"""Support polygon: the foot sole rectangles in single support, their convex hull in
double support, and the projection of the cZMP onto it (section III-A / IV-B).

The projection returns P_cZMP^proj and the projection amount
dP_cZMP = P_cZMP^proj - P_cZMP (the vector the cZMP was moved by; zero inside).
Plain-float geometry: polygons have at most 8 vertices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

Point = tuple[float, float]


@dataclass(frozen=True)
class SoleGeometry:
    length: float = 0.22   # m, along the foot x axis
    width: float = 0.14    # m
    offset_x: float = 0.02  # m, sole centre ahead of the ankle


def foot_rectangle(center: Point, yaw: float, sole: SoleGeometry, margin: float = 0.0) -> list[Point]:
    """Counter-clockwise corners of a sole centred at `center` (the sole centre),
    shrunk by `margin` on every side."""
    hl = sole.length / 2 - margin
    hw = sole.width / 2 - margin
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for lx, ly in ((hl, -hw), (hl, hw), (-hl, hw), (-hl, -hw)):
        out.append((center[0] + c * lx - s * ly, center[1] + s * lx + c * ly))
    return out


def convex_hull(points: list[Point]) -> list[Point]:
    """Andrew's monotone chain, counter-clockwise, no collinear points.
    (Hand-written: scipy.spatial.ConvexHull costs more per call than the control tick affords.)"""
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[Point] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[Point] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def contains(poly: list[Point], p: Point) -> bool:
    """p on or left of every edge (a, b) of the counter-clockwise polygon (it runs every
    tick: unpacked floats, the closing edge first)."""
    if not poly:
        return True
    px, py = p
    ax, ay = poly[-1]
    for bx, by in poly:
        if (bx - ax) * (py - ay) - (by - ay) * (px - ax) < -1e-12:
            return False
        ax, ay = bx, by
    return True


def _closest_on_segment(a: Point, b: Point, p: Point) -> Point:
    dx, dy = b[0] - a[0], b[1] - a[1]
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0 else ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / L2
    t = min(1.0, max(0.0, t))
    return (a[0] + t * dx, a[1] + t * dy)


def project(poly: list[Point], p: Point) -> tuple[Point, Point]:
    """Closest point of the convex polygon to p, and dP = proj - p."""
    if contains(poly, p):
        return p, (0.0, 0.0)
    best, bd = p, math.inf
    n = len(poly)
    for i in range(n):
        q = _closest_on_segment(poly[i], poly[(i + 1) % n], p)
        d = (q[0] - p[0]) ** 2 + (q[1] - p[1]) ** 2
        if d < bd:
            best, bd = q, d
    return best, (best[0] - p[0], best[1] - p[1])


@dataclass
class SupportPolygon:
    """The current support polygon built from the feet in contact."""

    vertices: list[Point]

    @staticmethod
    def from_feet(feet: list[tuple[Point, float]], sole: SoleGeometry, margin: float) -> "SupportPolygon":
        pts: list[Point] = []
        for center, yaw in feet:
            pts.extend(foot_rectangle(center, yaw, sole, margin))
        return SupportPolygon(convex_hull(pts))

    def project(self, p: Point) -> tuple[Point, Point]:
        return project(self.vertices, p)


class PolygonCache:
    """Support polygons by their feet ((sole centre xy, yaw) per foot): the polygon
    changes only when the feet do (an exact key: the same result as building it every
    tick, without the cost)."""

    def __init__(self, sole: SoleGeometry, margin: float, size: int = 64):
        self.sole, self.margin, self.size = sole, margin, size
        self._cache: dict = {}

    def get(self, feet: list[tuple[Point, float]]) -> SupportPolygon:
        key = tuple(feet)
        poly = self._cache.get(key)
        if poly is None:
            poly = SupportPolygon.from_feet(feet, self.sole, self.margin)
            if len(self._cache) > self.size:
                self._cache.clear()
            self._cache[key] = poly
        return poly
