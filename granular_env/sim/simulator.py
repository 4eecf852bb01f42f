"""PanSimulator: the batched state (B, H, W) and one step = pose -> transport -> toss ->
collapse -> spill (over the wall, or onto the plate) -> tracer contact time, run by one
compiled kernel over all pans and sub-steps.

The physics lives in functions of (state, params) in transport.py, collapse.py and toss.py;
this module owns the state arrays, input validation, the default pour, and volume accounting.
"""

from __future__ import annotations

import math
import time
import types
from collections.abc import Sequence

import numpy as np
from numba import config, njit, prange
from numba.core import types as numba_types
from numba.extending import overload

from ..materials import MATERIALS, Material
from ..pan import Pan
from .collapse import SURFACES, legacy_collapse, proposed_collapse, spill_over_wall
from .params import NUM_PARAMS, P_CELL, P_WALL, SimParams, pack_params
from .threads import ThreadChoice
from .toss import (
    F_ACTIVE,
    L_LANDED,
    L_LAUNCHED,
    L_PLATE,
    L_PLATE_TRACER,
    L_TRACER_ADDED,
    NUM_FLIGHT,
    NUM_LEDGER,
    Plate,
    add_contact_time,
    airborne_view_one,
    column_centroids,
    far_rim,
    plate_facing_wall,
    plate_geometry,
    toss_step,
)
from .transport import transport_step, update_pose
from .transport_flow import flow_step

TRANSPORT_RIGID, TRANSPORT_FLOW = 0, 1
TRANSPORTS = {"rigid": TRANSPORT_RIGID, "flow": TRANSPORT_FLOW}
COLLAPSE_LEGACY, COLLAPSE_PROPOSED, COLLAPSE_NONE = 0, 1, 2
# "none": no collapse step (the flow's pressure term collapses piles: the flow's default)
COLLAPSE_MODES = {"legacy": COLLAPSE_LEGACY, "proposed": COLLAPSE_PROPOSED, "none": COLLAPSE_NONE}

# Default pour: about two servings of fried rice (a serving is about 1 US cup, 240 mL).
DEFAULT_POUR_VOLUME = 5e-4  # m^3
POUR_AMOUNT_RANGE = (0.8, 1.2)  # x DEFAULT_POUR_VOLUME when no volume is given


# The collapse's apex regions (collapse.find_apex_regions), appended to the scratch space:
# floats acc_cut, acc_fill, acc_fill_t (grids), cut_f, fill_f, reg_e, reg_centre (2) (cells); ints label
# (grid, -1 between uses), reg_cells, bnd_cells (pairs), reg_start, bnd_start (cells + 1).
REGION_FLOATS, REGION_INTS = 8, 7
FLOW_GRIDS = 9  # the flow's work grids (transport_flow.flow_step), after the regions' floats


@njit(cache=True)
def _core_floats(n, W):
    """float64 entries of the scratch space before the regions' (`_views`): the regions' and
    then the flow's spaces start here."""
    return 16 * n + W + 1 + 5 * 8


@njit(cache=True)
def workspace_sizes(H, W):
    """(float64, int64) entries of one thread's scratch space for an (H, W) grid."""
    n = H * W
    return _core_floats(n, W) + REGION_FLOATS * n + FLOW_GRIDS * n, 16 * n + 2 + REGION_INTS * n + 2


@njit(cache=True)
def new_workspace(threads, H, W):
    """Scratch space for `threads` chunks of pans, kept by the simulator between steps (a step
    then allocates nothing). f_index starts at -1 and every collapse leaves it so; `done`
    holds stamps below the chunk's running stamp."""
    nf, ni = workspace_sizes(H, W)
    wf = np.zeros((threads, nf))
    wi = np.zeros((threads, ni), dtype=np.int64)
    n = H * W
    wi[:, n:2 * n] = -1
    wi[:, 16 * n + 2:17 * n + 2] = -1  # the regions' label grid
    return wf, wi


@njit(cache=True)
def _views(wf, wi, H, W):
    n = H * W
    grids = wf[:4 * n].reshape((4, H, W))
    cells = wf[4 * n:8 * n].reshape((4, n))
    heap_keys = wf[8 * n:16 * n + 1]
    centroid = wf[16 * n + 1:16 * n + 1 + W]
    small = wf[16 * n + 1 + W:16 * n + 1 + W + 5 * 8].reshape((5, 8))  # the collapse's per-neighbour limits
    done = wi[:n].reshape((H, W))
    f_index = wi[n:2 * n].reshape((H, W))
    pairs = wi[2 * n:8 * n].reshape((3, n, 2))
    heap_items = wi[8 * n:16 * n + 1]
    stamp_box = wi[16 * n + 1:16 * n + 2]
    f0 = _core_floats(n, W) + REGION_FLOATS * n  # after the regions' space (_region_views)
    flow = wf[f0:f0 + FLOW_GRIDS * n].reshape((FLOW_GRIDS, H, W))  # the flow's work space
    work = (grids[3], done, pairs[0], f_index, stamp_box, cells[0], cells[1], cells[2], cells[3], heap_keys,
            heap_items, _region_views(wf, wi, H, W))
    return grids[0], grids[1], grids[2], pairs[1], pairs[2], centroid, work, small, flow


