"""The serving plate and the pan's far rim, as the toss sees them.

The plate's place, the wall cells facing it, and the rim's lip per column. Set up once per pan,
in Python."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..checks import is_real
from .packed import PLATE_ROW

# The plate's geometry row (packed.PLATE_ROW), as the kernels read it.
G_HAS_PLATE, G_ROW, G_COL, G_RADIUS = PLATE_ROW.has_plate, PLATE_ROW.row, PLATE_ROW.col, PLATE_ROW.radius


@dataclass(frozen=True)
class Plate:
    """A round serving plate beside the pan, level with its rim.

    angle: direction of the plate's centre from the pan's centre, radians in the pan frame
        (0 = +x, towards increasing column index, where positive roll slides rice; pi/2 = +y,
        the far rim).
    gap: metres between the pan's rim and the plate's edge along that direction (>= 0).
    radius: the plate's radius in metres (> 0).
    """

    angle: float = 0.0
    gap: float = 0.03
    radius: float = 0.10

    def __post_init__(self):
        for key in ("angle", "gap", "radius"):
            value = getattr(self, key)
            if not is_real(value):
                raise TypeError(f"Plate.{key} must be a number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise ValueError(f"Plate.{key} must be finite, got {value!r}")
        if self.gap < 0:
            raise ValueError(f"Plate.gap must be >= 0 m (the plate sits beyond the rim), got {self.gap!r}")
        if self.radius <= 0:
            raise ValueError(f"Plate.radius must be > 0 m, got {self.radius!r}")

    @property
    def direction(self) -> tuple[float, float]:
        """Unit vector (y, x) from the pan's centre towards the plate."""
        return math.sin(self.angle), math.cos(self.angle)


def rim_distance(pan, angle: float) -> float:
    """Metres from the pan's centre to its polygon rim along `angle` (pan frame, 0 = +x)."""
    cx, cy = pan.centre
    ux, uy = math.cos(angle), math.sin(angle)
    best = math.inf
    poly = pan.polygon
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        ex, ey = b[0] - a[0], b[1] - a[1]
        denom = ux * ey - uy * ex
        if abs(denom) < 1e-15:
            continue
        # centre + t u = a + s e
        wx, wy = a[0] - cx, a[1] - cy
        t = (wx * ey - wy * ex) / denom
        s = (wx * uy - wy * ux) / denom
        if t > 0 and -1e-12 <= s <= 1 + 1e-12:
            best = min(best, t)
    return best * pan.cell


def plate_geometry(pan, plate: Plate | None) -> np.ndarray:
    """The kernel's (has_plate, centre row, centre column, radius) in cells."""
    geom = np.zeros(PLATE_ROW.size)
    if plate is None:
        return geom
    cx, cy = pan.centre
    dist = rim_distance(pan, plate.angle) + plate.gap + plate.radius
    uy, ux = plate.direction
    geom[G_HAS_PLATE] = 1.0
    geom[G_ROW] = cy + dist * uy / pan.cell
    geom[G_COL] = cx + dist * ux / pan.cell
    geom[G_RADIUS] = plate.radius / pan.cell
    return geom


def plate_facing_wall(pan, plate: Plate | None) -> np.ndarray:
    """(H, W) bool: the wall cells whose spill goes to the plate (they face it)."""
    wall = pan.wall
    if plate is None:
        return np.zeros_like(wall)
    cx, cy = pan.centre
    ys, xs = np.indices(pan.shape, dtype=float)
    dist = rim_distance(pan, plate.angle) + plate.gap + plate.radius
    half_width = math.asin(min(plate.radius / dist, 1.0))
    bearing = np.arctan2(ys - cy, xs - cx)
    off = np.abs((bearing - plate.angle + np.pi) % (2 * np.pi) - np.pi)
    return wall & (off <= half_width)


def far_rim(pan, lip_angle: float = math.radians(60.0)) -> tuple[np.ndarray, np.ndarray]:
    """Per column: the far-rim cell's y (m from the pan centre; -inf for an empty column) and
    facing in [0, 1]: 1 where the rim's outward normal points along +y, falling linearly in
    its +y component to 0 where the normal is `lip_angle` (rad) away from +y."""
    cos_lip = math.cos(lip_angle)
    H, W = pan.shape
    cx, cy = pan.centre
    rim_y = np.full(W, -np.inf)
    facing = np.zeros(W)
    poly = pan.polygon
    for x in range(W):
        rows = np.nonzero(pan.inside[:, x])[0]
        if rows.size == 0:
            continue
        rim_y[x] = (rows.max() - cy) * pan.cell
        # the polygon edge crossing this column highest up gives the far rim's normal
        best_y = -math.inf
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            lo, hi = min(a[0], b[0]), max(a[0], b[0])
            if not (lo <= x <= hi) or hi == lo:
                continue
            y_at = a[1] + (x - a[0]) * (b[1] - a[1]) / (b[0] - a[0])
            if y_at > best_y:
                best_y = y_at
                ex, ey = b[0] - a[0], b[1] - a[1]
                length = math.hypot(ex, ey)
                normal_y = abs(ex) / length  # the upper edge's outward normal points to +y
                facing[x] = normal_y
    facing = np.clip((facing - cos_lip) / (1.0 - cos_lip), 0.0, 1.0) if cos_lip < 1.0 else facing
    return rim_y, facing
