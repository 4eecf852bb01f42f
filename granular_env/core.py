"""PanCore, the batched shell both envs share: the simulator and the task, the spaces, action
and reset-option checks, seeded resets (material randomisation -> pour -> goal), and the
batched observation and info.

A step is two compiled calls: the simulator's step of every pan, then the task's read-out
(kernels.py). PanEnv (env.py) is PanCore with one pan;
PanVectorEnv (vector.py) is PanCore with B pans and autoreset.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any

import numpy as np
from gymnasium import error, spaces

from .actions import ACTION_SIZE, FLICK_THRESHOLD, check_action_mode, check_flick_threshold
from .checks import as_real_array, check_int, is_bool, is_real
from .kernels import split_action, split_actions, task_kernels
from .materials import Material, as_material
from .observation import K_EPISODE_STEPS, OBS_CONSTS, OBS_GRID, STATE_SIZE
from .pan import MAX_FILL_WALL_HEIGHTS, ROUND_PRESETS, Pan
from .randomisation import randomised_material
from .sim import PanSimulator, SimParams
from .sim.inputs import check_volume, checked_heights, checked_poses
from .sim.simulator import VOLUME_KEYS
from .tasks import check_task_name, make_task
from .tasks.base import R_REWARD

CTRL_DT = 1.0 / 30.0  # s: control at 30 Hz, the rate a Wii Remote's reports are read at here
# The envs' physics step is the control step: transport shifts as many cells as the body
# moves, collapse rates are per unit time (SimParams.collapse_reference_dt), and a flight
# lands where its path meets the bottom, so one step of 1/30 s tracks four of 1/120 s
# (tests/test_sim_timestep.py) at a quarter of the cost. Pass params=SimParams(sim_dt=...) for more;
# params that do not name sim_dt keep this step (SimParams.names_sim_dt).
ENV_SIM_PARAMS = SimParams(sim_dt=CTRL_DT)
MAX_SUBSTEPS = 1000  # physics steps per control step at most: sim_dt >= CTRL_DT / 1000 in the envs
SUBSTEP_TOLERANCE = 1e-6  # relative: how near a whole number of steps a named sim_dt must put a control step
# Observed bulk velocity unit, m/s: the launch speed of a full toss, sqrt(2 g 0.10 m) = 1.40
# m/s (Ko & Hu 2020, see SimParams.toss_lift), about what a slide across the pan reaches at
# the max tilt (clipped to +-1 beyond).
VELOCITY_SCALE = 1.4
GRID_MAX = MAX_FILL_WALL_HEIGHTS  # obs grid clip, in wall heights: the deepest fill a pour may make
COMMON_RESET_OPTIONS = frozenset({"volume", "heights", "pose"})
FIRST_ENV = 0  # PanEnv's one env
READOUT_SUMS = 1  # the field sums' place in the read-out's inputs (`PanCore._readout_inputs`)


def _env_params(params) -> SimParams:
    """The envs' SimParams: ENV_SIM_PARAMS by default; given params keep their fields, and
    the envs' 1/30 s step unless they name sim_dt, which must divide it into a whole number of
    steps, at most MAX_SUBSTEPS."""
    if params is None:
        return ENV_SIM_PARAMS
    if isinstance(params, dict):  # the JSON form of a recorded env spec
        params = SimParams.from_dict(params)
    if not isinstance(params, SimParams):
        raise TypeError(f"params must be a SimParams, got {type(params).__name__}")
    if not params.names_sim_dt:
        return dataclasses.replace(params, sim_dt=CTRL_DT)
    steps = CTRL_DT / params.sim_dt
    # a float32 1/60 is 2 steps to 4e-8: room for a step given in single precision
    if not (1 <= round(steps) <= MAX_SUBSTEPS and abs(steps - round(steps)) <= SUBSTEP_TOLERANCE * steps):
        raise ValueError(
            f"params.sim_dt must be the 1/30 s control step divided by a whole number n in 1..{MAX_SUBSTEPS} in "
            f"the envs (1/30, 1/60, 1/120, ... s; the envs step 1/30 s whatever it is), got {params.sim_dt!r}"
            f" ({steps:.7g} steps a control step)"
        )
    return params


def core_keywords() -> frozenset[str]:
    """The env options PanCore takes from a user (through PanEnv, PanVectorEnv, gym.make and the
    RLlib creator): its arguments less those the envs set themselves."""
    return frozenset(inspect.signature(PanCore.__init__).parameters) - frozenset(_CORE_INTERNAL)


def check_env_keywords(owner: str, kwargs: dict, own: tuple[str, ...]) -> None:
    """TypeError naming `owner` (PanEnv, PanVectorEnv) and every keyword it takes (`own` and
    PanCore's), for a keyword it does not take, before anything is built."""
    core = core_keywords()
    unknown = sorted(set(kwargs) - core)
    if unknown:
        raise TypeError(f"{owner} got unexpected keyword argument(s) {unknown}; allowed: {sorted({*own, *core})}")


class ResetNeeded(error.ResetNeeded, RuntimeError):
    """step() or render() before the first reset(): gymnasium's ResetNeeded, as gym.make's
    OrderEnforcing (and so SyncVectorEnv's envs) raise it, and a RuntimeError, as this package
    raised before."""


def check_reset_done(done: bool, call: str) -> None:
    """ResetNeeded for `call` (step, render) unless a reset has been done."""
    if not done:
        raise ResetNeeded(f"call reset() before {call}()")


_CORE_INTERNAL = ("self", "num_envs", "reuse_outputs")  # PanCore's arguments that the envs set themselves


def _check_core_arguments(radius_cells, randomize_material, task_options, max_episode_steps) -> None:
    if not is_real(radius_cells):
        raise TypeError(f"radius_cells must be a number (presets {ROUND_PRESETS}), got {type(radius_cells).__name__}")
    if not is_bool(randomize_material):
        raise TypeError(f"randomize_material must be a bool (True or False), got {type(randomize_material).__name__}")
    if task_options is not None and not isinstance(task_options, dict):
        raise TypeError(f"task_options must be a dict, got {type(task_options).__name__}")
    if max_episode_steps is not None:
        check_int("max_episode_steps", max_episode_steps, 1, note=" or None (the task's)")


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
        check_task_name(task)
        check_action_mode(action_mode)
        check_flick_threshold(flick_threshold)
        self.base_material = as_material(material)
        _check_core_arguments(radius_cells, randomize_material, task_options, max_episode_steps)
        params = _env_params(params)
        self.pan = Pan.round(radius_cells)
        self.task = make_task(task, self.pan, num_envs, task_options, reward_mode=reward_mode)
        self._bind_kernels()
        self.action_mode = action_mode
        self.flick_threshold = float(flick_threshold)
        self.max_episode_steps = int(max_episode_steps or self.task.max_episode_steps)
        self.randomize_material = bool(randomize_material)
        self._make_simulator(
            num_envs, pour_volume, dict(collapse=collapse, transport=transport, surface=surface, params=params)
        )
        self._set_timing()
        self._make_spaces()
        self._make_buffers(reuse_outputs)

    def _make_simulator(self, num_envs: int, pour_volume: float | None, options: dict) -> None:
        """The simulator of the task's pour (and plate), its kernel summing the reward's fields."""
        if pour_volume is None:
            pour_volume = self.task.pour_volume
        check_volume("pour_volume", pour_volume, self.pan.max_volume)
        plate = self.task.plate()
        if plate is not None:
            options["plate"] = plate
        # no observation, reward or frame reads the contact-time tracer, so the envs leave it out
        self.sim = PanSimulator(
            self.pan, self.base_material, num_envs=num_envs, pour_volume=pour_volume, track_tracer=False, **options
        )
        self.num_envs = self.sim.num_envs
        self.sim.set_readout_weights(self.task.weights)  # the kernel sums the reward's fields each step

    def _set_timing(self) -> None:
        """Physics steps per control step, and the scales of the observed pose, rates and speed."""
        sp = self.sim.sim_params
        substeps = CTRL_DT / sp.sim_dt
        self.substeps = max(1, int(round(substeps)))
        self.ctrl_dt = self.substeps * sp.sim_dt
        self.max_tilt = sp.max_tilt
        self.max_rate = sp.max_tilt_rate
        self.velocity_scale = VELOCITY_SCALE
        self.inv_wall = 1.0 / self.pan.wall_height

    def _make_spaces(self) -> None:
        H, W = self.pan.shape
        self.observation_space = spaces.Dict(
            {
                "grid": spaces.Box(0.0, GRID_MAX, (OBS_GRID.size, H, W), np.float32),
                "state": spaces.Box(-1.0, 1.0, (STATE_SIZE,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
        self.allowed_reset_options = COMMON_RESET_OPTIONS | self.task.reset_options

    def _make_buffers(self, reuse_outputs: bool) -> None:
        """The step counts, the split actions, the read-out's constants and its outputs' shapes."""
        B = self.num_envs
        self.elapsed = np.zeros(B, dtype=np.int64)
        self._grid_shape = (B, OBS_GRID.size, *self.pan.shape)
        self.reuse_outputs = reuse_outputs
        self._outputs = None  # the reused output arrays (`_reused_outputs`)
        self._inputs: tuple | None = None  # the read-out's input arrays (`_readout_inputs`)
        self._rates = np.zeros((B, 2))
        self._flick = np.zeros(B)
        self._any_flick = False
        self._obs_consts = np.zeros(OBS_CONSTS.size)
        obs_consts = {
            "inv_wall": self.inv_wall,
            "grid_max": GRID_MAX,
            "episode_steps": self.max_episode_steps,
            "inv_tilt": 1.0 / self.max_tilt,
            "inv_rate": 1.0 / self.max_rate,
            "inv_speed": 1.0 / self.velocity_scale,
        }
        for field, value in obs_consts.items():
            self._obs_consts[getattr(OBS_CONSTS, field)] = value

    # --- reset ---------------------------------------------------------------------------
    def check_options(self, options: dict | None, extra: frozenset = frozenset(), num_reset: int | None = None) -> dict:
        """The reset options for `num_reset` envs (default all), all checked before anything
        changes: names, the volume, the heights (as the simulator checks them, and their total
        volume), the pose and the task's (Gather's target). The simulator checks heights and
        pose again; `reset` undoes the draws made before a refusal of its."""
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
        allowed = self.allowed_reset_options | extra
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: {sorted(allowed)}")
        n = self.num_envs if num_reset is None else num_reset
        if options.get("volume") is not None:
            check_volume("options['volume']", options["volume"], self.pan.max_volume)
        if options.get("heights") is not None:
            checked_heights(options["heights"], n, self.pan, "options['heights']")
        checked_poses(options.get("pose"), n, self.sim.sim_params.max_tilt)
        self.task.check_reset_options(options, n)
        return options

    def reset(self, env_ids: np.ndarray, rngs: list, options: dict) -> None:
        """Seeded reset of the selected envs: material draw, pour, then the task's goal. Options
        must have passed check_options; a refusal of the simulator's (heights, pose) leaves the
        envs, their materials and their generators as they were."""
        saved_states = [rng.bit_generator.state for rng in rngs]
        saved_materials = [self.sim.materials[i] for i in env_ids] if self.randomize_material else None
        try:
            if self.randomize_material:
                self.sim.set_materials([randomised_material(self.base_material, rng) for rng in rngs], env_ids=env_ids)
            volume = options.get("volume")
            self.sim.reset(
                options.get("heights"),
                options.get("pose"),
                env_ids=env_ids,
                volume=None if volume is None else float(volume),
                rngs=rngs,
            )
        except Exception:
            for rng, state in zip(rngs, saved_states):
                rng.bit_generator.state = state
            if saved_materials is not None:
                self.sim.set_materials(saved_materials, env_ids=env_ids)
            raise
        self.task.reset(self.sim, env_ids, rngs, options)
        self.elapsed[env_ids] = 0

    def set_max_episode_steps(self, steps: int) -> None:
        """The episode length the time feature (obs OBS_TIME) counts to."""
        self.max_episode_steps = int(steps)
        self._obs_consts[K_EPISODE_STEPS] = self.max_episode_steps

    # --- step ----------------------------------------------------------------------------
    def check_actions(self, actions: Any) -> np.ndarray:
        """(B, ACTION_SIZE) float64 actions; TypeError for anything but real numbers, ValueError for a wrong
        shape or NaN/inf. Also splits them (clipped) into the rates and flicks that step() applies."""
        a = as_real_array(actions, "action", np.float64)
        if a.shape != (self.num_envs, ACTION_SIZE):
            raise ValueError(f"action must have shape ({self.num_envs}, {ACTION_SIZE}) (pitch rate, roll rate, "
                             f"flick per env), got {np.shape(actions)}")  # fmt: skip
        self._split_actions(a)
        return a

    def _split_actions(self, a: np.ndarray) -> None:
        pose_mode = self.action_mode == "pose"
        args = (pose_mode, self.sim.pose, 1.0 / self.ctrl_dt, self.max_tilt, self.flick_threshold)
        if a.ndim == 1:  # the one env's (ACTION_SIZE,)
            finite, self._any_flick = split_action(a, self.max_rate, self._rates, self._flick, 0, *args)
        else:
            finite, self._any_flick = split_actions(a, self.max_rate, self._rates, self._flick, *args)
        if not finite:
            raise ValueError("action must be finite (found NaN or inf)")

    def step(self, actions: np.ndarray) -> tuple:
        """Apply (B, ACTION_SIZE) actions for one control step; returns `results()`."""
        self.check_actions(actions)
        self._advance()
        return self.results()

    def advance(self, actions: np.ndarray) -> None:
        """step() without the dicts, for a float array of the right shape, (B, ACTION_SIZE)
        or, with one env, (ACTION_SIZE,) (PanEnv has checked it): ValueError for NaN/inf, else
        one step and its read-out (`_read_out`)."""
        self._split_actions(actions)
        self._advance()

    def _advance(self) -> None:
        """One step of every pan, then its read-out. The split made the rates and flicks valid,
        so the simulator's input checks are skipped."""
        self.sim.advance(self._rates, self._flick if self._any_flick else None, self.substeps)
        self._read_out(advance=True)

    def evaluate_at_reset(self) -> tuple:
        """The read-out of the state reset() left (spill terms 0, no step counted); returns `results()`."""
        self._read_out(advance=False)
        return self.results()

    def _read_out(self, advance: bool) -> None:
        """One compiled pass (the task's `read_out`) from the simulator's state to the read-out's arrays."""
        sim = self.sim
        kernel = self.kernels.read_out_parallel if sim.thread_choice.threads > 1 else self.kernels.read_out
        kernel(
            advance,
            sim.heights,
            sim.airborne_heights_view,
            sim._body,
            self._readout(self.task.field_sums(sim, advance)),
        )

    def _readout(self, sums: np.ndarray) -> tuple:
        """The read-out kernels' `readout` (kernels.read_out_env) with the field sums `sums` and
        new outputs (`_new_outputs`)."""
        return (*self._readout_inputs(sums), *self._new_outputs())

    def _readout_inputs(self, sums: np.ndarray) -> tuple:
        """The read-out's input arrays, kept while `sums` stays the same array (they are only
        ever changed in place): gathering them costs each step a dozen attribute lookups."""
        inputs = self._inputs
        if inputs is None or inputs[READOUT_SUMS] is not sums:
            sim, task = self.sim, self.task
            inputs = (sim.initial_volume, sums, task.goal_channel, task.observed, task.consts, task.state,
                      self.elapsed, self._obs_consts)  # fmt: skip
            self._inputs = inputs
        return inputs

    def _new_outputs(self) -> tuple:
        """A read-out's arrays (volume table, values: the task's REWARD_VALUES; success;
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
        """(values, volume table, success, terminated, and last the first env's column of values
        (REWARD_VALUES) and volumes (VOLUME_KEYS) as one flat view) for `reuse_outputs`; made on
        first use, and again after unpickling, which would have copied the views apart."""
        if self._outputs is None:
            num_values = self.task.num_values
            table = np.zeros((num_values + len(VOLUME_KEYS), self.num_envs))
            self._outputs = (
                table[:num_values],
                table[num_values:],
                np.zeros(self.num_envs, dtype=bool),
                np.zeros(self.num_envs, dtype=bool),
                table[:, FIRST_ENV],
            )
        return self._outputs

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_outputs"] = state["_inputs"] = None
        del state["kernels"]  # compiled functions: found again from the task's class
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind_kernels()

    def _bind_kernels(self) -> None:
        self.kernels = task_kernels(type(self.task))

    def results(self) -> tuple:
        """The last read-out as (reward (B,), terms {name: (B,)}, success (B,), terminated (B,),
        volumes {name: (B,)}), views of its fresh arrays. terminated: success with no rice in
        the air, when the task terminates on success (tasks/base.py); never at a reset."""
        values = self._values
        terms = dict(zip(self.task.reward_keys, values))
        volumes = dict(zip(VOLUME_KEYS, self._volume_table))
        return values[R_REWARD], terms, self._success, self._terminated, volumes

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