@njit(cache=True)
def _region_views(wf, wi, H, W):
    """The apex regions' scratch (collapse.find_apex_regions), after the rest of the space."""
    n = H * W
    f0 = _core_floats(n, W)
    acc = wf[f0:f0 + 3 * n].reshape((3, H, W))
    per_cell = wf[f0 + 3 * n:f0 + 8 * n].reshape((5, n))
    i0 = 16 * n + 2
    label = wi[i0:i0 + n].reshape((H, W))
    reg_cells = wi[i0 + n:i0 + 3 * n].reshape((n, 2))
    bnd_cells = wi[i0 + 3 * n:i0 + 5 * n].reshape((n, 2))
    reg_start = wi[i0 + 5 * n:i0 + 6 * n + 1]
    bnd_start = wi[i0 + 6 * n + 1:i0 + 7 * n + 2]
    return (label, reg_cells, reg_start, bnd_cells, bnd_start, per_cell[2], acc[0], acc[1], acc[2], per_cell[0],
            per_cell[1], per_cell[3:5])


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
        out[k, 0] = s_h
        out[k, 1] = s_a
        out[k, 2] = s_hh


@njit(cache=True)
def step_read_outs(h, air_h, flight, inside, cell, view, totals, air_centroid, air_changed, weights, sums):
    """What the envs read after every step, made while the pan is in cache: totals = (m^3 in
    the pan, m^3 airborne, whether `view` holds rice), summed as volumes() sums them, and
    view = the airborne rice over the pan cells it is above (zeroed once when it lands).
    sums = the weighted sums of the read-out weights (`weighted_sums`). Returns 1 while rice
    flies, else 0. (The airborne layer is all zeros between flights.)

    The layer changes only at a launch or a landing (`air_changed`: this step had one), so
    its total and its `column_centroids` (air_centroid, (W,)) are made then and kept for the
    rest of the flight."""
    flying = flight[F_ACTIVE] > 0.0
    totals[0] = grid_sum(h) * (cell * cell)
    if not flying:
        totals[1] = 0.0
    elif air_changed or totals[1] <= 0.0:
        totals[1] = grid_sum(air_h) * (cell * cell)
        column_centroids(air_h, air_centroid)
    if flying or totals[2] > 0.0:
        airborne_view_one(air_h, flight, inside, cell, view, air_centroid)
        totals[2] = 1.0 if flying else 0.0
    weighted_sums(h, view, flying, weights, sums)
    return 1 if flying else 0


# Columns of the per-pan state row (B, BODY_SIZE); the simulator's public arrays are views.
C_POSE, C_RATE, C_VEL, C_OFFSET = 0, 2, 4, 6  # (pitch, roll), its rates, (v_y, v_x), sub-cell offset
C_SPILLED, C_SPILLED_TRACER, C_SETTLED = 8, 9, 10
C_TOTALS = 11  # 3: step_read_outs
C_FLIGHT = C_TOTALS + 3
C_LEDGER = C_FLIGHT + NUM_FLIGHT
# --- the rigid transport's jam (transport.update_bulk_velocity): +-1 per axis (y, x), 0 free
C_JAM = C_LEDGER + NUM_LEDGER
BODY_SIZE = C_JAM + 2


def pan_row(field, b):
    """field[b], or None for a field that is not carried (the tracer with track_tracer=False)."""
    return None if field is None else field[b]


@overload(pan_row)
def _pan_row(field, b):
    # chosen by type when numba compiles, so a carried field stays a plain array, not an Optional
    if isinstance(field, numba_types.NoneType):
        return lambda field, b: None
    return lambda field, b: field[b]


@njit(cache=True)
def chunk_views(geometry, ws_f_row, ws_i_row, H, W):
    """(geometry, scratch) for step_pan, made once per chunk of pans: the pan's fixed vectors
    (`_geometry_views`) and one thread's scratch space (`_views`)."""
    return _geometry_views(geometry, H, W), _views(ws_f_row, ws_i_row, H, W)


@njit(cache=True)
def chunk_start(c, n_chunks, B):
    """The first pan of chunk c when B pans are split into n_chunks (chunk c ends at c + 1's start)."""
    return (c * B) // n_chunks


