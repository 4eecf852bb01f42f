"""The flow's volume: moved across the faces each sub-step, limited to what each cell holds.

sim/transport_flow.py has the model and the scheme (its step 3); sim/flow_faces.py makes the
face velocities and rolling fluxes that move it. The kernels compile with NumPy's error model
(flow_faces.py says why): every division here is guarded by a test of its divisor."""

from __future__ import annotations

from numba import njit

from .packed import FLUX_GRIDS, OVER_GRIDS
from .spill import is_wall_cell, take_over_wall

FLUX_VOLUME, FLUX_TRACER = FLUX_GRIDS.volume, FLUX_GRIDS.tracer
OVER_HEIGHT, OVER_TRACER = OVER_GRIDS.height, OVER_GRIDS.tracer
LO, HI = 0, 1  # a row's span in `spans` (`rice_rows`) and its marked cells' in `marks`


@njit(cache=True, error_model="numpy")
def _face_flux(h, u, y, x, dy, dx, c):
    """Upwind flux across the face at (y, x) of velocity u (cell-heights, signed)."""
    if u > 0.0:
        return u * c * h[y, x]
    if u < 0.0:
        return u * c * h[y + dy, x + dx]
    return 0.0


@njit(cache=True, error_model="numpy")
def _raw_fluxes(h, vel, flux, out_sum, c, band, spans):
    """flux[0:2] += every face's upwind flux (velocity x upwind height x c = dts / cell, in
    cell-heights, on top of the rolling flux already there); out_sum = each cell's outflow."""
    y0, y1 = band
    H, W = h.shape
    for y in range(y0, y1):
        for x in range(int(spans[y, LO]), int(spans[y, HI])):
            out_sum[y, x] = 0.0
    for y in range(y0, y1):
        for x in range(int(spans[y, LO]), int(spans[y, HI])):
            q0 = _face_flux(h, vel[0, y, x], y, x, 1, 0, c) + flux[0, y, x] if y < H - 1 else 0.0
            q1 = _face_flux(h, vel[1, y, x], y, x, 0, 1, c) + flux[1, y, x] if x < W - 1 else 0.0
            flux[0, y, x] = q0
            flux[1, y, x] = q1
            if q0 > 0.0:
                out_sum[y, x] += q0
            elif q0 < 0.0:
                out_sum[y + 1, x] -= q0
            if q1 > 0.0:
                out_sum[y, x] += q1
            elif q1 < 0.0:
                out_sum[y, x + 1] -= q1


@njit(cache=True, error_model="numpy")
def _limit_fluxes(h, tracer, flux, out_sum, film, band, spans):
    """Scale each cell's outflows to what it holds (all of it when less than `film` would
    stay), and give the tracer its share, read from the old heights. Returns the limited
    fluxes' sums per axis (cell-heights moved along +y and +x)."""
    y0, y1 = band
    for y in range(y0, y1):
        for x in range(int(spans[y, LO]), int(spans[y, HI])):
            s = out_sum[y, x]
            out_sum[y, x] = h[y, x] / s if s > 0.0 and h[y, x] - s < film else 1.0
    moved_y = 0.0
    moved_x = 0.0
    for y in range(y0, y1):
        for x in range(int(spans[y, LO]), int(spans[y, HI])):
            for axis in range(2):
                q = flux[FLUX_VOLUME + axis, y, x]
                if q == 0.0:
                    continue
                dy, dx = (1, 0) if axis == 0 else (0, 1)
                donor_y, donor_x = (y, x) if q > 0.0 else (y + dy, x + dx)
                q *= out_sum[donor_y, donor_x]
                flux[FLUX_VOLUME + axis, y, x] = q
                if axis == 0:
                    moved_y += q
                else:
                    moved_x += q
                if tracer is not None:
                    hd = h[donor_y, donor_x]
                    flux[FLUX_TRACER + axis, y, x] = tracer[donor_y, donor_x] * (q / hd if hd > 0.0 else 0.0)
    return moved_y, moved_x


