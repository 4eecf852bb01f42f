"""The Task base class and what every task shares: the packed arrays' layouts, the reward's
assembly from a task's progress and success, and the option checks.

A task (one module each: gather.py, spread.py, toss.py, serve.py) is a Task subclass with its
goal drawing, its constants and its compiled `score`; the env's step kernel is built for it
from that score (granular_env/kernels.py), so the single env (B = 1) and the vector env share
one implementation and neither has a Python loop over envs. Units: lengths in the goal state
and in the distance terms are in pan radii (`pan.radius`, the centre-to-outermost-cell
distance); volumes are fractions of the volume at reset.

Reward design (shared by all tasks; Ng, Harada & Russell 1999, "Policy invariance under
reward transformations"): the reward is the sum of three named terms, each in
info["reward_terms"]:
- "progress" = gamma * Phi(s') - Phi(s), potential-based shaping from the task's progress
  measure p(s) in [0, 1] (its `score`), Phi = p - 1 in [-1, 0]; Phi(s') = 0 at a terminal
  step. Shaping of this form leaves the optimal policy of the discounted task unchanged, so
  no potential can be farmed: over an episode it sums (discounted) to gamma^T Phi(s_T) -
  Phi(s_0). `gamma` (task option, default 0.98) should be the agent's discount
  (agents/sb3/ and agents/rllib/ train at it). With reward_mode="sparse" it is 0.
- "success" = `success_bonus` (10) at the step that ends the episode on success
  (`terminate_on_success`, default True); with terminate_on_success=False, (1 - gamma) x
  success_bonus at every step in success, which is worth the same bonus held forever.
- "spill" = -`spill_penalty` (10) x the fraction of the initial volume spilled this step.
The bonus is as large as the largest dense term (a whole-pan spill in one step, -10) and
larger than what any failing episode can collect: its shaping sums to at most
-Phi(s_0) + (1 - gamma) x T x max|Phi| (<= 6 for T = 300 and gamma = 0.98, undiscounted),
its spill term is <= 0, so no shortcut (spilling, dumping, stalling, ending the rice's
motion, re-tossing landed rice: Toss's progress saturates at its target) scores as well as a
success, which scores at least success_bonus - spill_penalty x (spill the task allows).
Every term is bounded whatever the actions. An episode ends early (terminated) only on
success with no rice in the air, and only if terminate_on_success.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit, prange

from ..checks import is_bool, is_real
from ..observation import (
    TASK_EXTRAS,
    TASK_OBSERVED,
    V_AIRBORNE,
    V_LANDED,
    V_PLATE,
    V_SPILLED,
)
from ..pan import Pan
from ..sim.layout import Layout
from ..sim.pour import DEFAULT_POUR_VOLUME
from ..sim.readouts import SUM_AIRBORNE, SUM_HEIGHTS, SUM_SQUARES  # noqa: F401 (re-exported: the tasks)
from ..sim.simulator import serial_and_parallel, weighted_sums

DEFAULT_SPILL_PENALTY = 10.0  # reward lost for spilling the whole initial volume (tuned)
DEFAULT_SUCCESS_BONUS = 10.0  # reward for succeeding: >= the largest dense term (a whole spill)
DEFAULT_GAMMA = 0.98  # the shaping's discount: the agents' (agents/sb3/, agents/rllib/)
REWARD_MODES = ("dense", "sparse")  # dense: progress + success + spill; sparse: success + spill
LOST_DISTANCE = 2.0  # pan radii: spilled rice counts as this far from any goal (the pan's diameter)
MAX_SPILL_PENALTY = 1e6  # beyond, the spill term would swamp every other (and near 1e308 overflow)

# Task.consts: the constants every task has; a task appends its own (`task_layout`).
TASK_CONSTS = Layout(
    "task consts",
    spill_penalty=1,
    cell_area=1,
    success_bonus=1,
    gamma=1,
    shaping=1,
    terminate=1,
    spill_limit=1,
    max_spill=1,
)
T_SPILL_PENALTY, T_CELL_AREA, T_SUCCESS_BONUS = (
    TASK_CONSTS.spill_penalty,
    TASK_CONSTS.cell_area,
    TASK_CONSTS.success_bonus,
)
T_GAMMA, T_SHAPING, T_TERMINATE = TASK_CONSTS.gamma, TASK_CONSTS.shaping, TASK_CONSTS.terminate
T_SPILL_LIMIT = TASK_CONSTS.spill_limit  # the observed spill budget's unit
T_MAX_SPILL = TASK_CONSTS.max_spill  # success needs less spilled (`Task.set_spill_limit`)
# Task.state (B, size): what every task keeps between steps per env; a task appends its own.
TASK_STATE = Layout("task state", prev_spilled=1, prev_potential=1)
S_PREV_SPILLED, S_PREV_POTENTIAL = TASK_STATE.prev_spilled, TASK_STATE.prev_potential
# Task.extras (observation.TASK_EXTRAS), written by `finish_score` at every read-out
X_SPILLED, X_SPILL_BUDGET, X_LANDED = TASK_EXTRAS.spilled, TASK_EXTRAS.spill_budget, TASK_EXTRAS.landed
X_PLATE, X_PROGRESS, X_SUCCESS = TASK_EXTRAS.plate, TASK_EXTRAS.progress, TASK_EXTRAS.success
# the read-out's values (B columns): the reward's terms, then the reward (info["reward_terms"] in order)
REWARD_VALUES = Layout("reward values", progress=1, success=1, spill=1, reward=1)
R_PROGRESS, R_SUCCESS, R_SPILL, R_REWARD = (
    REWARD_VALUES.progress,
    REWARD_VALUES.success,
    REWARD_VALUES.spill,
    REWARD_VALUES.reward,
)


def task_layout(name: str, base: Layout, **fields: int) -> Layout:
    """`base`'s fields (at the same columns), then a task's own: `task_layout("gather consts",
    TASK_CONSTS, success_fraction=1)`."""
    return Layout(name, **{field: base.width(field) for field in base.fields}, **fields)


def check_fraction(name: str, value, zero_allowed: bool) -> None:
    """ValueError unless value is a number in [0, 1] (or (0, 1] when zero is not allowed)."""
    if not is_real(value) or not ((value >= 0 if zero_allowed else value > 0) and value <= 1):
        raise ValueError(f"{name} must be in {'[' if zero_allowed else '('}0, 1], got {value!r}")


def _fraction(value: np.ndarray, initial: np.ndarray) -> np.ndarray:
    return value / np.where(initial > 0, initial, 1.0)


def _field_sums(heights, airborne, has_airborne, weights, out):
    """out[b, k] = (sum h w_k, sum a w_k, sum h^2 w_k) over the grid, for heights h and
    airborne heights a (B, H, W) and weight fields w_k = weights[b, k] (B, K, H, W): the
    simulator's `weighted_sums` per env (which its kernel also runs after every step). Each
    env's sums run in grid order in one thread, so the serial and the threaded kernel give
    the same bits."""
    for b in prange(heights.shape[0]):
        weighted_sums(heights[b], airborne[b], has_airborne[b], weights[b], out[b])


field_sums, field_sums_parallel = serial_and_parallel(_field_sums)


# --- compiled helpers of the scores ------------------------------------------------------
# The arithmetic and its order are those of the numpy expressions the scores replaced, and so
# are the bits.
@njit(cache=True)
def inverse_volume(initial):
    """1 / initial volume (0 for an empty pan), to turn volumes into fractions by one multiply."""
    return 1.0 / initial if initial > 0 else 0.0


@njit(cache=True)
def mean_distance(distance_sums, cell_area, inv, lost):
    """Volume-weighted mean distance (pan radii) of all the initial rice: the rice in the pan
    and in the air at the distances of a distance field (its row of `weighted_sums`, columns
    packed.READOUT_SUMS), the `lost` share at LOST_DISTANCE."""
    return (distance_sums[SUM_HEIGHTS] + distance_sums[SUM_AIRBORNE]) * cell_area * inv + LOST_DISTANCE * max(lost, 0.0)


@njit(cache=True)
def closeness(distance):
    """1 at distance 0, 0 at LOST_DISTANCE pan radii or more."""
    return 1.0 - min(max(distance, 0.0), LOST_DISTANCE) / LOST_DISTANCE


@njit(cache=True)
def staged_progress(fraction, target, distance):
    """A progress measure in two stages: half for the rice's closeness to the goal (`closeness`
    of its mean `distance`), half for the `fraction` of it there, full at `target`."""
    return 0.5 * min(fraction / target, 1.0) + 0.5 * closeness(distance)


@njit(cache=True)
def finish_score(b, progress, succeeded, inv, volumes, consts, state, advance, values, success, terminated, extras):
    """Env b's success, termination, observed extras and reward from its task's score.

    Parameters
    ----------
    b : int
        The env (column of `volumes`, `values`, `success`, `terminated`).
    progress : float
        The task's progress measure p in [0, 1]; the potential is p - 1.
    succeeded : bool
        The task's success test.
    inv : float
        1 / the env's initial volume (`inverse_volume`).
    volumes : (VOLUME_ROWS, B) float64, input
        The volume table.
    consts : (task consts,) float64, input
        The task's constants (TASK_CONSTS columns first).
    state : (task state,) float64, in/out
        Env b's Task.state row: the baselines of the shaping and of the spill term.
    advance : bool
        A step (True) or a reset's read-out (False: every term 0, the baselines set).
    values : (REWARD_VALUES, B) float64, output
        The reward's terms and the reward, column b.
    success, terminated : (B,) bool, output
        Column b: the success flag; success with nothing in the air at a step, when the task
        terminates on success.
    extras : (TASK_EXTRAS,) float32, output
        Env b's observed extras.
    """
    spilled = volumes[V_SPILLED, b] * inv
    landed = volumes[V_LANDED, b] * inv
    success[b] = succeeded
    terminal = advance and consts[T_TERMINATE] > 0.0 and success[b] and volumes[V_AIRBORNE, b] <= 0.0
    terminated[b] = terminal
    extras[X_SPILLED] = spilled
    extras[X_SPILL_BUDGET] = min(spilled / consts[T_SPILL_LIMIT], 1.0)
    extras[X_LANDED] = min(landed, 1.0)
    extras[X_PLATE] = volumes[V_PLATE, b] * inv
    extras[X_PROGRESS] = progress
    extras[X_SUCCESS] = 1.0 if success[b] else 0.0
    _finish_row(values, b, spilled, state, consts, advance, progress - 1.0, success[b], terminal)


@njit(cache=True)
def _finish_row(values, b, spilled, state, consts, advance, potential, success, terminal):
    """values[:, b]: "progress", "success", "spill" and the reward (their sum) from env b's
    potential Phi = p - 1 (Phi(s') = 0 at a terminal step), success flag and spilled
    fraction; at reset (not `advance`) the terms are 0 and the baselines (the previous
    potential and spilled fraction) are set. state: env b's Task.state row."""
    if advance:
        shaped = 0.0 if terminal else potential
        values[R_PROGRESS, b] = consts[T_SHAPING] * (consts[T_GAMMA] * shaped - state[S_PREV_POTENTIAL])
        if consts[T_TERMINATE] > 0.0:
            values[R_SUCCESS, b] = consts[T_SUCCESS_BONUS] if terminal else 0.0
        else:
            values[R_SUCCESS, b] = (1.0 - consts[T_GAMMA]) * consts[T_SUCCESS_BONUS] if success else 0.0
        values[R_SPILL, b] = -consts[T_SPILL_PENALTY] * (spilled - state[S_PREV_SPILLED])
    else:
        values[R_PROGRESS, b] = 0.0
        values[R_SUCCESS, b] = 0.0
        values[R_SPILL, b] = 0.0
    state[S_PREV_POTENTIAL] = potential
    state[S_PREV_SPILLED] = spilled
    values[R_REWARD, b] = values[R_PROGRESS, b] + values[R_SUCCESS, b] + values[R_SPILL, b]


class Task:
    """Base class of the tasks: goal drawing, constants, per-env state, and the compiled score.

    A subclass sets `name`, `max_episode_steps`, `pour_volume` (m^3, the mean of the default
    pour), `reset_options` (the names `reset(options=)` accepts beyond the common ones),
    `config_options` (the names its constructor takes through the env's `task_options`) and,
    when it has constants or per-env state of its own, `consts_layout` / `state_layout`
    (`task_layout` of TASK_CONSTS / TASK_STATE); it implements `_draw_goals` and may draw
    an overlay on the rendered frame (`draw_overlay`). A task that needs weighted sums of the
    field sets `num_weights` K; its `weights` (B, K, H, W) are summed against the heights each
    step (see `field_sums`).

    Its `score` is a compiled (numba) function, called for env b after each step and at reset:

        progress, succeeded = score(b, sums, goal_sum, volumes, inv, consts, state, observed)

    with sums env b's (K, 3) field sums (`field_sums`), goal_sum the heights summed against the
    goal channel (m), volumes the volume table (observation.VOLUME_ROWS, B), inv 1 / env b's
    initial volume, consts the task's constants, state env b's Task.state row and observed
    its TASK_OBSERVED row (a task whose goal state changes writes it there). It returns the
    progress measure p in [0, 1] and the success test; `finish_score` makes the reward from
    them (the module docstring). `reward_mode`, `success_bonus`, `gamma`,
    `terminate_on_success` and `spill_penalty` are chosen at construction (the env's
    `reward_mode=` and `task_options=`); `spill_limit` (consts' spill_limit) is the spilled
    fraction beyond which the task cannot succeed, the unit of the observed spill budget.
    """

    name = "task"
    max_episode_steps = 300
    pour_volume = DEFAULT_POUR_VOLUME  # m^3, mean of the default pour (0.8-1.2 x this)
    num_weights = 0
    reset_options: frozenset[str] = frozenset()
    # names accepted by the constructor (through the env's `task_options`)
    config_options: frozenset[str] = frozenset({"spill_penalty", "success_bonus", "gamma", "terminate_on_success"})
    consts_layout = TASK_CONSTS
    state_layout = TASK_STATE
    # the success thresholds `set_difficulty` may change after construction (a training
    # curriculum's knobs, with spill_penalty): name -> (consts column, zero allowed), each a
    # fraction in [0, 1]; "max_spill" (T_MAX_SPILL) goes through `set_spill_limit`
    threshold_columns: dict[str, tuple[int, bool]] = {}
    score: Any = None  # the compiled score (see above)
    reward_keys = REWARD_VALUES.fields[:R_REWARD]  # info["reward_terms"]' names, in order
    num_values = REWARD_VALUES.size  # rows of the read-out's values: the terms, then the reward

    def __init__(
        self,
        pan: Pan,
        num_envs: int,
        spill_penalty: float = DEFAULT_SPILL_PENALTY,
        success_bonus: float = DEFAULT_SUCCESS_BONUS,
        gamma: float = DEFAULT_GAMMA,
        terminate_on_success: bool = True,
        reward_mode: str = "dense",
    ) -> None:
        self._check_reward_options(spill_penalty, success_bonus, gamma, terminate_on_success, reward_mode)
        self.pan = pan
        self.num_envs = B = int(num_envs)
        self.spill_penalty = float(spill_penalty)
        self.success_bonus = float(success_bonus)
        self.gamma = float(gamma)
        self.terminate_on_success = bool(terminate_on_success)
        self.reward_mode = reward_mode
        H, W = pan.shape
        cx, cy = pan.centre
        self.radius_cells = pan.radius / pan.cell
        ys, xs = np.indices(pan.shape, dtype=float)
        # cell centres in pan radii from the pan centre, (H, W)
        self.grid_y = (ys - cy) / self.radius_cells
        self.grid_x = (xs - cx) / self.radius_cells
        self.inside = pan.inside
        self.cell_area = pan.cell**2
        self.goal_channel = np.zeros((B, H, W), dtype=np.float32)  # obs grid channel "goal"
        self.observed = np.zeros((B, TASK_OBSERVED.size), dtype=np.float32)  # the state's goal, then the extras
        self.state = np.zeros((B, self.state_layout.size))  # kept between steps
        self.consts = np.zeros(self.consts_layout.size)  # the score's constants
        self.consts[T_SPILL_PENALTY] = self.spill_penalty
        self.consts[T_CELL_AREA] = self.cell_area
        self.consts[T_SUCCESS_BONUS] = self.success_bonus
        self.consts[T_GAMMA] = self.gamma
        self.consts[T_SHAPING] = 1.0 if reward_mode == "dense" else 0.0
        self.consts[T_TERMINATE] = 1.0 if self.terminate_on_success else 0.0
        self.consts[T_SPILL_LIMIT] = 1.0
        self.weights = np.zeros((B, self.num_weights, H, W))

    @staticmethod
    def _check_reward_options(spill_penalty, success_bonus, gamma, terminate_on_success, reward_mode) -> None:
        if not (is_real(spill_penalty) and 0 <= spill_penalty <= MAX_SPILL_PENALTY):
            raise ValueError(f"spill_penalty must be a number in [0, {MAX_SPILL_PENALTY:g}], got {spill_penalty!r}")
        if not (is_real(success_bonus) and 0 <= success_bonus <= MAX_SPILL_PENALTY):
            raise ValueError(f"success_bonus must be a number in [0, {MAX_SPILL_PENALTY:g}], got {success_bonus!r}")
        if not (is_real(gamma) and 0 < gamma <= 1):
            raise ValueError(f"gamma must be a number in (0, 1] (the agent's discount), got {gamma!r}")
        if not is_bool(terminate_on_success):
            raise ValueError(f"terminate_on_success must be a bool, got {terminate_on_success!r}")
        if not isinstance(reward_mode, str) or reward_mode not in REWARD_MODES:
            raise ValueError(f"reward_mode must be one of {list(REWARD_MODES)}, got {reward_mode!r}")

    def set_spill_limit(self, max_spill: float) -> None:
        """Success needs less than `max_spill` spilled: the constant the scores compare with and
        the observed spill budget's unit."""
        self.max_spill = float(max_spill)
        self.consts[T_MAX_SPILL] = self.max_spill
        self.consts[T_SPILL_LIMIT] = max(self.max_spill, 1e-9)

    def set_difficulty(self, **options: float) -> None:
        """Change what success asks and what a spill costs, between updates of a training
        curriculum (agents/sb3/curriculum.py): the thresholds in `threshold_columns`
        (fractions, as the constructor takes them) and `spill_penalty`, all checked before any
        is set; the next step's score, reward and observation use them. ValueError for a name
        the task does not list or a value out of range."""
        self.check_difficulty(**options)
        for name, value in options.items():
            if name == "max_spill":
                self.set_spill_limit(value)
            elif name == "spill_penalty":
                self.spill_penalty = float(value)
                self.consts[T_SPILL_PENALTY] = self.spill_penalty
            else:
                setattr(self, name, float(value))
                self.consts[self.threshold_columns[name][0]] = float(value)

    def check_difficulty(self, **options: float) -> None:
        """ValueError unless `set_difficulty(**options)` would take every option (changes nothing)."""
        allowed = {*self.threshold_columns, "spill_penalty"}
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise ValueError(
                f"set_difficulty: unknown option(s) {unknown} for task {self.name!r}; allowed: {sorted(allowed)}"
            )
        for name, value in options.items():
            if name == "spill_penalty":
                self._check_reward_options(value, self.success_bonus, self.gamma, self.terminate_on_success, "dense")
            else:
                check_fraction(name, value, zero_allowed=self.threshold_columns[name][1])

    def difficulty(self) -> dict[str, float]:
        """The current values of the options `set_difficulty` may change."""
        return {name: float(getattr(self, name)) for name in (*self.threshold_columns, "spill_penalty")}

    @property
    def goal_state(self) -> np.ndarray:
        """(B, 2) the observed goal (obs OBS_GOAL; a view of `observed`)."""
        return self.observed[:, TASK_OBSERVED.slice("goal")]

    @property
    def extras(self) -> np.ndarray:
        """(B, NUM_EXTRAS) the observed extras (obs OBS_EXTRAS, X_* columns; a view of `observed`)."""
        return self.observed[:, TASK_OBSERVED.slice("extras")]

    # --- construction helpers for the env ------------------------------------------------
    def plate(self) -> Any:
        """The plate the simulator needs (Serve), or None."""
        return None

    @classmethod
    def check_config(cls, options: dict) -> None:
        unknown = sorted(set(options) - cls.config_options)
        if unknown:
            raise ValueError(
                f"task_options: unknown option(s) {unknown} for task {cls.name!r}; "
                f"allowed: {sorted(cls.config_options)}"
            )

    # --- reset ---------------------------------------------------------------------------
    def check_reset_options(self, options: dict, n: int) -> None:
        """ValueError for a bad task reset option for `n` envs, before anything is reset."""

    def reset(self, sim: Any, env_ids: np.ndarray, rngs: Any, options: dict) -> None:
        """Draw the goals of the selected envs (after the simulator has been reset)."""
        self._draw_goals(sim, env_ids, rngs, options)
        volumes = sim.last_volumes()  # the reset's own sums: no pass over the grids
        self.state[env_ids, S_PREV_SPILLED] = _fraction(volumes["spilled"], volumes["initial"])[env_ids]

    def _draw_goals(self, sim, env_ids: np.ndarray, rngs, options: dict) -> None:
        """Default: no goal (zeros)."""

    # --- per step ------------------------------------------------------------------------
    @property
    def spill_limit(self) -> float:
        """The spilled fraction beyond which the task cannot succeed (the observed spill budget's unit)."""
        return float(self.consts[T_SPILL_LIMIT])

    def field_sums(self, sim: Any, advance: bool) -> np.ndarray:
        """(B, K, 3) weighted sums of the field for the score: the ones the step's kernel made
        when it summed these weights, else summed now (at reset) over the heights and the
        airborne rice."""
        if advance and sim.readout_weights is self.weights:
            return sim.readout_sums
        B = self.num_envs
        out = np.empty((B, self.num_weights, 3))
        if self.num_weights:
            sums = field_sums_parallel if sim.thread_choice.threads > 1 else field_sums
            sums(sim.heights, sim.airborne_heights_view, sim.airborne, self.weights, out)
        return out

    # --- rendering -----------------------------------------------------------------------
    def draw_overlay(self, renderer: Any, image: np.ndarray, sim: Any, index: int) -> None:
        """Draw env `index`'s goal on `image` (the renderer's top view, before its rows are
        flipped for display) with the renderer's primitives. Default: nothing."""
