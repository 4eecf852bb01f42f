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
    P_DT,
    P_G,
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


TIE = 1e-10  # m: elevations this close are one plateau (far above rounding, far below a grain)


@njit(cache=True)
def find_apex_regions(h, e, inside, cand, n, min_h, regions):
    """Group the candidates into apex regions and return how many: a candidate's region is
    its plateau, the 8-connected cells with rice whose elevation ties with its own (within
    TIE), so a flat top is one apex whatever cell of it the scan met first. Fills label
    (cell -> region), the regions' cells, their boundary cells (those with an 8-neighbour
    outside the region: the nearest region cell to any outside point is one of them), their
    top elevations and centroids (cells); `clear_regions` resets label."""
    label, reg_cells, reg_start, bnd_cells, bnd_start, reg_e = regions[:6]
    reg_centre = regions[11]
    H, W = h.shape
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
                ny = y + _NEIGHBOURS_8[k, 0]
                nx = x + _NEIGHBOURS_8[k, 1]
                if (label[ny, nx] < 0 and inside[ny, nx] and h[ny, nx] > min_h
                        and abs(e[ny, nx] - e0) <= TIE):
                    label[ny, nx] = nreg
                    reg_cells[ncell, 0] = ny
                    reg_cells[ncell, 1] = nx
                    ncell += 1
                    top = max(top, e[ny, nx])
        for j in range(first, ncell):
            y, x = reg_cells[j, 0], reg_cells[j, 1]
            for k in range(8):
                if label[y + _NEIGHBOURS_8[k, 0], x + _NEIGHBOURS_8[k, 1]] != nreg:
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
        nreg += 1
        reg_start[nreg] = ncell
        bnd_start[nreg] = nbnd
    return nreg


@njit(cache=True)
def clear_regions(nreg, regions):
    label, reg_cells, reg_start = regions[0], regions[1], regions[2]
    for j in range(reg_start[nreg]):
        label[reg_cells[j, 0], reg_cells[j, 1]] = -1


@njit(cache=True)
def distance_to_region(y, x, r, regions, cell, bx, by):
    """Horizontal distance from cell (y, x) to region r's nearest cell (0 inside it)."""
    label, bnd_cells, bnd_start = regions[0], regions[3], regions[4]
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
    bnd_cells, bnd_start, reg_e = regions[3], regions[4], regions[5]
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


@njit(cache=True)
def _heap_push(keys, items, size, key, item):
    """Push onto a max-heap held in keys/items[:size]; return the new size (the heap is
    left as it is when full: the search then misses an improvement, never an array end)."""
    if size >= keys.shape[0]:
        return size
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
def _join_levels(r, regions, h, e, foot, nfoot, f_index, f_dist, tan_r, min_h, level, heap_keys, heap_items,
                 done, done_stamp):
    """For every footprint cell Q, the highest cone apex a at which Q is cut along with the
    apex region r.

    Q stands above the cone of apex a when a < e_Q + tan_r d_Q, and is cut when such cells
    connect it to the region (8-neighbours with rice, over the footprint): its level is the
    best path's bottleneck, found by a max-first search (a widest-path Dijkstra) started
    from the region's boundary cells. Unreached cells keep level -inf. One search serves
    every bisection step.
    """
    bnd_cells, bnd_start = regions[3], regions[4]
    H, W = h.shape
    for i in range(nfoot):
        level[i] = -np.inf
    size = 0
    for j in range(bnd_start[r], bnd_start[r + 1]):
        start = f_index[bnd_cells[j, 0], bnd_cells[j, 1]]
        ey = e[bnd_cells[j, 0], bnd_cells[j, 1]]
        level[start] = ey
        size = _heap_push(heap_keys, heap_items, size, ey, start)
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
def gravity_reach(dt, g, height):
    """The farthest gravity carries rice in one step dt from a fall of `height` (m):
    1/2 g dt^2 + sqrt(2 g H) dt, the bound on how far a collapse moves a heap's centre of mass."""
    return 0.5 * g * dt * dt + math.sqrt(2.0 * g * max(height, 0.0)) * dt


