"""The pan: a convex-polygon flat bottom on a square grid, a vertical wall, and presets.

A cell belongs to the pan when its centre lies inside the polygon (MODEL.md s.1). The grid
keeps one ring of outside cells around the inside so every inside cell has all eight
neighbours in the array; those outside cells always hold zero rice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .checks import is_int, is_real

# Circle presets: the paper's grids of 317, 529 and 901 cells are exactly the lattice points
# within 10, 13 and 17 cells of a centre; 21 stands in for its 1343-cell pan (MODEL.md s.1).
ROUND_PRESETS = (10, 13, 17, 21)

DEFAULT_DIAMETER_M = 0.26  # a 26 cm frying pan (the usual household size), bottom modelled flat
DEFAULT_WALL_HEIGHT_M = 0.05  # 5 cm side wall, typical of a 26 cm frying pan


def _check_positive(name: str, value: float) -> float:
    if not is_real(value):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value}")
    return value


def _convex_orientation(vertices: np.ndarray) -> float:
    """+1 for a strictly convex counter-clockwise polygon, -1 clockwise; ValueError otherwise."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    scale = np.max(np.abs(cross))
    if scale == 0 or not (np.all(cross > 1e-12 * scale) or np.all(cross < -1e-12 * scale)):
        raise ValueError("polygon must be convex with vertices in order (no reflex or repeated vertices)")
    total_turn = np.sum(np.arctan2(cross, np.sum(edges * np.roll(edges, -1, axis=0), axis=1)))
    if abs(abs(total_turn) - 2 * np.pi) > 1e-6:
        raise ValueError("polygon must be convex and simple (its edges turn once around)")
    return float(np.sign(cross[0]))


# A 403 x 403 grid (126k cells, 400x the default pan) takes seconds to build; 1000 took minutes.
MAX_RADIUS_CELLS = 200
MAX_GRID_SIDE = 2 * MAX_RADIUS_CELLS + 3  # cells a side of any pan's grid (a round pan's with its outside ring)
# The deepest fill any pour or given field may make, in wall heights: more is no pour (it
# overflows the envs' observation grid, which clips at this depth, and the volume sums).
MAX_FILL_WALL_HEIGHTS = 4.0


