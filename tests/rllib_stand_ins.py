"""Stand-ins for an RLlib Algorithm's EnvRunners, for the driver-side code that reaches them
through `algo.env_runner_group.foreach_env_runner` (agents/rllib/cluster.py), without Ray."""

from __future__ import annotations

from typing import Any


class StandInRunner:
    """An EnvRunner holding `env` (a RunnerEnv from agents.rllib's creator)."""

    def __init__(self, env: Any) -> None:
        self.env = env


def stand_in_algo(envs: list) -> Any:
    """An Algorithm whose remote EnvRunners each hold one of `envs`; `.runners` lists them."""
    runners = [StandInRunner(env) for env in envs]

    class Group:
        def num_remote_env_runners(self) -> int:
            return len(runners)

        def foreach_env_runner(self, fn: Any, local_env_runner: bool) -> list:
            return [fn(runner) for runner in runners]

    class Algo:
        env_runner_group = Group()

    algo = Algo()
    algo.runners = runners
    return algo
