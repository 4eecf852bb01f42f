"""Toss: flick the rice into the air and catch it without spilling: its constants and
compiled score (no goal to draw)."""

from __future__ import annotations

from typing import Any

from numba import njit

from ..observation import V_AIRBORNE, V_LANDED, V_SPILLED
from ..pan import Pan
from .base import T_MAX_SPILL, TASK_CONSTS, Task, task_layout

AIRBORNE_CREDIT = 0.5  # rice in the air counts this much of landed rice towards progress
CONSTS = task_layout("toss consts", TASK_CONSTS, landed_fraction=1)
T_LANDED_FRACTION = CONSTS.landed_fraction


@njit(cache=True)
def score(b, sums, goal_sum, volumes, inv, consts, state, observed):
    """Toss's (progress, success) of env b (Task.score), from the volume table."""
    spilled = volumes[V_SPILLED, b] * inv
    airborne = volumes[V_AIRBORNE, b] * inv
    landed = volumes[V_LANDED, b] * inv
    progress = min((landed + AIRBORNE_CREDIT * airborne) / consts[T_LANDED_FRACTION], 1.0)
    return progress, landed >= consts[T_LANDED_FRACTION] and spilled < consts[T_MAX_SPILL]


class Toss(Task):
    """Flip the rice: flick it into the air and catch it without spilling.

    Progress p = min((landed + 0.5 x airborne) / `landed_fraction`, 1): rice in the air
    counts half of what it is worth once caught (a launch is a stage; a spill takes it back),
    and the measure saturates at the target, so tossing landed rice again earns nothing more.
    Success: the cumulative landed volume since reset reaches `landed_fraction` (60%) of the
    initial volume with less than `max_spill` (5%) spilled. (Rice tossed twice counts twice.)
    """

    name = "toss"
    max_episode_steps = 150
    config_options = Task.config_options | {"landed_fraction", "max_spill"}
    consts_layout = CONSTS
    threshold_columns = {"landed_fraction": (T_LANDED_FRACTION, False), "max_spill": (T_MAX_SPILL, True)}
    score = staticmethod(score)

    def __init__(
        self, pan: Pan, num_envs: int, landed_fraction: float = 0.6, max_spill: float = 0.05, **reward_options: Any
    ) -> None:
        super().__init__(pan, num_envs, **reward_options)
        self.set_difficulty(landed_fraction=landed_fraction, max_spill=max_spill)
