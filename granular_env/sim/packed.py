"""The layouts of the simulator's packed arrays, each declared once.

The kernels' column constants (P_*, C_*, F_*, L_*, G_*, ...) are bound from these
(sim/layout.py) in the modules that own them.

Per pan: the parameter row (params.pack_params), the state row (simulator.PanSimulator's
`_body`, with the flight and the ledger inside it) and the plate's geometry. Per pan shape:
the pan's fixed vectors (`GEOMETRY`). Per thread: the float and int scratch blocks
(sim/workspace.py), whose fields grow with the grid. `tables()` prints them all for the docs.
"""

from __future__ import annotations

from .layout import Extent, Layout, SizedLayout

# One float64 row per pan (params.pack_params): what one step of sim_dt does.
PARAM_ROW = Layout(
    "parameter row",
    dt=1,
    gravity=1,
    max_tilt=1,
    max_rate=1,
    damping=1,
    rest_speed=1,
    mu_s=1,
    mu_k=1,
    tan_repose=1,
    collapse_speed=1,  # collapse_speed: the material's, per step
    collapse_tol=1,
    talus_tol=1,
    talus_rate=1,
    talus_passes=1,
    min_height=1,
    bisection_steps=1,
    legacy_passes=1,
    cell=1,
    wall_height=1,
    toss_lift=1,
    toss_throw=1,
    toss_reach=1,
    toss_share=1,
    max_flight=1,
    contact_depth=1,
    region_trigger=1,
    toss_scatter=1,
    max_regions=1,
    k_act=1,
    k_pass=1,
    cfl=1,
    max_substeps=1,
    film=1,
    roll_speed=1,
    roll_depth=1,
)

# The flight of one pan's airborne layer (sim/toss.py): world position (px, py, pz, in that
# order: launch writes them as one vector) and velocity (vx, vy, vz) of the layer's centroid
# relative to the pan's centre (X along the pan's x at zero tilt, Z up), the launch centroid
# in the pan frame (y0, x0), the current pan-frame displacement (dy, dx) and height z.
FLIGHT_ROW = Layout(
    "flight",
    active=1,
    time=1,
    px=1,
    py=1,
    pz=1,
    vx=1,
    vy=1,
    vz=1,
    y0=1,
    x0=1,
    dy=1,
    dx=1,
    z=1,
    flipped=1,
    strength=1,
)

# Cumulative since reset, m^3 (tracer: m^3 s).
LEDGER_ROW = Layout("ledger", plate=1, plate_tracer=1, launched=1, landed=1, tracer_added=1)

# What the last step summed (simulator.step_read_outs): m^3 in the pan, m^3 airborne, and
# 1 while the airborne view holds rice.
TOTALS_ROW = Layout("step totals", pan=1, airborne=1, view_held=1)

# One float64 row per pan (PanSimulator's `_body`): the public pose, rates, ... are views.
STATE_ROW = Layout(
    "state row",
    pose=2,  # (pitch, roll) rad
    rate=2,  # their rates achieved in the last step, rad/s
    vel=2,  # the body's bulk velocity (v_y, v_x), m/s
    offset=2,  # the rigid transport's sub-cell offset, cells
    spilled=1,
    spilled_tracer=1,  # m^3 (tracer: m^3 x its unit)
    settled=1,  # 1: at rest, nothing to do until the pose or the field changes
    totals=TOTALS_ROW.size,
    flight=FLIGHT_ROW.size,
    ledger=LEDGER_ROW.size,
    jam=2,  # the rigid transport's jam (transport.update_bulk_velocity): +-1 per axis (y, x), 0 free
)

# The serving plate as the kernels see it (toss.plate_geometry), in cells.
PLATE_ROW = Layout("plate geometry", has_plate=1, row=1, col=1, radius=1)

# The pan's fixed float vectors in one array (simulator.pack_geometry): cell centres' x and y
# (m from the pan centre), the far rim's y and facing per column (toss.far_rim), the centre
# (row, column) and the plate.
GEOMETRY = SizedLayout(
    "pan geometry",
    xs=Extent(columns=1),
    ys=Extent(rows=1),
    rim_y=Extent(columns=1),
    facing=Extent(columns=1),
    centre=Extent(fixed=2),
    plate=Extent(fixed=PLATE_ROW.size),
)

