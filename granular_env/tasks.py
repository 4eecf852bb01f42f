"""Tasks: goals, reward terms, success and termination, as functions of the simulator's arrays.

One small class per task (Gather, Spread, Toss, Serve): it draws the goals of the envs being
reset and holds the task's constants (`consts`) and per-env state (`state`). The per-step
score of every task is one compiled function, `score_env`, which the env's step kernel calls
for each env right after its physics; so the single env (B = 1) and the vector env share one
implementation and neither has a Python loop over envs. The env shells (env.py, vector.py)
only translate spaces, actions and seeding.

Units: lengths in the goal state and in the distance terms are in pan radii (`pan.radius`,
the centre-to-outermost-cell distance); volumes are fractions of the volume at reset.

Reward design (shared by all tasks; Ng, Harada & Russell 1999, "Policy invariance under
reward transformations"): the reward is the sum of three named terms, each in
info["reward_terms"]:
- "progress" = gamma * Phi(s') - Phi(s), potential-based shaping from the task's progress
  measure p(s) in [0, 1] (`progress_measure` below), Phi = p - 1 in [-1, 0]; Phi(s') = 0 at
  a terminal step. Shaping of this form leaves the optimal policy of the discounted task
  unchanged, so no potential can be farmed: over an episode it sums (discounted) to
  gamma^T Phi(s_T) - Phi(s_0). `gamma` (task option, default 0.98) should be the agent's
  discount (agents/sb3.py and agents/rllib.py use 0.98). With reward_mode="sparse" it is 0.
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

import math
import numbers
from typing import Any

import numpy as np
from numba import njit, prange

from .pan import Pan
from .sim.simulator import DEFAULT_POUR_VOLUME, VOLUME_KEYS, serial_and_parallel, weighted_sums

DEFAULT_SPILL_PENALTY = 10.0  # reward lost for spilling the whole initial volume (tuned)
DEFAULT_SUCCESS_BONUS = 10.0  # reward for succeeding: >= the largest dense term (a whole spill)
DEFAULT_GAMMA = 0.98  # the shaping's discount: the agents' (agents/sb3.py, agents/rllib.py)
REWARD_MODES = ("dense", "sparse")  # dense: progress + success + spill; sparse: success + spill
AIRBORNE_CREDIT = 0.5  # Toss: rice in the air counts this much of landed rice towards progress
MAX_TARGET_DRAWS = 32  # Gather: redraws of a target that the pour already fills
# Gather's draws: a compiled inside fraction differs from numpy's (another summation order) by
# under 1e-13; within this of a compared value, numpy's is computed instead
FRACTION_TOLERANCE = 1e-9
LOST_DISTANCE = 2.0  # pan radii: spilled rice counts as this far from any goal (the pan's diameter)
MAX_CV = 3.0  # the CV is clipped here (and an empty pan has it), so a nearly empty pan stays bounded
MAX_SPILL_PENALTY = 1e6  # beyond, the spill term would swamp every other (and near 1e308 overflow)


def _is_number(value) -> bool:
    """A real number (numpy scalars included), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _check_fraction(name: str, value, zero_allowed: bool) -> None:
    """ValueError unless value is a number in [0, 1] (or (0, 1] when zero is not allowed)."""
    if not _is_number(value) or not ((value >= 0 if zero_allowed else value > 0) and value <= 1):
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


@njit(cache=True)
def _disk_volume(heights, grid_y, grid_x, inside, centre_y, centre_x, radius):
    """(sum of heights over the pan cells within `radius` of the centre, whether a cell with
    rice lies so near the disk's rim that only hypot, as Gather._disks computes it, can say
    which side it is on). Grid coordinates as Task.grid_y, grid_x."""
    low = radius * radius * (1.0 - 1e-9)
    high = radius * radius * (1.0 + 1e-9)
    total = 0.0
    for y in range(heights.shape[0]):
        for x in range(heights.shape[1]):
            v = heights[y, x]
            if v == 0.0 or not inside[y, x]:
                continue
            dy = grid_y[y, x] - centre_y
            dx = grid_x[y, x] - centre_x
            d2 = dy * dy + dx * dx
            if d2 <= low:
                total += v
            elif d2 < high:
                return total, True
    return total, False