@njit(cache=True)
def collapse_region(h, tracer, e, inside, r, pr, cn, bx, by, xs, ys, cell, surface, b_min, work):
    """Judge apex region r on the field as it stood before this step's collapses and, if
    R < 1 - tol, add its surface (the cuts and the fills, and the tracer they carry) to the
    accumulators, so regions do not depend on the order they are taken in. Returns True if
    it added anything.

    The cone rises at tan(repose) from the region (distances from its nearest cell), so a
    flat top collapses as one apex. b_min: the lowest bottom elevation in the pan, which
    bounds how far the cone reaches.
    """
    dist, done, foot, f_index, stamp_box, f_e, f_h, f_dist, level, heap_keys, heap_items, regions = work
    reg_cells, reg_start, reg_e = regions[1], regions[2], regions[5]
    H, W = h.shape
    tan_r = pr[P_TAN_REPOSE]
    min_h = pr[P_MIN_H]
    speed = pr[P_SPEED]
    e_p = reg_e[r]
    y_lo, y_hi, x_lo, x_hi = H, -1, W, -1
    for j in range(reg_start[r], reg_start[r + 1]):
        y_lo = min(y_lo, reg_cells[j, 0])
        y_hi = max(y_hi, reg_cells[j, 0])
        x_lo = min(x_lo, reg_cells[j, 1])
        x_hi = max(x_hi, reg_cells[j, 1])
    nfoot = 0
    vp = 0.0
    ve = 0.0
    a_lo = e_p
    # The cone meets the bottom within (e_p - b_min) / tan_r horizontally; a pan distance is
    # at most the horizontal one over sqrt(1 - slope^2). Scan that box only.
    slope2 = min(bx * bx + by * by, 0.999)
    reach = (e_p - b_min) / tan_r / math.sqrt(1.0 - slope2)
    r_cells = int(reach / cell) + 1
    for y in range(max(y_lo - r_cells, 0), min(y_hi + r_cells + 1, H)):
        for x in range(max(x_lo - r_cells, 0), min(x_hi + r_cells + 1, W)):
            if not inside[y, x]:
                continue
            d = distance_to_region(y, x, r, regions, cell, bx, by)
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
            changed = _gaussian_amounts(h, r, regions, dist, foot, nfoot, f_h, speed * (1.0 - ve / vp), cell,
                                        min_h)
        else:
            changed = _cone_amounts(h, e, r, regions, foot, nfoot, f_index, f_e, f_h, f_dist, level, heap_keys,
                                    heap_items, done, stamp_box, a_lo, e_p, tan_r, cn, min_h, speed,
                                    int(pr[P_BISECT]))
        if changed:
            _accumulate(h, tracer, r, regions, foot, nfoot, f_h, xs, ys, cn, pr)
    for i in range(nfoot):  # leave the index clean for the next apex
        f_index[foot[i, 0], foot[i, 1]] = -1
    return changed


