"""RLlib's env creators over the native vector env: one registered creator per task
(`RLLIB_ENV_IDS`) that returns one PanVectorEnv of n pans, wrapped to seed every runner's pans
apart and count its batched steps."""

from __future__ import annotations

import collections
from collections.abc import Callable
from typing import Any

import numpy as np

from granular_env import ENV_IDS
from granular_env.checks import is_int

from .checks import require_ray

RLLIB_ENV_IDS = {task: f"granular_env_rllib/{task}" for task in ENV_IDS}
# a RunnerEnv keeps the latest ended episodes' success flags for the driver to take (it takes
# them after every iteration where a curriculum runs; none takes them where none does)
MAX_OUTCOMES = 10_000
PANVECTORENV_KEYS = frozenset(
    {
        "material",
        "radius_cells",
        "collapse",
        "surface",
        "params",
        "pour_volume",
        "randomize_material",
        "task_options",
        "max_episode_steps",
        "action_mode",
    }
)


def _runner_env(env: Any) -> Any:
    """`env` (a PanVectorEnv) as an EnvRunner's env: reset(seed=s) with an int seeds pan i
    with s * num_envs + i, `batched_steps` counts its step() calls, and `take_outcomes()`
    hands over the success flags of the episodes that ended since its last call.

    RLlib resets each EnvRunner's env with seed = config seed + runner index, and a vector
    env seeds pan i with seed + i, so two runners' pans would share seeds; this keeps every
    pan of every runner distinct. The count shows what each runner sampled (RLlib's own
    lifetime counter is the whole algorithm's); the outcomes are what a curriculum in the
    driver decides on (agents/rllib/curriculum.py)."""
    import gymnasium as gym

    class RunnerEnv(gym.vector.VectorWrapper):
        batched_steps = 0

        def __init__(self, env: Any) -> None:
            super().__init__(env)
            self.outcomes: collections.deque[bool] = collections.deque(maxlen=MAX_OUTCOMES)

        def reset(self, *, seed: Any = None, options: dict | None = None) -> Any:
            if is_int(seed):
                seed = [int(seed) * self.num_envs + i for i in range(self.num_envs)]
            return self.env.reset(seed=seed, options=options)

        def step(self, actions: Any) -> Any:
            self.batched_steps += 1
            obs, reward, terminated, truncated, info = self.env.step(actions)
            ended = np.logical_or(terminated, truncated)
            if ended.any():
                self.outcomes.extend(np.asarray(info["is_success"], dtype=bool)[ended].tolist())
            return obs, reward, terminated, truncated, info

        def take_outcomes(self) -> list[bool]:
            outcomes = list(self.outcomes)
            self.outcomes.clear()
            return outcomes

    return RunnerEnv(env)


def runner_env_of(env: Any) -> Any:
    """The RunnerEnv (`_runner_env`) inside RLlib's wrappers around an EnvRunner's env."""
    while env is not None:
        if hasattr(env, "take_outcomes"):
            return env
        env = getattr(env, "env", None)
    raise ValueError("this env was not made by agents.rllib's creator (no RunnerEnv inside)")


def make_env_creator(task: str) -> Callable[[dict], Any]:
    """RLlib's env creator for `task`: env_config -> a PanVectorEnv of env_config["num_envs"]
    pans (1 when RLlib asks for a single env), with the other keys passed to PanEnv's options."""
    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")

    def create(env_config: dict) -> Any:
        from granular_env import PanVectorEnv

        config = dict(env_config or {})
        num_envs = config.pop("num_envs", 1)
        unknown = sorted(set(config) - PANVECTORENV_KEYS)
        if unknown:
            raise ValueError(f"env_config: unknown key(s) {unknown}; allowed: num_envs, {sorted(PANVECTORENV_KEYS)}")
        return _runner_env(PanVectorEnv(num_envs, task=task, **config))

    return create


def register_envs() -> dict[str, str]:
    """Register the creators with ray.tune (every Ray worker that builds an env needs them:
    RLlib ships the registry to its actors); returns RLLIB_ENV_IDS."""
    require_ray()
    from ray.tune.registry import register_env

    for task, name in RLLIB_ENV_IDS.items():
        register_env(name, make_env_creator(task))
    return dict(RLLIB_ENV_IDS)
