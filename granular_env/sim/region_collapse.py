"""The proposed collapse of one apex region.

sim/collapse.py, steps 3-4: judge R = Ve / VP over its cone's footprint, find the deformation
surface (the stable cone holding the same rice, or the paper's Gaussians), and accumulate its
cuts and fills, applied for all regions at once (`apply_accumulated`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .apex_regions import distance_to_region
from .frame import NEIGHBOURS_8
from .heap import heap_pop, heap_push
from .params import P_BISECT, P_COLLAPSE_TOL, P_DT, P_G, P_MIN_H, P_SPEED, P_TAN_REPOSE
from .workspace import (
    R_ACC_CUT,
    R_ACC_FILL,
    R_ACC_FILL_T,
    R_BND_CELLS,
    R_BND_START,
    R_CELLS,
    R_CUT,
    R_FILL,
    R_START,
    R_TOP,
    W_DIST,
    W_DONE,
    W_F_DIST,
    W_F_E,
    W_F_H,
    W_F_INDEX,
    W_FOOT,
    W_HEAP_ITEMS,
    W_HEAP_KEYS,
    W_LEVEL,
    W_REGIONS,
    W_STAMP,
)

SURFACE_CONE = 0
SURFACE_GAUSSIAN = 1
SURFACES = {"cone": SURFACE_CONE, "gaussian": SURFACE_GAUSSIAN}


@njit(cache=True)
def _join_levels(r, work, h, e, nfoot, tan_r, min_h, done_stamp):
    """For every footprint cell Q, the highest cone apex a at which Q is cut along with the
    apex region r.

    Q stands above the cone of apex a when a < e_Q + tan_r d_Q, and is cut when such cells
    connect it to the region (8-neighbours with rice, over the footprint): its level is the
    best path's bottleneck, found by a max-first search (a widest-path Dijkstra) started
    from the region's boundary cells. Unreached cells keep level -inf. One search serves
    every bisection step. work: the collapse's work tuple (workspace.W_*); fills its level.
    """
    done, foot, f_index, f_dist, level = work[W_DONE], work[W_FOOT], work[W_F_INDEX], work[W_F_DIST], work[W_LEVEL]
    heap_keys, heap_items, regions = work[W_HEAP_KEYS], work[W_HEAP_ITEMS], work[W_REGIONS]
    bnd_cells, bnd_start = regions[R_BND_CELLS], regions[R_BND_START]
    H, W = h.shape
    for i in range(nfoot):
        level[i] = -np.inf
    size = 0
    for j in range(bnd_start[r], bnd_start[r + 1]):
        start = f_index[bnd_cells[j, 0], bnd_cells[j, 1]]
        ey = e[bnd_cells[j, 0], bnd_cells[j, 1]]
        level[start] = ey
        size = heap_push(heap_keys, heap_items, size, ey, start)
    while size > 0:
        key, i, size = heap_pop(heap_keys, heap_items, size)
        y, x = foot[i, 0], foot[i, 1]
        if done[y, x] == done_stamp:
            continue
        done[y, x] = done_stamp  # level[i] == key: a cell's first pop carries its best level
        for k in range(8):
            ny = y + NEIGHBOURS_8[k, 0]
            nx = x + NEIGHBOURS_8[k, 1]
            if ny < 0 or ny >= H or nx < 0 or nx >= W:
                continue
            j = f_index[ny, nx]
            if j < 0 or done[ny, nx] == done_stamp or h[ny, nx] <= min_h:
                continue
            through = min(key, e[ny, nx] + tan_r * f_dist[j])
            if through > level[j]:  # only improvements enter the heap
                level[j] = through
                size = heap_push(heap_keys, heap_items, size, through, j)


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
def gravity_share(shift, column, used, pr, cn):
    """The share of a move of the centre of mass by `shift` (m) that fits, with `used` already
    moved this step, within the gravity reach of a column `column` m tall."""
    room = gravity_reach(pr[P_DT], pr[P_G], cn * column) - used
    if shift <= room:
        return 1.0
    return max(room, 0.0) / shift


@njit(cache=True)
def _region_box(r, regions, H, W):
    """(y_lo, y_hi, x_lo, x_hi), inclusive: the rows and columns region r's cells span."""
    reg_cells, reg_start = regions[R_CELLS], regions[R_START]
    y_lo, y_hi, x_lo, x_hi = H, -1, W, -1
    for j in range(reg_start[r], reg_start[r + 1]):
        y_lo = min(y_lo, reg_cells[j, 0])
        y_hi = max(y_hi, reg_cells[j, 0])
        x_lo = min(x_lo, reg_cells[j, 1])
        x_hi = max(x_hi, reg_cells[j, 1])
    return y_lo, y_hi, x_lo, x_hi


@njit(cache=True)
def _footprint(h, e, inside, r, work, e_p, tan_r, cn, bx, by, xs, ys, cell, b_min):
    """The footprint of region r's cone of apex elevation e_p: the pan cells it stands over.

    Parameters
    ----------
    h, e, inside : (H, W) in: heights (m), world elevations, pan cells. r : in, the region.
    work : in/out, the collapse's work tuple (workspace.W_*): fills the footprint's cells,
    their index, elevations, heights and distances, and the distance grid.
    e_p : in, the apex elevation (m). tan_r : in, tan(repose). cn, bx, by : in, `frame_terms`.
    xs, ys : (W,), (H,) in: cell centres, m. cell : in, m. b_min : in, the lowest bottom (m).

    Returns
    -------
    (footprint cells, the cone's volume VP, the rice's volume under it Ve (both in cell
    heights), the lowest apex the bisection need try).
    """
    dist, foot, f_index = work[W_DIST], work[W_FOOT], work[W_F_INDEX]
    f_e, f_h, f_dist, regions = work[W_F_E], work[W_F_H], work[W_F_DIST], work[W_REGIONS]
    H, W = h.shape
    y_lo, y_hi, x_lo, x_hi = _region_box(r, regions, H, W)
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
    return nfoot, vp, ve, a_lo


