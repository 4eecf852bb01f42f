"""The clear error without the "rllib" extra (ray is imported lazily everywhere else)."""

from __future__ import annotations


def require_ray() -> None:
    try:
        import ray  # noqa: F401
        from ray.rllib.algorithms.ppo import PPOConfig  # noqa: F401
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError("agents.rllib needs ray[rllib]: pip install 'granular-env[rllib]'") from err
