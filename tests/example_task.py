"""An example task in one file (docs/TASKS.md walks through it): Centre, keep the rice's centre
of mass near the pan centre.

Registering it is one line, `register_task(Centre, "granular_env_example/Centre-v0")`; then
`gym.make` of that id, `PanEnv(task="centre")` and `PanVectorEnv(n, task="centre")` run it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from granular_env.observation import OBSERVED_GOAL, V_PAN, V_SPILLED
from granular_env.sim.layout import Layout
from granular_env.tasks import Task, task_layout
from granular_env.tasks.base import SUM_HEIGHTS, T_CELL_AREA, T_MAX_SPILL, TASK_CONSTS, check_fraction

# the task's constants: the common ones, then its own
CONSTS = task_layout("centre consts", TASK_CONSTS, tolerance=1)
T_TOLERANCE = CONSTS.tolerance
# the weight fields the kernel sums against the heights each step: the cells' y and x, pan radii
WEIGHTS = Layout("centre weights", y=1, x=1)
W_Y, W_X = WEIGHTS.y, WEIGHTS.x
# the observed goal (obs OBS_GOAL): the centre of mass (y, x), pan radii
GOAL = Layout("centre goal", y=1, x=1)
G_Y, G_X = OBSERVED_GOAL + GOAL.y, OBSERVED_GOAL + GOAL.x


@njit(cache=True)
def score(b, sums, goal_sum, volumes, inv, consts, state, observed):
    """Centre's (progress, success) of env b (Task.score): progress 1 - the centre of mass's
    distance from the pan centre (pan radii, at most 1) less the spilled fraction; success
    within `tolerance` with less than `max_spill` spilled."""
    in_pan = volumes[V_PAN, b]
    scale = consts[T_CELL_AREA] / in_pan if in_pan > 0 else 0.0
    com_y = sums[W_Y, SUM_HEIGHTS] * scale
    com_x = sums[W_X, SUM_HEIGHTS] * scale
    observed[G_Y] = com_y
    observed[G_X] = com_x
    distance = math.hypot(com_y, com_x)
    spilled = volumes[V_SPILLED, b] * inv
    progress = max(1.0 - min(distance, 1.0) - spilled, 0.0)
    return progress, distance <= consts[T_TOLERANCE] and spilled < consts[T_MAX_SPILL]


class Centre(Task):
    """Keep the rice's centre of mass within `tolerance` (0.15) pan radii of the pan centre,
    with less than `max_spill` (5%) spilled. Goal channel: 1 on the pan cells within the
    tolerance; goal state: the centre of mass (y, x) in pan radii."""

    name = "centre"
    max_episode_steps = 200
    pour_volume = 3e-4
    num_weights = WEIGHTS.size
    config_options = Task.config_options | {"tolerance", "max_spill"}
    consts_layout = CONSTS
    score = staticmethod(score)

    def __init__(
        self, pan: Any, num_envs: int, tolerance: float = 0.15, max_spill: float = 0.05, **reward_options: Any
    ) -> None:
        super().__init__(pan, num_envs, **reward_options)
        check_fraction("tolerance", tolerance, zero_allowed=False)
        check_fraction("max_spill", max_spill, zero_allowed=True)
        self.tolerance = float(tolerance)
        self.consts[T_TOLERANCE] = self.tolerance
        self.set_spill_limit(max_spill)
        self.weights[:, W_Y] = self.grid_y * self.inside
        self.weights[:, W_X] = self.grid_x * self.inside
        self.goal_channel[:] = (np.hypot(self.grid_y, self.grid_x) <= self.tolerance) & self.inside

    def draw_overlay(self, renderer: Any, image: np.ndarray, sim: Any, index: int) -> None:
        """The tolerance's circle around the pan centre."""
        renderer.draw_ring(image, (0.0, 0.0), self.tolerance)
