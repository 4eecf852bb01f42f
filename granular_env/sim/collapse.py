"""Collapse of over-steep rice: the paper's legacy rule (MODEL.md s.3) and its proposed
region collapse (s.4), both conservative and judged on one pan's (H, W) field.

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
   candidate apex, and the region collapse leaves cell-scale steps at its rim.

Slopes are judged in the world frame: elevation e = cos(pitch) cos(roll) h + b(x, y), with
b the bottom plane's height under gravity, against horizontal distances between the bottom
points. The legacy rule works in the pan frame, as the paper's does.

A tracer (any volume-weighted quantity carried by the rice, `tracer = concentration * h`)
moves with every flux, so collapse neither creates nor loses it. Every function also takes
tracer=None: the tracer is then not carried, and numba compiles that case without its work.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .frame import frame_terms, horizontal_distance
from .params import (
    P_BISECT,
    P_COLLAPSE_TOL,
    P_LEGACY_PASSES,
    P_MAX_REGIONS,
    P_MIN_H,
    P_REGION_TRIGGER,
    P_SPEED,
    P_TALUS_RATE,
    P_TALUS_TOL,
    P_TAN_REPOSE,
)

SURFACE_CONE = 0
SURFACE_GAUSSIAN = 1
SURFACES = {"cone": SURFACE_CONE, "gaussian": SURFACE_GAUSSIAN}

_NEIGHBOURS_8 = np.array(
    [[-1, -1], [-1, 0], [-1, 1], [0, -1], [0, 1], [1, -1], [1, 0], [1, 1]], dtype=np.int64
)


@njit(cache=True)
def elevation(h, inside, cn, bx, by, xs, ys, e):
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
        d = horizontal_distance(_NEIGHBOURS_8[k, 0] * cell, _NEIGHBOURS_8[k, 1] * cell, bx, by)
        out[k] = tan_r * d * (1.0 + tol)


@njit(cache=True)
def prune_candidates(e, cand, n, tan_r, cell, bx, by, survivors):
    """Keep candidates inside no higher candidate's cone, highest first; return count."""
    heights = np.empty(n)
    for i in range(n):
        heights[i] = e[cand[i, 0], cand[i, 1]]
    order = np.argsort(-heights, kind="mergesort")
    m = 0
    for i in order:
        qy, qx = cand[i, 0], cand[i, 1]
        eq = heights[i]
        covered = False
        for j in range(m):
            py, px = survivors[j, 0], survivors[j, 1]
            d = horizontal_distance((qy - py) * cell, (qx - px) * cell, bx, by)
            if eq <= e[py, px] - d * tan_r:
                covered = True
                break
        if not covered:
            survivors[m, 0] = qy
            survivors[m, 1] = qx
            m += 1
    return m


@njit(cache=True)
def _heap_push(keys, items, size, key, item):
    """Push onto a max-heap held in keys/items[:size]; return the new size."""
    i = size
    keys[i] = key
    items[i] = item
    while i > 0:
        parent = (i - 1) // 2
        if keys[parent] >= keys[i]:
            break
        keys[parent], keys[i] = keys[i], keys[parent]
        items[parent], items[i] = items[i], items[parent]
        i = parent
    return size + 1


@njit(cache=True)
def _heap_pop(keys, items, size):
    """Pop the max of keys/items[:size]; return (key, item, new size)."""
    key, item = keys[0], items[0]
    size -= 1
    keys[0], items[0] = keys[size], items[size]
    i = 0
    while True:
        left = 2 * i + 1
        if left >= size:
            break
        child = left
        if left + 1 < size and keys[left + 1] > keys[left]:
            child = left + 1
        if keys[i] >= keys[child]:
            break
        keys[child], keys[i] = keys[i], keys[child]
        items[child], items[i] = items[i], items[child]
        i = child
    return key, item, size