@njit(cache=True, error_model="numpy")
def _set_over(h, tracer, over, y, x, wall, cut):
    """Take the rice above the wall top at wall cell (y, x) out into `over` (zeroed at the
    step's first cut); returns cut (True from then on)."""
    if not cut:
        over[:] = 0.0
        cut = True
    excess, t = take_over_wall(h, tracer, y, x, wall)
    over[OVER_HEIGHT, y, x] += excess
    over[OVER_TRACER, y, x] += t
    return cut


@njit(cache=True, error_model="numpy")
def _apply_volume(h, tracer, vel, rolling, flux, over, inside, wall, cut, film, band, spans, marks):
    """Apply the limited fluxes; what rolls across a face (a face at rest with a flux) joins
    the rolling layer of the cell it arrives in. A cell is final once its own two faces are
    applied (the other two, shared with the cells above and to the left, came before it in the
    scan), so it is clamped, its rice above the wall top set aside (`_set_over`), its rolling
    layer held to its height (`_held_to`), and it is marked for the next rows then.

    Parameters
    ----------
    h, tracer : (H, W) in/out. vel : (2, H, W) in. rolling : (H, W) in/out: the rolling layer
    (m). flux : (4, H, W) in (FLUX_GRIDS). over : (2, H, W) in/out (OVER_GRIDS). inside :
    (H, W) bool, in. wall : in, m. cut : in, whether rice has gone over the rim so far. film :
    in, m. band, spans : in/out, the rows (`rice_rows`), which only grow (a face that stopped
    inside them may start again). marks : (H, W) scratch.

    Returns
    -------
    (the new band, cut).
    """
    y0, y1 = band
    H, W = h.shape
    m0, m1 = H, 0  # the rows with marked cells
    for y in range(y0, y1):
        first, last = W, -1  # the row's first and last marked cell
        for x in range(int(spans[y, LO]), int(spans[y, HI])):
            for axis in range(2):
                q = flux[FLUX_VOLUME + axis, y, x]
                if q == 0.0:
                    continue
                dy, dx = (1, 0) if axis == 0 else (0, 1)
                h[y, x] -= q
                h[y + dy, x + dx] += q
                if vel[axis, y, x] == 0.0:  # a rolling flux
                    if q > 0.0:
                        rolling[y + dy, x + dx] += q
                    else:
                        rolling[y, x] -= q
                if tracer is not None:
                    t = flux[FLUX_TRACER + axis, y, x]
                    tracer[y, x] -= t
                    tracer[y + dy, x + dx] += t
            if h[y, x] < 0.0:  # rounding of a fully emptied cell
                h[y, x] = 0.0
            elif h[y, x] > wall and is_wall_cell(inside, y, x):
                cut = _set_over(h, tracer, over, y, x, wall, cut)
            if rolling[y, x] != 0.0:
                rolling[y, x] = _held_to(rolling[y, x], h[y, x], film)
            if h[y, x] > film or vel[0, y, x] != 0.0 or vel[1, y, x] != 0.0:
                first = min(first, x)
                last = x
        marks[y, LO], marks[y, HI] = first, last
        if last >= 0:
            m0, m1 = min(m0, y), y + 1
    return _widen_rows(spans, marks, y0, y1, m0, m1), cut