@njit(cache=True)
def step_pan(b, h, tracer, flow_vel, body, params, inside, wall_cells, plate_cells, air_h, air_t, view, air_centroid,
             weights, sums, commands, flick, transport, collapse_mode, surface, substeps, geometry, scratch):
    """One step of pan b (its `substeps` physics steps, then `step_read_outs`). Returns 1
    while its rice flies, else 0. geometry, scratch: `chunk_views`. tracer and air_t are None
    when the tracer is not carried (PanSimulator(track_tracer=False)). flow_vel (B, 2, H, W):
    the flow's face velocities (transport_flow.py); transport: TRANSPORTS' value."""
    xs, ys, rim_y, facing, centre, plate_geom = geometry
    e, delta_h, delta_t, cand, survivors, centroid, work, small, flow_work = scratch
    has_plate = plate_geom[0] > 0.0
    pr = params[b]
    cell = pr[P_CELL]
    row = body[b]
    pose = row[C_POSE:C_POSE + 2]
    flight = row[C_FLIGHT:C_FLIGHT + NUM_FLIGHT]
    ledger = row[C_LEDGER:C_LEDGER + NUM_LEDGER]
    air_changed = False  # a launch or a landing this step
    tr, air_tr = pan_row(tracer, b), pan_row(air_t, b)  # None when the tracer is not carried
    for sub in range(substeps):
        if update_pose(pose, row[C_RATE:C_RATE + 2], commands[b], pr):
            row[C_SETTLED] = 0.0
        flowing = False
        if transport == TRANSPORT_RIGID:
            if transport_step(h[b], tr, inside, row[C_VEL:C_VEL + 2], row[C_OFFSET:C_OFFSET + 2], pose,
                              pr, cell, xs, ys, delta_h, row[C_JAM:C_JAM + 2]):
                row[C_SETTLED] = 0.0
        elif row[C_SETTLED] == 0.0:
            flowing = flow_step(h[b], tr, flow_vel[b], inside, pose, row[C_RATE:C_RATE + 2], pr, cell,
                                row[C_VEL:C_VEL + 2], flow_work)
        else:
            row[C_VEL] = 0.0
            row[C_VEL + 1] = 0.0
        strength = flick[b] if sub == 0 else 0.0
        tossed, lost, lost_t = toss_step(h[b], tr, air_h[b], air_tr, inside, xs, ys, rim_y, facing,
                                         flight, ledger, pose, strength, pr, plate_geom, cell, centroid,
                                         flow_vel[b], e, transport == TRANSPORT_FLOW)
        if tossed:
            air_changed = True
            row[C_SETTLED] = 0.0
            row[C_SPILLED] += lost * cell * cell
            row[C_SPILLED_TRACER] += lost_t * cell * cell
        if row[C_SETTLED] == 0.0:
            # the flow has not yet seen what a launch or a landing changed
            changed = flowing or (tossed and transport == TRANSPORT_FLOW)
            if collapse_mode == COLLAPSE_PROPOSED:
                changed |= proposed_collapse(h[b], tr, e, inside, pr, pose[0], pose[1],
                                             xs, ys, cell, surface, cand, survivors, work,
                                             delta_h, delta_t, small)
            elif collapse_mode == COLLAPSE_LEGACY:
                changed |= legacy_collapse(h[b], tr, inside, pr, centre[0], centre[1], cell, delta_h, delta_t)
            row[C_SETTLED] = 0.0 if changed else 1.0
        amount, amount_t = spill_over_wall(h[b], tr, wall_cells, pr[P_WALL])
        if amount > 0.0:
            row[C_SPILLED] += amount * cell * cell
            row[C_SPILLED_TRACER] += amount_t * cell * cell
            row[C_SETTLED] = 0.0
        if has_plate:
            amount, amount_t = spill_over_wall(h[b], tr, plate_cells, pr[P_WALL])
            if amount > 0.0:
                ledger[L_PLATE] += amount * cell * cell
                ledger[L_PLATE_TRACER] += amount_t * cell * cell
                row[C_SETTLED] = 0.0
        ledger[L_TRACER_ADDED] += add_contact_time(h[b], tr, inside, pr) * cell * cell
    return step_read_outs(h[b], air_h[b], flight, inside, cell, view[b], row[C_TOTALS:C_TOTALS + 3],
                          air_centroid[b], air_changed, weights[b], sums[b])


def _kernel(h, tracer, flow_vel, body, params, inside, wall_cells, plate_cells, geometry, air_h, air_t, ws_f, ws_i,
            view, air_centroid, weights, sums, commands, flick, transport, collapse_mode, surface, substeps, threads):
    """One step of every pan, in chunks of pans (one per thread, each with its own scratch).
    Few arguments, because each costs the caller's dispatch time: body holds each pan's small
    state (C_* columns), geometry the pan's fixed vectors (`pack_geometry`). The arguments up
    to `sums` are the same arrays at every step (PanSimulator._kernel_arrays); the env's
    kernel (env.py) takes them too and adds its read-out after each pan's step."""
    B, H, W = h.shape
    n_chunks = min(B, threads, ws_f.shape[0])
    n_flying = 0
    for c in prange(n_chunks):
        pan_geometry, scratch = chunk_views(geometry, ws_f[c], ws_i[c], H, W)
        for b in range(chunk_start(c, n_chunks, B), chunk_start(c + 1, n_chunks, B)):
            n_flying += step_pan(b, h, tracer, flow_vel, body, params, inside, wall_cells, plate_cells, air_h, air_t,
                                 view, air_centroid, weights, sums, commands, flick, transport, collapse_mode, surface,
                                 substeps, pan_geometry, scratch)
    return n_flying


def pack_geometry(xs, ys, rim_y, facing, centre_y, centre_x, plate_geom) -> np.ndarray:
    """The pan's fixed float vectors in one array for the kernel (`_geometry_views` unpacks)."""
    return np.concatenate([xs, ys, rim_y, facing, [centre_y, centre_x], plate_geom]).astype(np.float64)


