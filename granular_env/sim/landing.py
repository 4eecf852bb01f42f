"""The toss's landing, and the view of the layer in flight.

sim/toss.py has the model: the airborne layer comes down flipped, displaced and scattered, into
the pan, onto the plate or over the side; and the view of the layer in flight."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .flight import F_ACTIVE, F_DX, F_DY, F_FLIPPED
from .plate import G_COL, G_HAS_PLATE, G_RADIUS, G_ROW


@njit(cache=True)
def pass_momentum(h, before, inside, flow_vel, vy, vx):
    """The landed rice (h - before) brings its velocity (vy, vx) along the bottom into the
    flow: each face's velocity becomes the mass-weighted mean of its own (over the mean
    height of its two cells before) and the landed rice's (over their mean landed height)."""
    H, W = h.shape
    for axis in range(2):
        dy, dx = (1, 0) if axis == 0 else (0, 1)
        v = vy if axis == 0 else vx
        for y in range(H - dy):
            for x in range(W - dx):
                if not (inside[y, x] and inside[y + dy, x + dx]):
                    continue
                landed = 0.5 * (h[y, x] - before[y, x] + h[y + dy, x + dx] - before[y + dy, x + dx])
                if landed <= 0.0:
                    continue
                old = 0.5 * (before[y, x] + before[y + dy, x + dx])
                flow_vel[axis, y, x] = (old * flow_vel[axis, y, x] + landed * v) / (old + landed)


@njit(cache=True)
def column_centroids(air_h, centroid):
    """Row centroid of each column's strip of the layer (cell index units); -1 when empty."""
    H, W = air_h.shape
    for x in range(W):
        m = 0.0
        my = 0.0
        for y in range(H):
            m += air_h[y, x]
            my += air_h[y, x] * y
        centroid[x] = my / m if m > 0.0 else -1.0