@njit(cache=True)
def collapse_region(h, tracer, e, inside, r, pr, cn, bx, by, xs, ys, cell, surface, b_min, work):
    """Judge apex region r on the field as it stood before this step's collapses and, if
    R < 1 - tol, add its surface (the cuts and the fills, and the tracer they carry) to the
    accumulators, so regions do not depend on the order they are taken in. The cone rises at
    tan(repose) from the region (distances from its nearest cell), so a flat top collapses
    as one apex.

    Parameters
    ----------
    h, tracer, e, inside : (H, W) in: heights (m), tracer (or None), elevations, pan cells.
    r : in, the region. pr : in, the packed parameter row. cn, bx, by : in, `frame_terms`.
    xs, ys : (W,), (H,) in: cell centres, m. cell : in, m. surface : in, a SURFACES value.
    b_min : in, the lowest bottom elevation in the pan (m), which bounds the cone's reach.
    work : in/out, the collapse's work tuple (workspace.W_*): adds to its accumulators.

    Returns
    -------
    True if it added anything.
    """
    foot, f_index = work[W_FOOT], work[W_F_INDEX]
    tan_r = pr[P_TAN_REPOSE]
    min_h = pr[P_MIN_H]
    speed = pr[P_SPEED]
    e_p = work[W_REGIONS][R_TOP][r]
    nfoot, vp, ve, a_lo = _footprint(h, e, inside, r, work, e_p, tan_r, cn, bx, by, xs, ys, cell, b_min)
    changed = False
    if vp > 0.0 and ve / vp < 1.0 - pr[P_COLLAPSE_TOL]:
        if surface == SURFACE_GAUSSIAN:
            changed = _gaussian_amounts(h, r, work, nfoot, speed * (1.0 - ve / vp), cell, min_h)
        else:
            changed = _cone_amounts(h, e, r, work, nfoot, a_lo, e_p, tan_r, cn, min_h, speed, int(pr[P_BISECT]))
        if changed:
            _accumulate(h, tracer, r, work, nfoot, xs, ys, cn, pr)
    for i in range(nfoot):  # leave the index clean for the next apex
        f_index[foot[i, 0], foot[i, 1]] = -1
    return changed


@njit(cache=True)
def _cone_amounts(h, e, r, work, nfoot, a_lo, e_p, tan_r, cn, min_h, speed, steps):
    """Cuts and fills (the regions' cut and fill over the footprint) that relax region r
    `speed` of the way to the stable cone holding the same rice, its apex found by `steps`
    bisection steps between a_lo and e_p.

    Parameters
    ----------
    h, e : (H, W) in: heights (m) and elevations. r : in, the region. work : in/out, the
    collapse's work tuple (workspace.W_*) with `_footprint`'s nfoot cells: fills the cuts
    and fills. a_lo, e_p : in, the apex's bracket (m). tan_r : in, tan(repose).
    cn : in, cos(pitch) cos(roll). min_h : in, m. speed : in, the share of the way. steps : in.

    Returns
    -------
    False if the region moves no rice.
    """
    stamp_box, f_e, f_h, f_dist, level = work[W_STAMP], work[W_F_E], work[W_F_H], work[W_F_DIST], work[W_LEVEL]
    cut_f, fill_f = work[W_REGIONS][R_CUT], work[W_REGIONS][R_FILL]
    stamp_box[0] += 1
    _join_levels(r, work, h, e, nfoot, tan_r, min_h, stamp_box[0])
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
def _gaussian_amounts(h, r, work, nfoot, strength, cell, min_h):
    """The paper's surface (fig. 7) as cuts and fills: a narrow Gaussian lowers the apex
    region, a wide one raises the skirt (distances from the region). Returns False if none."""
    dist, foot, f_h, regions = work[W_DIST], work[W_FOOT], work[W_F_H], work[W_REGIONS]
    reg_cells, reg_start, cut_f, fill_f = regions[R_CELLS], regions[R_START], regions[R_CUT], regions[R_FILL]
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
def _accumulate(h, tracer, r, work, nfoot, xs, ys, cn, pr):
    """Add region r's cuts and fills to the accumulators, scaled down where they would move
    the heap's centre of mass (the rice over the footprint) farther in this step than
    gravity could (`gravity_reach` of the apex's column height). The tracer leaves a cut
    cell at its concentration before the step and is shared among the fills like the rice."""
    foot, f_h, regions = work[W_FOOT], work[W_F_H], work[W_REGIONS]
    reg_cells, reg_start = regions[R_CELLS], regions[R_START]
    acc_cut, acc_fill, acc_fill_t = regions[R_ACC_CUT], regions[R_ACC_FILL], regions[R_ACC_FILL_T]
    cut_f, fill_f = regions[R_CUT], regions[R_FILL]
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
    then clear the accumulators and bring e up to date.

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (or None). inside : (H, W) bool, in.
    pr : in, the packed parameter row. cn, bx, by : in, `frame_terms` of the pose.
    xs, ys : (W,), (H,) in: cell centres, m. e : (H, W) in/out: world elevations.
    regions : in/out, the regions' tuple (workspace.R_*): its accumulators are cleared.

    Returns
    -------
    How far it moved the centre of mass (m).
    """
    acc_cut, acc_fill, acc_fill_t = regions[R_ACC_CUT], regions[R_ACC_FILL], regions[R_ACC_FILL_T]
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