@njit(cache=True)
def _cone_amounts(h, e, r, regions, foot, nfoot, f_index, f_e, f_h, f_dist, level, heap_keys, heap_items, done,
                  stamp_box, a_lo, e_p, tan_r, cn, min_h, speed, steps):
    """Cuts and fills (regions' cut_f, fill_f over the footprint) that relax the region
    `speed` of the way to the stable cone holding the same rice. Returns False if none."""
    cut_f, fill_f = regions[9], regions[10]
    stamp_box[0] += 1
    _join_levels(r, regions, h, e, foot, nfoot, f_index, f_dist, tan_r, min_h, level, heap_keys, heap_items, done,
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
    for i in range(nfoot):
        gap = (a - tan_r * f_dist[i] - f_e[i]) / cn
        cut_f[i] = 0.0
        fill_f[i] = 0.0
        if level[i] > a:
            cut_f[i] = cut_scale * max(min(f_h[i], -gap), 0.0)
        elif gap > 0.0:
            fill_f[i] = gap * fill_scale
    return True


@njit(cache=True)
def _gaussian_amounts(h, r, regions, dist, foot, nfoot, f_h, strength, cell, min_h):
    """The paper's surface (fig. 7) as cuts and fills: a narrow Gaussian lowers the apex
    region, a wide one raises the skirt (distances from the region). Returns False if none."""
    reg_cells, reg_start, cut_f, fill_f = regions[1], regions[2], regions[9], regions[10]
    radius = 0.0
    for i in range(nfoot):
        radius = max(radius, dist[foot[i, 0], foot[i, 1]])
    sigma_narrow = cell
    sigma_wide = max(0.5 * radius, 1.5 * cell)
    sum_wide = 0.0
    for i in range(nfoot):
        sum_wide += math.exp(-0.5 * (dist[foot[i, 0], foot[i, 1]] / sigma_wide) ** 2)
    apex_h = 0.0
    for j in range(reg_start[r], reg_start[r + 1]):
        apex_h += h[reg_cells[j, 0], reg_cells[j, 1]]
    amplitude = strength * apex_h / (reg_start[r + 1] - reg_start[r])
    # no height below zero: the removal amplitude * w_narrow must stay under h everywhere
    for i in range(nfoot):
        w = math.exp(-0.5 * (dist[foot[i, 0], foot[i, 1]] / sigma_narrow) ** 2)
        if w > 0.0:
            amplitude = min(amplitude, f_h[i] / w)
    moved = 0.0
    for i in range(nfoot):
        cut_f[i] = amplitude * math.exp(-0.5 * (dist[foot[i, 0], foot[i, 1]] / sigma_narrow) ** 2)
        moved += cut_f[i]
    if moved <= min_h:
        return False
    for i in range(nfoot):
        fill_f[i] = moved * math.exp(-0.5 * (dist[foot[i, 0], foot[i, 1]] / sigma_wide) ** 2) / sum_wide
    return True


@njit(cache=True)
def _accumulate(h, tracer, r, regions, foot, nfoot, f_h, xs, ys, cn, pr):
    """Add region r's cuts and fills to the accumulators, scaled down where they would move
    the heap's centre of mass (the rice over the footprint) farther in this step than
    gravity could (`gravity_reach` of the apex's column height). The tracer leaves a cut
    cell at its concentration before the step and is shared among the fills like the rice."""
    reg_cells, reg_start = regions[1], regions[2]
    acc_cut, acc_fill, acc_fill_t, cut_f, fill_f = regions[6], regions[7], regions[8], regions[9], regions[10]
    body = 0.0
    moment_y = 0.0
    moment_x = 0.0
    moved = 0.0
    filled = 0.0
    for i in range(nfoot):
        y, x = foot[i, 0], foot[i, 1]
        body += f_h[i]
        net = fill_f[i] - cut_f[i]
        moment_y += net * ys[y]
        moment_x += net * xs[x]
        moved += cut_f[i]
        filled += fill_f[i]
    column = 0.0
    for j in range(reg_start[r], reg_start[r + 1]):
        column = max(column, h[reg_cells[j, 0], reg_cells[j, 1]])
    shift = math.sqrt(moment_y * moment_y + moment_x * moment_x) / body
    limit = gravity_reach(pr[P_DT], pr[P_G], cn * column)
    scale = min(1.0, limit / shift) if shift > 0.0 else 1.0
    pooled_tracer = 0.0
    for i in range(nfoot):
        y, x = foot[i, 0], foot[i, 1]
        if cut_f[i] > 0.0:
            acc_cut[y, x] += scale * cut_f[i]
            if tracer is not None:
                pooled_tracer += tracer[y, x] * (scale * cut_f[i] / h[y, x])
    for i in range(nfoot):
        if fill_f[i] > 0.0:
            y, x = foot[i, 0], foot[i, 1]
            acc_fill[y, x] += scale * fill_f[i]
            if tracer is not None:
                acc_fill_t[y, x] += pooled_tracer * (fill_f[i] / filled)


@njit(cache=True)
def apply_accumulated(h, tracer, inside, pr, cn, bx, by, xs, ys, e, regions):
    """Apply the regions' summed cuts and fills at once, all scaled alike (each region
    conserves its own rice, so the sum does) by the largest share at which no cell is cut
    below zero and the pan's centre of mass moves no farther than gravity could carry the
    tallest collapsing column (regions whose heaps overlap would otherwise add their moves);
    then clear the accumulators and bring e up to date. Returns how far it moved the centre
    of mass (m)."""
    acc_cut, acc_fill, acc_fill_t = regions[6], regions[7], regions[8]
    H, W = h.shape
    share = 1.0
    total = 0.0
    moment_y = 0.0
    moment_x = 0.0
    column = 0.0
    for y in range(H):
        for x in range(W):
            total += h[y, x]
            cut = acc_cut[y, x]
            if cut > 0.0:
                column = max(column, h[y, x])
                if cut > h[y, x]:
                    share = min(share, h[y, x] / cut)
            net = acc_fill[y, x] - cut
            moment_y += net * ys[y]
            moment_x += net * xs[x]
    shift = math.sqrt(moment_y * moment_y + moment_x * moment_x) / total if total > 0.0 else 0.0
    share = min(share, gravity_share(shift, column, 0.0, pr, cn))
    for y in range(H):
        for x in range(W):
            cut = acc_cut[y, x]
            fill = acc_fill[y, x]
            if cut == 0.0 and fill == 0.0:
                continue
            old = h[y, x]
            new_h = old + share * (fill - cut)
            h[y, x] = new_h if new_h > 0.0 else 0.0
            if tracer is not None:
                lost = tracer[y, x] * (share * cut / old) if cut > 0.0 else 0.0
                tracer[y, x] += share * acc_fill_t[y, x] - lost
                if h[y, x] == 0.0:
                    tracer[y, x] = 0.0
            acc_cut[y, x] = 0.0
            acc_fill[y, x] = 0.0
            acc_fill_t[y, x] = 0.0
            e[y, x] = cn * h[y, x] + bx * xs[x] + by * ys[y]
    return share * shift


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
    of candidates, whether any rice would move, how far the fluxes would move the pan's
    centre of mass (m), the tallest giving column (m)). One scan serves both because most steps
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
                    moment_y += q * _NEIGHBOURS_8[k, 0]
                    moment_x += q * _NEIGHBOURS_8[k, 1]
                    delta_h[y + _NEIGHBOURS_8[k, 0], x + _NEIGHBOURS_8[k, 1]] += q
                    if tracer is not None:
                        delta_t[y + _NEIGHBOURS_8[k, 0], x + _NEIGHBOURS_8[k, 1]] += q * concentration
            delta_h[y, x] -= out
            if tracer is not None:
                delta_t[y, x] -= out * concentration
            column = max(column, h[y, x])
            moved = True
    shift = cell * math.sqrt(moment_y * moment_y + moment_x * moment_x) / volume if moved else 0.0
    return n, moved, shift, column


