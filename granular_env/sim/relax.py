"""The collapse's slope-limited relaxation and candidate scan.

The relaxation (sim/collapse.py, step 5), whose scan also finds the proposed collapse's
candidate apexes (step 1): cells steeper than tan(repose) (1 + talus_tolerance) pass rice
downhill to their 8 neighbours, as much as gravity can carry in a step."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .frame import NEIGHBOURS_8, steep_limits
from .packed import NEIGHBOUR_LIMITS
from .params import P_MIN_H, P_TALUS_RATE, P_TALUS_TOL, P_TAN_REPOSE
from .region_collapse import gravity_share  # noqa: F401 (re-exported)

# The rows of the per-neighbour limits (packed.NEIGHBOUR_LIMITS, `small` (5, 8)).
N_TARGET, N_RELAX, N_GATE = NEIGHBOUR_LIMITS.target, NEIGHBOUR_LIMITS.relax, NEIGHBOUR_LIMITS.gate
N_EXCESS, N_CANDIDATE = NEIGHBOUR_LIMITS.excess, NEIGHBOUR_LIMITS.candidate


@njit(cache=True)
def _is_candidate(e, inside, y, x):
    """Higher than the mean of its two x-neighbours and of its two y-neighbours (paper eqs.
    2, 3; a neighbour outside the pan is left out of its mean)."""
    for axis in range(2):
        total = 0.0
        count = 0
        for s in (-1, 1):
            ny = y + s * (axis == 0)
            nx = x + s * (axis == 1)
            if inside[ny, nx]:
                total += e[ny, nx]
                count += 1
        if count > 0 and not e[y, x] > total / count:
            return False
    return True


@njit(cache=True, inline="always")
def _scan_limits(pr, cell, bx, by, cand_limits, find, small):
    """Fill small's target (the drop to each neighbour at exactly the repose slope), relax
    (drops beyond these pass rice) and gate (drops at or below this matter to neither test)."""
    target = small[N_TARGET]
    steep_limits(pr[P_TAN_REPOSE], 0.0, cell, bx, by, target)
    relax_limit = small[N_RELAX]
    gate = small[N_GATE]
    tol = pr[P_TALUS_TOL]
    for k in range(8):
        relax_limit[k] = target[k] * (1.0 + tol)
        gate[k] = min(relax_limit[k], cand_limits[k]) if find else relax_limit[k]


@njit(cache=True, inline="always")
def _cell_excess(e, inside, y, x, cand_limits, find, small):
    """Cell (y, x)'s drops to its 8 neighbours: small's excess[k] = the drop beyond the repose
    slope where it passes rice. Returns (sum of the excesses, sum of their squares, whether
    it is steeper than cand_limits towards some neighbour, the bits k of excess in use)."""
    ev = e[y, x]
    total = 0.0
    total2 = 0.0
    steep = False
    active = 0  # bit k: excess[k] holds a positive excess towards neighbour k
    for k in range(8):
        ny = y + NEIGHBOURS_8[k, 0]
        nx = x + NEIGHBOURS_8[k, 1]
        drop = ev - e[ny, nx]
        if drop <= small[N_GATE, k] or not inside[ny, nx]:
            continue
        if find and drop > cand_limits[k]:
            steep = True
        if drop > small[N_RELAX, k]:
            small[N_EXCESS, k] = drop - small[N_TARGET, k]
            active |= 1 << k
            total += small[N_EXCESS, k]
            total2 += small[N_EXCESS, k] * small[N_EXCESS, k]
    return total, total2, steep, active


@njit(cache=True, inline="always")
def _pass_downhill(h, tracer, delta_h, delta_t, y, x, out, small, active, total, moment_y, moment_x):
    """Cell (y, x) passes `out` of its rice to its neighbours in proportion to their excess.

    Parameters
    ----------
    h, tracer : (H, W) in: heights (m) and tracer (or None). delta_h, delta_t : (H, W) in/out:
    the fluxes. y, x : in, the cell. out : in, the height it gives. small : in, the limits
    whose excess row, active : in, bits k of it in use, and total : in, their sum, are
    `_cell_excess`'s.
    moment_y, moment_x : in, the moments of the fluxes so far (cells x m).

    Returns
    -------
    (moment_y, moment_x) with this cell's fluxes added.
    """
    concentration = 0.0
    if tracer is not None:
        concentration = tracer[y, x] / h[y, x]
    for k in range(8):
        if active & (1 << k) and small[N_EXCESS, k] > 0.0:
            q = out * small[N_EXCESS, k] / total
            moment_y += q * NEIGHBOURS_8[k, 0]
            moment_x += q * NEIGHBOURS_8[k, 1]
            delta_h[y + NEIGHBOURS_8[k, 0], x + NEIGHBOURS_8[k, 1]] += q
            if tracer is not None:
                delta_t[y + NEIGHBOURS_8[k, 0], x + NEIGHBOURS_8[k, 1]] += q * concentration
    delta_h[y, x] -= out
    if tracer is not None:
        delta_t[y, x] -= out * concentration
    return moment_y, moment_x


@njit(cache=True)
def slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand_limits, cand, small):
    """One pass over the field: the slope-limited relaxation's fluxes (Jacobi, 8 neighbours:
    cells steeper than tan(repose) (1 + talus_tolerance) pass rice downhill) and, when
    `cand_limits` has 8 entries, the candidate apexes (cells steeper than cand_limits towards
    a neighbour that pass `_is_candidate`). One scan serves both because most steps have no
    candidate, and then the fluxes are applied as they are.

    Parameters
    ----------
    h, tracer, e, inside : (H, W) in: heights (m), tracer (or None), world elevations, pan cells.
    pr : in, the packed parameter row. cn, bx, by : in, `frame_terms` of the pose. cell : in, m.
    delta_h, delta_t : (H, W) out: the fluxes of rice and of tracer.
    cand_limits : (8,) or (0,) in: the candidates' drops per neighbour (empty: no search).
    cand : (n, 2) out: the candidates' cells. small : (NEIGHBOUR_LIMITS.size, 8) scratch.

    Returns
    -------
    (number of candidates, whether any rice would move, how far the fluxes would move the
    pan's centre of mass (m), the tallest giving column (m)).
    """
    H, W = h.shape
    rate = pr[P_TALUS_RATE]  # talus_rate x collapse speed, per step (pack_params)
    min_h = pr[P_MIN_H]
    find = cand_limits.shape[0] == 8
    _scan_limits(pr, cell, bx, by, cand_limits, find, small)
    delta_h[:, :] = 0.0
    if tracer is not None:
        delta_t[:, :] = 0.0
    moved = False
    n = 0
    volume = 0.0
    moment_y = 0.0
    moment_x = 0.0
    column = 0.0
    for y in range(H):
        for x in range(W):
            if not inside[y, x]:
                continue
            volume += h[y, x]
            if h[y, x] <= min_h:
                continue
            total, total2, steep, active = _cell_excess(e, inside, y, x, cand_limits, find, small)
            if steep and _is_candidate(e, inside, y, x):
                cand[n, 0] = y
                cand[n, 1] = x
                n += 1
            if total <= 0.0:
                continue
            out = rate * total2 / total / (2.0 * cn)
            if out > h[y, x]:
                out = h[y, x]
            moment_y, moment_x = _pass_downhill(h, tracer, delta_h, delta_t, y, x, out, small, active, total,
                                                moment_y, moment_x)  # fmt: skip
            column = max(column, h[y, x])
            moved = True
    shift = cell * math.sqrt(moment_y * moment_y + moment_x * moment_x) / volume if moved else 0.0
    return n, moved, shift, column


@njit(cache=True)
def apply_fluxes(h, tracer, delta_h, delta_t, share=1.0):
    """Add `share` of the fluxes delta_h (and the tracer's delta_t: a cell that gives as much
    rice as it takes, from rice of another tracer content, has a tracer flux alone)."""
    H, W = h.shape
    for y in range(H):
        for x in range(W):
            if delta_h[y, x] != 0.0:
                new_h = h[y, x] + share * delta_h[y, x]
                h[y, x] = new_h if new_h > 0.0 else 0.0
            if tracer is not None and (delta_h[y, x] != 0.0 or delta_t[y, x] != 0.0):
                tracer[y, x] += share * delta_t[y, x]
                if h[y, x] == 0.0:
                    tracer[y, x] = 0.0


_NO_LIMITS = np.empty(0)


@njit(cache=True)
def relax_slopes(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand, small, used, tallest):
    """One Jacobi pass of slope-limited relaxation over 8 neighbours, within what is left of
    the step's gravity reach after `used` m.

    Parameters
    ----------
    h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, small : as `slope_scan`
    takes them (h, tracer in/out: the fluxes are applied; e is read as it stands).
    cand : (n, 2), untouched. used : in, how far this step has moved the centre of mass (m).
    tallest : in, m: the reach is judged on no taller a column than this, the step's first
    scan's (a column may have grown in the step; the bound is on the columns it began with).

    Returns
    -------
    (True if it moved rice, `used` with this pass's move added, the tallest giving column (m)).
    """
    _, moved, shift, column = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, _NO_LIMITS, cand,
                                         small)  # fmt: skip
    column = min(column, tallest)
    if moved:
        moved, used = apply_within_reach(h, tracer, delta_h, delta_t, shift, column, used, pr, cn)
    return moved, used, column


@njit(cache=True)
def apply_within_reach(h, tracer, delta_h, delta_t, shift, column, used, pr, cn):
    """Apply a pass's fluxes (`slope_scan`'s delta_h, delta_t, moving the centre of mass by
    `shift` m) at the share that fits within what is left, after `used` m, of the gravity reach
    of a column `column` m tall. Returns (whether any of them was applied, `used` with this
    move added)."""
    share = gravity_share(shift, column, used, pr, cn)
    if share <= 0.0:
        return False, used
    apply_fluxes(h, tracer, delta_h, delta_t, share)
    return True, used + share * shift