@njit(cache=True)
def _join_levels(py, px, h, e, foot, nfoot, f_index, f_dist, tan_r, min_h, level, heap_keys, heap_items,
                 done, done_stamp):
    """For every footprint cell Q, the highest cone apex a at which Q is cut along with P.

    Q stands above the cone of apex a when a < e_Q + tan_r d_Q, and is cut when such cells
    connect it to P (8-neighbours with rice, over the footprint): its level is the best
    path's bottleneck, found by a max-first search (a widest-path Dijkstra). Unreached cells
    keep level -inf. One search serves every bisection step.
    """
    H, W = h.shape
    for i in range(nfoot):
        level[i] = -np.inf
    start = f_index[py, px]
    level[start] = e[py, px]
    size = _heap_push(heap_keys, heap_items, 0, e[py, px], start)
    while size > 0:
        key, i, size = _heap_pop(heap_keys, heap_items, size)
        y, x = foot[i, 0], foot[i, 1]
        if done[y, x] == done_stamp:
            continue
        done[y, x] = done_stamp  # level[i] == key: a cell's first pop carries its best level
        for k in range(8):
            ny = y + _NEIGHBOURS_8[k, 0]
            nx = x + _NEIGHBOURS_8[k, 1]
            if ny < 0 or ny >= H or nx < 0 or nx >= W:
                continue
            j = f_index[ny, nx]
            if j < 0 or done[ny, nx] == done_stamp or h[ny, nx] <= min_h:
                continue
            through = min(key, e[ny, nx] + tan_r * f_dist[j])
            if through > level[j]:  # only improvements enter the heap
                level[j] = through
                size = _heap_push(heap_keys, heap_items, size, through, j)


@njit(cache=True)
def _cut_and_fill(a, nfoot, f_e, f_h, f_dist, level, tan_r, cn):
    """Volumes (height units summed over cells) cut above and filled below cone apex a."""
    cut = 0.0
    fill = 0.0
    for i in range(nfoot):
        gap = (a - tan_r * f_dist[i] - f_e[i]) / cn
        if level[i] > a:
            cut += min(f_h[i], -gap)
        elif gap > 0.0:
            fill += gap
    return cut, fill


@njit(cache=True)
def collapse_region(h, tracer, e, inside, py, px, pr, cn, bx, by, xs, ys, cell, surface, b_min, work):
    """Collapse the cone region of apex (py, px) if R < 1 - tol. Returns True if it did.

    b_min: the lowest bottom elevation in the pan, which bounds how far the cone reaches.
    """
    dist, done, foot, f_index, stamp_box, f_e, f_h, f_dist, level, heap_keys, heap_items = work
    H, W = h.shape
    tan_r = pr[P_TAN_REPOSE]
    min_h = pr[P_MIN_H]
    speed = pr[P_SPEED]
    e_p = e[py, px]
    nfoot = 0
    vp = 0.0
    ve = 0.0
    a_lo = e_p
    # The cone meets the bottom within (e_p - b_min) / tan_r horizontally; a pan distance is
    # at most the horizontal one over sqrt(1 - slope^2). Scan that box only.
    slope2 = min(bx * bx + by * by, 0.999)
    reach = (e_p - b_min) / tan_r / math.sqrt(1.0 - slope2)
    r_cells = int(reach / cell) + 1
    y0, y1 = max(py - r_cells, 0), min(py + r_cells + 1, H)
    x0, x1 = max(px - r_cells, 0), min(px + r_cells + 1, W)
    for y in range(y0, y1):
        for x in range(x0, x1):
            if not inside[y, x]:
                continue
            d = horizontal_distance((y - py) * cell, (x - px) * cell, bx, by)
            dist[y, x] = d
            b = bx * xs[x] + by * ys[y]
            hc = (e_p - tan_r * d - b) / cn
            if hc > 0.0:
                foot[nfoot, 0] = y
                foot[nfoot, 1] = x
                f_index[y, x] = nfoot
                f_e[nfoot] = e[y, x]
                f_h[nfoot] = h[y, x]
                f_dist[nfoot] = d
                nfoot += 1
                vp += hc
                ve += min(h[y, x], hc)
                a_lo = min(a_lo, b + tan_r * d)
    changed = False
    if vp > 0.0 and ve / vp < 1.0 - pr[P_COLLAPSE_TOL]:
        if surface == SURFACE_GAUSSIAN:
            changed = _gaussian_surface(h, tracer, e, py, px, dist, foot, nfoot, speed * (1.0 - ve / vp), cell,
                                        cn, bx, by, xs, ys, min_h)
        else:
            changed = _collapse_to_cone(h, tracer, e, py, px, foot, nfoot, f_index, f_e, f_h, f_dist, level,
                                        heap_keys, heap_items, done, stamp_box, a_lo, e_p, tan_r, cn, min_h,
                                        speed, int(pr[P_BISECT]), bx, by, xs, ys)
    for i in range(nfoot):  # leave the index clean for the next apex
        f_index[foot[i, 0], foot[i, 1]] = -1
    return changed


