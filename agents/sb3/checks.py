"""The names agents.sb3 accepts (tasks, algorithms) and its check for the optional training extra,
run when the package is imported (this module comes first), before any module imports torch."""

from __future__ import annotations

from granular_env import ENV_IDS

ALGOS = ("ppo", "sac")
TASKS = tuple(ENV_IDS)
MAX_SEED = 2**32 - 1  # SB3 seeds numpy's legacy generator (np.random.seed) with a run's seed


def require_sb3() -> None:
    """Raise a clear ImportError when torch or stable-baselines3 is missing."""
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("agents.sb3 needs torch and stable-baselines3: pip install 'granular-env[training]'") from exc


require_sb3()


def check_task(task: str) -> str:
    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    return task
