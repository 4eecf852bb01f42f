"""The proposed collapse's apex regions.

sim/collapse.py, steps 1-2: candidates grouped into plateaus, and the pruning of those inside a
higher one's cone."""

from __future__ import annotations

import numpy as np
from numba import njit

from .frame import NEIGHBOURS_8, horizontal_distance
from .workspace import (
    R_BND_CELLS,
    R_BND_START,
    R_CELLS,
    R_CENTRE,
    R_LABEL,
    R_START,
    R_TOP,
)

TIE = 1e-10  # m: elevations this close are one plateau (far above rounding, far below a grain)


@njit(cache=True)
def _close_region(nreg, first, ncell, nbnd, top, regions):
    """Region nreg holds reg_cells[first:ncell]: record its boundary cells (from nbnd on), its
    top elevation and its centroid; returns the boundary cells' new count."""
    label, reg_cells, bnd_cells = regions[R_LABEL], regions[R_CELLS], regions[R_BND_CELLS]
    reg_e, reg_centre = regions[R_TOP], regions[R_CENTRE]
    for j in range(first, ncell):
        y, x = reg_cells[j, 0], reg_cells[j, 1]
        for k in range(8):
            if label[y + NEIGHBOURS_8[k, 0], x + NEIGHBOURS_8[k, 1]] != nreg:
                bnd_cells[nbnd, 0] = y
                bnd_cells[nbnd, 1] = x
                nbnd += 1
                break
    reg_e[nreg] = top
    sum_y = 0.0
    sum_x = 0.0
    for j in range(first, ncell):
        sum_y += reg_cells[j, 0]
        sum_x += reg_cells[j, 1]
    reg_centre[0, nreg] = sum_y / (ncell - first)
    reg_centre[1, nreg] = sum_x / (ncell - first)
    return nbnd


@njit(cache=True)
def find_apex_regions(h, e, inside, cand, n, min_h, regions):
    """Group the candidates into apex regions and return how many: a candidate's region is
    its plateau, the 8-connected cells with rice whose elevation ties with its own (within
    TIE), so a flat top is one apex whatever cell of it the scan met first. Fills label
    (cell -> region), the regions' cells, their boundary cells (those with an 8-neighbour
    outside the region: the nearest region cell to any outside point is one of them), their
    top elevations and centroids (cells); `clear_regions` resets label."""
    label, reg_cells, reg_start = regions[R_LABEL], regions[R_CELLS], regions[R_START]
    bnd_start = regions[R_BND_START]
    nreg = 0
    ncell = 0
    nbnd = 0
    reg_start[0] = 0
    bnd_start[0] = 0
    for i in range(n):
        y0, x0 = cand[i, 0], cand[i, 1]
        if label[y0, x0] >= 0:
            continue
        e0 = e[y0, x0]
        first = ncell
        label[y0, x0] = nreg
        reg_cells[ncell, 0] = y0
        reg_cells[ncell, 1] = x0
        ncell += 1
        head = first
        top = e0
        while head < ncell:  # breadth-first flood fill; reg_cells is its queue
            y, x = reg_cells[head, 0], reg_cells[head, 1]
            head += 1
            for k in range(8):
                ny = y + NEIGHBOURS_8[k, 0]
                nx = x + NEIGHBOURS_8[k, 1]
                if label[ny, nx] < 0 and inside[ny, nx] and h[ny, nx] > min_h and abs(e[ny, nx] - e0) <= TIE:
                    label[ny, nx] = nreg
                    reg_cells[ncell, 0] = ny
                    reg_cells[ncell, 1] = nx
                    ncell += 1
                    top = max(top, e[ny, nx])
        nbnd = _close_region(nreg, first, ncell, nbnd, top, regions)
        nreg += 1
        reg_start[nreg] = ncell
        bnd_start[nreg] = nbnd
    return nreg


@njit(cache=True)
def clear_regions(nreg, regions):
    label, reg_cells, reg_start = regions[R_LABEL], regions[R_CELLS], regions[R_START]
    for j in range(reg_start[nreg]):
        label[reg_cells[j, 0], reg_cells[j, 1]] = -1


@njit(cache=True)
def distance_to_region(y, x, r, regions, cell, bx, by):
    """Horizontal distance from cell (y, x) to region r's nearest cell (0 inside it)."""
    label, bnd_cells, bnd_start = regions[R_LABEL], regions[R_BND_CELLS], regions[R_BND_START]
    if label[y, x] == r:
        return 0.0
    best = np.inf
    for j in range(bnd_start[r], bnd_start[r + 1]):
        d = horizontal_distance((y - bnd_cells[j, 0]) * cell, (x - bnd_cells[j, 1]) * cell, bx, by)
        if d < best:
            best = d
    return best


@njit(cache=True)
def prune_regions(nreg, regions, tan_r, cell, bx, by, keep):
    """Keep the regions inside no higher survivor's cone, highest first; return the count.
    Tied regions are apart (else they would be one plateau), so neither covers the other and
    the survivors do not depend on the order of the scan."""
    bnd_cells, bnd_start, reg_e = regions[R_BND_CELLS], regions[R_BND_START], regions[R_TOP]
    order = np.argsort(-reg_e[:nreg], kind="mergesort")
    m = 0
    for q in order:
        covered = False
        for j in range(m):
            p = keep[j]
            gap = np.inf
            for i in range(bnd_start[q], bnd_start[q + 1]):
                gap = min(gap, distance_to_region(bnd_cells[i, 0], bnd_cells[i, 1], p, regions, cell, bx, by))
            if reg_e[q] <= reg_e[p] - gap * tan_r:
                covered = True
                break
        if not covered:
            keep[m] = q
            m += 1
    return m
