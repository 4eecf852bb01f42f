"""World-frame geometry of the tilted pan: elevations, horizontal distances and the slopes
they make towards the 8 neighbours.

Pan frame: x along columns, y along rows, heights normal to the bottom. Positive pitch lowers
the +y rim and positive roll the +x rim. The world elevation of rice height h over the bottom
point (x, y) (metres from the pan centre) is e = cn * h + bx * x + by * y.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# The 8 neighbours (dy, dx) of a cell, in scan order.
NEIGHBOURS_8 = np.array([[-1, -1], [-1, 0], [-1, 1], [0, -1], [0, 1], [1, -1], [1, 0], [1, 1]], dtype=np.int64)


@njit(cache=True)
def frame_terms(pitch, roll):
    """(cn, bx, by) of e = cn * h + bx * x + by * y."""
    cn = math.cos(pitch) * math.cos(roll)
    bx = -math.sin(roll) * math.cos(pitch)
    by = -math.sin(pitch)
    return cn, bx, by


@njit(cache=True)
def horizontal_distance(dy_m, dx_m, bx, by):
    """Horizontal distance between two points of the bottom plane `dy_m, dx_m` apart."""
    length2 = dx_m * dx_m + dy_m * dy_m
    rise = bx * dx_m + by * dy_m
    return math.sqrt(max(length2 - rise * rise, 0.0))


@njit(cache=True)
def elevation(h, inside, cn, bx, by, xs, ys, e):
    """e (H, W) = the world elevation of every pan cell's surface (0 outside the pan)."""
    H, W = h.shape
    for y in range(H):
        for x in range(W):
            if inside[y, x]:
                e[y, x] = cn * h[y, x] + bx * xs[x] + by * ys[y]
            else:
                e[y, x] = 0.0


@njit(cache=True)
def steep_limits(tan_r, tol, cell, bx, by, out):
    """Elevation drop to each of the 8 neighbours above which a slope exceeds tan(repose)(1 + tol)."""
    for k in range(8):
        d = horizontal_distance(NEIGHBOURS_8[k, 0] * cell, NEIGHBOURS_8[k, 1] * cell, bx, by)
        out[k] = tan_r * d * (1.0 + tol)