@njit(cache=True)
def _collapse_to_cone(h, tracer, e, py, px, foot, nfoot, f_index, f_e, f_h, f_dist, level, heap_keys,
                      heap_items, done, stamp_box, a_lo, e_p, tan_r, cn, min_h, speed, steps, bx, by, xs, ys):
    """Relax the region `speed` of the way to the stable cone holding the same rice."""
    stamp_box[0] += 1
    _join_levels(py, px, h, e, foot, nfoot, f_index, f_dist, tan_r, min_h, level, heap_keys, heap_items, done,
                 stamp_box[0])
    lo, hi = a_lo, e_p
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        cut, fill = _cut_and_fill(mid, nfoot, f_e, f_h, f_dist, level, tan_r, cn)
        if cut > fill:
            lo = mid
        else:
            hi = mid
    # The upper end keeps cut <= fill; then move min(cut, fill), scaling both sides by at
    # most 1, so no cell is cut below or filled above the cone even where cut(a) jumps (a
    # thin layer joining the connected set).
    a = hi
    cut, fill = _cut_and_fill(a, nfoot, f_e, f_h, f_dist, level, tan_r, cn)
    if cut <= min_h or fill <= min_h:
        return False
    transfer = speed * min(cut, fill)
    cut_scale = transfer / cut
    fill_scale = transfer / fill
    pooled_tracer = 0.0
    for i in range(nfoot):
        if level[i] <= a:
            continue
        y, x = foot[i, 0], foot[i, 1]
        amount = cut_scale * min(f_h[i], (f_e[i] - (a - tan_r * f_dist[i])) / cn)
        if amount <= 0.0:
            continue
        if tracer is not None:
            moved_tracer = tracer[y, x] * (amount / h[y, x])
            tracer[y, x] -= moved_tracer
            pooled_tracer += moved_tracer
        new_h = h[y, x] - amount
        h[y, x] = new_h if new_h > 0.0 else 0.0
        e[y, x] = cn * h[y, x] + bx * xs[x] + by * ys[y]
    for i in range(nfoot):
        if level[i] > a:
            continue
        gap = (a - tan_r * f_dist[i] - f_e[i]) / cn
        if gap > 0.0:
            y, x = foot[i, 0], foot[i, 1]
            amount = gap * fill_scale
            h[y, x] += amount
            if tracer is not None:
                tracer[y, x] += pooled_tracer * (amount / transfer)
            e[y, x] = cn * h[y, x] + bx * xs[x] + by * ys[y]
    return True


@njit(cache=True)
def _gaussian_surface(h, tracer, e, py, px, dist, foot, nfoot, strength, cell, cn, bx, by, xs, ys,
                      min_h):
    """The paper's surface (fig. 7): narrow Gaussian lowers the peak, wide one raises the skirt."""
    radius = 0.0
    for i in range(nfoot):
        radius = max(radius, dist[foot[i, 0], foot[i, 1]])
    sigma_narrow = cell
    sigma_wide = max(0.5 * radius, 1.5 * cell)
    sum_narrow = 0.0
    sum_wide = 0.0
    for i in range(nfoot):
        d = dist[foot[i, 0], foot[i, 1]]
        sum_narrow += math.exp(-0.5 * (d / sigma_narrow) ** 2)
        sum_wide += math.exp(-0.5 * (d / sigma_wide) ** 2)
    amplitude = strength * h[py, px]
    # no height below zero: the removal amplitude * w_narrow must stay under h everywhere
    for i in range(nfoot):
        y, x = foot[i, 0], foot[i, 1]
        w = math.exp(-0.5 * (dist[y, x] / sigma_narrow) ** 2)
        if w > 0.0:
            amplitude = min(amplitude, h[y, x] / w)
    moved = amplitude * sum_narrow
    if moved <= min_h:
        return False
    pooled_tracer = 0.0
    for i in range(nfoot):
        y, x = foot[i, 0], foot[i, 1]
        amount = amplitude * math.exp(-0.5 * (dist[y, x] / sigma_narrow) ** 2)
        if amount > 0.0 and h[y, x] > 0.0:
            if tracer is not None:
                moved_tracer = tracer[y, x] * min(amount / h[y, x], 1.0)
                tracer[y, x] -= moved_tracer
                pooled_tracer += moved_tracer
            h[y, x] = max(h[y, x] - amount, 0.0)
    for i in range(nfoot):
        y, x = foot[i, 0], foot[i, 1]
        share = math.exp(-0.5 * (dist[y, x] / sigma_wide) ** 2) / sum_wide
        h[y, x] += moved * share
        if tracer is not None:
            tracer[y, x] += pooled_tracer * share
        e[y, x] = cn * h[y, x] + bx * xs[x] + by * ys[y]
    return True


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