# --- per-step scores: one compiled function for every task, per env ----------------------
# `score_env` writes env b's terms into values[:n, b], then `_finish_row` adds the spill term
# and the reward. The env's step kernel (env.py) calls it for every env with the volumes and
# the observation, so a step's whole read-out is one compiled call. The arithmetic and its order
# are those of the numpy expressions it replaced, and so are the bits.
GATHER, SPREAD, TOSS, SERVE = range(4)  # Task.kind
# Task.consts: the task's constants, one array for every task (unused ones are 0)
(T_SPILL_PENALTY, T_CELL_AREA, T_SUCCESS_FRACTION, T_MAX_SPILL, T_NUM_CELLS, T_LANDED_FRACTION, T_SUCCESS_BONUS,
 T_GAMMA, T_SHAPING, T_TERMINATE, T_SPILL_LIMIT) = range(11)
NUM_TASK_CONSTS = 11
# Task.state columns (B, NUM_TASK_STATE): per-env values a task keeps between steps
S_PREV_SPILLED, S_PREV_POTENTIAL, S_LAYER, S_THRESHOLD, S_CV0 = range(5)
NUM_TASK_STATE = 5
# Task.extras columns (B, NUM_EXTRAS): obs state[10:16], written by score_env every read-out
(X_SPILLED, X_SPILL_BUDGET, X_LANDED, X_PLATE, X_PROGRESS, X_SUCCESS) = range(6)
NUM_EXTRAS = 6
# volume table rows (the simulator's VOLUME_KEYS order)
_V_PAN, _V_AIRBORNE, _V_SPILLED, _V_PLATE = (VOLUME_KEYS.index(k) for k in ("pan", "airborne", "spilled", "plate"))
_V_INITIAL, _V_LANDED = VOLUME_KEYS.index("initial"), VOLUME_KEYS.index("landed")


@njit(cache=True)
def _inverse_volume(initial):
    """1 / initial volume (0 for an empty pan), to turn volumes into fractions by one multiply."""
    return 1.0 / initial if initial > 0 else 0.0


@njit(cache=True)
def _finish_row(values, b, spilled, state, consts, advance, potential, success, terminal):
    """values[:4, b] = "progress", "success", "spill" and the reward (their sum, in that
    order) from env b's potential Phi = p - 1 (Phi(s') = 0 at a terminal step), success flag
    and spilled fraction; at reset (not `advance`) the terms are 0 and the baselines (the
    previous potential and spilled fraction) are set. state: env b's Task.state row."""
    if advance:
        shaped = 0.0 if terminal else potential
        values[0, b] = consts[T_SHAPING] * (consts[T_GAMMA] * shaped - state[S_PREV_POTENTIAL])
        if consts[T_TERMINATE] > 0.0:
            values[1, b] = consts[T_SUCCESS_BONUS] if terminal else 0.0
        else:
            values[1, b] = (1.0 - consts[T_GAMMA]) * consts[T_SUCCESS_BONUS] if success else 0.0
        values[2, b] = -consts[T_SPILL_PENALTY] * (spilled - state[S_PREV_SPILLED])
    else:
        values[0, b] = 0.0
        values[1, b] = 0.0
        values[2, b] = 0.0
    state[S_PREV_POTENTIAL] = potential
    state[S_PREV_SPILLED] = spilled
    values[3, b] = values[0, b] + values[1, b] + values[2, b]


@njit(cache=True)
def _mean_distance(sums, cell_area, inv, lost):
    """Volume-weighted mean distance (pan radii) of all the initial rice: the rice in the pan
    and in the air at the distances of weight field 0, the `lost` share at LOST_DISTANCE."""
    return (sums[0, 0] + sums[0, 1]) * cell_area * inv + LOST_DISTANCE * max(lost, 0.0)


@njit(cache=True)
def _closeness(distance):
    """1 at distance 0, 0 at LOST_DISTANCE pan radii or more."""
    return 1.0 - min(max(distance, 0.0), LOST_DISTANCE) / LOST_DISTANCE


