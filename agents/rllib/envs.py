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
from granular_env.core import core_keywords

from .checks import require_ray
from .rewards import RewardScale, check_reward_gamma

RLLIB_ENV_IDS = {task: f"granular_env_rllib/{task}" for task in ENV_IDS}
# a RunnerEnv keeps its latest ended episodes for the driver, which takes them after every iteration
MAX_EPISODES = 10_000
NORMALIZE_REWARD = "normalize_reward"  # env_config's key for the creator's reward scaling, not PanVectorEnv's
PANVECTORENV_KEYS = core_keywords() - {"task"}  # env_config's PanVectorEnv options (the creator sets the task)


def _runner_env(env: Any, reward_gamma: float | None = None) -> Any:
    """`env` (a PanVectorEnv) as an EnvRunner's env: reset(seed=s) with an int seeds pan i
    with s * num_envs + i, `batched_steps` counts its step() calls, and `take_episodes()`
    hands over (success, return) of the episodes that ended since its last call, the return
    the env's rewards' sum. With `reward_gamma` the rewards RLlib gets are scaled as SB3's
    VecNormalize scales them (`RewardScale`, its `reward_scale`).

    RLlib resets each EnvRunner's env with seed = config seed + runner index, and a vector
    env seeds pan i with seed + i, so two runners' pans would share seeds; this keeps every
    pan of every runner distinct. The count shows what each runner sampled (RLlib's own
    lifetime counter is the whole algorithm's); the episodes are what the driver's curve and
    curriculum read (agents/rllib/training.py, curriculum.py), as SB3's read its Monitor's."""
    import gymnasium as gym

    class RunnerEnv(gym.vector.VectorWrapper):
        batched_steps = 0

        def __init__(self, env: Any) -> None:
            super().__init__(env)
            self.episodes: collections.deque[tuple[bool, float]] = collections.deque(maxlen=MAX_EPISODES)
            self.reward_scale = RewardScale(env.num_envs, reward_gamma) if reward_gamma is not None else None
            self._returns = np.zeros(env.num_envs)
            self._resetting = np.zeros(env.num_envs, dtype=bool)

        def reset(self, *, seed: Any = None, options: dict | None = None) -> Any:
            if is_int(seed):
                seed = [int(seed) * self.num_envs + i for i in range(self.num_envs)]
            reset = self.env.reset(seed=seed, options=options)  # a bad reset_mask is refused first
            mask = (options or {}).get("reset_mask")
            pans = slice(None) if mask is None else np.asarray(mask, dtype=bool)
            self._returns[pans], self._resetting[pans] = 0.0, False
            if self.reward_scale is not None:
                self.reward_scale.restart(pans)
            return reset

        def step(self, actions: Any) -> Any:
            self.batched_steps += 1
            obs, reward, terminated, truncated, info = self.env.step(actions)
            ended = np.logical_or(terminated, truncated)
            live = ~self._resetting  # a reset step's reward (the reset's 0) is no episode's
            self._returns[live] += reward[live]
            if ended.any():
                success = np.asarray(info["is_success"], dtype=bool)[ended].tolist()
                self.episodes.extend(zip(success, self._returns[ended].tolist()))
                self._returns[ended] = 0.0
            self._resetting = ended
            if self.reward_scale is not None:
                reward = self.reward_scale(reward, live, ended)
            return obs, reward, terminated, truncated, info

        def take_episodes(self) -> list[tuple[bool, float]]:
            episodes = list(self.episodes)
            self.episodes.clear()
            return episodes

    return RunnerEnv(env)


def runner_env_of(env: Any) -> Any:
    """The RunnerEnv (`_runner_env`) inside RLlib's wrappers around an EnvRunner's env."""
    while env is not None:
        if hasattr(env, "take_episodes"):
            return env
        env = getattr(env, "env", None)
    raise ValueError("this env was not made by agents.rllib's creator (no RunnerEnv inside)")


def make_env_creator(task: str) -> Callable[[dict], Any]:
    """RLlib's env creator for `task`: env_config -> a PanVectorEnv of env_config["num_envs"]
    pans (1 when RLlib asks for a single env), its rewards scaled as SB3's VecNormalize scales
    them where env_config["normalize_reward"] is a discount (`RewardScale`; None, False or
    absent: the raw rewards), with the other keys passed to PanEnv's options."""
    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")

    def create(env_config: dict) -> Any:
        from granular_env import PanVectorEnv

        config = dict(env_config or {})
        num_envs = config.pop("num_envs", 1)
        reward_gamma = check_reward_gamma(config.pop(NORMALIZE_REWARD, None))
        unknown = sorted(set(config) - PANVECTORENV_KEYS)
        if unknown:
            allowed = f"num_envs, {NORMALIZE_REWARD}, {sorted(PANVECTORENV_KEYS)}"
            raise ValueError(f"env_config: unknown key(s) {unknown}; allowed: {allowed}")
        return _runner_env(PanVectorEnv(num_envs, task=task, **config), reward_gamma)

    return create


def register_envs() -> dict[str, str]:
    """Register the creators with ray.tune (every Ray worker that builds an env needs them:
    RLlib ships the registry to its actors); returns RLLIB_ENV_IDS."""
    require_ray()
    from ray.tune.registry import register_env

    for task, name in RLLIB_ENV_IDS.items():
        register_env(name, make_env_creator(task))
    return dict(RLLIB_ENV_IDS)
