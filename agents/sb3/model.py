"""A saved SB3 model: `load_model` reads a PPO or SAC zip, `SB3Policy` acts with it through
agents/policy.py's interface."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .checks import require_sb3


class SB3Policy:
    """A trained SB3 model behind the shared Policy interface (deterministic by default)."""

    def __init__(self, model: Any, deterministic: bool = True) -> None:
        self.model = model
        self.deterministic = deterministic

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", deterministic: bool = True) -> SB3Policy:
        return cls(load_model(path, device=device), deterministic=deterministic)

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
