"""The success-threshold curriculum on RLlib: one StageSchedule (agents/sb3/curriculum.py) in the
driver, fed by every EnvRunner's ended episodes after each iteration and setting every
EnvRunner's task when it changes stage (Toss, Serve; SB3's SuccessCurriculum does the same
after each rollout). A runner that RLlib restarts comes back on the task as built; the next
collection puts it back on the stage."""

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

    def take_episodes(self) -> list[tuple[bool, float]]:
        """(success, return) of the training episodes every sampling EnvRunner ended since the
        last call. A runner whose task is not at the current stage (RLlib restarted it: its env
        was made anew, on the task as built) is set back to the stage, and its episodes, which
        ended on another task, are left out."""
        current = self.reference.difficulty()

        def take(runner: Any) -> list[tuple[bool, float]]:
            env = runner_env_of(runner.env)
            episodes = env.take_episodes()
            if env.unwrapped.task.difficulty() != current:
                env.unwrapped.task.set_difficulty(**current)
                return []
            return episodes

        return _every_runners(self.algo, take)


def take_runner_episodes(algo: Any, tasks: RunnerTasks | None) -> list[tuple[bool, float]]:
    """(success, return) of the training episodes every sampling EnvRunner of `algo` ended since
    the last call: through `tasks` where a curriculum runs (`RunnerTasks.take_episodes`)."""
    if tasks is not None:
        return tasks.take_episodes()
    return _every_runners(algo, lambda runner: runner_env_of(runner.env).take_episodes())


def _every_runners(algo: Any, take: Any) -> list[tuple[bool, float]]:
    """The episodes `take(runner)` hands over from each sampling EnvRunner of `algo`, as one list."""
    return [episode for episodes in foreach_sampling_runner(algo, take) for episode in episodes]
