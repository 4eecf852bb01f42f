"""The envs' tasks, one module each, registered here (docs/TASKS.md shows how to add one).

A task is a Task subclass (base.py) with its goal drawing, its constants and its compiled
score; `register_task(cls, env_id)` makes it a task of the envs and a Gymnasium id.
"""

from .base import (
    DEFAULT_GAMMA,
    DEFAULT_SPILL_PENALTY,
    DEFAULT_SUCCESS_BONUS,
    LOST_DISTANCE,
    REWARD_MODES,
    Task,
    task_layout,
)
from .gather import FRACTION_TOLERANCE, MAX_TARGET_DRAWS, Gather
from .registry import ENV_IDS, TASKS, check_task_name, make_task, register_task, unregister_task
from .serve import Serve
from .spread import MAX_CV, Spread
from .toss import AIRBORNE_CREDIT, Toss

register_task(Gather, "granular_env/Gather-v1")
register_task(Spread, "granular_env/Spread-v1")
register_task(Toss, "granular_env/Toss-v1")
register_task(Serve, "granular_env/Serve-v1")

__all__ = [
    "AIRBORNE_CREDIT",
    "DEFAULT_GAMMA",
    "DEFAULT_SPILL_PENALTY",
    "DEFAULT_SUCCESS_BONUS",
    "ENV_IDS",
    "FRACTION_TOLERANCE",
    "LOST_DISTANCE",
    "MAX_CV",
    "MAX_TARGET_DRAWS",
    "REWARD_MODES",
    "TASKS",
    "Gather",
    "Serve",
    "Spread",
    "Task",
    "Toss",
    "check_task_name",
    "make_task",
    "register_task",
    "task_layout",
    "unregister_task",
]
