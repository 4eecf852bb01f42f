"""PPO on the native vector env: `ppo_config` (new API stack, the SB3 PPO's defaults) and the
callback that logs each episode's success."""

from __future__ import annotations

from typing import Any

import numpy as np

from granular_env import ENV_IDS
from granular_env.tasks import DEFAULT_GAMMA

from .checks import require_ray
from .envs import RLLIB_ENV_IDS, register_envs
from .module import grid_state_module_class


def success_callbacks_class() -> type:
    """An RLlibCallback that logs each ended episode's info["is_success"] as "is_success"."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class EpisodeSuccess(RLlibCallback):
        def on_episode_end(self, *, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
            if metrics_logger is not None:
                info = episode.get_infos(-1)
                metrics_logger.log_value(
                    "is_success", float(bool(info.get("is_success", False))), reduce="mean", window=100
                )

    return EpisodeSuccess


def ppo_config(
    task: str,
    *,
    num_env_runners: int = 1,
    num_envs_per_env_runner: int = 16,
    seed: int = 0,
    train_batch_size: int = 1024,
    minibatch_size: int = 256,
    num_epochs: int = 5,
    lr: float = 3e-4,
    gamma: float = DEFAULT_GAMMA,
    lambda_: float = 0.95,
    env_config: dict | None = None,
    model_config: dict | None = None,
) -> Any:
    """A PPOConfig (new API stack) over the native vector env of `task`.

    Each of `num_env_runners` EnvRunners (0: sample in the driver) holds one PanVectorEnv of
    `num_envs_per_env_runner` pans; the defaults follow agents/sb3/training.py's PPO (1,024 samples
    per update, minibatches of 256, 5 epochs, lr 3e-4, gamma DEFAULT_GAMMA, GAE 0.95), and the
    network's extractor is the task's (agents/hyperparameters.toml) unless model_config names one."""
    require_ray()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from agents.sb3.hyperparameters import default_extractor

    _check_arguments(task, num_env_runners, num_envs_per_env_runner, train_batch_size, minibatch_size, num_epochs)
    register_envs()
    network = {"extractor": default_extractor(task), **(model_config or {})}
    module = RLModuleSpec(module_class=grid_state_module_class(), model_config=network)
    return (
        PPOConfig()
        .environment(RLLIB_ENV_IDS[task], env_config=dict(env_config or {}))
        .env_runners(
            num_env_runners=int(num_env_runners),
            num_envs_per_env_runner=int(num_envs_per_env_runner),
            gym_env_vectorize_mode="vector_entry_point",
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
        )
        .training(
            train_batch_size_per_learner=int(train_batch_size),
            minibatch_size=int(minibatch_size),
            num_epochs=int(num_epochs),
            lr=lr,
            gamma=gamma,
            lambda_=lambda_,
            clip_param=0.2,
            entropy_coeff=0.0,
            vf_loss_coeff=0.5,
            vf_clip_param=float("inf"),
        )
        .rl_module(rl_module_spec=module)
        .callbacks(success_callbacks_class())
        .debugging(seed=int(seed), log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=100)
    )


def _check_arguments(task: str, *counts: Any) -> None:
    """`task` is registered; the counts (ppo_config's, in its order) are ints, num_env_runners >= 0, the rest >= 1."""
    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    names = ("num_env_runners", "num_envs_per_env_runner", "train_batch_size", "minibatch_size", "num_epochs")
    for name, value in zip(names, counts, strict=True):
        low = 0 if name == "num_env_runners" else 1
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