@njit(cache=True)
def slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand_limits, cand, small):
    """One pass over the field: the slope-limited relaxation's fluxes into delta_h/delta_t
    (Jacobi, 8 neighbours: cells steeper than tan(repose) (1 + talus_tolerance) pass rice
    downhill) and, when `cand_limits` has 8 entries, the candidate apexes into cand (cells
    steeper than cand_limits towards a neighbour that pass `_is_candidate`). Returns (number
    of candidates, whether any rice would move). One scan serves both because most steps
    have no candidate, and then the fluxes are applied as they are. small: (>= 4, 8) scratch
    (a step allocates nothing)."""
    H, W = h.shape
    tan_r = pr[P_TAN_REPOSE]
    tol = pr[P_TALUS_TOL]
    rate = pr[P_TALUS_RATE]  # talus_rate x collapse speed, per step (pack_params)
    min_h = pr[P_MIN_H]
    find = cand_limits.shape[0] == 8
    target = small[0]  # the drop to each neighbour at exactly the repose slope
    steep_limits(tan_r, 0.0, cell, bx, by, target)
    relax_limit = small[1]  # drops beyond these pass rice
    gate = small[2]  # drops at or below this matter to neither test
    for k in range(8):
        relax_limit[k] = target[k] * (1.0 + tol)
        gate[k] = min(relax_limit[k], cand_limits[k]) if find else relax_limit[k]
    excess = small[3]
    delta_h[:, :] = 0.0
    if tracer is not None:
        delta_t[:, :] = 0.0
    moved = False
    n = 0
    for y in range(H):
        for x in range(W):
            if not inside[y, x] or h[y, x] <= min_h:
                continue
            ev = e[y, x]
            total = 0.0
            total2 = 0.0
            steep = False
            active = 0  # bit k: excess[k] holds a positive excess towards neighbour k
            for k in range(8):
                ny = y + _NEIGHBOURS_8[k, 0]
                nx = x + _NEIGHBOURS_8[k, 1]
                drop = ev - e[ny, nx]
                if drop <= gate[k] or not inside[ny, nx]:
                    continue
                if find and drop > cand_limits[k]:
                    steep = True
                if drop > relax_limit[k]:
                    excess[k] = drop - target[k]
                    active |= 1 << k
                    total += excess[k]
                    total2 += excess[k] * excess[k]
            if steep and _is_candidate(e, inside, y, x):
                cand[n, 0] = y
                cand[n, 1] = x
                n += 1
            if total <= 0.0:
                continue
            out = rate * total2 / total / (2.0 * cn)
            if out > h[y, x]:
                out = h[y, x]
            concentration = 0.0
            if tracer is not None:
                concentration = tracer[y, x] / h[y, x]
            for k in range(8):
                if active & (1 << k) and excess[k] > 0.0:
                    q = out * excess[k] / total
                    delta_h[y + _NEIGHBOURS_8[k, 0], x + _NEIGHBOURS_8[k, 1]] += q
                    if tracer is not None:
                        delta_t[y + _NEIGHBOURS_8[k, 0], x + _NEIGHBOURS_8[k, 1]] += q * concentration
            delta_h[y, x] -= out
            if tracer is not None:
                delta_t[y, x] -= out * concentration
            moved = True
    return n, moved


@njit(cache=True)
def apply_fluxes(h, tracer, delta_h, delta_t):
    H, W = h.shape
    for y in range(H):
        for x in range(W):
            if delta_h[y, x] != 0.0:
                new_h = h[y, x] + delta_h[y, x]
                h[y, x] = new_h if new_h > 0.0 else 0.0
                if tracer is not None:
                    tracer[y, x] += delta_t[y, x]
                    if h[y, x] == 0.0:
                        tracer[y, x] = 0.0


