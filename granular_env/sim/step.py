"""One step of one pan and of a batch: the kernels.

`step_pan`: pose -> transport -> toss -> collapse -> spill -> tracer contact time ->
read-outs; `pan_loop` runs it over the pans, serial or threaded. The simulator and the envs
share these two compilations (an env reads its pans out after them: kernels.py)."""

from __future__ import annotations

from numba import njit, prange
from numba.core import types as numba_types
from numba.extending import overload

from .._jit_cache import serial_and_parallel
from .collapse import legacy_collapse, proposed_collapse, spill_over_wall
from .packed import FLOW_STATE, STATE_ROW
from .params import P_CELL, P_FILM, P_WALL
from .plate import G_HAS_PLATE
from .readouts import NUM_TOTALS, step_read_outs
from .toss import L_PLATE, L_PLATE_TRACER, L_TRACER_ADDED, NUM_FLIGHT, NUM_LEDGER, add_contact_time, toss_step
from .transport import transport_step, update_pose
from .transport_flow import flow_step, hold_rolling
from .workspace import chunk_views

TRANSPORT_RIGID, TRANSPORT_FLOW = 0, 1
TRANSPORTS = {"rigid": TRANSPORT_RIGID, "flow": TRANSPORT_FLOW}
COLLAPSE_LEGACY, COLLAPSE_PROPOSED, COLLAPSE_NONE = 0, 1, 2
# "none": no collapse step (the flow's pressure term collapses piles: the flow's default)
COLLAPSE_MODES = {"legacy": COLLAPSE_LEGACY, "proposed": COLLAPSE_PROPOSED, "none": COLLAPSE_NONE}

# The state row's columns (packed.STATE_ROW); the simulator's public arrays are views of them.
C_POSE, C_RATE, C_VEL, C_OFFSET = STATE_ROW.pose, STATE_ROW.rate, STATE_ROW.vel, STATE_ROW.offset
C_SPILLED, C_SPILLED_TRACER, C_SETTLED = STATE_ROW.spilled, STATE_ROW.spilled_tracer, STATE_ROW.settled
C_TOTALS, C_FLIGHT, C_LEDGER, C_JAM = STATE_ROW.totals, STATE_ROW.flight, STATE_ROW.ledger, STATE_ROW.jam
FS_VEL, FS_ROLLING = FLOW_STATE.vel, FLOW_STATE.rolling  # the flow's grids (packed.FLOW_STATE)
BODY_SIZE = STATE_ROW.size

PARALLEL_MIN_ENVS = 8  # batches this large use the threaded kernels; below, a thread launch costs more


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
def chunk_start(c, n_chunks, B):
    """The first pan of chunk c when B pans are split into n_chunks (chunk c ends at c + 1's start)."""
    return (c * B) // n_chunks


@njit(cache=True)
def _transport(h, tracer, flow, inside, row, pose, pr, cell, xs, ys, delta_h, flow_work, transport):
    """The transport of one physics step of one pan: the rigid body's shifts, or the flow
    (skipped, with its mean velocity zeroed, while the pan is settled).

    Parameters
    ----------
    h, tracer : (H, W) in/out: heights (m) and tracer (or None). flow : (FLOW_STATE.size, H, W)
    in/out: the flow's grids (packed.FLOW_STATE). inside : (H, W) bool, in. row : (BODY_SIZE,)
    in/out: the pan's state row.
    pose : (2,) in: the pan's pose this step. pr : in, the packed parameter row. cell : in, m.
    xs, ys : (W,), (H,) in: cell centres, m. delta_h : (H, W) scratch. flow_work : in/out,
    the flow's work grids (`chunk_views`). transport : in, a TRANSPORTS value.

    Returns
    -------
    Whether the flow moved rice or still moves (False for the rigid transport).
    """
    if transport == TRANSPORT_RIGID:
        if transport_step(
            h,
            tracer,
            inside,
            row[C_VEL : C_VEL + 2],
            row[C_OFFSET : C_OFFSET + 2],
            pose,
            pr,
            cell,
            xs,
            ys,
            delta_h,
            row[C_JAM : C_JAM + 2],
        ):
            row[C_SETTLED] = 0.0
        return False
    if row[C_SETTLED] == 0.0:
        return flow_step(h, tracer, flow, inside, pose, row[C_RATE : C_RATE + 2], pr, cell, row[C_VEL : C_VEL + 2],
                         flow_work)  # fmt: skip
    row[C_VEL] = 0.0
    row[C_VEL + 1] = 0.0
    return False


