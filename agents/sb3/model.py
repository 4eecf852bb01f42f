"""A saved SB3 model: `load_model` reads a PPO or SAC zip, `SB3Policy` acts with it through
agents/policy.py's interface, and the env settings a model was trained with travel in its zip
(`record_env_settings`, `saved_env_settings`)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from granular_env.actions import check_action_mode

from .checks import require_sb3

# The model attribute that holds the env settings its actions mean something in. SB3 saves a
# model's plain attributes as JSON in the zip's "data" entry and sets them again on load.
ENV_SETTINGS = "granular_env_settings"


class SB3Policy:
    """A trained SB3 model behind the shared Policy interface (deterministic by default)."""

    def __init__(self, model: Any, deterministic: bool = True) -> None:
        self.model = model
        self.deterministic = deterministic

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", deterministic: bool = True) -> SB3Policy:
        return cls(load_model(path, device=device), deterministic=deterministic)

    @property
    def action_mode(self) -> str | None:
        """The env's action_mode the model was trained in, or None for a model saved without it
        (before 2026-12-24: trained in "rates" unless its run said `--action-mode pose`)."""
        return trained_env_settings(self.model).get("action_mode")

    def act(self, obs: Any) -> np.ndarray:
        size = _model_state_size(self.model)
        if size is not None and isinstance(obs, dict) and np.shape(obs["state"])[-1] > size:
            # a model trained before the state grew (issue 12 appended the task's extras) sees its first entries
            obs = {**obs, "state": np.asarray(obs["state"])[..., :size]}
        actions, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.asarray(actions, dtype=np.float32)

    def reset(self, env_ids: Any = None) -> None:
        pass


def _model_state_size(model: Any) -> int | None:
    """The length of obs["state"] a model was trained on, or None when it has no such space."""
    space: Any = getattr(model, "observation_space", None)
    try:
        return int(space["state"].shape[0])
    except (TypeError, KeyError, IndexError, AttributeError):
        return None


def record_env_settings(model: Any, task: str, env_kwargs: dict) -> None:
    """Keep on `model` (and so in every zip saved from it) the task and the env's action_mode
    it trains in: a policy's actions read in another mode would be another policy."""
    mode = check_action_mode(env_kwargs.get("action_mode", "rates"))
    setattr(model, ENV_SETTINGS, {"task": task, "action_mode": mode})


def trained_env_settings(model: Any) -> dict:
    """The settings `record_env_settings` kept on a model ({} for a model saved without them)."""
    settings = getattr(model, ENV_SETTINGS, None)
    return dict(settings) if isinstance(settings, dict) else {}


def saved_model_data(path: str | Path) -> dict:
    """A saved model zip's JSON "data" entry (its plain attributes), read without loading the
    model; a missing or unreadable file raises a ValueError that names it."""
    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    try:
        with zipfile.ZipFile(path) as archive:
            return dict(json.loads(archive.read("data")))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not a saved SB3 model zip: {exc}") from exc


def saved_env_settings(path: str | Path) -> dict:
    """The settings recorded in a saved model zip ({} where it records none; `saved_model_data`)."""
    settings = saved_model_data(path).get(ENV_SETTINGS)
    return dict(settings) if isinstance(settings, dict) else {}


def load_model(path: str | Path, device: str = "cpu") -> Any:
    """Load a PPO or SAC zip saved by `train` (the algorithm is read from the file name or tried)."""
    require_sb3()
    from stable_baselines3 import PPO, SAC

    path = Path(path)
    if not path.exists() and not path.with_suffix(".zip").exists():
        raise FileNotFoundError(f"no model at {path}")
    order = (SAC, PPO) if "sac" in path.name.lower() else (PPO, SAC)
    last_error = None
    for cls in order:
        try:
            return cls.load(path, device=device)
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            last_error = exc
    raise ValueError(f"{path} is neither a PPO nor a SAC model: {last_error}")
