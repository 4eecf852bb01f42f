"""PPO on the native vector env: `ppo_config` (new API stack, the hyperparameter file's settings
as SB3 trains with them) and the callback that logs each episode's success."""

from __future__ import annotations

from typing import Any

from granular_env import ENV_IDS
from granular_env.checks import check_int, is_int

from .checks import require_ray
from .envs import NORMALIZE_REWARD, RLLIB_ENV_IDS, register_envs
from .module import grid_state_module_class
from .rewards import check_reward_gamma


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


# RLlib drops a remote EnvRunner's sample that takes longer than its 60 s default, and goes on with
# the runner's episodes advanced: an EnvRunner's first sample compiles the env's numba kernels where
# their cache is cold (about 75 s on a 2-core machine), so a fresh checkout's run lost its first
# iteration and went another way than the same run on a warm cache.
SAMPLE_TIMEOUT_S = 900.0

# SB3's PPO clips the gradient's global norm at 0.5 (max_grad_norm); RLlib does not by default. With
# the rewards scaled by the running std of the return, which is small (about 0.2) while a policy has
# not yet succeeded, the scaled rewards are large, and the unclipped value gradient took over the
# shared extractor: Serve never left its first stage in 1.2M steps, where with this clip it left it at
# 28k (raw: 22k; docs/PERFORMANCE.md).
SCALED_GRAD_CLIP = 0.5

# agents/hyperparameters.toml's PPO keys (SB3's names) and RLlib's for them
RLLIB_PPO_KEYS = {
    "rollout_samples": "train_batch_size",
    "batch_size": "minibatch_size",
    "n_epochs": "num_epochs",
    "learning_rate": "lr",
    "gamma": "gamma",
    "gae_lambda": "lambda_",
    "clip_range": "clip_param",
    "ent_coef": "entropy_coeff",
    "max_grad_norm": "grad_clip",
}


def file_ppo_settings(task: str, timesteps: int | None = None, **training: Any) -> dict:
    """The hyperparameter file's PPO settings for `task` (agents.sb3's [ppo] and [ppo.<task>],
    the same SB3 trains with) under RLlib's names (`RLLIB_PPO_KEYS`), with `training` (RLlib's
    names) over them. A "lin_<start>" learning rate becomes RLlib's schedule from start at step
    0 to 0 at `timesteps` (which it then needs); a scheduled clip range has no RLlib form and is
    refused, as is a name RLlib's PPO would not take from here."""
    from agents.sb3.hyperparameters import file_hyperparameters, linear_start

    table = file_hyperparameters("ppo", task)
    unknown = sorted(set(table) - set(RLLIB_PPO_KEYS))
    if unknown:
        raise ValueError(f"[ppo] keys {unknown} have no RLlib setting here; known: {sorted(RLLIB_PPO_KEYS)}")
    unknown = sorted(set(training) - set(RLLIB_PPO_KEYS.values()))
    if unknown:
        raise ValueError(f"unknown PPO setting(s) {unknown}; allowed: {sorted(RLLIB_PPO_KEYS.values())}")
    settings = {**{RLLIB_PPO_KEYS[key]: value for key, value in table.items()}, **training}
    if isinstance(settings.get("clip_param"), str):
        raise ValueError(f"clip_param {settings['clip_param']!r}: RLlib's PPO takes a constant clip_param")
    if isinstance(settings.get("lr"), str):
        start = linear_start("lr", settings["lr"])
        if not is_int(timesteps) or timesteps < 1:
            raise ValueError(f"the {task!r} learning rate {settings['lr']!r} is a schedule: timesteps (an int >= 1) "
                             f"sets its end, got {timesteps!r}")  # fmt: skip
        settings["lr"] = [[0, start], [int(timesteps), 0.0]]
    return settings