@njit(cache=True, inline="always")
def _spill(h, tracer, row, ledger, wall_cells, plate_cells, has_plate, pr, cell):
    """Rice over the wall top leaves the pan: spilled, or onto the plate at the cells facing it."""
    amount, amount_t = spill_over_wall(h, tracer, wall_cells, pr[P_WALL])
    if amount > 0.0:
        row[C_SPILLED] += amount * cell * cell
        row[C_SPILLED_TRACER] += amount_t * cell * cell
        row[C_SETTLED] = 0.0
    if has_plate:
        amount, amount_t = spill_over_wall(h, tracer, plate_cells, pr[P_WALL])
        if amount > 0.0:
            ledger[L_PLATE] += amount * cell * cell
            ledger[L_PLATE_TRACER] += amount_t * cell * cell
            row[C_SETTLED] = 0.0


@njit(cache=True)
def step_pan(b, h, tracer, flow, body, params, inside, wall_cells, plate_cells, air_h, air_t, view, air_centroid,
             weights, sums, commands, flick, transport, collapse_mode, surface, substeps, geometry,
             scratch):  # fmt: skip
    """One step of pan b: its `substeps` physics steps, then `step_read_outs`.

    Parameters
    ----------
    b : in, the pan. h, tracer : (B, H, W) in/out: heights (m) and tracer (None when not
    carried, PanSimulator(track_tracer=False)). flow : (B, FLOW_STATE.size, H, W) in/out: the
    flow's grids (packed.FLOW_STATE: face velocities, rolling layer; transport_flow.py).
    body : (B, BODY_SIZE) in/out: the state rows.
    params : (B, NUM_PARAMS) in. inside : (H, W) bool, in. wall_cells, plate_cells : (n, 2)
    in: the wall cells that spill over the side and onto the plate. air_h, air_t : (B, H, W)
    in/out: the airborne layer and its tracer (or None). view : (B, H, W) out: the airborne
    view. air_centroid : (B, W) in/out. weights : (B, K, H, W) in. sums : (B, K, 3) out.
    commands : (B, 2) in: tilt rates, rad/s. flick : (B,) in. transport, collapse_mode,
    surface : in, TRANSPORTS, COLLAPSE_MODES and SURFACES values. substeps : in.
    geometry, scratch : in, `chunk_views`.

    Returns
    -------
    1 while pan b's rice flies, else 0.
    """
    xs, ys, rim_y, facing, centre, plate_geom = geometry
    e, delta_h, delta_t, cand, survivors, centroid, work, small, flow_work = scratch
    pr, row, h_b, tr, air_tr = params[b], body[b], h[b], pan_row(tracer, b), pan_row(air_t, b)
    cell = pr[P_CELL]
    pose = row[C_POSE : C_POSE + 2]
    flight = row[C_FLIGHT : C_FLIGHT + NUM_FLIGHT]
    ledger = row[C_LEDGER : C_LEDGER + NUM_LEDGER]
    air_changed = False  # a launch or a landing this step
    for sub in range(substeps):
        if update_pose(pose, row[C_RATE : C_RATE + 2], commands[b], pr):
            row[C_SETTLED] = 0.0
        flowing = _transport(h_b, tr, flow[b], inside, row, pose, pr, cell, xs, ys, delta_h, flow_work,
                             transport)  # fmt: skip
        strength = flick[b] if sub == 0 else 0.0
        tossed, lost, lost_t = toss_step(h_b, tr, air_h[b], air_tr, inside, xs, ys, rim_y, facing, flight, ledger, pose,
                                         strength, pr, plate_geom, cell, centroid, flow[b, FS_VEL : FS_VEL + 2], e,
                                         transport == TRANSPORT_FLOW)  # fmt: skip
        if tossed:
            air_changed = True
            row[C_SETTLED] = 0.0
            row[C_SPILLED] += lost * cell * cell
            row[C_SPILLED_TRACER] += lost_t * cell * cell
        # the flow has not yet seen what a launch or a landing changed
        changed = flowing or (tossed and transport == TRANSPORT_FLOW)
        if row[C_SETTLED] == 0.0:  # the collapse, then settled when nothing changed
            if collapse_mode == COLLAPSE_PROPOSED:
                changed |= proposed_collapse(h_b, tr, e, inside, pr, pose[0], pose[1], xs, ys, cell, surface, cand,
                                             survivors, work, delta_h, delta_t, small)  # fmt: skip
            elif collapse_mode == COLLAPSE_LEGACY:
                changed |= legacy_collapse(h_b, tr, inside, pr, centre[0], centre[1], cell, delta_h, delta_t)
            row[C_SETTLED] = 0.0 if changed else 1.0
        _spill(h_b, tr, row, ledger, wall_cells, plate_cells, plate_geom[G_HAS_PLATE] > 0.0, pr, cell)
        if transport == TRANSPORT_FLOW:  # the toss, a collapse or the spill may have taken rolling rice
            hold_rolling(h_b, flow[b, FS_ROLLING], pr[P_FILM])
        ledger[L_TRACER_ADDED] += add_contact_time(h_b, tr, inside, pr) * cell * cell
    return step_read_outs(h_b, air_h[b], flight, inside, cell, view[b], row[C_TOTALS : C_TOTALS + NUM_TOTALS],
                          air_centroid[b], air_changed, weights[b], sums[b])  # fmt: skip