@njit(cache=True)
def _geometry_views(geometry, H, W):
    xs = geometry[:W]
    ys = geometry[W:W + H]
    rim_y = geometry[W + H:2 * W + H]
    facing = geometry[2 * W + H:3 * W + H]
    centre = geometry[3 * W + H:3 * W + H + 2]
    plate_geom = geometry[3 * W + H + 2:]
    return xs, ys, rim_y, facing, centre, plate_geom


def serial_and_parallel(func):
    """(serial, threaded) njit compilations of `func`, whose loop over pans is a prange.

    numba keys its disk cache by the function's name, so each compilation gets a name of its
    own (`func`'s with "_serial" or "_parallel"), or the one compiled first would be loaded
    for both (a one-pan step then pays for thread launches)."""
    def renamed(suffix: str):
        name = f"{func.__name__}_{suffix}"
        clone = types.FunctionType(func.__code__, func.__globals__, name, func.__defaults__, func.__closure__)
        clone.__qualname__ = name
        return clone

    return njit(cache=True)(renamed("serial")), njit(cache=True, parallel=True)(renamed("parallel"))


_step_serial, _step_parallel = serial_and_parallel(_kernel)
PARALLEL_MIN_ENVS = 8  # batches this large use the threaded kernels; below, a thread launch costs more


@njit(cache=True)
def _cone_holding(r, target, slope):
    """Heights max(apex - slope r, 0) over the cells at distances r, with the apex found by
    60 bisection steps so that they sum to `target`; then scaled to hold it exactly."""
    lo, hi = 0.0, slope * r.max() + target / r.size
    for _ in range(60):
        apex = 0.5 * (lo + hi)
        total = 0.0
        for i in range(r.size):
            total += max(apex - slope * r[i], 0.0)
        if total < target:
            lo = apex
        else:
            hi = apex
    cone = np.maximum(hi - slope * r, 0.0)
    return cone * (target / cone.sum())


def pour_mound(pan: Pan, rng: np.random.Generator, volume: float, repose_slope: float, cells=None) -> np.ndarray:
    """A poured mound of exactly `volume` m^3: a cone at a random spot whose flank slope, drawn
    between 0.4 and 0.9 of the repose slope, sets its spread; it rests as poured. `cells`:
    `pour_cells(pan)`, when the caller keeps it."""
    ins_y, ins_x, reach = pour_cells(pan) if cells is None else cells
    cx, cy = pan.centre
    angle = rng.uniform(0.0, 2 * np.pi)
    radius = 0.4 * reach * np.sqrt(rng.uniform())
    mx, my = cx + radius * np.cos(angle), cy + radius * np.sin(angle)
    slope = rng.uniform(0.4, 0.9) * repose_slope
    r = np.hypot(ins_x - mx, ins_y - my) * pan.cell
    field = np.zeros(pan.shape)
    field[ins_y, ins_x] = _cone_holding(r, volume / pan.cell**2, slope)
    return field


def pour_cells(pan: Pan):
    """The pan's inside cells (row-major) and the farthest one's distance from the centre."""
    ins_y, ins_x = np.nonzero(pan.inside)
    cx, cy = pan.centre
    return ins_y, ins_x, float(np.sqrt((ins_x - cx) ** 2 + (ins_y - cy) ** 2).max())


@njit(cache=True)
def _grid_sums(a, b, scale, out):
    """out[0, i], out[1, i] = scale x the sums of a[i] and b[i] (B, H, W), no temporaries."""
    for i in range(a.shape[0]):
        out[0, i] = grid_sum(a[i]) * scale
        out[1, i] = grid_sum(b[i]) * scale


VOLUME_KEYS = ("pan", "airborne", "spilled", "plate", "total", "initial", "launched", "landed")


@njit(cache=True)
def volume_column(pan, airborne, spilled, ledger, initial, out, b):
    """out[k, b] = pan b's volume named VOLUME_KEYS[k], from its totals and ledger row."""
    plate = ledger[L_PLATE]
    out[0, b] = pan
    out[1, b] = airborne
    out[2, b] = spilled
    out[3, b] = plate
    out[4, b] = pan + airborne + spilled + plate
    out[5, b] = initial
    out[6, b] = ledger[L_LAUNCHED]
    out[7, b] = ledger[L_LANDED]


@njit(cache=True)
def _volume_rows(pan, airborne, spilled, ledger, initial, out):
    """out[k] = the (B,) volumes named VOLUME_KEYS[k], in one pass (the dict's rows)."""
    for b in range(pan.shape[0]):
        volume_column(pan[b], airborne[b], spilled[b], ledger[b], initial[b], out, b)


def _by_place(pan, airborne, spilled, plate) -> dict[str, np.ndarray]:
    """Per-pan integrals of one carried quantity by where it is, and their total (fresh arrays)."""
    return {"pan": pan, "airborne": airborne, "spilled": spilled.copy(), "plate": plate.copy(),
            "total": pan + airborne + spilled + plate}


def _is_positive_number(value) -> bool:
    return bool(isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
                and np.isfinite(value) and value > 0)


def _as_material(material) -> Material:
    if isinstance(material, Material):
        return material
    if isinstance(material, str):
        if material not in MATERIALS:
            raise ValueError(f"material must be one of {sorted(MATERIALS)} or a Material, got {material!r}")
        return MATERIALS[material]
    raise TypeError(f"material must be a Material or one of {sorted(MATERIALS)}, got {type(material).__name__}")


