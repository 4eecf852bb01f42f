"""The read-outs of the state: grid sums, step totals, airborne view, volume table.

The grid sums every volume read-out is made of, the step's totals and airborne view (made by
the kernel while a pan is in cache), the reward sums against weight fields, and the volume
table (VOLUME_KEYS)."""

from __future__ import annotations

import numpy as np
from numba import njit

from .flight import F_ACTIVE
from .landing import airborne_view_one, column_centroids
from .packed import READOUT_SUMS, TOTALS_ROW, VOLUME_TABLE
from .toss import L_LANDED, L_LAUNCHED, L_PLATE

# The step totals' columns (packed.TOTALS_ROW).
TOTAL_PAN, TOTAL_AIRBORNE, TOTAL_VIEW_HELD = TOTALS_ROW.pan, TOTALS_ROW.airborne, TOTALS_ROW.view_held
NUM_TOTALS = TOTALS_ROW.size
# The read-out sums' columns (packed.READOUT_SUMS).
SUM_HEIGHTS, SUM_AIRBORNE, SUM_SQUARES = READOUT_SUMS.heights, READOUT_SUMS.airborne, READOUT_SUMS.squares
# The volume table's rows (packed.VOLUME_TABLE), named VOLUME_KEYS.
VOLUME_KEYS = VOLUME_TABLE.fields
V_PAN, V_AIRBORNE, V_SPILLED = VOLUME_TABLE.pan, VOLUME_TABLE.airborne, VOLUME_TABLE.spilled
V_PLATE, V_TOTAL, V_INITIAL = VOLUME_TABLE.plate, VOLUME_TABLE.total, VOLUME_TABLE.initial
V_LAUNCHED, V_LANDED = VOLUME_TABLE.launched, VOLUME_TABLE.landed


@njit(cache=True)
def grid_sum(a):
    """The sum of an (H, W) grid in row-major order (every volume read-out sums this way, so
    the kernel's totals and volumes() agree to the bit)."""
    total = 0.0
    for y in range(a.shape[0]):
        for x in range(a.shape[1]):
            total += a[y, x]
    return total


@njit(cache=True)
def weighted_sums(h, air, flying, weights, out):
    """out[k] = (sum h w_k, sum a w_k, sum h^2 w_k) over one pan's grid for the weight fields
    w_k = weights[k] (K, H, W), heights h and airborne heights a (summed only while flying),
    in grid order, skipping cells of weight 0 (the tasks' reward sums)."""
    H, W = h.shape
    for k in range(weights.shape[0]):
        s_h = 0.0
        s_a = 0.0
        s_hh = 0.0
        for y in range(H):
            for x in range(W):
                w = weights[k, y, x]
                if w == 0.0:
                    continue
                v = h[y, x]
                s_h += v * w
                s_hh += v * v * w
                if flying:
                    s_a += air[y, x] * w
        out[k, SUM_HEIGHTS] = s_h
        out[k, SUM_AIRBORNE] = s_a
        out[k, SUM_SQUARES] = s_hh


@njit(cache=True)
def step_read_outs(h, air_h, flight, inside, cell, view, totals, air_centroid, air_changed, weights, sums):
    """What the envs read after every step, made while the pan is in cache: totals = (m^3 in
    the pan, m^3 airborne, whether `view` holds rice), summed as volumes() sums them, and
    view = the airborne rice over the pan cells it is above (zeroed once when it lands).
    sums = the weighted sums of the read-out weights (`weighted_sums`). Returns 1 while rice
    flies, else 0. (The airborne layer is all zeros between flights.)

    The layer changes only at a launch or a landing (`air_changed`: this step had one), so
    its total and its `column_centroids` (air_centroid, (W,)) are made then and kept for the
    rest of the flight.

    Parameters
    ----------
    h, air_h : (H, W) in: heights and the airborne layer (m). flight : (NUM_FLIGHT,) in.
    inside : (H, W) bool, in. cell : in, m. view : (H, W) in/out. totals : (NUM_TOTALS,)
    in/out (packed.TOTALS_ROW). air_centroid : (W,) in/out. air_changed : in.
    weights : (K, H, W) in. sums : (K, 3) out (packed.READOUT_SUMS).
    """
    flying = flight[F_ACTIVE] > 0.0
    totals[TOTAL_PAN] = grid_sum(h) * (cell * cell)
    if not flying:
        totals[TOTAL_AIRBORNE] = 0.0
    elif air_changed or totals[TOTAL_AIRBORNE] <= 0.0:
        totals[TOTAL_AIRBORNE] = grid_sum(air_h) * (cell * cell)
        column_centroids(air_h, air_centroid)
    if flying or totals[TOTAL_VIEW_HELD] > 0.0:
        airborne_view_one(air_h, flight, inside, cell, view, air_centroid)
        totals[TOTAL_VIEW_HELD] = 1.0 if flying else 0.0
    weighted_sums(h, view, flying, weights, sums)
    return 1 if flying else 0


@njit(cache=True)
def grid_sums(a, b, scale, out):
    """out[0, i], out[1, i] = scale x the sums of a[i] and b[i] (B, H, W), no temporaries."""
    for i in range(a.shape[0]):
        out[0, i] = grid_sum(a[i]) * scale
        out[1, i] = grid_sum(b[i]) * scale


@njit(cache=True)
def volume_column(pan, airborne, spilled, ledger, initial, out, b):
    """out[k, b] = pan b's volume named VOLUME_KEYS[k], from its totals and ledger row."""
    plate = ledger[L_PLATE]
    out[V_PAN, b] = pan
    out[V_AIRBORNE, b] = airborne
    out[V_SPILLED, b] = spilled
    out[V_PLATE, b] = plate
    out[V_TOTAL, b] = pan + airborne + spilled + plate
    out[V_INITIAL, b] = initial
    out[V_LAUNCHED, b] = ledger[L_LAUNCHED]
    out[V_LANDED, b] = ledger[L_LANDED]


@njit(cache=True)
def volume_rows(pan, airborne, spilled, ledger, initial, out):
    """out[k] = the (B,) volumes named VOLUME_KEYS[k], in one pass (the dict's rows)."""
    for b in range(pan.shape[0]):
        volume_column(pan[b], airborne[b], spilled[b], ledger[b], initial[b], out, b)


def by_place(pan, airborne, spilled, plate) -> dict[str, np.ndarray]:
    """Per-pan integrals of one carried quantity by where it is, and their total (fresh arrays)."""
    return {
        "pan": pan,
        "airborne": airborne,
        "spilled": spilled.copy(),
        "plate": plate.copy(),
        "total": pan + airborne + spilled + plate,
    }