@njit(cache=True, error_model="numpy")
def _move_volume(h, tracer, vel, rolling, flux, out_sum, over, inside, wall, cut, dts, cell, film, band, spans, marks):
    """Move volume across every face (upwind height x velocity x dts / cell, plus the rolling
    layer's flux that `_update_faces` left in flux[0:2]), each cell's outflow limited to what
    it holds, and all of it sent when less than `film` would stay (a residue thinner than
    that never moves: `_update_faces`).

    Rice above the wall top at a wall cell is going over the rim: it is taken out of the field
    into `over` as each sub-step ends, so it cannot flow back in within a long step, and
    `flow_step` puts it back at the step's end for the spill (s.6) to count.

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (or None). vel : (2, H, W) in.
    rolling : (H, W) in/out: the rolling layer (m), which takes what rolled in.
    flux : (4, H, W) in/out (FLUX_GRIDS): the rolling fluxes in, the moved volumes out.
    out_sum : (H, W) scratch. over : (2, H, W) in/out (OVER_GRIDS): the rice over the rim.
    inside : (H, W) bool, in. wall : in, the wall height (m). cut : in, whether any rice has
    gone over the rim this step so far. dts, cell : in, s and m. film : in, m.
    band, spans : in/out, the rows the sub-steps visit (`rice_rows`). marks : (H, W) scratch.

    Returns
    -------
    (cell-heights moved along +y, along +x, the new band, cut).
    """
    _raw_fluxes(h, vel, flux, out_sum, dts / cell, band, spans)
    moved_y, moved_x = _limit_fluxes(h, tracer, flux, out_sum, film, band, spans)
    band, cut = _apply_volume(h, tracer, vel, rolling, flux, over, inside, wall, cut, film, band, spans, marks)
    return moved_y, moved_x, band, cut


@njit(cache=True, inline="always", error_model="numpy")
def _held_to(layer, h, film):
    """A rolling layer within its cell's rice: at most h, and none where h is within `film`."""
    return min(layer, h) if h > film else 0.0


@njit(cache=True, error_model="numpy")
def _put_back_over(h, tracer, over):
    """The rice set aside over the rim goes back above the wall top, where the spill takes it."""
    H, W = h.shape
    for y in range(H):
        for x in range(W):
            if over[OVER_HEIGHT, y, x] != 0.0:
                h[y, x] += over[OVER_HEIGHT, y, x]
                if tracer is not None:
                    tracer[y, x] += over[OVER_TRACER, y, x]


@njit(cache=True, error_model="numpy")
def rice_rows(h, vel, film, spans, marks):
    """The cells the sub-steps visit, row by row: those that hold more than `film` or touch a
    moving face (vel[0] or vel[1] nonzero at their index) and the eight around each, as each
    row's span spans[y, LO] <= x < spans[y, HI] (floats) for the rows y0 <= y < y1 returned
    ((0, 0): none). Every face beyond is empty and at rest, and a sub-step reads its work
    grids (the faces' states, excess and fluxes) only at rice and next to it, so it skips the
    rest. spans : (H, W) out. marks : (H, W) scratch (`_widen_rows`)."""
    H, W = h.shape
    m0, m1 = H, 0
    for y in range(H):
        first, last = W, -1
        for x in range(W):
            if h[y, x] > film or vel[0, y, x] != 0.0 or vel[1, y, x] != 0.0:
                first = min(first, x)
                last = x
        marks[y, LO], marks[y, HI] = first, last
        if last >= 0:
            m0, m1 = min(m0, y), y + 1
    return _widen_rows(spans, marks, 0, 0, m0, m1)


@njit(cache=True, error_model="numpy")
def _widen_rows(spans, marks, y0, y1, m0, m1):
    """The rows y0 <= y < y1 of `spans` (`rice_rows`) joined, in place, with the marked cells
    of rows m0 <= y < m1 and the eight around each, clipped to the grid; marks[y, LO] and
    marks[y, HI] hold a row's first and last marked column (LO > HI: none). Returns the joined
    rows (y0, y1)."""
    H, W = spans.shape
    if m1 <= m0:
        return y0, y1
    n0, n1 = max(m0 - 1, 0), min(m1 + 1, H)
    if y1 > y0:
        n0, n1 = min(n0, y0), max(n1, y1)
    for y in range(n0, n1):
        lo, hi = (spans[y, LO], spans[y, HI]) if y0 <= y < y1 else (float(W), 0.0)
        for r in range(max(y - 1, m0), min(y + 2, m1)):
            if marks[r, LO] <= marks[r, HI]:
                lo = min(lo, marks[r, LO] - 1.0)
                hi = max(hi, marks[r, HI] + 2.0)
        spans[y, LO], spans[y, HI] = max(lo, 0.0), min(hi, float(W))
    return n0, n1
