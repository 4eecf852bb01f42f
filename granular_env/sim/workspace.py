"""The kernels' per-thread scratch space and the pan's packed geometry.

How the packed blocks (packed.FLOAT_SCRATCH, INT_SCRATCH, GEOMETRY) are made and seen as
the arrays the physics takes. Kept by the simulator between steps, so a step allocates nothing."""

from __future__ import annotations

import numpy as np
from numba import njit

from .layout import Layout, block
from .packed import FLOAT_SCRATCH, FLOW_WORK, GEOMETRY, INT_SCRATCH, NEIGHBOUR_LIMITS

# The views' tuples, by position (numba unpacks them as constants; each declared once here).
# The apex regions' (`region_views`; collapse.find_apex_regions): the label grid, the regions'
# cells and starts, their boundary cells and starts, their top elevations, the accumulators
# (cut, fill, fill tracer), one region's cuts and fills over its footprint, the centroids (2, n).
REGION_VIEWS = Layout(
    "regions' views", label=1, cells=1, start=1, bnd_cells=1, bnd_start=1, top=1,
    acc_cut=1, acc_fill=1, acc_fill_t=1, cut=1, fill=1, centre=1,
)  # fmt: skip
R_LABEL, R_CELLS, R_START, R_TOP = REGION_VIEWS.label, REGION_VIEWS.cells, REGION_VIEWS.start, REGION_VIEWS.top
R_BND_CELLS, R_BND_START, R_CENTRE = REGION_VIEWS.bnd_cells, REGION_VIEWS.bnd_start, REGION_VIEWS.centre
R_ACC_CUT, R_ACC_FILL, R_ACC_FILL_T = REGION_VIEWS.acc_cut, REGION_VIEWS.acc_fill, REGION_VIEWS.acc_fill_t
R_CUT, R_FILL = REGION_VIEWS.cut, REGION_VIEWS.fill
# One thread's scratch (`views`; step.step_pan).
SCRATCH_VIEWS = Layout(
    "scratch views", elevation=1, delta_h=1, delta_t=1, cand=1, survivors=1, centroid=1, work=1, limits=1, flow=1,
)  # fmt: skip
S_ELEVATION, S_DELTA_H, S_DELTA_T = SCRATCH_VIEWS.elevation, SCRATCH_VIEWS.delta_h, SCRATCH_VIEWS.delta_t
S_CAND, S_SURVIVORS, S_CENTROID = SCRATCH_VIEWS.cand, SCRATCH_VIEWS.survivors, SCRATCH_VIEWS.centroid
S_WORK, S_LIMITS, S_FLOW = SCRATCH_VIEWS.work, SCRATCH_VIEWS.limits, SCRATCH_VIEWS.flow
# The region collapse's work (`views`; region_collapse.collapse_region).
WORK_VIEWS = Layout(
    "work views", dist=1, done=1, foot=1, f_index=1, stamp=1, f_e=1, f_h=1, f_dist=1, level=1,
    heap_keys=1, heap_items=1, regions=1,
)  # fmt: skip
W_DIST, W_DONE, W_FOOT, W_F_INDEX = WORK_VIEWS.dist, WORK_VIEWS.done, WORK_VIEWS.foot, WORK_VIEWS.f_index
W_STAMP, W_F_E, W_F_H, W_F_DIST = WORK_VIEWS.stamp, WORK_VIEWS.f_e, WORK_VIEWS.f_h, WORK_VIEWS.f_dist
W_LEVEL, W_HEAP_KEYS, W_HEAP_ITEMS = WORK_VIEWS.level, WORK_VIEWS.heap_keys, WORK_VIEWS.heap_items
W_REGIONS = WORK_VIEWS.regions

FS_ELEVATION, FS_DELTA_H = FLOAT_SCRATCH.span("elevation"), FLOAT_SCRATCH.span("delta_h")
FS_DELTA_T, FS_DISTANCE = FLOAT_SCRATCH.span("delta_t"), FLOAT_SCRATCH.span("distance")
FS_FOOT_E, FS_FOOT_H = FLOAT_SCRATCH.span("foot_e"), FLOAT_SCRATCH.span("foot_h")
FS_FOOT_DIST, FS_LEVEL = FLOAT_SCRATCH.span("foot_dist"), FLOAT_SCRATCH.span("level")
FS_HEAP_KEYS, FS_CENTROID = FLOAT_SCRATCH.span("heap_keys"), FLOAT_SCRATCH.span("centroid")
FS_LIMITS, FS_FLOW = FLOAT_SCRATCH.span("limits"), FLOAT_SCRATCH.span("flow")
FS_ACC_CUT, FS_ACC_FILL = FLOAT_SCRATCH.span("acc_cut"), FLOAT_SCRATCH.span("acc_fill")
FS_ACC_FILL_T, FS_CUT_F = FLOAT_SCRATCH.span("acc_fill_t"), FLOAT_SCRATCH.span("cut_f")
FS_FILL_F, FS_REG_E = FLOAT_SCRATCH.span("fill_f"), FLOAT_SCRATCH.span("reg_e")
FS_REG_CENTRE = FLOAT_SCRATCH.span("reg_centre")
IS_DONE, IS_F_INDEX, IS_FOOT = INT_SCRATCH.span("done"), INT_SCRATCH.span("f_index"), INT_SCRATCH.span("foot")
IS_CAND, IS_SURVIVORS = INT_SCRATCH.span("cand"), INT_SCRATCH.span("survivors")
IS_HEAP_ITEMS, IS_STAMP = INT_SCRATCH.span("heap_items"), INT_SCRATCH.span("stamp")
IS_LABEL, IS_REG_CELLS = INT_SCRATCH.span("label"), INT_SCRATCH.span("reg_cells")
IS_BND_CELLS, IS_REG_START = INT_SCRATCH.span("bnd_cells"), INT_SCRATCH.span("reg_start")
IS_BND_START = INT_SCRATCH.span("bnd_start")
GEO_XS, GEO_YS, GEO_RIM_Y = GEOMETRY.span("xs"), GEOMETRY.span("ys"), GEOMETRY.span("rim_y")
GEO_FACING, GEO_CENTRE, GEO_PLATE = GEOMETRY.span("facing"), GEOMETRY.span("centre"), GEOMETRY.span("plate")
NUM_LIMITS, NUM_FLOW_GRIDS = NEIGHBOUR_LIMITS.size, FLOW_WORK.size