@njit(cache=True)
def scatter_taps(sigma, taps):
    """Fill taps[0:2K+1] with a discrete Gaussian of `sigma` cells cut at K = floor(2 sigma),
    normalised to sum 1; return K (0: no scatter)."""
    reach = int(math.floor(2.0 * sigma))
    reach = min(reach, (taps.shape[0] - 1) // 2)
    if reach <= 0:
        taps[0] = 1.0
        return 0
    total = 0.0
    for k in range(-reach, reach + 1):
        w = math.exp(-0.5 * (k / sigma) ** 2)
        taps[k + reach] = w
        total += w
    for k in range(2 * reach + 1):
        taps[k] /= total
    return reach


@njit(cache=True)
def strip_position(y, x, centroid_y, dy, dx, flipped):
    """Where the airborne rice from cell (y, x) is now, in fractional cells: its column's strip
    reversed about the strip's centroid row once flipped, moved by the flight (dy, dx).
    Returns (row, column, their fractions) for bilinear splitting: (y_lo, x_lo, fy, fx)."""
    ty = (2.0 * centroid_y - y if flipped else float(y)) + dy
    tx = x + dx
    y_lo = math.floor(ty)
    x_lo = math.floor(tx)
    return int(y_lo), int(x_lo), ty - y_lo, tx - x_lo


@njit(cache=True)
def _deposit(h, tracer, inside, geom, taps, reach, y_lo, x_lo, fy, fx, v, t, sums):
    """Split one airborne cell's rice v (and tracer t) bilinearly over the four cells nearest
    its landing point and scatter each share over the taps' square; rice over no pan cell
    goes to the plate where it is over it, else over the side.

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (or None). inside : (H, W) bool, in.
    geom : in, the plate's row (packed.PLATE_ROW). taps, reach : in, `scatter_taps`.
    y_lo, x_lo, fy, fx : in, `strip_position`. v, t : in, the cell's rice (m) and tracer.
    sums : in, (landed in the pan, spilled, spilled tracer, on the plate, plate tracer) so far.

    Returns
    -------
    sums with this cell's rice added.
    """
    H, W = h.shape
    landed, spilled, spilled_t, plate, plate_t = sums
    has_plate = geom[G_HAS_PLATE] > 0.0
    plate_r2 = geom[G_RADIUS] * geom[G_RADIUS]
    for k in range(4):
        wy = fy if k // 2 == 1 else 1.0 - fy
        wx = fx if k % 2 == 1 else 1.0 - fx
        if wy * wx <= 0.0:
            continue
        for oy in range(-reach, reach + 1):
            yy = y_lo + k // 2 + oy
            for ox in range(-reach, reach + 1):
                xx = x_lo + k % 2 + ox
                w = wy * wx * taps[oy + reach] * taps[ox + reach]
                part = v * w
                part_t = t * w
                if 0 <= yy < H and 0 <= xx < W and inside[yy, xx]:
                    h[yy, xx] += part
                    if tracer is not None:
                        tracer[yy, xx] += part_t
                    landed += part
                elif has_plate and (yy - geom[G_ROW]) ** 2 + (xx - geom[G_COL]) ** 2 <= plate_r2:
                    plate += part
                    plate_t += part_t
                else:
                    spilled += part
                    spilled_t += part_t
    return landed, spilled, spilled_t, plate, plate_t


@njit(cache=True)
def land(h, tracer, air_h, air_t, inside, flight, geom, cell, centroid, sigma_cells):
    """Deposit the layer flipped, displaced and scattered (a Gaussian of sigma_cells, cut at
    2 sigma); clear the flight.

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (or None). air_h, air_t : (H, W)
    in/out: the airborne layer and its tracer (cleared). inside : (H, W) bool, in.
    flight : (NUM_FLIGHT,) in/out: the flight row (cleared). geom : in, the plate's row.
    cell : in, m. centroid : (W,) out: the layer's `column_centroids`. sigma_cells : in.

    Returns
    -------
    Height-sums (m) of (landed in the pan, spilled, spilled tracer, on the plate, plate tracer).
    """
    H, W = h.shape
    column_centroids(air_h, centroid)
    taps = np.empty(2 * max(H, W) + 1)
    reach = scatter_taps(sigma_cells, taps)
    dy = flight[F_DY] / cell
    dx = flight[F_DX] / cell
    sums = (0.0, 0.0, 0.0, 0.0, 0.0)
    for x in range(W):
        if centroid[x] < 0.0:
            continue
        for y in range(H):
            v = air_h[y, x]
            if v <= 0.0:
                continue
            t = 0.0
            if tracer is not None:
                t = air_t[y, x]
            y_lo, x_lo, fy, fx = strip_position(y, x, centroid[x], dy, dx, True)
            sums = _deposit(h, tracer, inside, geom, taps, reach, y_lo, x_lo, fy, fx, v, t, sums)
            air_h[y, x] = 0.0
            if tracer is not None:
                air_t[y, x] = 0.0
    flight[:] = 0.0
    return sums


@njit(cache=True)
def airborne_view_one(air_h, flight, inside, cell, out, centroid):
    """(H, W) one pan's airborne rice over the pan cells it is above now (flipped once past
    the apex); rice over no pan cell is left out of the view (not out of the accounting).
    `out` is overwritten; centroid: the layer's `column_centroids` (W,)."""
    H, W = air_h.shape
    out[:, :] = 0.0
    if flight[F_ACTIVE] <= 0.0:
        return
    dy = flight[F_DY] / cell
    dx = flight[F_DX] / cell
    flipped = flight[F_FLIPPED] > 0.0
    for x in range(W):
        if centroid[x] < 0.0:
            continue
        for y in range(H):
            v = air_h[y, x]
            if v <= 0.0:
                continue
            y_lo, x_lo, fy, fx = strip_position(y, x, centroid[x], dy, dx, flipped)
            for k in range(4):
                yy = y_lo + k // 2
                xx = x_lo + k % 2
                if 0 <= yy < H and 0 <= xx < W and inside[yy, xx]:
                    wy = fy if k // 2 == 1 else 1.0 - fy
                    wx = fx if k % 2 == 1 else 1.0 - fx
                    out[yy, xx] += v * wy * wx
