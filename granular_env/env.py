"""PanEnv: one frying pan as a Gymnasium Env, a thin shell over PanCore (core.py) with one pan.

The batched shell, the observation and the compiled kernels live in core.py, observation.py
and kernels.py; the names other modules import from here are re-exported.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from .actions import ACTION_SIZE, flick_action  # noqa: F401 (flick_action: re-exported)
from .checks import as_real_array, check_int
from .core import (  # noqa: F401 (CTRL_DT ... VELOCITY_SCALE: re-exported)
    COMMON_RESET_OPTIONS,
    CTRL_DT,
    ENV_SIM_PARAMS,
    FIRST_ENV,
    GRID_MAX,
    MAX_SUBSTEPS,
    VELOCITY_SCALE,
    PanCore,
    check_env_keywords,
    check_reset_done,
)
from .keys import keys_to_action
from .observation import STATE_SIZE  # noqa: F401 (re-exported)
from .randomisation import RANDOMISATION_RANGES, randomised_material  # noqa: F401 (re-exported)
from .sim import PanSimulator
from .sim.simulator import VOLUME_KEYS
from .tasks.base import R_REWARD


class PanEnv(gym.Env):
    """A frying pan of fried rice: tilt it (and flick it) to gather, spread, toss or serve.

    ## Description
    The pan's contents are a height field on a round pan's grid (docs/MODEL.md): tilting the
    pan drives a per-cell granular flow (`transport="flow"`, the default since v1), held by
    Coulomb friction below its friction angle, resting against the low wall and at the angle
    of repose on a heap; rice heaped over the wall spills, and a flick throws rice from the
    far rim back towards the handle (the paper's deformation surface is the field's net change
    per step). The tasks (`task=`): "gather" (into the segment of the pan beyond a chord 0.3
    pan radii from the centre, on a seeded side), "spread" (an even layer), "toss" (flick
    and catch), "serve" (onto a plate beyond the far rim, where the flick throws from).
    Registered as granular_env/Gather-v1, Spread-v1, Toss-v1, Serve-v1; the sizes and
    thresholds were measured against this model (granular_env/tasks/, one module each).

    ## Action Space
    `Box(-1, 1, (3,), float32)` (laid out as actions.ACTION: tilt, flick), read by `action_mode`:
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
    given; `params=SimParams(sim_dt=1/120)` runs four finer ones; a sim_dt that does not divide
    1/30 s is refused).

    ## Observation Space
    `Dict("grid": Box(0, 4, (3, H, W), float32), "state": Box(-1, 1, (16,), float32))`.
    grid channels (observation.OBS_GRID): "heights" the rice height / wall height, "airborne"
    the airborne rice height / wall height over the cell it is above, "goal" the goal
    (Gather: 1 on the goal region; Spread: the even-layer height / wall height on pan cells;
    Serve: 1 on the rim cells facing the plate; Toss: 0); all 0 outside the pan. state
    (observation.OBS_STATE; entries are only appended, so each keeps its place):
    - OBS_POSE [pitch, roll] / max tilt; OBS_RATE [pitch rate, roll rate] / max rate;
      OBS_VEL [v_y, v_x] / 1.4 m/s;
    - OBS_GOAL the goal state (Gather: its bearing's rim point (y, x), or the disk's centre,
      in pan radii; Serve: plate direction (sin, cos); Spread: [this episode's success CV
      threshold, the current CV] / 3; Toss: 0);
    - OBS_AIRBORNE airborne fraction of the initial volume; OBS_TIME time, 2 t /
      max_episode_steps - 1;
    - the task's extras: OBS_SPILLED spilled fraction; OBS_SPILL_BUDGET spilled / the task's
      spill limit, clipped to 1 (1: success is out of reach; the limit is max_spill, 5%, and
      for Gather 1 - success_fraction, 10%); OBS_LANDED landed fraction (cumulative, clipped
      to 1); OBS_PLATE plate fraction (Serve; else 0); OBS_PROGRESS the task's progress
      measure p in [0, 1] (granular_env/tasks/); OBS_SUCCESS 1 while the success flag holds,
      else 0.
    All fractions are of the volume at reset.

    ## Rewards
    Chosen at construction (`reward_mode`, `task_options`); the sum of three named terms in
    `info["reward_terms"]` (granular_env/tasks/base.py has the formulas):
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
    A seeded pour: the simulator's heap of a random amount (0.8-1.2 x `pour_volume`, at most the
    pan's max_volume, 4 wall heights deep) at a random spot, the pan level and at rest, and a
    seeded goal (Gather's bearing is redrawn while the pour already fills half of its segment).
    `reset(options=...)` accepts "volume" (m^3, exact pour), "heights" ((H, W) m), "pose" ((2,) rad) and, for Gather,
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
    flow and "proposed" under the rigid body. After construction, `env.unwrapped.core.task.
    set_difficulty(...)` changes Toss's and Serve's success thresholds and any task's
    spill_penalty, for a training curriculum (docs/TASKS.md); the next step scores with them.

    ## Version History
    * v0: initial release. Revised (issue 5): Spread's OBS_GOAL carries the episode's CV
      threshold and the current CV (/ 3) instead of zeros, so its success is observable.
      Revised (issue 4, speed): one physics step of 1/30 s per control step (was four of
      1/120 s) and the velocity in OBS_VEL over a fixed 1.4 m/s (was the per-step cap).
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
      episodes end on success; the extras OBS_SPILLED ... OBS_SUCCESS appended (spilled, spill
      budget, landed, plate, progress, success); a flick only above a[2] = 0.5 (was any a[2] >
      0); action_mode="pose".
      Revised (2026-12-25): `transport="rigid"`'s jam holds a body whose moving rice all piles
      onto its stopped pile at the wall, and it moves whole over bare bottom (docs/MODEL.md
      s.2.2); the default flow is unchanged. Each material's rolling layer rolls at its own
      `Material.rolling_speed`: stew's at 0.6 m/s (was 0.14, fried rice's), so its over-full
      pours held steep stop spilling; fried rice and sand are unchanged. A stew recording made
      before replays with `scripts/replay_dataset.py ID --params '{"flow_roll_speed": 0.14}'`
      (`agents.datasets.recorded_env(dataset, params={...})`: over the recorded fields).
      The flow's moving faces take the passive pressure where they slide up the surface into
      rice their grid line backs (docs/MODEL.md s.2.1), so stew held on a diagonal tilt no
      longer creeps over the rim: every flow trajectory changes a little.
      step() and render() before reset() raise gymnasium's ResetNeeded (a RuntimeError, as
      step() raised before; the vector env's render returned frames).
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 30}
    _np_random: Any  # gym.Env's, restored by a refused reset
    _np_random_seed: Any

    def __init__(self, task: str = "gather", render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        check_env_keywords("PanEnv", kwargs, ("task", "render_mode"))
        self.core = PanCore(1, task=task, reuse_outputs=True, **kwargs)
        # a bare PanEnv(max_episode_steps=n) truncates by itself; else the TimeLimit gym.make adds does
        self._own_limit = self.core.max_episode_steps if kwargs.get("max_episode_steps") is not None else None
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
        if seed is not None:  # gymnasium's own check raises its Error, takes True and refuses numpy ints
            seed = check_int("seed", seed, 0, note=" or None")
        saved: tuple = (self._np_random, self._np_random_seed, self.core.sim.rngs)
        super().reset(seed=seed)
        try:
            self.core.sim.rngs = [self.np_random]
            self.core.reset(np.array([FIRST_ENV]), [self.np_random], options)
        except Exception:
            self._np_random, self._np_random_seed, self.core.sim.rngs = saved
            raise
        # the time feature counts to the first limit that ends the episode: its own, or a TimeLimit's
        limit = min((n for n in (self._own_limit, enclosing_time_limit(self)) if n is not None), default=None)
        if limit is not None and limit != self.core.max_episode_steps:
            self.core.set_max_episode_steps(limit)
        self._reset_done = True
        self.core.evaluate_at_reset()
        _, info = self._info()
        if self.render_mode == "human":
            self.render()
        return self._obs(), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        check_reset_done(self._reset_done, "step")
        # native float32 and float64 arrays go to the compiled split as they are, uncast
        if type(action) is np.ndarray and action.dtype.char in "fd" and action.dtype.isnative:
            a = action
        else:
            a = as_real_array(action, "action")
        if a.shape != (ACTION_SIZE,):
            raise ValueError(f"action must have shape ({ACTION_SIZE},) (pitch rate, roll rate, flick), got {a.shape}")
        self.core.advance(a)
        reward, info = self._info()
        if self.render_mode == "human":
            self.render()
        # terminated: success with nothing in the air (PanCore.results); the TimeLimit truncates
        terminated = bool(self.core._terminated[FIRST_ENV])
        truncated = self._own_limit is not None and self.core.elapsed[FIRST_ENV] >= self.core.max_episode_steps
        return self._obs(), reward, terminated, truncated, info

    def _obs(self) -> dict[str, np.ndarray]:
        core = self.core
        return {"grid": core._grid[FIRST_ENV], "state": core._state[FIRST_ENV]}

    def _info(self) -> tuple[float, dict[str, Any]]:
        """(reward, info) of the one env from the last read-out's arrays, as Python scalars."""
        core = self.core
        reward_keys = core.task.reward_keys
        values = core._reused_outputs()[-1].tolist()  # the flat view: the terms, the reward, then the volumes
        volumes_0 = dict(zip(VOLUME_KEYS, values[core.task.num_values :]))
        initial = volumes_0["initial"]
        return values[R_REWARD], {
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
        frame = self._renderer.frame_from_sim(self.core.sim, FIRST_ENV, self.core.task)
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
    """The least max_episode_steps of the TimeLimit wrappers whose reset() is calling `env`'s, if
    any: the episode is truncated at the first of them.

    gym.make(id, max_episode_steps=n) puts the limit in a TimeLimit around the env and tells
    the env nothing (its spec says None), and a TimeLimit a user wraps around gym.make(id) stands
    outside the registered one; the time feature (OBS_TIME) must count to the limit that ends
    the episode, in the single env and in "sync"/"async" vector envs alike. The wrappers' resets
    are callers of this reset, so their frames are on the stack."""
    frame: Any = sys._getframe(1)
    limits = []
    for _ in range(MAX_WRAPPER_FRAMES):
        if frame is None:
            break
        owner = frame.f_locals.get("self")
        if isinstance(owner, gym.wrappers.TimeLimit) and owner.unwrapped is env:
            limits.append(int(owner._max_episode_steps))
        frame = frame.f_back
    return min(limits, default=None)