_NO_LIMITS = np.empty(0)


@njit(cache=True)
def relax_slopes(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand, small):
    """One Jacobi pass of slope-limited relaxation over 8 neighbours. Returns True if it moved rice."""
    _, moved = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, _NO_LIMITS, cand,
                          small)  # no limits: cand is not touched
    if moved:
        apply_fluxes(h, tracer, delta_h, delta_t)
    return moved


@njit(cache=True)
def proposed_collapse(h, tracer, e, inside, pr, pitch, roll, xs, ys, cell, surface, cand, survivors,
                      work, delta_h, delta_t, small):
    """Candidates, pruning, region collapses one after another, then slope relaxation.

    The relaxation's fluxes come from the same scan as the candidates; a region collapse
    changes the field, and then the relaxation is judged again on the new field."""
    cn, bx, by = frame_terms(pitch, roll)
    elevation(h, inside, cn, bx, by, xs, ys, e)
    limits = small[4]
    steep_limits(pr[P_TAN_REPOSE], pr[P_REGION_TRIGGER], cell, bx, by, limits)
    n, moved = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, limits, cand, small)
    collapsed = False
    if n > 0:
        b_min = np.inf
        for y in range(h.shape[0]):
            for x in range(h.shape[1]):
                if inside[y, x]:
                    b_min = min(b_min, bx * xs[x] + by * ys[y])
        m = prune_candidates(e, cand, n, pr[P_TAN_REPOSE], cell, bx, by, survivors)
        for i in range(min(m, int(pr[P_MAX_REGIONS]))):  # the lower apexes wait for the next step
            if collapse_region(h, tracer, e, inside, survivors[i, 0], survivors[i, 1], pr, cn, bx, by,
                               xs, ys, cell, surface, b_min, work):
                collapsed = True
    if collapsed:
        moved = relax_slopes(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand, small)
    elif moved:
        apply_fluxes(h, tracer, delta_h, delta_t)
    return collapsed or moved


@njit(cache=True)
def _level(h, tracer, ys, xs, count):
    total = 0.0
    total_t = 0.0
    for i in range(count):
        total += h[ys[i], xs[i]]
        if tracer is not None:
            total_t += tracer[ys[i], xs[i]]
    for i in range(count):
        h[ys[i], xs[i]] = total / count
        if tracer is not None:
            tracer[ys[i], xs[i]] = total_t / count


@njit(cache=True)
def legacy_collapse(h, tracer, inside, pr, centre_y, centre_x, cell):
    """The paper's rule (s.3): sequential row-major passes, levelling towards the centre.

    Threshold T = tan(repose) * cell. Returns True if any cell changed.
    """
    H, W = h.shape
    threshold = pr[P_TAN_REPOSE] * cell
    ys = np.empty(3, dtype=np.int64)
    xs = np.empty(3, dtype=np.int64)
    changed = False
    for _ in range(int(pr[P_LEGACY_PASSES])):
        for y in range(H):
            for x in range(W):
                if not inside[y, x]:
                    continue
                ys[0] = y
                xs[0] = x
                count = 1
                for along_x in (True, False):  # the neighbour one cell towards the centre on each axis
                    offset = x - centre_x if along_x else y - centre_y
                    if abs(offset) < 1.0:
                        continue
                    step = -1 if offset > 0 else 1
                    ny, nx = (y, x + step) if along_x else (y + step, x)
                    if inside[ny, nx] and h[y, x] - h[ny, nx] > threshold:
                        ys[count] = ny
                        xs[count] = nx
                        count += 1
                if count > 1:
                    _level(h, tracer, ys, xs, count)
                    changed = True
    return changed


@njit(cache=True)
def spill_over_wall(h, tracer, wall_cells, wall_height):
    """Rice above the wall at the wall cells (n, 2) leaves the pan. Returns (height-sum,
    tracer) spilled."""
    spilled = 0.0
    spilled_t = 0.0
    for i in range(wall_cells.shape[0]):
        y, x = wall_cells[i, 0], wall_cells[i, 1]
        if h[y, x] > wall_height:
            excess = h[y, x] - wall_height
            t = 0.0
            if tracer is not None:
                t = tracer[y, x] * excess / h[y, x]
                tracer[y, x] -= t
            h[y, x] = wall_height
            spilled += excess
            spilled_t += t
    return spilled, spilled_t