def pan_loop(h, tracer, flow, body, params, inside, wall_cells, plate_cells, geometry, air_h, air_t, ws_f, ws_i,
             view, air_centroid, weights, sums, commands, flick, transport, collapse_mode, surface, substeps,
             threads):  # fmt: skip
    """One step of every pan, in chunks of pans (one per thread, each with its own scratch).
    Compiled serial and threaded (`step_serial`, `step_parallel`); the arguments are
    `PanSimulator.kernel_args`, flat rather than one tuple: the dispatch types an array
    argument faster than a tuple of them.

    Parameters
    ----------
    h, tracer, flow, body, params, inside, wall_cells, plate_cells, air_h, air_t, view,
    air_centroid, weights, sums, commands, flick, transport, collapse_mode, surface, substeps :
        as `step_pan` takes them (in/out alike).
    geometry : in, the pan's fixed vectors (workspace.pack_geometry).
    ws_f, ws_i : (threads, ...) in/out: each thread's scratch (workspace.new_workspace).
    threads : in, how many chunks of pans to run at once (at most ws_f's rows).

    Returns
    -------
    The number of pans with rice in flight.
    """
    B, H, W = h.shape
    n_chunks = min(B, threads, ws_f.shape[0])
    n_flying = 0
    for c in prange(n_chunks):
        pan_geometry, scratch = chunk_views(geometry, ws_f[c], ws_i[c], H, W)
        for b in range(chunk_start(c, n_chunks, B), chunk_start(c + 1, n_chunks, B)):
            n_flying += step_pan(b, h, tracer, flow, body, params, inside, wall_cells, plate_cells, air_h, air_t,
                                 view, air_centroid, weights, sums, commands, flick, transport, collapse_mode, surface,
                                 substeps, pan_geometry, scratch)  # fmt: skip
    return n_flying


step_serial, step_parallel = serial_and_parallel(pan_loop)
