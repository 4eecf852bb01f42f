"""stable-baselines3 glue, one concern per module:

  checks.py      the task and algorithm names, the clear error without the "training" extra
  vec_env.py     PanSB3VecEnv: the SB3 VecEnv adapter over PanVectorEnv (make_sb3_vec_env)
  extractor.py   the features extractor for the height grid plus pan state, policy_kwargs
  model.py       load_model and SB3Policy (a saved model behind agents/policy.py's interface),
                 the env settings a zip records (record_env_settings, saved_env_settings)
  evaluation.py  run_episodes, evaluate (with 95% intervals), markdown_table
  curves.py      the training callbacks that record learning curves, their CSV and plot
  training.py    train
  curriculum.py  StageSchedule (easier success thresholds first: Toss, Serve) and SB3's
                 SuccessCurriculum callback over it (agents.rllib drives the same schedule)
  hyperparameters.py  the per-task hyperparameters and curricula (agents/hyperparameters.toml)
  warm_start.py  pretrain_from_policy: DAgger from a scripted controller into a PPO policy

Every public name is importable from here (`from agents.sb3 import train, evaluate`).
torch and stable-baselines3 are optional (the "training" extra): importing this package
without them raises an ImportError that says how to install them (checks.py, imported first).
"""

from __future__ import annotations

from .checks import ALGOS, MAX_SEED, TASKS, check_task, require_sb3
from .curriculum import StageSchedule, SuccessCurriculum, check_curriculum, write_curriculum_csv
from .curves import CurveRecorder, EvaluationRecorder, curve_notes, make_callbacks, plot_learning_curve, write_curve_csv
from .evaluation import (
    EVALUATION_SEED,
    VALIDATION_SEED,
    evaluate,
    markdown_table,
    mean_interval,
    run_episodes,
    wilson_interval,
)
from .extractor import PanFeaturesExtractor, _features_extractor_class, policy_kwargs
from .hyperparameters import default_curriculum, default_extractor, default_hyperparameters, params_gamma
from .model import SB3Policy, load_model, record_env_settings, saved_env_settings, trained_env_settings
from .training import train
from .vec_env import PanSB3VecEnv, make_sb3_vec_env
from .warm_start import pretrain_from_policy

__all__ = [
    "ALGOS",
    "MAX_SEED",
    "TASKS",
    "CurveRecorder",
    "EVALUATION_SEED",
    "EvaluationRecorder",
    "VALIDATION_SEED",
    "PanFeaturesExtractor",
    "PanSB3VecEnv",
    "SB3Policy",
    "StageSchedule",
    "SuccessCurriculum",
    "_features_extractor_class",
    "check_curriculum",
    "check_task",
    "curve_notes",
    "default_curriculum",
    "default_extractor",
    "default_hyperparameters",
    "evaluate",
    "load_model",
    "make_callbacks",
    "make_sb3_vec_env",
    "markdown_table",
    "mean_interval",
    "params_gamma",
    "plot_learning_curve",
    "policy_kwargs",
    "pretrain_from_policy",
    "record_env_settings",
    "require_sb3",
    "run_episodes",
    "saved_env_settings",
    "train",
    "trained_env_settings",
    "wilson_interval",
    "write_curriculum_csv",
    "write_curve_csv",
]