@njit(cache=True)
def apply_fluxes(h, tracer, delta_h, delta_t, share=1.0):
    """Add `share` of the fluxes delta_h (and the tracer's delta_t)."""
    H, W = h.shape
    for y in range(H):
        for x in range(W):
            if delta_h[y, x] != 0.0:
                new_h = h[y, x] + share * delta_h[y, x]
                h[y, x] = new_h if new_h > 0.0 else 0.0
                if tracer is not None:
                    tracer[y, x] += share * delta_t[y, x]
                    if h[y, x] == 0.0:
                        tracer[y, x] = 0.0


_NO_LIMITS = np.empty(0)


@njit(cache=True)
def gravity_share(shift, column, used, pr, cn):
    """The share of a move of the centre of mass by `shift` (m) that fits, with `used` already
    moved this step, within the gravity reach of a column `column` m tall."""
    room = gravity_reach(pr[P_DT], pr[P_G], cn * column) - used
    if shift <= room:
        return 1.0
    return max(room, 0.0) / shift


@njit(cache=True)
def relax_slopes(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand, small, used):
    """One Jacobi pass of slope-limited relaxation over 8 neighbours, within what is left of
    the step's gravity reach after `used` m. Returns True if it moved rice."""
    _, moved, shift, column = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t,
                                         _NO_LIMITS, cand, small)  # no limits: cand is not touched
    if moved:
        apply_fluxes(h, tracer, delta_h, delta_t, gravity_share(shift, column, used, pr, cn))
    return moved


@njit(cache=True)
def proposed_collapse(h, tracer, e, inside, pr, pitch, roll, xs, ys, cell, surface, cand, survivors,
                      work, delta_h, delta_t, small):
    """Candidates, apex regions, pruning, the region collapses (all judged on the field as it
    stood, applied at once), then slope relaxation.

    The relaxation's fluxes come from the same scan as the candidates; a region collapse
    changes the field, and then the relaxation is judged again on the new field. At most
    max_regions_per_step regions collapse per step, highest first, and with the last one
    every region tied with it, so no tie is broken by the order of the scan."""
    regions = work[11]
    cn, bx, by = frame_terms(pitch, roll)
    elevation(h, inside, cn, bx, by, xs, ys, e)
    limits = small[4]
    steep_limits(pr[P_TAN_REPOSE], pr[P_REGION_TRIGGER], cell, bx, by, limits)
    n, moved, shift, column = slope_scan(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, limits,
                                         cand, small)
    collapsed = False
    used = 0.0
    if n > 0:
        b_min = np.inf
        for y in range(h.shape[0]):
            for x in range(h.shape[1]):
                if inside[y, x]:
                    b_min = min(b_min, bx * xs[x] + by * ys[y])
        nreg = find_apex_regions(h, e, inside, cand, n, pr[P_MIN_H], regions)
        keep = survivors[:, 0]
        m = prune_regions(nreg, regions, pr[P_TAN_REPOSE], cell, bx, by, keep)
        reg_e = regions[5]
        count = min(m, int(pr[P_MAX_REGIONS]))  # the lower apexes wait for the next step
        while count < m and reg_e[keep[count]] >= reg_e[keep[count - 1]] - TIE:
            count += 1
        for i in range(count):
            if collapse_region(h, tracer, e, inside, keep[i], pr, cn, bx, by, xs, ys, cell, surface, b_min, work):
                collapsed = True
        clear_regions(nreg, regions)
        if collapsed:
            used = apply_accumulated(h, tracer, inside, pr, cn, bx, by, xs, ys, e, regions)
    if collapsed:
        moved = relax_slopes(h, tracer, e, inside, pr, cn, bx, by, cell, delta_h, delta_t, cand, small, used)
    elif moved:
        apply_fluxes(h, tracer, delta_h, delta_t, gravity_share(shift, column, 0.0, pr, cn))
    return collapsed or moved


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