@njit(cache=True)
def score_env(kind, b, sums, goal_sum, volumes, consts, state, goal_state, advance, values, success, terminated,
              extras):
    """Env b's reward terms and reward (values[:, b]), success[b], terminated[b] and its
    observed extras (extras: its Task.extras row) for the task `kind`, from its field sums
    (K, 3), the goal sum (the heights summed against the goal channel, in m) and the volume
    table (VOLUME_KEYS rows, B columns). state: env b's Task.state row; goal_state: its
    observed goal state (Spread writes it). The progress measure p in [0, 1] of each task is
    documented on its class; the potential is p - 1."""
    inv = _inverse_volume(volumes[_V_INITIAL, b])
    spilled = volumes[_V_SPILLED, b] * inv
    airborne = volumes[_V_AIRBORNE, b] * inv
    landed = volumes[_V_LANDED, b] * inv
    plate = volumes[_V_PLATE, b] * inv
    if kind == GATHER:
        lost = 1.0 - (volumes[_V_PAN, b] + volumes[_V_AIRBORNE, b]) * inv
        distance = _mean_distance(sums, consts[T_CELL_AREA], inv, lost)
        inside = goal_sum * (consts[T_CELL_AREA] * inv)  # the goal channel is the region
        progress = 0.5 * min(inside / consts[T_SUCCESS_FRACTION], 1.0) + 0.5 * _closeness(distance)
        success[b] = inside >= consts[T_SUCCESS_FRACTION]
    elif kind == SPREAD:
        n_cells = consts[T_NUM_CELLS]
        mean = sums[0, 0] / n_cells
        mean_square = sums[0, 2] / n_cells
        std = math.sqrt(max(mean_square - mean * mean, 0.0))
        cv = min(std / mean, MAX_CV) if mean > 0 else MAX_CV
        threshold = state[S_THRESHOLD]
        # obs state[6:8]: this episode's success threshold and the current CV, both / MAX_CV,
        # so that the success flag (relative to the CV at reset) is Markov in the observation
        goal_state[0] = threshold / MAX_CV
        goal_state[1] = cv / MAX_CV
        span = state[S_CV0] - threshold
        if span <= 1e-9:  # the pour already meets the threshold (a fixed cv_threshold)
            span = max(MAX_CV - threshold, 1e-9)
        progress = 1.0 - 0.5 * min(max(cv - threshold, 0.0) / span, 2.0)
        success[b] = cv < threshold and spilled < consts[T_MAX_SPILL]
    elif kind == TOSS:
        progress = min((landed + AIRBORNE_CREDIT * airborne) / consts[T_LANDED_FRACTION], 1.0)
        success[b] = landed >= consts[T_LANDED_FRACTION] and spilled < consts[T_MAX_SPILL]
    else:  # SERVE
        distance = _mean_distance(sums, consts[T_CELL_AREA], inv, spilled)
        progress = 0.5 * min(plate / consts[T_SUCCESS_FRACTION], 1.0) + 0.5 * _closeness(distance)
        success[b] = plate >= consts[T_SUCCESS_FRACTION] and spilled < consts[T_MAX_SPILL]
    terminal = advance and consts[T_TERMINATE] > 0.0 and success[b] and volumes[_V_AIRBORNE, b] <= 0.0
    terminated[b] = terminal
    extras[X_SPILLED] = spilled
    extras[X_SPILL_BUDGET] = min(spilled / consts[T_SPILL_LIMIT], 1.0)
    extras[X_LANDED] = min(landed, 1.0)
    extras[X_PLATE] = plate
    extras[X_PROGRESS] = progress
    extras[X_SUCCESS] = 1.0 if success[b] else 0.0
    _finish_row(values, b, spilled, state, consts, advance, progress - 1.0, success[b], terminal)