class PanSimulator:
    """B pans of granular material, stepped together.

    Arrays (views of the live state; copy before keeping, and edit them in place: the
    kernel holds on to these very arrays):
      heights (B, H, W) m, normal to the bottom, 0 outside the pan; tracer (B, H, W), a
      volume-weighted quantity carried by the rice (tracer = concentration * height);
      pose (B, 2) pitch, roll in rad; rates (B, 2) rad/s achieved in the last step;
      velocity (B, 2) the body's bulk velocity (v_y, v_x) in m/s; offset (B, 2) its sub-cell
      displacement in cells; spilled (B,) m^3; airborne_heights (B, H, W) the flying rice
      over the pan cells it is above (a computed view); flight (B, NUM_FLIGHT) each pan's
      flight state (columns in sim/toss.py); plate: the serving Plate or None (settable).

    A flick (step's `flick`) launches rice from the far rim on a ballistic flight that lands
    flipped (sim/toss.py); a flick while rice is airborne is ignored.

    track_tracer=False leaves the tracer out of the physics: `tracer` stays 0 and the heights
    are those a tracked run would give, bit for bit. The envs run so (they never read it),
    which spares a step a quarter of its field traffic.
    """

    def __init__(
        self,
        pan: Pan,
        material: Material | str | Sequence[Material | str] = "fried_rice",
        num_envs: int = 1,
        seed: int | None = None,
        collapse: str | None = None,
        surface: str = "cone",
        params: SimParams | None = None,
        pour_volume: float = DEFAULT_POUR_VOLUME,
        plate: Plate | None = None,
        track_tracer: bool = True,
        transport: str = "flow",
    ):
        if not isinstance(pan, Pan):
            raise TypeError(f"pan must be a Pan, got {type(pan).__name__}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if not isinstance(transport, str) or transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {sorted(TRANSPORTS)}, got {transport!r}")
        if collapse is None:
            collapse = "none" if transport == "flow" else "proposed"
        if not isinstance(collapse, str) or collapse not in COLLAPSE_MODES:
            raise ValueError(f"collapse must be one of {sorted(COLLAPSE_MODES)}, got {collapse!r}")
        if not isinstance(surface, str) or surface not in SURFACES:
            raise ValueError(f"surface must be one of {sorted(SURFACES)}, got {surface!r}")
        if params is None:
            params = SimParams()
        if not isinstance(params, SimParams):
            raise TypeError(f"params must be a SimParams, got {type(params).__name__}")
        if not _is_positive_number(pour_volume):
            raise ValueError(f"pour_volume must be a finite volume > 0 in m^3, got {pour_volume!r}")
        self.pan = pan
        self.num_envs = B = int(num_envs)
        self.collapse = collapse
        self.transport = transport
        self.surface = surface
        self.sim_params = params
        self.pour_volume = float(pour_volume)
        if not isinstance(track_tracer, bool):
            raise TypeError(f"track_tracer must be a bool, got {type(track_tracer).__name__}")
        self.track_tracer = track_tracer
        H, W = pan.shape
        self._inside = np.ascontiguousarray(pan.inside)
        self._wall = np.ascontiguousarray(pan.wall)
        cx, cy = pan.centre
        self._centre = (float(cy), float(cx))
        self._xs = (np.arange(W) - cx) * pan.cell
        self._ys = (np.arange(H) - cy) * pan.cell
        self.heights = np.zeros((B, H, W))
        self.tracer = np.zeros((B, H, W))
        self.flow_velocity = np.zeros((B, 2, H, W))  # the flow's face velocities (transport_flow.py)
        self._body = np.zeros((B, BODY_SIZE))  # pose, rates, ... as views (_bind_body)
        self._bind_body()
        self.initial_volume = np.zeros(B)
        self._airborne = np.zeros((B, H, W))
        self._airborne_tracer = np.zeros((B, H, W))
        self._airborne_view = np.zeros((B, H, W))  # made by the kernel (step_read_outs)
        self._air_centroid = np.zeros((B, W))  # the airborne layer's column centroids, kept for a flight
        self.num_airborne = 0  # pans with rice in flight, as the last step or reset left them
        self.set_readout_weights(np.zeros((B, 0, H, W)))
        self.initial_tracer = np.zeros(B)
        self._rim_y, self._facing = far_rim(pan, params.toss_lip_angle)
        self._pour_cells = pour_cells(pan)
        self._ws_f, self._ws_i = new_workspace(max(1, min(B, config.NUMBA_NUM_THREADS)), H, W)
        self.thread_choice = ThreadChoice(B, PARALLEL_MIN_ENVS)  # threads per kernel call (sim/threads.py)
        self.plate = plate
        self._no_flick = np.zeros(B)
        self._params = np.zeros((B, NUM_PARAMS))
        self.materials: list[Material] = [MATERIALS["fried_rice"]] * B
        self.set_materials(material)
        seeds = np.random.SeedSequence(seed).spawn(B)
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.reset()

    # --- configuration -------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.sim_params.sim_dt

    @property
    def plate(self) -> Plate | None:
        """The serving plate beside the pan, or None. Setting it applies to every pan at once."""
        return self._plate

    @plate.setter
    def plate(self, plate: Plate | None) -> None:
        if plate is not None and not isinstance(plate, Plate):
            raise TypeError(f"plate must be a granular_env.sim.toss.Plate or None, got {type(plate).__name__}")
        self._plate = plate
        self._plate_geom = plate_geometry(self.pan, plate)
        plate_wall = plate_facing_wall(self.pan, plate)
        # (n, 2) wall cells, row-major: the spill passes visit only these
        self._plate_cells = np.ascontiguousarray(np.argwhere(plate_wall), dtype=np.int64)
        self._spill_cells = np.ascontiguousarray(np.argwhere(self._wall & ~plate_wall), dtype=np.int64)
        self._geometry = pack_geometry(self._xs, self._ys, self._rim_y, self._facing, *self._centre, self._plate_geom)
        self._fixed_args: tuple | None = None

    def set_readout_weights(self, weights: np.ndarray) -> None:
        """Weight fields (B, K, H, W) whose sums against the heights every step leaves in
        `readout_sums` (B, K, 3) (see `weighted_sums`; the envs' reward sums, made while the
        pan is in cache). The array is kept, not copied: edits to it apply from the next step."""
        B, H, W = self.heights.shape
        if not isinstance(weights, np.ndarray) or weights.dtype != np.float64 or weights.ndim != 4 \
                or weights.shape[0] != B or weights.shape[2:] != (H, W) or not weights.flags.c_contiguous:
            raise ValueError(f"weights must be a C-contiguous float64 array of shape ({B}, K, {H}, {W})")
        self._readout_weights = weights
        self.readout_sums = np.zeros((B, weights.shape[1], 3))
        self._fixed_args = None

    @property
    def readout_weights(self) -> np.ndarray:
        return self._readout_weights

    def _bind_body(self) -> None:
        """The public per-pan arrays as views of the state rows (again after unpickling)."""
        body = self._body
        self.pose = body[:, C_POSE:C_POSE + 2]
        self.rates = body[:, C_RATE:C_RATE + 2]
        self.velocity = body[:, C_VEL:C_VEL + 2]
        self.offset = body[:, C_OFFSET:C_OFFSET + 2]
        self.spilled = body[:, C_SPILLED]
        self.spilled_tracer = body[:, C_SPILLED_TRACER]
        self._settled = body[:, C_SETTLED]
        self._totals = body[:, C_TOTALS:C_TOTALS + 3]
        self.flight = body[:, C_FLIGHT:C_FLIGHT + NUM_FLIGHT]
        self._ledger = body[:, C_LEDGER:C_LEDGER + NUM_LEDGER]

    _BODY_VIEWS = ("pose", "rates", "velocity", "offset", "spilled", "spilled_tracer", "_settled", "_totals",
                   "flight", "_ledger")

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for name in self._BODY_VIEWS:  # pickled as copies they would no longer be the state
            del state[name]
        state["_fixed_args"] = None  # likewise
        return state

    def _kernel_arrays(self) -> tuple:
        """The kernel's arguments that stay the same arrays from step to step (the state, only
        ever changed in place), gathered once: looking up fifteen attributes at every step
        costs more than a third of a microsecond. Rebuilt after set_readout_weights, a new
        plate, or unpickling."""
        if self._fixed_args is None:
            tracer, air_tracer = (self.tracer, self._airborne_tracer) if self.track_tracer else (None, None)
            self._fixed_args = (self.heights, tracer, self.flow_velocity, self._body, self._params, self._inside,
                                self._spill_cells, self._plate_cells, self._geometry, self._airborne, air_tracer,
                                self._ws_f, self._ws_i, self._airborne_view, self._air_centroid, self._readout_weights,
                                self.readout_sums)
        return self._fixed_args

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_body()

    @property
    def material(self) -> Material:
        return self.materials[0]

    def set_materials(self, material, env_ids=None) -> None:
        """One material for the selected pans, or a sequence with one per selected pan."""
        ids = self._env_ids(env_ids)
        if isinstance(material, (Material, str)) or not isinstance(material, Sequence):
            chosen = [_as_material(material)] * len(ids)
        else:
            chosen = [_as_material(m) for m in material]
            if len(chosen) != len(ids):
                raise ValueError(f"material: got {len(chosen)} materials for {len(ids)} pans")
        for i, m in zip(ids, chosen):
            self.materials[i] = m
            self._params[i] = pack_params(self.sim_params, m, self.pan.cell, self.pan.wall_height)
            self._settled[i] = 0.0

    def _env_ids(self, env_ids) -> np.ndarray:
        if env_ids is None:
            return np.arange(self.num_envs)
        ids = np.atleast_1d(np.asarray(env_ids))
        if ids.dtype == bool:
            if ids.shape != (self.num_envs,):
                raise ValueError(f"env_ids mask must have shape ({self.num_envs},), got {ids.shape}")
            return np.nonzero(ids)[0]
        if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
            raise ValueError(f"env_ids must be a 1-D array of ints or a bool mask, got {ids!r}")
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise ValueError(f"env_ids must lie in [0, {self.num_envs}), got {ids.tolist()}")
        return ids

    # --- reset ---------------------------------------------------------------------------
    def reset(self, heights=None, pose=None, *, env_ids=None, volume=None, rngs=None) -> None:
        """Start the selected pans (all by default) from `heights` or a seeded pour.

        heights: None (pour), (H, W) for every selected pan, or (n, H, W); metres, >= 0,
        finite, zero outside the pan. pose: None (level), (2,) or (n, 2) pitch, roll in rad,
        within the max tilt. volume: the pour's m^3 (None: random amount around the default).
        rngs: one numpy Generator per selected pan for the pour (default: the simulator's).
        """
        ids = self._env_ids(env_ids)
        n = len(ids)
        H, W = self.pan.shape
        if rngs is not None:
            rngs = list(rngs)
            if len(rngs) != n:
                raise ValueError(f"rngs: got {len(rngs)} generators for {n} pans")
        if heights is None:
            if volume is not None and not _is_positive_number(volume):
                raise ValueError(f"volume must be a finite volume > 0 in m^3, got {volume!r}")
            fields = np.empty((n, H, W))
            for k, i in enumerate(ids):
                rng = self.rngs[i] if rngs is None else rngs[k]
                amount = volume if volume is not None else self.pour_volume * rng.uniform(*POUR_AMOUNT_RANGE)
                fields[k] = pour_mound(self.pan, rng, amount, self.materials[i].repose_slope, self._pour_cells)
        else:
            fields = np.array(heights, dtype=float)
            if fields.shape == (H, W):
                fields = np.broadcast_to(fields, (n, H, W))
            if fields.shape != (n, H, W):
                raise ValueError(f"heights must have shape ({H}, {W}) or ({n}, {H}, {W}), got {fields.shape}")
            if not np.all(np.isfinite(fields)):
                raise ValueError("heights must be finite (found NaN or inf)")
            if np.any(fields < 0):
                raise ValueError(f"heights must be >= 0 (min {fields.min():.3g} m)")
            outside = fields[:, ~self._inside]
            if np.any(outside != 0):
                raise ValueError(
                    f"heights must be 0 outside the pan ({int(np.count_nonzero(outside))} outside cells are not)"
                )
        if pose is None:
            poses = np.zeros((n, 2))
        else:
            poses = np.array(pose, dtype=float)
            if poses.shape == (2,):
                poses = np.broadcast_to(poses, (n, 2))
            if poses.shape != (n, 2):
                raise ValueError(f"pose must have shape (2,) or ({n}, 2), got {poses.shape}")
            limit = self.sim_params.max_tilt
            if not np.all(np.isfinite(poses)) or np.any(np.abs(poses) > limit):
                raise ValueError(f"pose must be finite pitch, roll within +-max_tilt = {limit:.4f} rad")
        self.heights[ids] = fields
        self.tracer[ids] = 0.0
        self.flow_velocity[ids] = 0.0
        self.pose[ids] = poses
        for arr in (self.rates, self.velocity, self.offset):
            arr[ids] = 0.0
        self._body[ids, C_JAM:C_JAM + 2] = 0.0
        self.spilled[ids] = 0.0
        self.spilled_tracer[ids] = 0.0
        self._airborne[ids] = 0.0
        self._airborne_tracer[ids] = 0.0
        self.flight[ids] = 0.0
        self._ledger[ids] = 0.0
        self._settled[ids] = 0.0
        self.initial_volume[ids] = self.heights[ids].sum(axis=(1, 2)) * self.pan.cell**2
        self.initial_tracer[ids] = 0.0
        self._airborne_view[ids] = 0.0
        pan, airborne = self._grid_totals(self.heights[ids], self._airborne[ids])
        self._totals[ids, 0], self._totals[ids, 1], self._totals[ids, 2] = pan, airborne, 0.0
        self.num_airborne = int(np.count_nonzero(self.flight[:, F_ACTIVE] > 0))

    # --- step ----------------------------------------------------------------------------
    def step(self, tilt_rate, flick=None, substeps: int = 1) -> None:
        """Advance `substeps` steps of dt under commanded tilt rates (B, 2) rad/s.

        Rates are clipped to the max rate; the tilt stays within the max tilt. flick (B,) in
        [0, 1] is a jerk of the handle at the first sub-step (0: none; ignored while that pan's
        rice is airborne).
        """
        B = self.num_envs
        rates = np.asarray(tilt_rate, dtype=float)
        if rates.shape == (2,) and B == 1:
            rates = rates[None]
        if rates.shape != (B, 2):
            raise ValueError(f"tilt_rate must have shape ({B}, 2), got {rates.shape}")
        if not math.isfinite(rates.sum()):  # one reduction: NaN and inf both poison the sum
            if not np.isfinite(rates).all():
                raise ValueError("tilt_rate must be finite (found NaN or inf)")
        if flick is not None:
            strength = np.asarray(flick, dtype=float)
            if strength.shape == () and B == 1:
                strength = strength[None]
            if strength.shape != (B,):
                raise ValueError(f"flick must have shape ({B},), got {strength.shape}")
            if not (strength.min() >= 0.0 and strength.max() <= 1.0):  # NaN fails both
                raise ValueError("flick must be finite and in [0, 1]")
            strength = np.ascontiguousarray(strength)
        else:
            strength = self._no_flick
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an int >= 1, got {substeps!r}")
        self.advance(np.ascontiguousarray(rates), strength, int(substeps))

    def advance(self, tilt_rate: np.ndarray, flick: np.ndarray | None, substeps: int) -> None:
        """step() without its checks, for callers that have made the inputs valid (the envs):
        tilt_rate a C-contiguous float64 (B, 2), finite; flick None or a C-contiguous float64
        (B,) in [0, 1]; substeps an int >= 1."""
        threaded, args = self.kernel_args(tilt_rate, flick, substeps)
        start = time.perf_counter()
        self.num_airborne = (_step_parallel if threaded else _step_serial)(*args)
        self.thread_choice.done(time.perf_counter() - start)

    def kernel_args(self, tilt_rate: np.ndarray, flick: np.ndarray | None, substeps: int) -> tuple[bool, tuple]:
        """(threaded, arguments) of the kernel call advance() makes, for a kernel that runs the
        same step (the env's, which adds its read-out); its return value is num_airborne. The
        thread count is thread_choice's: report the call's time to thread_choice.done()."""
        threads = self.thread_choice.next()
        return threads > 1, (*self._kernel_arrays(), tilt_rate, self._no_flick if flick is None else flick,
                             TRANSPORTS[self.transport], COLLAPSE_MODES[self.collapse], SURFACES[self.surface],
                             substeps, threads)

    # --- read-outs -----------------------------------------------------------------------
    def volumes(self) -> dict[str, np.ndarray]:
        """m^3 per pan: in the pan, airborne, spilled, on the plate, their total, the start, and
        (cumulative since reset) launched by flicks and landed back in the pan."""
        return self._volume_dict(*self._grid_totals(self.heights, self._airborne))

    def last_volumes(self) -> dict[str, np.ndarray]:
        """volumes() from the grid sums the last step() or reset() made (the same values, without
        summing the grids again); stale if heights were edited by hand since."""
        return dict(zip(VOLUME_KEYS, self.last_volume_table()))

    def last_volume_table(self) -> np.ndarray:
        """last_volumes() as one fresh (len(VOLUME_KEYS), B) array, row k named VOLUME_KEYS[k]."""
        return self._volume_table(self._totals[:, 0], self._totals[:, 1])

    def _volume_dict(self, pan: np.ndarray, airborne: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(VOLUME_KEYS, self._volume_table(pan, airborne)))

    def _volume_table(self, pan: np.ndarray, airborne: np.ndarray) -> np.ndarray:
        table = np.empty((len(VOLUME_KEYS), self.num_envs))
        _volume_rows(pan, airborne, self.spilled, self._ledger, self.initial_volume, table)
        return table

    def tracer_totals(self) -> dict[str, np.ndarray]:
        """The tracer's volume integral per pan (m^3 x its unit; for contact time m^3 s) in the
        pan, airborne, spilled, on the plate, their total, the start, and what its model has
        added since reset: total == initial + added up to rounding."""
        totals = _by_place(*self._grid_totals(self.tracer, self._airborne_tracer), self.spilled_tracer,
                           self._ledger[:, L_PLATE_TRACER])
        totals["initial"] = self.initial_tracer.copy()
        totals["added"] = self._ledger[:, L_TRACER_ADDED].copy()
        return totals

    def _grid_totals(self, in_pan: np.ndarray, airborne: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) integrals of two (n, H, W) fields over the cells, m^2 x their unit."""
        sums = np.empty((2, in_pan.shape[0]))
        _grid_sums(in_pan, airborne, self.pan.cell**2, sums)
        return sums[0], sums[1]

    @property
    def airborne_heights(self) -> np.ndarray:
        """(B, H, W) m: the airborne rice over the pan cell it is above now (zeros when none);
        flipped once past the apex. A new array (a view for observations, not the state)."""
        return self._airborne_view.copy()

    @property
    def airborne_heights_view(self) -> np.ndarray:
        """airborne_heights without the copy: the simulator's own array, rewritten by every step
        (read it, do not keep or edit it)."""
        return self._airborne_view

    @property
    def airborne_layer(self) -> np.ndarray:
        """(B, H, W) m: the airborne rice over the cells it was launched from (the live state;
        it changes only at a launch or a landing, so the kernel sums it then and keeps the total
        for the flight: a hand edit mid-flight shows in volumes(), not in last_volumes())."""
        return self._airborne

    @property
    def airborne_tracer(self) -> np.ndarray:
        """(B, H, W): the airborne rice's tracer, laid out like airborne_layer (the live state)."""
        return self._airborne_tracer

    @property
    def airborne(self) -> np.ndarray:
        """(B,) bool: whether each pan has rice in flight."""
        return self.flight[:, F_ACTIVE] > 0

    def centre_of_mass(self) -> np.ndarray:
        """(B, 2) centre of the rice in the pan, (y, x) in metres from the pan centre."""
        mass = self.heights.sum(axis=(1, 2))
        safe = np.where(mass > 0, mass, 1.0)
        cy = (self.heights.sum(axis=2) @ self._ys) / safe
        cx = (self.heights.sum(axis=1) @ self._xs) / safe
        return np.stack([cy, cx], axis=1)
