"""The paper's legacy collapse rule (MODEL.md s.3), as Jacobi passes."""

from __future__ import annotations

import numpy as np
from numba import njit

from .params import P_LEGACY_PASSES, P_TAN_REPOSE
from .relax import apply_fluxes

# Each Jacobi pass of the legacy rule moves this share of the paper's levelling: a cell takes
# part in at most three groups (its own, and as the neighbour towards the centre of one cell
# along x and one along y), and in each it gives at most all its rice, so no cell runs dry.
LEGACY_RELAXATION = 1.0 / 3.0


@njit(cache=True)
def legacy_collapse(h, tracer, inside, pr, centre_y, centre_x, cell, delta_h, delta_t):
    """The paper's rule (s.3), levelling each over-steep cell with its neighbours one cell
    towards the centre, as Jacobi passes: every pass judges all cells on the field as it
    stood and moves LEGACY_RELAXATION of each group's levelling at once, so the order of the
    scan does not matter (the paper's sequential passes creep along the scan's direction).

    Threshold T = tan(repose) * cell. delta_h, delta_t: (H, W) scratch. Returns True if any
    cell changed.
    """
    H, W = h.shape
    threshold = pr[P_TAN_REPOSE] * cell
    ny_ = np.empty(2, dtype=np.int64)
    nx_ = np.empty(2, dtype=np.int64)
    changed = False
    for _ in range(int(pr[P_LEGACY_PASSES])):
        delta_h[:, :] = 0.0
        if tracer is not None:
            delta_t[:, :] = 0.0
        moved = False
        for y in range(H):
            for x in range(W):
                if not inside[y, x] or h[y, x] <= 0.0:
                    continue
                count = 0
                total = h[y, x]
                for along_x in (True, False):  # the neighbour one cell towards the centre on each axis
                    offset = x - centre_x if along_x else y - centre_y
                    if abs(offset) < 1.0:
                        continue
                    step = -1 if offset > 0 else 1
                    ny, nx = (y, x + step) if along_x else (y + step, x)
                    if inside[ny, nx] and h[y, x] - h[ny, nx] > threshold:
                        ny_[count] = ny
                        nx_[count] = nx
                        count += 1
                        total += h[ny, nx]
                if count == 0:
                    continue
                mean = total / (count + 1)
                concentration = tracer[y, x] / h[y, x] if tracer is not None else 0.0
                for j in range(count):
                    # towards the group's mean; a neighbour above it gives rice to the others
                    q = LEGACY_RELAXATION * (mean - h[ny_[j], nx_[j]])
                    delta_h[ny_[j], nx_[j]] += q
                    delta_h[y, x] -= q
                    if tracer is not None:
                        c = concentration if q > 0.0 else tracer[ny_[j], nx_[j]] / h[ny_[j], nx_[j]]
                        delta_t[ny_[j], nx_[j]] += q * c
                        delta_t[y, x] -= q * c
                moved = True
        if not moved:
            break
        apply_fluxes(h, tracer, delta_h, delta_t)
        changed = True
    return changed