class Task:
    """Base class: goal drawing, per-step reward terms, success.

    Subclasses set `name`, `max_episode_steps`, `reset_options` (the names `reset(options=)`
    accepts beyond the common ones), `kind` (its branch of `score_env`, which scores every
    env from `consts`, the per-env `state` and the volumes) and `spill_limit` (the spilled
    fraction beyond which it cannot succeed: obs state[11] is the spilled fraction over it),
    and implement `_draw_goals`. Every task's reward terms are `term_names` then "spill"
    (the module docstring); `reward_mode`, `success_bonus`, `gamma`, `terminate_on_success`
    and `spill_penalty` are chosen at construction (the env's `reward_mode=` and
    `task_options=`). A task that needs weighted sums of the field sets `num_weights` K; its
    `weights` (B, K, H, W) are summed against the heights each step (see `field_sums`).
    """

    kind = -1
    num_weights = 0
    term_names: tuple[str, ...] = ("progress", "success")

    name = "task"
    max_episode_steps = 300
    pour_volume = DEFAULT_POUR_VOLUME  # m^3, mean of the default pour (0.8-1.2 x this)
    reset_options: frozenset[str] = frozenset()
    # names accepted by the constructor (through the env's `task_options`)
    config_options: frozenset[str] = frozenset({"spill_penalty", "success_bonus", "gamma", "terminate_on_success"})

    def __init__(self, pan: Pan, num_envs: int, spill_penalty: float = DEFAULT_SPILL_PENALTY,
                 success_bonus: float = DEFAULT_SUCCESS_BONUS, gamma: float = DEFAULT_GAMMA,
                 terminate_on_success: bool = True, reward_mode: str = "dense") -> None:
        if not (_is_number(spill_penalty) and 0 <= spill_penalty <= MAX_SPILL_PENALTY):
            raise ValueError(f"spill_penalty must be a number in [0, {MAX_SPILL_PENALTY:g}], got {spill_penalty!r}")
        if not (_is_number(success_bonus) and 0 <= success_bonus <= MAX_SPILL_PENALTY):
            raise ValueError(f"success_bonus must be a number in [0, {MAX_SPILL_PENALTY:g}], got {success_bonus!r}")
        if not (_is_number(gamma) and 0 < gamma <= 1):
            raise ValueError(f"gamma must be a number in (0, 1] (the agent's discount), got {gamma!r}")
        if not isinstance(terminate_on_success, (bool, np.bool_)):
            raise ValueError(f"terminate_on_success must be a bool, got {terminate_on_success!r}")
        if not isinstance(reward_mode, str) or reward_mode not in REWARD_MODES:
            raise ValueError(f"reward_mode must be one of {list(REWARD_MODES)}, got {reward_mode!r}")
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
        self.goal_channel = np.zeros((B, H, W), dtype=np.float32)  # obs grid channel 2
        # what the observation's state carries of the task: [6:8] the goal state, then the extras
        self.observed = np.zeros((B, 2 + NUM_EXTRAS), dtype=np.float32)
        self.reward_keys = (*self.term_names, "spill")  # info["reward_terms"]' names, in order
        self.state = np.zeros((B, NUM_TASK_STATE))  # S_* columns, kept between steps
        self.consts = np.zeros(NUM_TASK_CONSTS)  # T_* entries (score_env's constants)
        self.consts[T_SPILL_PENALTY] = self.spill_penalty
        self.consts[T_CELL_AREA] = self.cell_area
        self.consts[T_SUCCESS_BONUS] = self.success_bonus
        self.consts[T_GAMMA] = self.gamma
        self.consts[T_SHAPING] = 1.0 if reward_mode == "dense" else 0.0
        self.consts[T_TERMINATE] = 1.0 if self.terminate_on_success else 0.0
        self.consts[T_SPILL_LIMIT] = 1.0
        self.weights = np.zeros((B, self.num_weights, H, W))

    @property
    def goal_state(self) -> np.ndarray:
        """(B, 2) obs state[6:8], the goal (a view of `observed`)."""
        return self.observed[:, :2]

    @property
    def extras(self) -> np.ndarray:
        """(B, NUM_EXTRAS) obs state[10:16], X_* columns (a view of `observed`)."""
        return self.observed[:, 2:]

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
    def num_values(self) -> int:
        """Rows of score_env's values: the terms, "spill", then the reward."""
        return len(self.reward_keys) + 1

    @property
    def spill_limit(self) -> float:
        """The spilled fraction beyond which the task cannot succeed (obs state[11]'s unit)."""
        return float(self.consts[T_SPILL_LIMIT])

    def field_sums(self, sim: Any, advance: bool) -> np.ndarray:
        """(B, K, 3) weighted sums of the field for score_env: the ones the step's kernel made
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


class Gather(Task):
    """Gather the rice against the rim on a seeded side of the pan (v1), or into a target disk (v0).

    `region="segment"` (the default, v1): the goal is the circular segment of the pan beyond
    a chord `chord` (0.3) pan radii from the centre, across a bearing drawn uniformly and
    redrawn (up to MAX_TARGET_DRAWS times) while the segment already holds more than
    `max_initial_inside` (50%) of the poured rice; or set by reset option `target=(y, x)`,
    any non-zero vector along the bearing. Goal state: the bearing's rim point (y, x) in pan
    radii. Channel 2: 1 on the segment's pan cells. A cook gathers the rice at the front of
    the pan before a toss or before serving it, or pushes it to one side to free the other.

    Why not a disk in the middle of the pan (v0's goal, `region="disk"`): a disk of
    `target_radius` (0.6) pan radii whose centre is drawn over the centres that keep it in
    the pan. Under the flow (docs/MODEL.md s.2.1) sliding rice spreads sideways (Coulomb
    friction brakes it along its own velocity, so the earth pressure spreads a moving heap
    almost unopposed), and only a wall compacts it: measured on the 317-cell pan, the best
    scripted strategies left 0.70-0.78 of the rice inside any 0.6-radius disk the task draws,
    against the 0.9 success asks for; gathered at the rim at 30-40 deg, 0.91-0.96 lies beyond
    the 0.3 chord. v0's disk was reachable only by the one-object body (`transport="rigid"`),
    which translates the pour without deforming it.

    Progress p = 0.5 x min(inside / `success_fraction`, 1) + 0.5 x (1 - distance / 2), where
    inside is the fraction of the initial volume in the goal region and distance the
    volume-weighted mean distance of the rice to it in pan radii (to the segment, 0 inside
    it; to the disk's centre), spilled rice counted at LOST_DISTANCE (2, so spilling lowers
    both halves). Success: inside >= `success_fraction` (0.9); spilling more than
    1 - success_fraction makes it unreachable (obs state[11]).
    """

    name = "gather"
    kind = GATHER
    max_episode_steps = 300
    pour_volume = 2.5e-4
    num_weights = 1  # distance to the goal (the region is the goal channel: score_env's goal sum)
    reset_options = frozenset({"target"})
    regions = ("segment", "disk")
    config_options = Task.config_options | {"region", "chord", "target_radius", "success_fraction",
                                            "max_initial_inside"}

    def __init__(self, pan: Pan, num_envs: int, region: str = "segment", chord: float = 0.3,
                 target_radius: float = 0.6, success_fraction: float = 0.9, max_initial_inside: float = 0.5,
                 **reward_options: Any) -> None:
        super().__init__(pan, num_envs, **reward_options)
        if region not in self.regions:
            raise ValueError(f"region must be one of {self.regions}, got {region!r}")
        if not (_is_number(chord) and 0.0 <= chord <= 0.8):
            raise ValueError(f"chord must be a number in [0, 0.8] pan radii, got {chord!r}")
        if not (_is_number(target_radius) and 0.1 <= target_radius <= 1.0):
            raise ValueError(f"target_radius must be a number in [0.1, 1] pan radii, got {target_radius!r}")
        _check_fraction("success_fraction", success_fraction, zero_allowed=False)
        if not (_is_number(max_initial_inside) and 0 < max_initial_inside < success_fraction):
            raise ValueError(f"max_initial_inside must be in (0, success_fraction), got {max_initial_inside!r}")
        self.region = region
        self.chord = float(chord)
        self.target_radius = float(target_radius)
        self.success_fraction = float(success_fraction)
        self.max_initial_inside = float(max_initial_inside)
        self.consts[T_SUCCESS_FRACTION] = self.success_fraction
        self.consts[T_SPILL_LIMIT] = 1.0 - self.success_fraction  # beyond, the disk cannot hold enough
        self.target = np.zeros((self.num_envs, 2))

    def _regions(self, target: np.ndarray):
        """(n, H, W) distances to the goals of `target` (n, 2) and the goal regions' pan cells:
        the segments beyond the chord across each bearing, or the disks around each centre."""
        if self.region == "segment":
            along = self.grid_y[None] * target[:, 0, None, None] + self.grid_x[None] * target[:, 1, None, None]
            return np.maximum(self.chord - along, 0.0), (along >= self.chord) & self.inside
        dist = np.hypot(self.grid_y[None] - target[:, 0, None, None], self.grid_x[None] - target[:, 1, None, None])
        return dist, (dist <= self.target_radius) & self.inside

    def _inside_fraction(self, heights: np.ndarray, centre: tuple[float, float], total: float) -> float:
        """The fraction of `heights` (H, W) in the goal region of `centre` (y, x), by numpy (the reference)."""
        return float((heights * self._regions(np.array([centre]))[1][0]).sum() / total)

    def _draw_target(self, heights: np.ndarray, total: float, rng: np.random.Generator, reach: float):
        """One pour's target: drawn until its region holds at most `max_initial_inside` of the
        rice, else the emptiest of MAX_TARGET_DRAWS draws. A segment's is a bearing's rim point.

        A disk's fractions come from a compiled pass (`_disk_volume`); numpy's (`_inside_fraction`)
        replaces one only where rounding could matter: a cell on the disk's rim, or a fraction
        within FRACTION_TOLERANCE of a value it is compared with. So the draws, and the target,
        are those of the numpy pipeline, without its cost on every draw."""
        best, best_inside, best_exact = None, math.inf, False
        for _ in range(MAX_TARGET_DRAWS):
            # rng.uniform(0, 2 pi) and rng.uniform() as numpy computes them (low + (high - low)
            # x random()), a quarter of the cost: the same draws
            angle = 2 * np.pi * rng.random()
            if self.region == "segment":
                y, x = math.sin(angle), math.cos(angle)
                inside, exact = self._inside_fraction(heights, (y, x), total), True
            else:
                r = reach * math.sqrt(rng.random())
                y, x = r * math.sin(angle), r * math.cos(angle)
                volume, on_rim = _disk_volume(heights, self.grid_y, self.grid_x, self.inside, y, x,
                                              self.target_radius)
                inside = float(volume / total)
                exact = (on_rim or abs(inside - self.max_initial_inside) <= FRACTION_TOLERANCE
                         or abs(inside - best_inside) <= FRACTION_TOLERANCE)
                if exact:
                    inside = self._inside_fraction(heights, (y, x), total)
                    if best is not None and not best_exact:
                        best_inside, best_exact = self._inside_fraction(heights, best, total), True
            if inside < best_inside:
                best, best_inside, best_exact = (y, x), inside, exact
            if inside <= self.max_initial_inside:
                break
        return best

    def check_reset_options(self, options: dict, n: int) -> None:
        self._target_option(options, n)

    def _target_option(self, options: dict, n: int) -> np.ndarray | None:
        """options["target"] as (n, 2) pan radii (a segment's: scaled to its rim point), or
        None; ValueError when it is not a finite (y, x) whose region fits in the pan."""
        if options.get("target") is None:
            return None
        raw = np.asarray(options["target"])
        if raw.dtype.kind not in "iuf":
            raise ValueError(f"options['target'] must be real (y, x) pan radii, got dtype {raw.dtype}")
        target = raw.astype(float)
        if target.shape == (2,):
            target = np.broadcast_to(target, (n, 2))
        if target.shape != (n, 2) or not np.all(np.isfinite(target)):
            raise ValueError(f"options['target'] must be finite (y, x) of shape (2,) or ({n}, 2), got {target!r}")
        norm = np.hypot(target[:, 0], target[:, 1])
        if self.region == "segment":
            if np.any(norm < 1e-6):
                raise ValueError(f"options['target'] must be a non-zero (y, x) bearing for region='segment', "
                                 f"got {target.tolist()}")
            return target / norm[:, None]
        reach = 1.0 - self.target_radius
        if np.any(norm > reach + 1e-9):
            raise ValueError(
                f"options['target'] must lie within {reach:.3f} pan radii of the centre "
                f"(1 - target_radius) so the disk fits in the pan, got {target.tolist()}"
            )
        return target

    def _draw_goals(self, sim, env_ids, rngs, options):
        reach = 1.0 - self.target_radius
        n = len(env_ids)
        target = self._target_option(options, n)
        if target is None:
            heights = sim.heights[env_ids]
            total = np.maximum(heights.sum(axis=(1, 2)), 1e-300)
            target = np.empty((n, 2))
            for k, rng in enumerate(rngs):
                target[k] = self._draw_target(heights[k], total[k], rng, reach)
        self.target[env_ids] = target
        dist, region = self._regions(target)
        self.weights[env_ids, 0] = dist * self.inside
        self.goal_channel[env_ids] = region
        self.goal_state[env_ids] = target


class Spread(Task):
    """Spread the rice into an even layer for frying.

    Goal: the even layer that holds the initial volume, h* = V0 / pan area. Channel 2:
    h* / wall_height on pan cells. Progress p = 1 - 0.5 x min((CV - threshold)+ / (CV0 -
    threshold), 2): 0.5 at reset (CV0, the pour's), 1 at the threshold, 0 at 1.6 x CV0 (with the
    default relative threshold) or beyond (an empty pan has CV 3, so dumping the rice only loses progress).
    Success: the CV of the heights over the pan (std / mean) is below the episode's
    threshold, `cv_ratio` (0.4) x the CV of the pour at reset, with less than `max_spill`
    (5%) of the rice spilled; `cv_threshold=x` sets a fixed threshold x instead.

    Why relative by default (measured on the 317-cell pan, fried rice, default 3e-4 m^3
    pour): the pour's heaps start anywhere from CV 1.0 to 2.2 (1000 seeds). Any fixed
    threshold is then trivial for wide pours or out of reach for narrow ones, while a relative
    one can never be met by doing nothing (a settled heap keeps its CV). Why 0.4 (v1; v0 had
    0.8): under the flow rice spreads readily, and on validation seeds 20000-20099 the
    heuristic succeeds 0.99 / 0.99 / 0.99 / 0.98 at a ratio of 0.6 / 0.5 / 0.4 / 0.3 while
    uniform random actions succeed 0.57 / 0.43 / 0.19 / 0.06 (0.88 at 0.8); on seeds 0-99
    the heuristic is 1.00 at 0.4 and 0.93 at 0.3. The progress and the success
    flag depend on the CV at reset, so the goal state (obs state[6:8]) carries it: [this
    episode's CV threshold, the current CV] / MAX_CV (success is then Markov in the
    observation: state[7] < state[6] with little spilled).
    """

    name = "spread"
    kind = SPREAD
    max_episode_steps = 300
    pour_volume = 3e-4
    num_weights = 1  # the pan's cells
    config_options = Task.config_options | {"cv_ratio", "cv_threshold", "max_spill"}

    def __init__(self, pan: Pan, num_envs: int, cv_ratio: float = 0.4, cv_threshold: float | None = None,
                 max_spill: float = 0.05, **reward_options: Any) -> None:
        super().__init__(pan, num_envs, **reward_options)
        if not (_is_number(cv_ratio) and 0 < cv_ratio < 1):
            raise ValueError(f"cv_ratio must be in (0, 1), got {cv_ratio!r}")
        if cv_threshold is not None and not (_is_number(cv_threshold) and 0 < cv_threshold < MAX_CV):
            raise ValueError(f"cv_threshold must be None or in (0, {MAX_CV}), got {cv_threshold!r}")
        _check_fraction("max_spill", max_spill, zero_allowed=True)
        self.cv_ratio = float(cv_ratio)
        self.cv_threshold = None if cv_threshold is None else float(cv_threshold)
        self.max_spill = float(max_spill)
        self._n_cells = pan.num_cells
        self.consts[T_NUM_CELLS] = self._n_cells
        self.consts[T_MAX_SPILL] = self.max_spill
        self.consts[T_SPILL_LIMIT] = max(self.max_spill, 1e-9)
        self.weights[:, 0] = self.inside

    @property
    def threshold(self) -> np.ndarray:
        """(B,) this episode's CV threshold (a view of the state)."""
        return self.state[:, S_THRESHOLD]

    @property
    def layer(self) -> np.ndarray:
        """(B,) h*, m: the even layer's height (a view of the state)."""
        return self.state[:, S_LAYER]

    def reset(self, sim: Any, env_ids: Any, rngs: Any, options: Any) -> None:
        layer = sim.initial_volume[env_ids] / (self._n_cells * self.cell_area)
        self.layer[env_ids] = layer
        self.goal_channel[env_ids] = (layer / self.pan.wall_height)[:, None, None] * self.inside
        cv = self.cv(sim)[env_ids]
        self.state[env_ids, S_CV0] = cv
        if self.cv_threshold is None:
            self.threshold[env_ids] = self.cv_ratio * cv
        else:
            self.threshold[env_ids] = self.cv_threshold
        super().reset(sim, env_ids, rngs, options)

    def cv(self, sim: Any) -> np.ndarray:
        """(B,) coefficient of variation of the heights over the pan cells (MAX_CV when empty)."""
        h = sim.heights[:, self.inside]
        mean = h.mean(axis=1)
        std = h.std(axis=1)
        return np.where(mean > 0, np.minimum(std / np.where(mean > 0, mean, 1.0), MAX_CV), MAX_CV)


class Toss(Task):
    """Flip the rice: flick it into the air and catch it without spilling.

    Progress p = min((landed + 0.5 x airborne) / `landed_fraction`, 1): rice in the air
    counts half of what it is worth once caught (a launch is a stage; a spill takes it back),
    and the measure saturates at the target, so tossing landed rice again earns nothing more.
    Success: the cumulative landed volume since reset reaches `landed_fraction` (60%) of the
    initial volume with less than `max_spill` (5%) spilled. (Rice tossed twice counts twice.)
    """

    name = "toss"
    kind = TOSS
    max_episode_steps = 150
    config_options = Task.config_options | {"landed_fraction", "max_spill"}

    def __init__(self, pan: Pan, num_envs: int, landed_fraction: float = 0.6, max_spill: float = 0.05,
                 **reward_options: Any) -> None:
        super().__init__(pan, num_envs, **reward_options)
        _check_fraction("landed_fraction", landed_fraction, zero_allowed=False)
        _check_fraction("max_spill", max_spill, zero_allowed=True)
        self.landed_fraction = float(landed_fraction)
        self.max_spill = float(max_spill)
        self.consts[T_LANDED_FRACTION] = self.landed_fraction
        self.consts[T_MAX_SPILL] = self.max_spill
        self.consts[T_SPILL_LIMIT] = max(self.max_spill, 1e-9)


class Serve(Task):
    """Move the rice out of the pan onto a plate beside the rim.

    Goal: a round plate (`plate_radius` m, default 0.10) `plate_gap` m (0.03) beyond the
    rim in direction `plate_angle` (rad, pan frame; 0 = +x, the way positive roll slides
    rice; default pi/2 = +y, beyond the far rim). The default puts the plate where the
    flick's lip throws from: a cook serves by tilting the far rim down over the plate and
    tossing. (Tilting alone leaves rice below the wall height in the pan, and a heap sliding
    against a side wall spills along the whole arc it meets, not only over the plate.)
    Goal state: the unit vector (sin, cos) of that direction; channel 2: 1 on the
    rim cells that face the plate. Progress p = 0.5 x min(plate / `success_fraction`, 1) +
    0.5 x (1 - distance / 2), staged: distance (pan radii) is the volume-weighted mean
    distance of the rice to the plate-side rim point (plate rice at 0, spilled rice at
    LOST_DISTANCE), so bringing the rice to the rim is half the progress, the plate the rest.
    Success: plate >= `success_fraction` (90%) with less than `max_spill` (5%) spilled.
    """

    name = "serve"
    kind = SERVE
    max_episode_steps = 300
    num_weights = 1  # distance to the plate-side rim point
    config_options = Task.config_options | {"plate_angle", "plate_gap", "plate_radius", "success_fraction",
                                            "max_spill"}

    def __init__(self, pan: Pan, num_envs: int, plate_angle: float = math.pi / 2, plate_gap: float = 0.03,
                 plate_radius: float = 0.10, success_fraction: float = 0.9, max_spill: float = 0.05,
                 **reward_options: Any) -> None:
        super().__init__(pan, num_envs, **reward_options)
        for key, value in (("plate_angle", plate_angle), ("plate_gap", plate_gap), ("plate_radius", plate_radius)):
            if not _is_number(value) or not math.isfinite(value):
                raise ValueError(f"{key} must be a finite number, got {value!r}")
        if not (0 <= plate_gap <= 1.0 and 0 < plate_radius <= 1.0):
            raise ValueError(f"plate_gap must be in [0, 1] m and plate_radius in (0, 1] m, got {plate_gap!r}, "
                             f"{plate_radius!r}")
        _check_fraction("success_fraction", success_fraction, zero_allowed=False)
        _check_fraction("max_spill", max_spill, zero_allowed=True)
        self.plate_angle = float(plate_angle)
        self.plate_gap = float(plate_gap)
        self.plate_radius = float(plate_radius)
        self.success_fraction = float(success_fraction)
        self.max_spill = float(max_spill)
        self.consts[T_SUCCESS_FRACTION] = self.success_fraction
        self.consts[T_MAX_SPILL] = self.max_spill
        self.consts[T_SPILL_LIMIT] = max(self.max_spill, 1e-9)
        direction = np.array([math.sin(self.plate_angle), math.cos(self.plate_angle)])
        self.goal_state[:] = direction
        # rim cells facing the plate: within the plate's angular half-width seen from the centre
        reach = 1.0 + (self.plate_gap + self.plate_radius) / pan.radius
        half_width = max(math.asin(min(1.0, self.plate_radius / pan.radius / reach)), math.radians(15.0))
        cell_angle = np.arctan2(self.grid_y, self.grid_x)
        facing = np.cos(cell_angle - self.plate_angle) >= math.cos(half_width)
        self.goal_channel[:] = pan.wall & facing
        self.weights[:, 0] = np.hypot(self.grid_y - direction[0], self.grid_x - direction[1]) * self.inside

    def plate(self) -> Any:
        from .sim.toss import Plate

        return Plate(angle=self.plate_angle, gap=self.plate_gap, radius=self.plate_radius)


TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (Gather, Spread, Toss, Serve)}


def make_task(name: str, pan: Pan, num_envs: int, options: dict | None = None, reward_mode: str = "dense") -> Task:
    """The task called `name` with constructor `options` (validated against its allowed names)
    and `reward_mode` (REWARD_MODES)."""
    if not isinstance(name, str) or name not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {name!r}")
    cls = TASKS[name]
    options = dict(options or {})
    cls.check_config(options)
    return cls(pan, num_envs, reward_mode=reward_mode, **options)