# The collapse's per-neighbour elevation drops (collapse.slope_scan), one row of 8 each.
NEIGHBOUR_LIMITS = Layout("per-neighbour limits", target=1, relax=1, gate=1, excess=1, candidate=1)

# The flow's state per pan (PanSimulator's `_flow`, (B, FLOW_STATE.size, H, W); transport_flow.py),
# each (H, W): the face velocities (v on y-faces, v on x-faces), m/s, and the rolling layer's
# depth, m (the rolling rice of each cell, at most its height).
FLOW_STATE = Layout("flow state grids", vel=2, rolling=1)

# The flow's work grids (transport_flow.flow_step), each (H, W), per axis where 2 wide.
FLOW_WORK = Layout("flow work grids", new_vel=2, flux=4, out_sum=1, over=2, waiting=1, spans=1, marks=1)
# Inside `flux`: the volume fluxes per axis and the tracer's; while the faces are classified,
# the same grids hold the faces' states and their rolling excess. `waiting`: the faces of one
# axis left waiting on the rice they push, a list of flat indices (flow_faces._classify_faces).
# `spans`: the cells a sub-step visits, one span per row; `marks`: each row's marked cells
# (flow_volume.rice_rows).
FLUX_GRIDS = Layout("flux grids", volume=2, tracer=2)
# Inside `over`: the rice set aside above the wall top this step, and its tracer.
OVER_GRIDS = Layout("over the rim", height=1, tracer=1)

GRID = Extent(cells=1)
HEAP = Extent(cells=8, fixed=1)  # the widest-path search's heap: 8 pushes per cell at most, + 1

# One thread's float64 scratch (sim/workspace.py).
FLOAT_SCRATCH = SizedLayout(
    "float scratch",
    elevation=GRID,
    delta_h=GRID,
    delta_t=GRID,
    distance=GRID,  # (H, W) grids
    foot_e=GRID,
    foot_h=GRID,
    foot_dist=GRID,
    level=GRID,  # per footprint cell (collapse_region)
    heap_keys=HEAP,
    centroid=Extent(columns=1),  # the landing's column centroids
    limits=Extent(fixed=NEIGHBOUR_LIMITS.size * 8),
    # the apex regions (collapse.find_apex_regions): accumulators (grids), then per region/cell
    acc_cut=GRID,
    acc_fill=GRID,
    acc_fill_t=GRID,
    cut_f=GRID,
    fill_f=GRID,
    reg_e=GRID,
    reg_centre=Extent(cells=2),
    flow=Extent(cells=FLOW_WORK.size),
)

# One thread's int64 scratch (sim/workspace.py).
INT_SCRATCH = SizedLayout(
    "int scratch",
    done=GRID,  # the widest-path search's stamps (below the running stamp between uses)
    f_index=GRID,  # cell -> footprint index, -1 between uses
    foot=Extent(cells=2),
    cand=Extent(cells=2),
    survivors=Extent(cells=2),  # (n, 2) cells
    heap_items=HEAP,
    stamp=Extent(fixed=1),  # the running stamp
    label=GRID,  # cell -> apex region, -1 between uses
    reg_cells=Extent(cells=2),
    bnd_cells=Extent(cells=2),  # (n, 2) cells of the regions, their boundaries
    reg_start=Extent(cells=1, fixed=1),
    bnd_start=Extent(cells=1, fixed=1),
)


def tables() -> str:
    """Markdown tables of the fixed-width layouts (for docs/MODEL.md)."""
    rows = (PARAM_ROW, STATE_ROW, FLIGHT_ROW, LEDGER_ROW, TOTALS_ROW, PLATE_ROW, FLOW_STATE)
    return "\n\n".join(layout.table() for layout in rows)


# The volume table (readouts.volume_column; PanSimulator.volumes' keys, in order): m^3 per pan.
VOLUME_TABLE = Layout("volume table", pan=1, airborne=1, spilled=1, plate=1, total=1, initial=1, launched=1, landed=1)

# Per pan and weight field (PanSimulator.readout_sums, (B, K, 3); readouts.weighted_sums):
# sum h w, sum a w (airborne, while flying) and sum h^2 w.
READOUT_SUMS = Layout("read-out sums", heights=1, airborne=1, squares=1)
