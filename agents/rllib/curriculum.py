"""The success-threshold curriculum on RLlib: one StageSchedule (agents/sb3/curriculum.py) in the
driver, fed by every EnvRunner's ended episodes after each iteration and setting every
EnvRunner's task when it changes stage (Toss, Serve; SB3's SuccessCurriculum does the same
after each rollout)."""

from __future__ import annotations

from typing import Any

from .cluster import foreach_sampling_runner
from .envs import runner_env_of


class RunnerTasks:
    """The task of every EnvRunner of `algo` as one Task for a StageSchedule: `difficulty` and
    `check_difficulty` are `reference`'s (a Task built in the driver with the runners' options,
    so a bad stage is refused here before any runner changes), `set_difficulty` sets it and
    then every runner's."""

    def __init__(self, algo: Any, reference: Any) -> None:
        self.algo, self.reference = algo, reference

    def difficulty(self) -> dict[str, float]:
        return self.reference.difficulty()

    def check_difficulty(self, **options: float) -> None:
        self.reference.check_difficulty(**options)

    def set_difficulty(self, **options: float) -> None:
        self.reference.set_difficulty(**options)

        def apply(runner: Any) -> dict:
            task = runner_env_of(runner.env).unwrapped.task
            task.set_difficulty(**options)
            return task.difficulty()

        values = foreach_sampling_runner(self.algo, apply)
        if any(v != self.reference.difficulty() for v in values):
            raise RuntimeError(f"an EnvRunner's task did not take the stage {options}: {values}")


def take_outcomes(algo: Any) -> list[bool]:
    """The success flags of the training episodes every sampling EnvRunner saw end since the
    last call."""
    per_runner = foreach_sampling_runner(algo, lambda runner: runner_env_of(runner.env).take_outcomes())
    return [flag for flags in per_runner for flag in flags]
