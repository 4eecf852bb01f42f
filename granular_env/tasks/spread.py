"""Spread: the rice into an even layer (its CV below a threshold relative to the pour's): its
goal drawing, constants and compiled score."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from ..checks import is_real
from ..observation import OBSERVED_GOAL, V_SPILLED
from ..pan import Pan
from ..sim.layout import Layout
from .base import (
    SUM_HEIGHTS,
    SUM_SQUARES,
    T_MAX_SPILL,
    TASK_CONSTS,
    TASK_STATE,
    Task,
    check_fraction,
    task_layout,
)

MAX_CV = 3.0  # the CV is clipped here (and an empty pan has it), so a nearly empty pan stays bounded
CONSTS = task_layout("spread consts", TASK_CONSTS, num_cells=1)
T_NUM_CELLS = CONSTS.num_cells
STATE = task_layout("spread state", TASK_STATE, layer=1, threshold=1, cv0=1)
S_LAYER, S_THRESHOLD, S_CV0 = STATE.layer, STATE.threshold, STATE.cv0
WEIGHTS = Layout("spread weights", pan=1)  # 1 on the pan's cells
W_PAN = WEIGHTS.pan
# the observed goal: this episode's success threshold and the current CV, both / MAX_CV
GOAL = Layout("spread goal", threshold=1, cv=1)
G_THRESHOLD, G_CV = OBSERVED_GOAL + GOAL.threshold, OBSERVED_GOAL + GOAL.cv


@njit(cache=True)
def score(b, sums, goal_sum, volumes, inv, consts, state, observed):
    """Spread's (progress, success) of env b (Task.score), from the sums of the heights and of
    their squares over the pan's cells; writes the observed goal, so that the
    success flag (relative to the CV at reset) is Markov in the observation."""
    spilled = volumes[V_SPILLED, b] * inv
    n_cells = consts[T_NUM_CELLS]
    mean = sums[W_PAN, SUM_HEIGHTS] / n_cells
    mean_square = sums[W_PAN, SUM_SQUARES] / n_cells
    std = math.sqrt(max(mean_square - mean * mean, 0.0))
    cv = min(std / mean, MAX_CV) if mean > 0 else MAX_CV
    threshold = state[S_THRESHOLD]
    observed[G_THRESHOLD] = threshold / MAX_CV
    observed[G_CV] = cv / MAX_CV
    span = state[S_CV0] - threshold
    if span <= 1e-9:  # the pour already meets the threshold (a fixed cv_threshold)
        span = max(MAX_CV - threshold, 1e-9)
    progress = 1.0 - 0.5 * min(max(cv - threshold, 0.0) / span, 2.0)
    return progress, cv < threshold and spilled < consts[T_MAX_SPILL]


class Spread(Task):
    """Spread the rice into an even layer for frying.

    Goal: the even layer that holds the initial volume, h* = V0 / pan area. Goal channel:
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
    flag depend on the CV at reset, so the goal state (obs OBS_GOAL) carries it: [this
    episode's CV threshold, the current CV] / MAX_CV (success is then Markov in the
    observation: the observed CV below the observed threshold with little spilled).
    """

    name = "spread"
    max_episode_steps = 300
    pour_volume = 3e-4
    num_weights = WEIGHTS.size
    config_options = Task.config_options | {"cv_ratio", "cv_threshold", "max_spill"}
    consts_layout = CONSTS
    state_layout = STATE
    score = staticmethod(score)

    def __init__(
        self,
        pan: Pan,
        num_envs: int,
        cv_ratio: float = 0.4,
        cv_threshold: float | None = None,
        max_spill: float = 0.05,
        **reward_options: Any,
    ) -> None:
        super().__init__(pan, num_envs, **reward_options)
        if not (is_real(cv_ratio) and 0 < cv_ratio < 1):
            raise ValueError(f"cv_ratio must be in (0, 1), got {cv_ratio!r}")
        if cv_threshold is not None and not (is_real(cv_threshold) and 0 < cv_threshold < MAX_CV):
            raise ValueError(f"cv_threshold must be None or in (0, {MAX_CV}), got {cv_threshold!r}")
        check_fraction("max_spill", max_spill, zero_allowed=True)
        self.cv_ratio = float(cv_ratio)
        self.cv_threshold = None if cv_threshold is None else float(cv_threshold)
        self.set_spill_limit(max_spill)
        self._n_cells = pan.num_cells
        self.consts[T_NUM_CELLS] = self._n_cells
        self.weights[:, W_PAN] = self.inside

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
