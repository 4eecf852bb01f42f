"""Collapse of over-steep rice: the proposed region collapse (MODEL.md s.4).

The paper's legacy rule (s.3) is in collapse_legacy.py (and importable from here); both are
conservative and judged on one pan's (H, W) field.

Proposed collapse, as implemented here:
1. candidates: cells whose world elevation exceeds the mean of their two x-neighbours and
   of their two y-neighbours (a neighbour outside the pan is left out of its mean) and that
   are steeper than tan(repose) * (1 + region_trigger) towards some neighbour (stable peaks
   and slight over-steepening are left to step 5);
2. cone pruning from the highest down: Q is dropped when it lies inside a higher
   survivor's cone (e_Q <= e_P - d_PQ tan(repose)); all cones share one slope, so this
   equals the paper's sequential pruning;
3. R = Ve / VP over the pan cells the cone of P covers; the region collapses if R < 1 - tol;
4. the deformation surface (default "cone"): the stable cone of apex elevation a that holds
   the same rice. Rice connected to P above the cone a is cut down to it, every place
   below it is filled up to it, and a is found by bisection so cut == fill; the fill is then
   scaled by cut / fill so volume is conserved to rounding. The surface is applied at the
   fraction `collapse_speed` of its full size. `surface="gaussian"` applies the paper's
   difference of a narrow and a wide Gaussian instead (amplitude speed * (1 - R) * h_P,
   normalised over the region, limited so that no height goes negative).
5. a slope-limited relaxation over the 8 neighbours then passes rice downhill wherever a
   slope still exceeds tan(repose) * (1 + talus_tolerance): ridges and cliffs have no
   candidate apex, and the region collapse leaves cell-scale steps at its rim. A step makes
   talus_passes passes per collapse_reference_dt, each judged on the field the last left,
   all within the step's gravity reach.

Modules: candidates and the relaxation in relax.py, apex regions in apex_regions.py, one
region's collapse in region_collapse.py, the legacy rule in collapse_legacy.py.

Slopes are judged in the world frame: elevation e = cos(pitch) cos(roll) h + b(x, y), with
b the bottom plane's height under gravity, against horizontal distances between the bottom
points. The legacy rule works in the pan frame, as the paper's does.

A tracer (any volume-weighted quantity carried by the rice, `tracer = concentration * h`)
moves with every flux, so collapse neither creates nor loses it. Every function also takes
tracer=None: the tracer is then not carried, and numba compiles that case without its work.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .apex_regions import TIE, clear_regions, find_apex_regions, prune_regions
from .collapse_legacy import LEGACY_RELAXATION, legacy_collapse  # noqa: F401 (re-exported)
from .frame import elevation, frame_terms, steep_limits
from .params import P_MAX_REGIONS, P_MIN_H, P_REGION_TRIGGER, P_TALUS_PASSES, P_TAN_REPOSE
from .region_collapse import (  # noqa: F401 (re-exported)
    SURFACE_CONE,
    SURFACE_GAUSSIAN,
    SURFACES,
    apply_accumulated,
    collapse_region,
    gravity_reach,
)
from .relax import N_CANDIDATE, apply_within_reach, relax_slopes, slope_scan
from .spill import spill_over_wall  # noqa: F401 (re-exported)
from .workspace import R_TOP, W_REGIONS


@njit(cache=True, inline="always")
def _lowest_bottom(inside, bx, by, xs, ys):
    """The lowest bottom elevation in the pan (m), which bounds how far a cone reaches."""
    b_min = np.inf
    for y in range(inside.shape[0]):
        for x in range(inside.shape[1]):
            if inside[y, x]:
                b_min = min(b_min, bx * xs[x] + by * ys[y])
    return b_min


@njit(cache=True)
def _collapse_regions(h, tracer, e, inside, pr, cn, bx, by, xs, ys, cell, surface, cand, n, survivors, work):
    """Group the n candidates into apex regions, prune them, and collapse the highest (at most
    max_regions_per_step, with every region tied with the last one), all judged on the field
    as it stood and applied at once.

    Parameters
    ----------
    h, tracer, e : (H, W) in/out: heights (m), tracer (or None), world elevations (kept current).
    inside : (H, W) bool, in. pr : in, the packed parameter row.
    cn, bx, by : in, `frame_terms` of the pose. xs, ys : (W,), (H,) in: cell centres, m.
    cell : in, m. surface : in, a SURFACES value.
    cand : (n, 2) in: the candidates (`slope_scan`). n : in, their count.
    survivors : (n, 2) int scratch. work : the collapse's scratch (workspace.views).

    Returns
    -------
    (whether any region collapsed, how far that moved the centre of mass (m)).
    """
    regions = work[W_REGIONS]
    b_min = _lowest_bottom(inside, bx, by, xs, ys)
    nreg = find_apex_regions(h, e, inside, cand, n, pr[P_MIN_H], regions)
    keep = survivors[:, 0]
    m = prune_regions(nreg, regions, pr[P_TAN_REPOSE], cell, bx, by, keep)
    reg_e = regions[R_TOP]
    count = min(m, int(pr[P_MAX_REGIONS]))  # the lower apexes wait for the next step
    while count < m and reg_e[keep[count]] >= reg_e[keep[count - 1]] - TIE:
        count += 1
    collapsed = False
    for i in range(count):
        if collapse_region(h, tracer, e, inside, keep[i], pr, cn, bx, by, xs, ys, cell, surface, b_min, work):
            collapsed = True
    clear_regions(nreg, regions)
    used = 0.0
    if collapsed:
        used = apply_accumulated(h, tracer, inside, pr, cn, bx, by, xs, ys, e, regions)
    return collapsed, used


@njit(cache=True)
def proposed_collapse(h, tracer, e, inside, pr, pitch, roll, xs, ys, cell, surface, cand, survivors, work, delta_h,
                      delta_t, small):  # fmt: skip
    """Candidates, apex regions, pruning, the region collapses (`_collapse_regions`), then
    slope relaxation. The relaxation's fluxes come from the same scan as the candidates; a
    region collapse changes the field, and then the relaxation is judged again on it.

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (or None). e : (H, W) out: elevations.
    inside : (H, W) bool, in. pr : in, the packed parameter row. pitch, roll : in, rad.
    xs, ys : (W,), (H,) in: cell centres, m. cell : in, m. surface : in, a SURFACES value.
    cand, survivors : (n, 2) int scratch. work : the collapse's scratch (workspace.views).
    delta_h, delta_t : (H, W) scratch. small : (NEIGHBOUR_LIMITS.size, 8) scratch.

    Returns
    -------
    True if any rice moved.
    """
    cn, bx, by = frame_terms(pitch, roll)
    elevation(h, inside, cn, bx, by, xs, ys, e)
    limits = small[N_CANDIDATE]
    steep_limits(pr[P_TAN_REPOSE], pr[P_REGION_TRIGGER], cell, bx, by, limits)
    n, moved, shift, column = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, limits, cand,
                                         small)  # fmt: skip
    collapsed = False
    used = 0.0
    if n > 0:
        collapsed, used = _collapse_regions(h, tracer, e, inside, pr, cn, bx, by, xs, ys, cell, surface, cand, n,
                                            survivors, work)  # fmt: skip
    passes = int(pr[P_TALUS_PASSES])
    if not collapsed:  # the scan's fluxes are the first pass
        passes -= 1
        if moved:
            _, used = apply_within_reach(h, tracer, delta_h, delta_t, shift, column, used, pr, cn)
    # every further pass is judged on the field the last left, its reach on the step's first
    # columns (a region's fill may stand taller)
    more = moved or collapsed
    for k in range(passes):
        if not more:
            break
        if k > 0 or not collapsed:  # a region collapse keeps e current; the passes' fluxes do not
            elevation(h, inside, cn, bx, by, xs, ys, e)
        more, used, column = relax_slopes(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand, small,
                                          used, column)  # fmt: skip
    return collapsed or moved