def ppo_config(
    task: str,
    *,
    num_env_runners: int = 1,
    num_envs_per_env_runner: int = 16,
    seed: int = 0,
    timesteps: int | None = None,
    env_config: dict | None = None,
    model_config: dict | None = None,
    **training: Any,
) -> Any:
    """A PPOConfig (new API stack) over the native vector env of `task`.

    Each of `num_env_runners` EnvRunners (0: sample in the driver) holds one PanVectorEnv of
    `num_envs_per_env_runner` pans. PPO's settings are the hyperparameter file's for `task`,
    as SB3 trains (`file_ppo_settings`: 1,024 samples per update, minibatches of 256, 5 epochs,
    lr 3e-4, GAE 0.95, clip 0.2; Serve's gamma 0.995 and decaying lr, whose end is
    `timesteps`), with `training` (RLlib's names: train_batch_size, minibatch_size, num_epochs,
    lr, gamma, lambda_, ...) over them. The task's shaping takes the agent's discount
    (task_options["gamma"], unless env_config sets one), as agents.sb3's train does. The
    network's extractor is the task's (agents/hyperparameters.toml) unless model_config names one.
    Where the file says nothing RLlib's defaults stay; three differ from SB3's: an adaptive KL
    penalty, no gradient clip and raw rewards, unless env_config["normalize_reward"] is True or a
    discount (VecNormalize's scaling, README), which brings SB3's clip (`SCALED_GRAD_CLIP`)."""
    require_ray()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from agents.sb3.hyperparameters import default_extractor

    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    settings = file_ppo_settings(task, timesteps, **training)
    _check_arguments(num_env_runners, num_envs_per_env_runner, settings)
    env_config, settings = _env_config(env_config, settings)
    register_envs()
    network = {"extractor": default_extractor(task), **(model_config or {})}
    module = RLModuleSpec(module_class=grid_state_module_class(), model_config=network)
    return (
        PPOConfig()
        .environment(RLLIB_ENV_IDS[task], env_config=env_config)
        .env_runners(
            num_env_runners=int(num_env_runners),
            num_envs_per_env_runner=int(num_envs_per_env_runner),
            gym_env_vectorize_mode="vector_entry_point",
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
            sample_timeout_s=SAMPLE_TIMEOUT_S,
        )
        .training(
            train_batch_size_per_learner=int(settings.pop("train_batch_size")),
            **settings,
            vf_loss_coeff=0.5,
            vf_clip_param=float("inf"),
        )
        .rl_module(rl_module_spec=module)
        .callbacks(success_callbacks_class())
        .debugging(seed=int(seed), log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=100)
    )


def _env_config(env_config: dict | None, settings: dict) -> tuple[dict, dict]:
    """(env_config, settings), copies: env_config with the agent's discount (settings["gamma"])
    as the shaping's (unless it sets one) and as the reward scaling's where normalize_reward is
    True; settings with SCALED_GRAD_CLIP where the rewards are scaled, unless it names a grad_clip."""
    from agents.sb3.hyperparameters import with_shaping_discount

    config = with_shaping_discount(dict(env_config or {}), settings["gamma"])
    if config.get(NORMALIZE_REWARD) is True:
        config[NORMALIZE_REWARD] = settings["gamma"]
    if check_reward_gamma(config.get(NORMALIZE_REWARD)) is not None:  # here, not first in a remote EnvRunner
        settings = {"grad_clip": SCALED_GRAD_CLIP, **settings}
    return config, settings


def _check_arguments(num_env_runners: Any, num_envs_per_env_runner: Any, settings: dict) -> None:
    """The counts are ints, num_env_runners >= 0, the rest >= 1."""
    check_counts(
        num_env_runners=(num_env_runners, 0),
        num_envs_per_env_runner=(num_envs_per_env_runner, 1),
        **{name: (settings.get(name), 1) for name in ("train_batch_size", "minibatch_size", "num_epochs")},
    )


def check_counts(**counts: tuple[Any, int]) -> None:
    """ValueError naming the first of `counts` (name=(value, lowest allowed)) that is not an int
    at or above its lowest."""
    for name, (value, low) in counts.items():
        check_int(name, value, low)