@dataclass(frozen=True, eq=False)
class Pan:
    """A flat-bottomed pan: `polygon` (N, 2) vertices in cells (x, y), `cell` side in metres.

    Grid coordinates: `heights[..., y, x]`; cell (x, y) has its centre at (x, y) in the
    polygon's frame. `inside` (H, W) marks the pan's cells.
    """

    polygon: np.ndarray
    cell: float
    wall_height: float
    name: str = "custom"
    inside: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        polygon = np.asarray(self.polygon, dtype=float)
        if polygon.ndim != 2 or polygon.shape[1] != 2 or len(polygon) < 3:
            raise ValueError(f"polygon must have shape (N >= 3, 2), got {polygon.shape}")
        if not np.all(np.isfinite(polygon)):
            raise ValueError("polygon vertices must be finite")
        _check_positive("cell", self.cell)
        _check_positive("wall_height", self.wall_height)
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {type(self.name).__name__}")
        orientation = _convex_orientation(polygon)
        if orientation < 0:
            polygon = polygon[::-1]
        lo = np.floor(polygon.min(axis=0) - 0.5).astype(int)  # one outside ring all round
        hi = np.ceil(polygon.max(axis=0) + 0.5).astype(int)
        sides = hi - lo + 1
        if sides.max() > MAX_GRID_SIDE:
            raise ValueError(
                f"polygon spans a grid of {sides[0]} x {sides[1]} cells (x by y, its outside ring included); "
                f"at most {MAX_GRID_SIDE} a side"
            )
        xs = np.arange(lo[0], hi[0] + 1)
        ys = np.arange(lo[1], hi[1] + 1)
        gx, gy = np.meshgrid(xs, ys)
        inside = np.ones(gx.shape, dtype=bool)
        for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
            inside &= (b[0] - a[0]) * (gy - a[1]) - (b[1] - a[1]) * (gx - a[0]) >= 0
        if inside.sum() < 5:
            raise ValueError(f"polygon covers only {int(inside.sum())} cell centres; need at least 5")
        object.__setattr__(self, "polygon", polygon - lo)
        object.__setattr__(self, "inside", inside)
        object.__setattr__(self, "cell", float(self.cell))
        object.__setattr__(self, "wall_height", float(self.wall_height))

    # --- presets -------------------------------------------------------------------------
    @classmethod
    def round(
        cls,
        radius_cells: float = 10,
        diameter: float = DEFAULT_DIAMETER_M,
        wall_height: float = DEFAULT_WALL_HEIGHT_M,
    ) -> Pan:
        """A round pan holding the lattice points within `radius_cells` of its centre.

        radius 10/13/17/21 give 317/529/901/1373 cells (the paper's 317/529/901/~1343).
        The bottom `diameter` (m) spans 2 * radius_cells + 1 cells.
        """
        if not is_real(radius_cells):
            raise TypeError(f"radius_cells must be a number, got {type(radius_cells).__name__}")
        if not math.isfinite(radius_cells) or not 2 <= radius_cells <= MAX_RADIUS_CELLS:
            raise ValueError(f"radius_cells must be in [2, {MAX_RADIUS_CELLS}], got {radius_cells}")
        radius_cells = float(radius_cells)  # numpy scalars, Fractions: a plain float from here on
        diameter = _check_positive("diameter", diameter)
        r = radius_cells
        # Circumradius a hair above r, with enough sides that the inscribed radius is still
        # >= r: points at distance r are in, the next lattice distance sqrt(r^2+1) is out.
        eps = min(1e-3, 0.25 / r**2)
        sides = 512
        while np.cos(np.pi / sides) * (1 + eps) < 1 + eps / 4:
            sides *= 2
        angles = np.arange(sides) * 2 * np.pi / sides
        polygon = r * (1 + eps) * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        cell = diameter / (2 * int(np.floor(r)) + 1)
        return cls(polygon, cell, wall_height, name=f"round{radius_cells:g}")

    @classmethod
    def rectangle(
        cls,
        width_cells: int = 21,
        depth_cells: int = 15,
        cell: float = DEFAULT_DIAMETER_M / 21,
        wall_height: float = DEFAULT_WALL_HEIGHT_M,
    ) -> Pan:
        """A rectangular pan (a tamagoyaki or sheet pan) of width x depth cells."""
        for name, value in (("width_cells", width_cells), ("depth_cells", depth_cells)):
            if not is_int(value):
                raise TypeError(f"{name} must be an int, got {type(value).__name__}")
            if not 3 <= value <= MAX_GRID_SIDE - 2:  # its grid adds one outside ring all round
                raise ValueError(f"{name} must be in 3..{MAX_GRID_SIDE - 2}, got {value}")
        half_w, half_d = (width_cells - 1) / 2 + 0.25, (depth_cells - 1) / 2 + 0.25
        polygon = np.array([[-half_w, -half_d], [half_w, -half_d], [half_w, half_d], [-half_w, half_d]])
        return cls(polygon, cell, wall_height, name=f"rect{width_cells}x{depth_cells}")

    # --- derived geometry ----------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.inside.shape

    @property
    def num_cells(self) -> int:
        return int(self.inside.sum())

    @property
    def area(self) -> float:
        """Bottom area in m^2 as the grid sees it (inside cells times cell area)."""
        return self.num_cells * self.cell**2

    @property
    def max_volume(self) -> float:
        """m^3: the most rice a pour or a given field may hold, the pan filled
        MAX_FILL_WALL_HEIGHTS wall heights deep."""
        return MAX_FILL_WALL_HEIGHTS * self.area * self.wall_height

    @property
    def centre(self) -> np.ndarray:
        """Centroid of the inside cells, (x, y) in cells (a new array)."""
        return self._centre.copy()

    @cached_property
    def _centre(self) -> np.ndarray:
        # every pour reads the centre: worked out once (it took ~20 us a reset)
        ys, xs = np.nonzero(self.inside)
        return np.array([xs.mean(), ys.mean()])

    @property
    def radius(self) -> float:
        """Largest distance from the centre to an inside cell centre, in metres."""
        ys, xs = np.nonzero(self.inside)
        c = self.centre
        return float(np.sqrt((xs - c[0]) ** 2 + (ys - c[1]) ** 2).max() * self.cell)

    @property
    def wall(self) -> np.ndarray:
        """Inside cells with an outside 4-neighbour: where rice meets the wall."""
        padded = np.pad(self.inside, 1)
        outside_nb = ~padded[:-2, 1:-1] | ~padded[2:, 1:-1] | ~padded[1:-1, :-2] | ~padded[1:-1, 2:]
        return self.inside & outside_nb

    def liquid_bound(self, pitch: float, roll: float) -> float:
        """m^3 a liquid keeps in the pan tilted to (pitch, roll) rad: the volume under the
        horizontal plane through the lowest wall top. The pan is a flat-bottomed prism of
        wall_height over its inside cells (cell**2 each), the wall standing at its wall cells,
        as the simulator spills (rice above the wall height at a wall cell leaves)."""
        ys, xs = np.indices(self.shape)
        cx, cy = self.centre
        x = (xs - cx) * self.cell
        y = (ys - cy) * self.cell
        cn = np.cos(pitch) * np.cos(roll)
        bottom = -np.sin(roll) * np.cos(pitch) * x - np.sin(pitch) * y
        level = (bottom + cn * self.wall_height)[self.wall].min()
        depth = np.clip((level - bottom[self.inside]) / cn, 0.0, self.wall_height)
        return float(depth.sum() * self.cell**2)

    def __repr__(self) -> str:
        return f"Pan({self.name!r}, cells={self.num_cells}, grid={self.shape}, cell={self.cell:.4f} m)"

    def __reduce__(self):
        return (_rebuild_pan, (self.polygon, self.cell, self.wall_height, self.name))


def _rebuild_pan(polygon, cell, wall_height, name):
    return Pan(polygon, cell, wall_height, name=name)


def grid_coordinates(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, float]:
    """(ys, xs, radius_cells) of a round pan's grid of `shape` (H, W): each row's and column's
    offset from the grid centre in pan radii, and the radius in cells. A round pan of radius r
    cells spans 2 r + 3 cells (its grid keeps one ring of outside cells), so this reads the
    geometry off an observation's grid alone."""
    H, W = shape
    radius_cells = (min(H, W) - 3) / 2
    ys = (np.arange(H) - (H - 1) / 2) / radius_cells
    xs = (np.arange(W) - (W - 1) / 2) / radius_cells
    return ys, xs, radius_cells
