"""PanSimulator: the batched state (B, H, W) and one step = pose -> transport -> toss ->
collapse -> spill (over the wall, or onto the plate) -> tracer contact time, run by one
compiled kernel over all pans and sub-steps (sim/step.py).

The physics lives in functions of (state, params) in transport.py, transport_flow.py,
collapse.py and toss.py; this module owns the state arrays and input validation. The pour is
in pour.py, the scratch space in workspace.py, the read-outs and volume table in readouts.py,
the packed arrays' layouts in packed.py.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from numba import config

from .._jit_cache import serial_and_parallel  # noqa: F401 (re-exported: env.py, tasks.py)
from ..materials import MATERIALS, Material, as_material
from ..pan import Pan
from .collapse import SURFACES
from .inputs import checked_heights, checked_options, checked_poses, checked_pour_inputs, checked_step_inputs
from .packed import FLOW_STATE, STATE_ROW
from .params import NUM_PARAMS, SimParams, pack_params
from .plate import Plate, far_rim, plate_facing_wall, plate_geometry
from .pour import POUR_AMOUNT_RANGE, pour_cells, pour_mound
from .readouts import (  # noqa: F401 (re-exported: env.py, tasks.py)
    NUM_TOTALS,
    TOTAL_AIRBORNE,
    TOTAL_PAN,
    TOTAL_VIEW_HELD,
    VOLUME_KEYS,
    by_place,
    grid_sums,
    volume_column,
    volume_rows,
    weighted_sums,
)
from .step import (  # noqa: F401 (re-exported: env.py and the tests import them from here)
    BODY_SIZE,
    C_FLIGHT,
    C_LEDGER,
    C_POSE,
    C_RATE,
    C_SETTLED,
    C_SPILLED,
    C_SPILLED_TRACER,
    C_TOTALS,
    C_VEL,
    COLLAPSE_MODES,
    PARALLEL_MIN_ENVS,
    TRANSPORTS,
    chunk_start,
    step_pan,
    step_parallel,
    step_serial,
)
from .threads import ThreadChoice
from .toss import F_ACTIVE, L_PLATE_TRACER, L_TRACER_ADDED
from .workspace import chunk_views, new_workspace, pack_geometry  # noqa: F401 (chunk_views: re-exported, env.py)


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
      flight state (columns: packed.FLIGHT_ROW); flow_velocity (B, 2, H, W) the flow's face
      velocities in m/s and flow_rolling (B, H, W) its rolling layer in m (transport_flow.py);
      plate: the serving Plate or None (settable).

    A flick (step's `flick`) launches rice from the far rim on a ballistic flight that lands
    flipped (sim/toss.py); a flick while rice is airborne is ignored.

    track_tracer=False leaves the tracer out of the physics: `tracer` stays 0 and the heights
    are those a tracked run would give, bit for bit. The envs run so (they never read it),
    which spares a step the tracer's field traffic.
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
        pour_volume: float | None = None,
        plate: Plate | None = None,
        track_tracer: bool = True,
        transport: str = "flow",
    ):
        collapse, params, pour_volume = checked_options(
            pan, num_envs, transport, collapse, surface, params, pour_volume, track_tracer, seed
        )
        self.pan = pan
        self.num_envs = B = int(num_envs)
        self.collapse = collapse
        self.transport = transport
        self.surface = surface
        self.sim_params = params
        self.pour_volume = float(pour_volume)
        self.track_tracer = bool(track_tracer)
        H, W = pan.shape
        self._inside = np.ascontiguousarray(pan.inside)
        self._wall = np.ascontiguousarray(pan.wall)
        cx, cy = pan.centre
        self._centre = (float(cy), float(cx))
        self._xs = (np.arange(W) - cx) * pan.cell
        self._ys = (np.arange(H) - cy) * pan.cell
        self._allocate_state(B, H, W)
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

    def _allocate_state(self, B: int, H: int, W: int) -> None:
        self.heights = np.zeros((B, H, W))
        self.tracer = np.zeros((B, H, W))
        self._flow = np.zeros((B, FLOW_STATE.size, H, W))  # the flow's grids (packed.FLOW_STATE); views below
        self._body = np.zeros((B, BODY_SIZE))  # the state rows (packed.STATE_ROW); pose, rates, ... are views
        self._bind_body()
        self.initial_volume = np.zeros(B)
        self._airborne = np.zeros((B, H, W))
        self._airborne_tracer = np.zeros((B, H, W))
        self._airborne_view = np.zeros((B, H, W))  # made by the kernel (step_read_outs)
        self._air_centroid = np.zeros((B, W))  # the airborne layer's column centroids, kept for a flight
        self.num_airborne = 0  # pans with rice in flight, as the last step or reset left them
        self.set_readout_weights(np.zeros((B, 0, H, W)))
        self.initial_tracer = np.zeros(B)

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
            raise TypeError(f"plate must be a granular_env.sim.plate.Plate or None, got {type(plate).__name__}")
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
        if (
            not isinstance(weights, np.ndarray)
            or weights.dtype != np.float64
            or weights.ndim != 4
            or weights.shape[0] != B
            or weights.shape[2:] != (H, W)
            or not weights.flags.c_contiguous
        ):
            raise ValueError(f"weights must be a C-contiguous float64 array of shape ({B}, K, {H}, {W})")
        self._readout_weights = weights
        self.readout_sums = np.zeros((B, weights.shape[1], 3))
        self._fixed_args = None

    @property
    def readout_weights(self) -> np.ndarray:
        return self._readout_weights

    def _bind_body(self) -> None:
        """The public per-pan arrays as views of the state rows and flow grids (again after unpickling)."""
        body = self._body
        self.pose = body[:, STATE_ROW.slice("pose")]
        self.rates = body[:, STATE_ROW.slice("rate")]
        self.velocity = body[:, STATE_ROW.slice("vel")]
        self.offset = body[:, STATE_ROW.slice("offset")]
        self.spilled = body[:, C_SPILLED]
        self.spilled_tracer = body[:, C_SPILLED_TRACER]
        self._settled = body[:, C_SETTLED]
        self._totals = body[:, STATE_ROW.slice("totals")]
        self.flight = body[:, STATE_ROW.slice("flight")]
        self._ledger = body[:, STATE_ROW.slice("ledger")]
        self.flow_velocity = self._flow[:, FLOW_STATE.slice("vel")]
        self.flow_rolling = self._flow[:, FLOW_STATE.rolling]

    _BODY_VIEWS = tuple("pose rates velocity offset spilled spilled_tracer _settled _totals flight _ledger".split())
    _BODY_VIEWS += ("flow_velocity", "flow_rolling")  # (views of _flow)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for name in self._BODY_VIEWS:  # pickled as copies they would no longer be the state
            del state[name]
        state["_fixed_args"] = None  # likewise
        return state

    def _kernel_arrays(self) -> tuple:
        """The kernel's arguments that stay the same arrays from step to step (the state, only
        ever changed in place), gathered once rather than looked up at every step. Rebuilt
        after set_readout_weights, a new plate, or unpickling."""
        if self._fixed_args is None:
            tracer, air_tracer = (self.tracer, self._airborne_tracer) if self.track_tracer else (None, None)
            self._fixed_args = (
                self.heights,
                tracer,
                self._flow,
                self._body,
                self._params,
                self._inside,
                self._spill_cells,
                self._plate_cells,
                self._geometry,
                self._airborne,
                air_tracer,
                self._ws_f,
                self._ws_i,
                self._airborne_view,
                self._air_centroid,
                self._readout_weights,
                self.readout_sums,
            )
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
        if isinstance(material, (Material, str, bytes)) or not isinstance(material, Sequence):
            chosen = [as_material(material)] * len(ids)
        else:
            chosen = [as_material(m) for m in material]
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
        if ids.size == 0:
            return np.arange(0)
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
        finite, zero outside the pan, at most pan.max_volume a pan. pose: None (level), (2,) or
        (n, 2) pitch, roll in rad, within the max tilt. volume: the pour's m^3, at most
        pan.max_volume (None: random amount around the default).
        rngs: one numpy Generator per selected pan for the pour (default: the simulator's).
        """
        ids = self._env_ids(env_ids)
        rngs = checked_pour_inputs(volume, rngs, len(ids), self.pan.max_volume)
        poses = checked_poses(pose, len(ids), self.sim_params.max_tilt)  # before the pour draws
        if heights is None:
            fields = self._poured(ids, volume, rngs)
        else:
            fields = checked_heights(heights, len(ids), self.pan)
        self.heights[ids] = fields
        self.pose[ids] = poses
        for arr in (
            self.tracer,
            self._flow,
            self.rates,
            self.velocity,
            self.offset,
            self.spilled,
            self.spilled_tracer,
            self._airborne,
            self._airborne_tracer,
            self.flight,
            self._ledger,
            self._settled,
            self.initial_tracer,
            self._airborne_view,
        ):
            arr[ids] = 0.0
        self._body[ids, STATE_ROW.slice("jam")] = 0.0
        self.initial_volume[ids] = self.heights[ids].sum(axis=(1, 2)) * self.pan.cell**2
        pan, airborne = self._grid_totals(self.heights[ids], self._airborne[ids])
        self._totals[ids, TOTAL_PAN], self._totals[ids, TOTAL_AIRBORNE] = pan, airborne
        self._totals[ids, TOTAL_VIEW_HELD] = 0.0
        self.num_airborne = int(np.count_nonzero(self.flight[:, F_ACTIVE] > 0))

    def _poured(self, ids: np.ndarray, volume, rngs) -> np.ndarray:
        """(n, H, W): a seeded pour for each selected pan (`pour_mound`)."""
        fields = np.empty((len(ids), *self.pan.shape))
        for k, i in enumerate(ids):
            rng = self.rngs[i] if rngs is None else rngs[k]
            if volume is None:  # a random amount around pour_volume, within the pan's cap
                amount = min(self.pour_volume * rng.uniform(*POUR_AMOUNT_RANGE), self.pan.max_volume)
            else:
                amount = volume
            fields[k] = pour_mound(self.pan, rng, amount, self.materials[i].repose_slope, self._pour_cells)
        return fields

    # --- step ----------------------------------------------------------------------------
    def step(self, tilt_rate, flick=None, substeps: int = 1) -> None:
        """Advance `substeps` steps of dt under commanded tilt rates (B, 2) rad/s.

        Rates are clipped to the max rate; the tilt stays within the max tilt. flick (B,) in
        [0, 1] is a jerk of the handle at the first sub-step (0: none; ignored while that pan's
        rice is airborne).
        """
        rates, strength = checked_step_inputs(tilt_rate, flick, substeps, self.num_envs)
        self.advance(rates, strength, int(substeps))

    def advance(self, tilt_rate: np.ndarray, flick: np.ndarray | None, substeps: int) -> None:
        """step() without its checks, for callers that have made the inputs valid (the envs):
        tilt_rate a C-contiguous float64 (B, 2), finite; flick None or a C-contiguous float64
        (B,) in [0, 1]; substeps an int >= 1."""
        threaded, args = self.kernel_args(tilt_rate, flick, substeps)
        start = time.perf_counter()
        self.num_airborne = (step_parallel if threaded else step_serial)(*args)
        self.thread_choice.done(time.perf_counter() - start)

    def kernel_args(self, tilt_rate: np.ndarray, flick: np.ndarray | None, substeps: int) -> tuple[bool, tuple]:
        """(threaded, arguments) of the kernel call advance() makes (step.pan_loop's); its
        return value is num_airborne. The thread count is thread_choice's: report the call's
        time to thread_choice.done()."""
        threads = self.thread_choice.next()
        return threads > 1, (
            *self._kernel_arrays(),
            tilt_rate,
            self._no_flick if flick is None else flick,
            TRANSPORTS[self.transport],
            COLLAPSE_MODES[self.collapse],
            SURFACES[self.surface],
            substeps,
            threads,
        )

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
        return self._volume_table(self._totals[:, TOTAL_PAN], self._totals[:, TOTAL_AIRBORNE])

    def _volume_dict(self, pan: np.ndarray, airborne: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(VOLUME_KEYS, self._volume_table(pan, airborne)))

    def _volume_table(self, pan: np.ndarray, airborne: np.ndarray) -> np.ndarray:
        table = np.empty((len(VOLUME_KEYS), self.num_envs))
        volume_rows(pan, airborne, self.spilled, self._ledger, self.initial_volume, table)
        return table

    def tracer_totals(self) -> dict[str, np.ndarray]:
        """The tracer's volume integral per pan (m^3 x its unit; for contact time m^3 s) in the
        pan, airborne, spilled, on the plate, their total, the start, and what its model has
        added since reset: total == initial + added up to rounding."""
        totals = by_place(
            *self._grid_totals(self.tracer, self._airborne_tracer), self.spilled_tracer, self._ledger[:, L_PLATE_TRACER]
        )
        totals["initial"] = self.initial_tracer.copy()
        totals["added"] = self._ledger[:, L_TRACER_ADDED].copy()
        return totals

    def _grid_totals(self, in_pan: np.ndarray, airborne: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) integrals of two (n, H, W) fields over the cells, m^2 x their unit."""
        sums = np.empty((2, in_pan.shape[0]))
        grid_sums(in_pan, airborne, self.pan.cell**2, sums)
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