def workspace_sizes(H: int, W: int) -> tuple[int, int]:
    """(float64, int64) entries of one thread's scratch space for an (H, W) grid."""
    return FLOAT_SCRATCH.size.at(H, W), INT_SCRATCH.size.at(H, W)


def new_workspace(threads: int, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """Scratch space for `threads` chunks of pans, kept by the simulator between steps. f_index
    and label start at -1 and every collapse leaves them so; `done` holds stamps below the
    chunk's running stamp."""
    nf, ni = workspace_sizes(H, W)
    wf = np.zeros((threads, nf))
    wi = np.zeros((threads, ni), dtype=np.int64)
    wi[:, INT_SCRATCH.slice("f_index", H, W)] = -1
    wi[:, INT_SCRATCH.slice("label", H, W)] = -1
    return wf, wi


@njit(cache=True, inline="always")
def views(wf, wi, H, W):
    """One thread's scratch as step_pan takes it, a tuple in S_* order: (elevation, delta_h,
    delta_t, candidates, survivors, column centroids, the region collapse's work tuple (W_*),
    the per-neighbour limits, the flow's work grids)."""
    n = H * W
    work = (
        block(wf, FS_DISTANCE, H, W).reshape((H, W)),
        block(wi, IS_DONE, H, W).reshape((H, W)),
        block(wi, IS_FOOT, H, W).reshape((n, 2)),
        block(wi, IS_F_INDEX, H, W).reshape((H, W)),
        block(wi, IS_STAMP, H, W),
        block(wf, FS_FOOT_E, H, W),
        block(wf, FS_FOOT_H, H, W),
        block(wf, FS_FOOT_DIST, H, W),
        block(wf, FS_LEVEL, H, W),
        block(wf, FS_HEAP_KEYS, H, W),
        block(wi, IS_HEAP_ITEMS, H, W),
        region_views(wf, wi, H, W),
    )
    return (
        block(wf, FS_ELEVATION, H, W).reshape((H, W)),
        block(wf, FS_DELTA_H, H, W).reshape((H, W)),
        block(wf, FS_DELTA_T, H, W).reshape((H, W)),
        block(wi, IS_CAND, H, W).reshape((n, 2)),
        block(wi, IS_SURVIVORS, H, W).reshape((n, 2)),
        block(wf, FS_CENTROID, H, W),
        work,
        block(wf, FS_LIMITS, H, W).reshape((NUM_LIMITS, 8)),
        block(wf, FS_FLOW, H, W).reshape((NUM_FLOW_GRIDS, H, W)),
    )


@njit(cache=True, inline="always")
def region_views(wf, wi, H, W):
    """The apex regions' scratch (collapse.find_apex_regions), a tuple in R_* order."""
    n = H * W
    return (
        block(wi, IS_LABEL, H, W).reshape((H, W)),
        block(wi, IS_REG_CELLS, H, W).reshape((n, 2)),
        block(wi, IS_REG_START, H, W),
        block(wi, IS_BND_CELLS, H, W).reshape((n, 2)),
        block(wi, IS_BND_START, H, W),
        block(wf, FS_REG_E, H, W),
        block(wf, FS_ACC_CUT, H, W).reshape((H, W)),
        block(wf, FS_ACC_FILL, H, W).reshape((H, W)),
        block(wf, FS_ACC_FILL_T, H, W).reshape((H, W)),
        block(wf, FS_CUT_F, H, W),
        block(wf, FS_FILL_F, H, W),
        block(wf, FS_REG_CENTRE, H, W).reshape((2, n)),
    )


def pack_geometry(xs, ys, rim_y, facing, centre_y, centre_x, plate_geom) -> np.ndarray:
    """The pan's fixed float vectors in one array for the kernel (`geometry_views` unpacks)."""
    H, W = len(ys), len(xs)
    geometry = np.zeros(GEOMETRY.size.at(H, W))
    for field, values in (
        ("xs", xs),
        ("ys", ys),
        ("rim_y", rim_y),
        ("facing", facing),
        ("centre", [centre_y, centre_x]),
        ("plate", plate_geom),
    ):
        geometry[GEOMETRY.slice(field, H, W)] = values
    return geometry


@njit(cache=True, inline="always")
def geometry_views(geometry, H, W):
    """(xs, ys, rim_y, facing, centre, plate) of the packed geometry (packed.GEOMETRY)."""
    return (
        block(geometry, GEO_XS, H, W),
        block(geometry, GEO_YS, H, W),
        block(geometry, GEO_RIM_Y, H, W),
        block(geometry, GEO_FACING, H, W),
        block(geometry, GEO_CENTRE, H, W),
        block(geometry, GEO_PLATE, H, W),
    )


@njit(cache=True)
def chunk_views(geometry, ws_f_row, ws_i_row, H, W):
    """(geometry, scratch) for step_pan, made once per chunk of pans: the pan's fixed vectors
    (`geometry_views`) and one thread's scratch space (`views`)."""
    return geometry_views(geometry, H, W), views(ws_f_row, ws_i_row, H, W)
