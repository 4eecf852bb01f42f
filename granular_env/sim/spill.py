"""The spill: rice above the wall top at the wall cells leaves the pan (MODEL.md s.6)."""

from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def is_wall_cell(inside, y, x):
    """Whether pan cell (y, x) is a wall cell (Pan.wall's rule: an outside 4-neighbour), for the
    kernels, which are not handed that mask (the pan's ring of outside cells keeps the reads on
    the grid)."""
    return not (inside[y - 1, x] and inside[y + 1, x] and inside[y, x - 1] and inside[y, x + 1])


@njit(cache=True, inline="always")
def take_over_wall(h, tracer, y, x, wall_height):
    """Take the rice above `wall_height` at cell (y, x) (its height exceeds it) off the field,
    with its share of the tracer (None: not carried). Returns (height, tracer) taken."""
    excess = h[y, x] - wall_height
    t = 0.0
    if tracer is not None:
        t = tracer[y, x] * excess / h[y, x]
        tracer[y, x] -= t
    h[y, x] = wall_height
    return excess, t


@njit(cache=True)
def spill_over_wall(h, tracer, wall_cells, wall_height):
    """Rice above the wall at the wall cells (n, 2) leaves the pan. Returns (height-sum,
    tracer) spilled."""
    spilled = 0.0
    spilled_t = 0.0
    for i in range(wall_cells.shape[0]):
        y, x = wall_cells[i, 0], wall_cells[i, 1]
        if h[y, x] > wall_height:
            excess, t = take_over_wall(h, tracer, y, x, wall_height)
            spilled += excess
            spilled_t += t
    return spilled, spilled_t
