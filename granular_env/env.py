"""PanEnv: one frying pan as a Gymnasium Env, and PanCore, the batched shell both envs share.

PanCore owns what is common to the single env and the vector env: building the simulator
and the task, the spaces, validating actions and reset options, seeded resets (material
randomisation -> pour -> goal), and the batched observation and info. A step is one
compiled call (`step_and_read_out`): each pan's physics, then its read-out (volumes, the
task's score, the observation) while its arrays are in cache. PanEnv is PanCore with one
pan; PanVectorEnv (vector.py) is PanCore with B pans and autoreset.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import sys
import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from numba import njit, prange

from .actions import FLICK_THRESHOLD, check_action_mode, check_flick_threshold, flick_action  # noqa: F401 (flick_action: re-exported)
from .keys import keys_to_action
from .materials import MATERIALS, Material
from .observation import OBS_AIRBORNE, OBS_EXTRAS, OBS_STATE, OBS_TIME, STATE_SIZE
from .pan import ROUND_PRESETS, Pan
from .sim import PanSimulator, SimParams
from .sim.simulator import (
    C_FLIGHT,
    C_LEDGER,
    C_POSE,
    C_RATE,
    C_SPILLED,
    C_TOTALS,
    C_VEL,
    VOLUME_KEYS,
    chunk_start,
    chunk_views,
    serial_and_parallel,
    step_pan,
    volume_column,
)
from .sim.toss import F_ACTIVE, NUM_LEDGER
from .tasks import NUM_EXTRAS, TASKS, make_task, score_env

CTRL_DT = 1.0 / 30.0  # s: control at 30 Hz, the rate a Wii Remote's reports are read at here
# The envs' physics step is the control step: transport shifts as many cells as the body
# moves, collapse rates are per unit time (SimParams.collapse_reference_dt), and a flight
# lands where its path meets the bottom, so one step of 1/30 s tracks four of 1/120 s
# (tests/test_sim_timestep.py) at a quarter of the cost. Pass params=SimParams(sim_dt=...) for more;
# params that do not name sim_dt keep this step (SimParams.names_sim_dt).
ENV_SIM_PARAMS = SimParams(sim_dt=CTRL_DT)
MAX_SUBSTEPS = 1000  # physics steps per control step at most: sim_dt >= CTRL_DT / 1000 in the envs
# Observed bulk velocity unit, m/s: the launch speed of a full toss, sqrt(2 g 0.10 m) = 1.40
# m/s (Ko & Hu 2020, see SimParams.toss_lift), about what a slide across the pan reaches at
# the max tilt (clipped to +-1 beyond).
VELOCITY_SCALE = 1.4
GRID_MAX = 4.0  # obs grid clip, in wall heights
_S_POSE, _S_RATE, _S_VEL, _S_GOAL = OBS_STATE.pose, OBS_STATE.rate, OBS_STATE.velocity, OBS_STATE.goal
_S_EXTRAS = OBS_EXTRAS.start
assert OBS_EXTRAS.stop - OBS_EXTRAS.start == NUM_EXTRAS, "the task extras fill the state's tail"
COMMON_RESET_OPTIONS = frozenset({"volume", "heights", "pose"})

# Domain randomisation (tuned): each factor multiplies the preset value, drawn uniformly.
RANDOMISATION_RANGES = {
    "angle_of_repose": (0.85, 1.15),
    "static_friction": (0.8, 1.2),  # kinetic friction keeps its ratio to static
    "collapse_speed": (0.7, 1.3),  # then clipped to (0, 1]
}


# obs_consts columns (PanCore._obs_consts): one array instead of six arguments per call
K_INV_WALL, K_GRID_MAX, K_EPISODE_STEPS, K_INV_TILT, K_INV_RATE, K_INV_SPEED = range(6)
V_AIRBORNE, V_INITIAL = VOLUME_KEYS.index("airborne"), VOLUME_KEYS.index("initial")


@njit(cache=True)
def _observe_grid(heights, airborne, flying, goal, consts, grid):
    """One env's float32 observation grid: (heights, airborne heights (while `flying`)) / wall
    height clipped to the grid maximum, and the goal. Returns the goal sum, sum(heights *
    goal) over the goal's cells in grid order: Gather's rice in its disk, to the bit what a
    read-out weight field equal to the disk would sum (`weighted_sums`), for no extra pass."""
    H, W = heights.shape
    inv_wall = consts[K_INV_WALL]
    grid_max = consts[K_GRID_MAX]
    goal_sum = 0.0
    for y in range(H):
        for x in range(W):
            v = heights[y, x]
            grid[0, y, x] = min(v * inv_wall, grid_max)
            g = goal[y, x]
            grid[2, y, x] = g
            if g != 0.0:
                goal_sum += v * g
    if flying:
        for y in range(H):
            for x in range(W):
                grid[1, y, x] = min(airborne[y, x] * inv_wall, grid_max)
    else:
        grid[1] = 0.0
    return goal_sum


@njit(cache=True)
def _observe_state(row, goal_state, volumes, b, elapsed, consts, state):
    """Env b's state vector (observation.OBS_STATE), clipped to [-1, 1]. row: its simulator
    state row (pose, rates, velocity columns); goal_state: its task's observed row (the goal
    state, then the extras for OBS_EXTRAS); volumes: the volume table; consts: the K_*
    constants."""
    episode_steps = consts[K_EPISODE_STEPS]
    for k in range(2):
        state[_S_POSE + k] = _unit_clip(row[C_POSE + k] * consts[K_INV_TILT])
        state[_S_RATE + k] = _unit_clip(row[C_RATE + k] * consts[K_INV_RATE])
        state[_S_VEL + k] = _unit_clip(row[C_VEL + k] * consts[K_INV_SPEED])
        state[_S_GOAL + k] = _unit_clip(goal_state[k])
    initial = volumes[V_INITIAL, b]
    state[OBS_AIRBORNE] = _unit_clip(volumes[V_AIRBORNE, b] / initial if initial > 0 else 0.0)
    state[OBS_TIME] = _unit_clip(2.0 * min(elapsed, episode_steps) / episode_steps - 1.0)
    for k in range(NUM_EXTRAS):
        state[_S_EXTRAS + k] = _unit_clip(goal_state[2 + k])


@njit(cache=True)
def _unit_clip(value):
    return min(max(value, -1.0), 1.0)


@njit(cache=True)
def read_out_env(b, kind, advance, heights, airborne, body, initial, sums, goal, goal_state, task_consts,
                 task_state, elapsed, obs_consts, volumes, values, success, terminated, grid, state):
    """Everything env b's step reports: the step count (when `advance`), the volume table's
    column from the simulator's totals, the observation's grid (`_observe_grid`), the task's
    terms, reward, success and termination (`score_env`), then the observation's state
    (`_observe_state`, after the score, which sets Spread's goal state and every task's
    extras). goal_state: the task's `observed` (B, 2 + NUM_EXTRAS). Outputs: volumes
    (VOLUME_KEYS rows, B), values (the task's rows, B), success (B,), terminated (B,), grid
    (B, 3, H, W), state (B, STATE_SIZE)."""
    row = body[b]
    if advance:
        elapsed[b] += 1
    volume_column(row[C_TOTALS], row[C_TOTALS + 1], row[C_SPILLED], row[C_LEDGER:C_LEDGER + NUM_LEDGER],
                  initial[b], volumes, b)
    goal_sum = _observe_grid(heights[b], airborne[b], row[C_FLIGHT + F_ACTIVE] > 0.0, goal[b], obs_consts, grid[b])
    score_env(kind, b, sums[b], goal_sum, volumes, task_consts, task_state[b], goal_state[b], advance, values,
              success, terminated, goal_state[b, 2:])
    _observe_state(row, goal_state[b], volumes, b, elapsed[b], obs_consts, state[b])


def _read_out(kind, advance, heights, airborne, body, initial, sums, goal, goal_state, task_consts, task_state,
              elapsed, obs_consts, volumes, values, success, terminated, grid, state):
    """read_out_env for every env, in one compiled call (at reset; a step uses `step_and_read_out`)."""
    for b in prange(heights.shape[0]):
        read_out_env(b, kind, advance, heights, airborne, body, initial, sums, goal, goal_state, task_consts,
                     task_state, elapsed, obs_consts, volumes, values, success, terminated, grid, state)


def _step_and_read_out(h, tracer, flow_vel, body, params, inside, wall_cells, plate_cells, geometry, air_h, air_t,
                       ws_f, ws_i, view, air_centroid, weights, sums, commands, flick, transport, collapse_mode,
                       surface, substeps, threads, kind, initial, goal, goal_state, task_consts, task_state,
                       elapsed, obs_consts, volumes, values,
                       success, terminated, grid, state):
    """The simulator's kernel (the same arguments up to `threads`, PanSimulator.kernel_args)
    with read_out_env made for each pan right after its step, while its arrays are in cache:
    an env step is one compiled call (each call and each argument costs dispatch time).
    Returns the number of pans with rice in flight."""
    B, H, W = h.shape
    n_chunks = min(B, threads, ws_f.shape[0])
    n_flying = 0
    for c in prange(n_chunks):
        pan_geometry, scratch = chunk_views(geometry, ws_f[c], ws_i[c], H, W)
        for b in range(chunk_start(c, n_chunks, B), chunk_start(c + 1, n_chunks, B)):
            n_flying += step_pan(b, h, tracer, flow_vel, body, params, inside, wall_cells, plate_cells, air_h, air_t,
                                 view, air_centroid, weights, sums, commands, flick, transport, collapse_mode, surface,
                                 substeps, pan_geometry, scratch)
            read_out_env(b, kind, True, h, view, body, initial, sums, goal, goal_state, task_consts, task_state,
                         elapsed, obs_consts, volumes, values, success, terminated, grid, state)
    return n_flying


read_out, read_out_parallel = serial_and_parallel(_read_out)
step_and_read_out, step_and_read_out_parallel = serial_and_parallel(_step_and_read_out)


@njit(cache=True)
def split_action(action, max_rate, rates, flick, b, pose_mode, pose, to_rate, max_tilt, threshold):
    """Clip env b's action (3,) to [-1, 1] into its tilt rates rates[b] (rad/s) and flick
    strength flick[b]. Rates mode: rates = a[:2] x max_rate. Pose mode (`pose_mode`): a[:2] is
    the target (pitch, roll) / max_tilt, and the rates are those that reach it in one control
    step (`to_rate` = 1 / its duration) from pose[b], clipped to +-max_rate. Flick: none at
    a[2] <= threshold, else strength (a[2] - threshold) / (1 - threshold) in (0, 1].
    Returns (finite, flicks)."""
    finite = True
    for k in range(3):
        v = action[k]
        if not np.isfinite(v):
            finite = False
        v = min(max(v, -1.0), 1.0)
        if k == 2:
            flick[b] = (v - threshold) / (1.0 - threshold) if v > threshold else 0.0
        elif pose_mode:
            rate = (v * max_tilt - pose[b, k]) * to_rate
            rates[b, k] = min(max(rate, -max_rate), max_rate)
        else:
            rates[b, k] = v * max_rate
    return finite, flick[b] > 0.0


@njit(cache=True)
def split_actions(actions, max_rate, rates, flick, pose_mode, pose, to_rate, max_tilt, threshold):
    """split_action for every row of (B, 3) actions. Returns (all finite, any flick)."""
    finite = True
    any_flick = False
    for b in range(actions.shape[0]):
        row_finite, flicks = split_action(actions[b], max_rate, rates, flick, b, pose_mode, pose, to_rate, max_tilt,
                                          threshold)
        finite = finite and row_finite
        any_flick = any_flick or flicks
    return finite, any_flick


def _check_material(material) -> Material:
    if isinstance(material, Material):
        return material
    if isinstance(material, str) and material in MATERIALS:
        return MATERIALS[material]
    raise ValueError(f"material must be one of {sorted(MATERIALS)} or a Material, got {material!r}")


def randomised_material(base: Material, rng: np.random.Generator) -> Material:
    """`base` with repose, friction and collapse speed scaled by seeded random factors."""
    lo, hi = RANDOMISATION_RANGES["angle_of_repose"]
    repose = min(base.angle_of_repose * rng.uniform(lo, hi), math.radians(80.0))
    lo, hi = RANDOMISATION_RANGES["static_friction"]
    friction_scale = rng.uniform(lo, hi)
    lo, hi = RANDOMISATION_RANGES["collapse_speed"]
    speed = min(base.collapse_speed * rng.uniform(lo, hi), 1.0)
    return base.replace(
        name=f"{base.name}~",
        angle_of_repose=repose,
        static_friction=base.static_friction * friction_scale,
        kinetic_friction=base.kinetic_friction * friction_scale,
        collapse_speed=speed,
    )


def _is_integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def as_real_array(values: Any, name: str, dtype: Any = None) -> np.ndarray:
    """`values` as an array of real numbers in native byte order (cast to `dtype` when given, else
    float32/float64 kept and other dtypes cast to float64); TypeError naming `name` for complex,
    bool, text or object values, which would otherwise be cast with a warning or not at all."""
    a = np.asarray(values)
    if a.dtype.kind not in "iuf":
        kind = {"c": "complex", "b": "bool", "U": "text", "S": "bytes", "O": "object"}.get(a.dtype.kind, "")
        raise TypeError(f"{name} must hold real numbers (an int or float dtype), got {kind} dtype {a.dtype}")
    if dtype is not None:
        return a.astype(dtype, copy=False)
    if a.dtype.char in "fd" and a.dtype.isnative:
        return a
    return a.astype(np.float64)


def _env_params(params) -> SimParams:
    """The envs' SimParams: ENV_SIM_PARAMS by default; given params keep their fields, and
    the envs' 1/30 s step unless they name sim_dt, which must leave at most MAX_SUBSTEPS steps."""
    if params is None:
        return ENV_SIM_PARAMS
    if not isinstance(params, SimParams):
        raise TypeError(f"params must be a SimParams, got {type(params).__name__}")
    if not params.names_sim_dt:
        return dataclasses.replace(params, sim_dt=CTRL_DT)
    if CTRL_DT / params.sim_dt > MAX_SUBSTEPS + 0.5:
        raise ValueError(f"params.sim_dt must be in [{CTRL_DT / MAX_SUBSTEPS:.3g}, 0.1] s in the envs (at most "
                         f"{MAX_SUBSTEPS} physics steps per 1/30 s control step), got {params.sim_dt!r}")
    return params


class PanCore:
    """The batched shell over one PanSimulator of `num_envs` pans and one Task.

    Not an Env itself: PanEnv and PanVectorEnv translate its batched arrays. Every read-out
    makes a new observation; its volume table, values and success are new arrays too unless
    `reuse_outputs` (PanEnv, which turns them into Python scalars at once).
    """

    def __init__(
        self,
        num_envs: int,
        task: str = "gather",
        material: str | Material = "fried_rice",
        radius_cells: float = 10,
        collapse: str | None = None,
        surface: str = "cone",
        params: SimParams | None = None,
        transport: str = "flow",
        pour_volume: float | None = None,
        randomize_material: bool = False,
        task_options: dict | None = None,
        max_episode_steps: int | None = None,
        reuse_outputs: bool = False,
        action_mode: str = "rates",
        reward_mode: str = "dense",
        flick_threshold: float = FLICK_THRESHOLD,
    ) -> None:
        if not isinstance(task, str) or task not in TASKS:
            raise ValueError(f"task must be one of {sorted(TASKS)}, got {task!r}")
        check_action_mode(action_mode)
        check_flick_threshold(flick_threshold)
        self.base_material = _check_material(material)
        if isinstance(radius_cells, bool) or not isinstance(radius_cells, (int, float, np.integer, np.floating)):
            raise TypeError(
                f"radius_cells must be a number (presets {ROUND_PRESETS}), got {type(radius_cells).__name__}"
            )
        if not isinstance(randomize_material, bool):
            raise TypeError(f"randomize_material must be a bool, got {type(randomize_material).__name__}")
        if task_options is not None and not isinstance(task_options, dict):
            raise TypeError(f"task_options must be a dict, got {type(task_options).__name__}")
        if max_episode_steps is not None and not (_is_integer(max_episode_steps) and max_episode_steps >= 1):
            raise ValueError(f"max_episode_steps must be an int >= 1 or None (the task's), got {max_episode_steps!r}")
        params = _env_params(params)
        self.pan = Pan.round(radius_cells)
        self.task = make_task(task, self.pan, num_envs, task_options, reward_mode=reward_mode)
        self.action_mode = action_mode
        self.flick_threshold = float(flick_threshold)
        self.max_episode_steps = int(max_episode_steps or self.task.max_episode_steps)
        self.randomize_material = randomize_material
        # m^3: more than fills the pan GRID_MAX wall heights deep is no pour (and overflows the sums)
        self.max_volume = GRID_MAX * self.pan.num_cells * self.pan.cell ** 2 * self.pan.wall_height
        if pour_volume is None:
            pour_volume = self.task.pour_volume
        self.check_volume("pour_volume", pour_volume)
        sim_kwargs = {}
        plate = self.task.plate()
        if plate is not None:
            sim_kwargs["plate"] = plate
        # no observation, reward or frame reads the contact-time tracer, so the envs leave it out
        self.sim = PanSimulator(self.pan, self.base_material, num_envs=num_envs, collapse=collapse,
                                transport=transport, surface=surface, params=params,
                                pour_volume=pour_volume, track_tracer=False, **sim_kwargs)
        self.num_envs = B = self.sim.num_envs
        self.sim.set_readout_weights(self.task.weights)  # the kernel sums the reward's fields each step
        sp = self.sim.sim_params
        substeps = CTRL_DT / sp.sim_dt
        self.substeps = max(1, int(round(substeps)))
        self.ctrl_dt = self.substeps * sp.sim_dt
        self.max_tilt = sp.max_tilt
        self.max_rate = sp.max_tilt_rate
        self.velocity_scale = VELOCITY_SCALE
        self.inv_wall = 1.0 / self.pan.wall_height
        H, W = self.pan.shape
        self.observation_space = spaces.Dict(
            {
                "grid": spaces.Box(0.0, GRID_MAX, (3, H, W), np.float32),
                "state": spaces.Box(-1.0, 1.0, (STATE_SIZE,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.allowed_reset_options = COMMON_RESET_OPTIONS | self.task.reset_options
        self.elapsed = np.zeros(B, dtype=np.int64)
        self._grid_shape = (B, 3, H, W)
        self.reuse_outputs = reuse_outputs
        self._outputs = None  # the reused output arrays (`_reused_outputs`)
        self._rates = np.zeros((B, 2))
        self._flick = np.zeros(B)
        self._any_flick = False
        self._obs_consts = np.array([self.inv_wall, GRID_MAX, self.max_episode_steps, 1.0 / self.max_tilt,
                                     1.0 / self.max_rate, 1.0 / self.velocity_scale])

    # --- reset ---------------------------------------------------------------------------
    def check_volume(self, name: str, volume: Any) -> None:
        if isinstance(volume, (bool, np.bool_)) or not isinstance(volume, numbers.Real) \
                or not (math.isfinite(volume) and 0 < float(volume) <= self.max_volume):
            raise ValueError(f"{name} must be a volume in (0, {self.max_volume:.3g}] m^3 (the pan filled "
                             f"{GRID_MAX:g} wall heights deep), got {volume!r}")

    def check_options(self, options: dict | None, extra: frozenset = frozenset(), num_reset: int | None = None) -> dict:
        """The reset options, all checked before anything changes: names, the volume, the task's
        (Gather's target, for `num_reset` envs; default all). heights and pose are checked by
        the simulator, before it changes anything; `reset` undoes the draws made before that."""
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        allowed = self.allowed_reset_options | extra
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: {sorted(allowed)}")
        if options.get("volume") is not None:
            self.check_volume("options['volume']", options["volume"])
        self.task.check_reset_options(options, self.num_envs if num_reset is None else num_reset)
        return options

    def reset(self, env_ids: np.ndarray, rngs: list, options: dict) -> None:
        """Seeded reset of the selected envs: material draw, pour, then the task's goal. Options
        must have passed check_options; a refusal of the simulator's (heights, pose) leaves the
        envs, their materials and their generators as they were."""
        saved_states = [rng.bit_generator.state for rng in rngs]
        saved_materials = [self.sim.materials[i] for i in env_ids] if self.randomize_material else None
        try:
            if self.randomize_material:
                self.sim.set_materials([randomised_material(self.base_material, rng) for rng in rngs],
                                       env_ids=env_ids)
            volume = options.get("volume")
            self.sim.reset(options.get("heights"), options.get("pose"), env_ids=env_ids,
                           volume=None if volume is None else float(volume), rngs=rngs)
        except Exception:
            for rng, state in zip(rngs, saved_states):
                rng.bit_generator.state = state
            if saved_materials is not None:
                self.sim.set_materials(saved_materials, env_ids=env_ids)
            raise
        self.task.reset(self.sim, env_ids, rngs, options)
        self.elapsed[env_ids] = 0

    def set_max_episode_steps(self, steps: int) -> None:
        """The episode length the time feature (state[9]) counts to."""
        self.max_episode_steps = int(steps)
        self._obs_consts[K_EPISODE_STEPS] = self.max_episode_steps

    # --- step ----------------------------------------------------------------------------
    def check_actions(self, actions: Any) -> np.ndarray:
        """(B, 3) float64 actions; TypeError for anything but real numbers, ValueError for a wrong
        shape or NaN/inf. Also splits them (clipped) into the rates and flicks that step() applies."""
        a = as_real_array(actions, "action", np.float64)
        if a.shape != (self.num_envs, 3):
            expected = "(3,)" if self.num_envs == 1 else f"({self.num_envs}, 3)"
            raise ValueError(
                f"action must have shape {expected} (pitch rate, roll rate, flick), got {np.shape(actions)}"
            )
        self._split_actions(a)
        return a

    def _split_actions(self, a: np.ndarray) -> None:
        pose_mode = self.action_mode == "pose"
        args = (pose_mode, self.sim.pose, 1.0 / self.ctrl_dt, self.max_tilt, self.flick_threshold)
        if a.ndim == 1:  # the one env's (3,)
            finite, self._any_flick = split_action(a, self.max_rate, self._rates, self._flick, 0, *args)
        else:
            finite, self._any_flick = split_actions(a, self.max_rate, self._rates, self._flick, *args)
        if not finite:
            raise ValueError("action must be finite (found NaN or inf)")

    def step(self, actions: np.ndarray) -> tuple:
        """Apply (B, 3) actions for one control step; returns `results()`."""
        self.check_actions(actions)
        self._advance()
        return self.results()

    def advance(self, actions: np.ndarray) -> None:
        """step() without the dicts, for a float array of the right shape, (B, 3) or, with one
        env, (3,) (PanEnv has checked it): ValueError for NaN/inf, else one step and its
        read-out (`_read_out`)."""
        self._split_actions(actions)
        self._advance()

    def _advance(self) -> None:
        """One step and its read-out in one compiled call (`step_and_read_out`). The split made
        the rates and flicks valid, so the simulator's input checks are skipped."""
        sim, task = self.sim, self.task
        flick = self._flick if self._any_flick else None
        if sim.readout_weights is not task.weights:  # replaced by hand: step, then read out
            sim.advance(self._rates, flick, self.substeps)
            self._read_out(advance=True)
            return
        threaded, args = sim.kernel_args(self._rates, flick, self.substeps)
        kernel = step_and_read_out_parallel if threaded else step_and_read_out
        outputs = self._new_outputs()
        start = time.perf_counter()
        sim.num_airborne = kernel(*args, task.kind, sim.initial_volume, task.goal_channel, task.observed,
                                  task.consts, task.state, self.elapsed, self._obs_consts, *outputs)
        sim.thread_choice.done(time.perf_counter() - start)

    def evaluate_at_reset(self) -> tuple:
        """The read-out of the state reset() left (spill terms 0, no step counted); returns `results()`."""
        self._read_out(advance=False)
        return self.results()

    def _read_out(self, advance: bool) -> None:
        """One compiled pass (`read_out`) from the simulator's state to the read-out's arrays."""
        sim, task = self.sim, self.task
        kernel = read_out_parallel if sim.thread_choice.threads > 1 else read_out
        kernel(task.kind, advance, sim.heights, sim.airborne_heights_view, sim._body, sim.initial_volume,
               task.field_sums(sim, advance), task.goal_channel, task.observed, task.consts, task.state,
               self.elapsed, self._obs_consts, *self._new_outputs())

    def _new_outputs(self) -> tuple:
        """A read-out's arrays (volume table, values: the task's terms, "spill", reward; success;
        terminated; grid; state), kept as the last read-out's: the observation always new, the
        rest new unless `reuse_outputs`."""
        B = self.num_envs
        if self.reuse_outputs:
            values, volumes, success, terminated, _ = self._reused_outputs()
        else:
            volumes = np.empty((len(VOLUME_KEYS), B))
            values = np.empty((self.task.num_values, B))
            success = np.empty(B, dtype=bool)
            terminated = np.empty(B, dtype=bool)
        self._volume_table, self._values, self._success, self._terminated = volumes, values, success, terminated
        self._grid = grid = np.empty(self._grid_shape, dtype=np.float32)
        self._state = state = np.empty((B, STATE_SIZE), dtype=np.float32)
        return volumes, values, success, terminated, grid, state

    def _reused_outputs(self):
        """(values, volume table, success, terminated, the first env's column of values and
        volumes as one flat view) for `reuse_outputs`; made on first use, and again after
        unpickling, which would have copied the views apart."""
        if self._outputs is None:
            num_values = self.task.num_values
            table = np.zeros((num_values + len(VOLUME_KEYS), self.num_envs))
            self._outputs = (table[:num_values], table[num_values:], np.zeros(self.num_envs, dtype=bool),
                             np.zeros(self.num_envs, dtype=bool), table[:, 0])
        return self._outputs

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_outputs"] = None
        return state

    def results(self) -> tuple:
        """The last read-out as (reward (B,), terms {name: (B,)}, success (B,), terminated (B,),
        volumes {name: (B,)}), views of its fresh arrays. terminated: success with no rice in
        the air, when the task terminates on success (tasks.py); never at a reset."""
        values = self._values
        terms = dict(zip(self.task.reward_keys, values))
        volumes = dict(zip(VOLUME_KEYS, self._volume_table))
        return values[-1], terms, self._success, self._terminated, volumes

    # --- observation and info ------------------------------------------------------------
    def observe(self) -> dict[str, np.ndarray]:
        """The batched observation {"grid": (B, 3, H, W), "state": (B, STATE_SIZE)} float32 of the
        last read-out (after step() or evaluate_at_reset()); every read-out makes new arrays."""
        return {"grid": self._grid, "state": self._state}

    def make_renderer(self, fps: int) -> Any:
        """A PanRenderer for this pan and task (pygame is imported only when a window opens)."""
        from .render import PanRenderer

        return PanRenderer(self.pan, plate=self.task.plate(), fps=fps)

    @staticmethod
    def batched_info(success: np.ndarray, terms: dict, volumes: dict) -> dict[str, Any]:
        initial = volumes["initial"]
        spilled = volumes["spilled"] / np.where(initial > 0, initial, 1.0)
        return {
            "is_success": np.asarray(success, dtype=bool),
            "reward_terms": {k: np.asarray(v, dtype=np.float64) for k, v in terms.items()},
            "spilled_fraction": spilled,
            "volumes": {k: np.asarray(v, dtype=np.float64) for k, v in volumes.items()},
        }


class PanEnv(gym.Env):
    """A frying pan of fried rice: tilt it (and flick it) to gather, spread, toss or serve.

    ## Description
    The pan's contents are a height field on a round pan's grid, moved by deformation
    surfaces (MODEL.md): tilting the pan makes the body slide as one object, over-steep
    piles collapse to the angle of repose, rice heaped over the wall spills, and a flick
    throws rice from the far rim back towards the handle. The tasks (`task=`):
    "gather" (into a target disk of 0.6 pan radii), "spread" (an even layer), "toss"
    (flick and catch), "serve" (onto a plate beyond the far rim, where the flick throws
    from). Registered as granular_env/Gather-v1, Spread-v1, Toss-v1, Serve-v1; the
    sizes and thresholds were measured against this model (granular_env/tasks.py).

    ## Action Space
    `Box(-1, 1, (3,), float32)`, read by `action_mode` (granular_env/actions.py):
    - "rates" (default; the Wii Remote's axes): [pitch rate, roll rate] as fractions of the
      maximum tilt rate (pi rad/s);
    - "pose": [pitch, roll] targets as fractions of the maximum tilt (40 deg), reached at most
      at the maximum tilt rate (pi / 30 rad a step) and then held; 0 is the level pan.
    Positive pitch slides rice towards increasing row index, positive roll towards increasing
    column index. a[2] is the flick: none at a[2] <= `flick_threshold` (FLICK_THRESHOLD, 0.5),
    else strength (a[2] - 0.5) / 0.5 in (0, 1] (`flick_action(strength)` gives the action
    value for a strength), so an exploring policy's noise around 0 does not flick. Out-of-range
    values are clipped; any int or float dtype, in either byte order, is taken as float64; a
    wrong shape or NaN raises ValueError, complex, bool, text or object values TypeError. One
    step is 1/30 s (one physics step of 1/30 s by default, whatever other SimParams field is
    given; `params=SimParams(sim_dt=1/120)` runs four finer ones).

    ## Observation Space
    `Dict("grid": Box(0, 4, (3, H, W), float32), "state": Box(-1, 1, (16,), float32))`:
    grid channel 0 is the rice height / wall height, channel 1 the airborne rice height /
    wall height over the cell it is above, channel 2 the goal (Gather: 1 on the goal region;
    Spread: the even-layer height / wall height on pan cells; Serve: 1 on the rim cells
    facing the plate; Toss: 0); all 0 outside the pan. state (entries are only appended, so
    index i keeps its meaning):
    - [0:2] [pitch, roll] / max tilt; [2:4] [pitch rate, roll rate] / max rate; [4:6]
      [v_y, v_x] / 1.4 m/s;
    - [6:8] the goal state (Gather: its bearing's rim point (y, x), or the disk's centre, in
      pan radii; Serve: plate direction (sin, cos); Spread: [this episode's success CV
      threshold, the current CV] / 3; Toss: 0);
    - [8] airborne fraction of the initial volume; [9] time, 2 t / max_episode_steps - 1;
    - [10] spilled fraction; [11] spilled / the task's spill limit, clipped to 1 (1: success
      is out of reach; the limit is max_spill, 5%, and for Gather 1 - success_fraction, 10%);
      [12] landed fraction (cumulative, clipped to 1); [13] plate fraction (Serve; else 0);
      [14] the task's progress measure p in [0, 1] (granular_env/tasks.py); [15] 1 while
      the success flag holds, else 0.
    All fractions are of the volume at reset.

    ## Rewards
    Chosen at construction (`reward_mode`, `task_options`); the sum of three named terms in
    `info["reward_terms"]` (granular_env/tasks.py has the formulas):
    - "progress": potential-based shaping gamma * Phi(s') - Phi(s) with Phi = p - 1 from the
      task's progress measure p (Gather: 0.5 x in-region / 90% + 0.5 x (1 - mean distance to
      the goal region / 2 pan radii), spilled rice at 2; Spread: how far the CV has come from the
      pour's towards the threshold; Toss: (landed + 0.5 x airborne) / 60%, saturating; Serve:
      0.5 x plate / 90% + 0.5 x (1 - mean distance to the plate-side rim / 2)); gamma
      (task option, 0.98: the agents') keeps the optimal policy unchanged (Ng et al. 1999).
      0 with reward_mode="sparse";
    - "success": success_bonus (10) at the step the episode ends on success;
    - "spill": -spill_penalty (10) x the fraction of the initial volume spilled this step.
    No failing episode, whatever shortcut it takes (dump, stall, spill, flick every step,
    re-toss), returns as much as a success (tests/test_env_rewards.py). The undiscounted sum
    of the progress terms includes (1 - gamma) |Phi| a step, so compare policies by their
    discounted return (or pass task_options={"gamma": 1.0} for plain differences).

    ## Starting State
    A seeded pour: the simulator's heap of a random amount (0.8-1.2 x `pour_volume`) at a
    random spot, the pan level and at rest, and a seeded goal (Gather's bearing is redrawn
    while the pour already fills half of its segment). `reset(options=...)` accepts
    "volume" (m^3, exact pour), "heights" ((H, W) m), "pose" ((2,) rad) and, for Gather,
    "target" ((y, x): the bearing, or with region="disk" the centre in pan radii); other
    names raise ValueError listing these. Every option is checked before anything changes:
    a refused reset leaves the env (its pans, materials and generator) as it was.

    ## Episode End
    Success (`info["is_success"]`, every step): Gather >= 90% of the rice in the segment beyond
    the chord 0.3 pan radii from the centre across the seeded bearing (in the disk, for
    region="disk");
    Spread CV of the heights < 0.4 x its value at reset with < 5% spilled; Toss >= 60% of
    the volume landed back with < 5% spilled; Serve >= 90% on the plate with < 5% spilled.
    An episode terminates on success with no rice in the air (with the success bonus; the
    flag is then set at its last step); `task_options={"terminate_on_success": False}` runs
    to the time limit instead and pays (1 - gamma) x success_bonus at every step in success.
    A policy is judged by the flag at the episode's last step. Episodes are truncated at 300
    steps (Toss 150) by the registered TimeLimit. With
    `gym.make(id, max_episode_steps=n)` the time feature counts to n (the TimeLimit's), in
    every vectorization mode; a bare `PanEnv(max_episode_steps=n)` truncates at n itself.

    ## Arguments
    `gym.make("granular_env/Gather-v1", render_mode=None, material="fried_rice",
    radius_cells=10, transport="flow", collapse=None, surface="cone", pour_volume=None (the task's:
    Gather 2.5e-4 m^3, Spread 3e-4 m^3, Toss and Serve 5e-4 m^3),
    randomize_material=False, task_options=None, action_mode="rates", reward_mode="dense",
    flick_threshold=0.5)`. `randomize_material=True` scales the material's repose, friction
    and collapse speed by seeded factors at every reset. `task_options` passes task constants
    (e.g. {"chord": 0.4} for Gather) and the reward's: spill_penalty (10),
    success_bonus (10), gamma (0.98), terminate_on_success (True). action_mode: "rates" or
    "pose"; reward_mode: "dense" or "sparse" (no progress term); other values raise
    ValueError naming the argument and the allowed values.
    `transport="rigid"` is the paper's one-object body; `collapse=None` is "none" under the
    flow and "proposed" under the rigid body.

    ## Version History
    * v0: initial release. Revised (issue 5): Spread's state[6:8] carries the episode's CV
      threshold and the current CV (/ 3) instead of zeros, so its success is observable.
      Revised (issue 4, speed): one physics step of 1/30 s per control step (was four of
      1/120 s) and the velocity in state[4:6] over a fixed 1.4 m/s (was the per-step cap).
    * v1 (issue 11, physics v2): the per-cell flow (`transport="flow"`, docs/MODEL.md s.2.1)
      is the default, so rice flows, rests against the wall and stays in a tilted pan; Gather's
      goal is the rim segment on a seeded side (a slid heap spreads under the flow, so v0's
      disk cannot be reached); Spread's threshold is 0.4 x the pour's CV (was 0.8, which
      random actions now meet 88% of the time). v0's goals are Gather's
      `task_options={"region": "disk"}` and Spread's `{"cv_ratio": 0.8}`, and its physics
      `transport="rigid"` before the rigid body's jam fix (its rewards, state and flick
      mapping are not kept); gym.make of a v0 id names v1.
      Also (issue 12, learning): rewards are potential-based shaping + a success bonus +
      the spill cost (were per-task dense terms that dumping or re-tossing could win);
      episodes end on success; state[10:16] appended (spilled, spill budget, landed, plate,
      progress, success); a flick only above a[2] = 0.5 (was any a[2] > 0); action_mode="pose".
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 30}
    _np_random: Any  # gym.Env's, restored by a refused reset
    _np_random_seed: Any

    def __init__(self, task: str = "gather", render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.core = PanCore(1, task=task, reuse_outputs=True, **kwargs)
        # a bare PanEnv(max_episode_steps=n) truncates by itself; else the TimeLimit gym.make adds does
        self._truncates = kwargs.get("max_episode_steps") is not None
        self.task_name = task
        self.render_mode = render_mode
        self.observation_space = self.core.observation_space
        self.action_space = self.core.action_space
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.core.ctrl_dt))}
        self._renderer: Any = None  # a PanRenderer, made on the first render()
        self._reset_done = False

    @property
    def sim(self) -> PanSimulator:
        return self.core.sim

    @property
    def task(self) -> Any:
        return self.core.task

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict[str, np.ndarray], dict]:
        options = self.core.check_options(options)  # first: a refused reset changes nothing
        saved: tuple = (self._np_random, self._np_random_seed, self.core.sim.rngs)
        super().reset(seed=seed)
        try:
            self.core.sim.rngs = [self.np_random]
            self.core.reset(np.array([0]), [self.np_random], options)
        except Exception:
            self._np_random, self._np_random_seed, self.core.sim.rngs = saved
            raise
        if not self._truncates:
            limit = enclosing_time_limit(self)
            if limit is not None and limit != self.core.max_episode_steps:
                self.core.set_max_episode_steps(limit)
        self._reset_done = True
        self.core.evaluate_at_reset()
        _, info = self._info()
        if self.render_mode == "human":
            self.render()
        return self._obs(), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        if not self._reset_done:
            raise RuntimeError("call reset() before step()")
        # native float32 and float64 arrays go to the compiled split as they are (a cast costs 0.4 us)
        if type(action) is np.ndarray and action.dtype.char in "fd" and action.dtype.isnative:
            a = action
        else:
            a = as_real_array(action, "action")
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,) (pitch rate, roll rate, flick), got {a.shape}")
        self.core.advance(a)
        reward, info = self._info()
        if self.render_mode == "human":
            self.render()
        # terminated: success with nothing in the air (PanCore.results); the TimeLimit truncates
        terminated = bool(self.core._terminated[0])
        truncated = self._truncates and self.core.elapsed[0] >= self.core.max_episode_steps
        return self._obs(), reward, terminated, truncated, info

    def _obs(self) -> dict[str, np.ndarray]:
        core = self.core
        return {"grid": core._grid[0], "state": core._state[0]}

    def _info(self) -> tuple[float, dict[str, Any]]:
        """(reward, info) of the one env from the last read-out's arrays, as Python scalars."""
        core = self.core
        reward_keys = core.task.reward_keys
        # the terms, "spill", the reward, then the volumes: one list from one flat view
        values = core._reused_outputs()[4].tolist()
        volumes_0 = dict(zip(VOLUME_KEYS, values[len(reward_keys) + 1:]))
        initial = volumes_0["initial"]
        return values[len(reward_keys)], {
            "is_success": core._success.item(0),
            "reward_terms": dict(zip(reward_keys, values)),
            "spilled_fraction": volumes_0["spilled"] / initial if initial > 0 else 0.0,
            "volumes": volumes_0,
        }

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self._renderer is None:
            self._renderer = self.core.make_renderer(self.metadata["render_fps"])
        frame = self._renderer.frame_from_sim(self.core.sim, 0, self.core.task)
        if self.render_mode == "rgb_array":
            return frame
        self._renderer.show(frame)
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def get_keys_to_action(self) -> dict[tuple[int, ...], np.ndarray]:
        """Held pygame keys -> action, for `gymnasium.utils.play.play(env, noop=keys.NOOP)`:
        the keyboard policy's keys (granular_env/keys.py), each combination one constant action."""
        try:
            import pygame
        except ImportError as err:
            raise ImportError("get_keys_to_action needs pygame: pip install 'granular-env[render]'") from err
        with warnings.catch_warnings():  # before pygame.init(), which play() calls next: the names are SDL's own
            warnings.simplefilter("ignore")
            return keys_to_action(pygame.key.key_code)

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderer"] = None  # a pygame window does not pickle; it reopens on demand
        return state


MAX_WRAPPER_FRAMES = 24  # how far up the call stack a reset looks for the TimeLimit calling it


def enclosing_time_limit(env: gym.Env) -> int | None:
    """max_episode_steps of the TimeLimit wrapper whose reset() is calling `env`'s, if any.

    gym.make(id, max_episode_steps=n) puts the limit in a TimeLimit around the env and tells
    the env nothing (its spec says None); the time feature (state[9]) must count to that n,
    in the single env and in "sync"/"async" vector envs alike. The wrapper's reset is a
    caller of this reset, so its frame is on the stack."""
    frame: Any = sys._getframe(1)
    for _ in range(MAX_WRAPPER_FRAMES):
        if frame is None:
            return None
        owner = frame.f_locals.get("self")
        if isinstance(owner, gym.wrappers.TimeLimit) and owner.unwrapped is env:
            return int(owner._max_episode_steps)
        frame = frame.f_back
    return None


def make_rngs(seed: int | None, num_envs: int) -> list[np.random.Generator]:
    """One Generator per sub-env, seeded seed + i exactly as SyncVectorEnv seeds its envs."""
    if seed is None:
        return [seeding.np_random(None)[0] for _ in range(num_envs)]
    return [seeding.np_random(seed + i)[0] for i in range(num_envs)]
