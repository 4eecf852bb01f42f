"""Evaluation: seeded roll-outs of any policy (`run_episodes`), their success rate, return and
spill with 95% intervals (`evaluate`), and a markdown table of the results."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granular_env.actions import ACTION_SIZE
from granular_env.checks import check_int

from .checks import check_task

# The seeds' convention: reported results are episodes EVALUATION_SEED + k; the evaluations
# during training, by which runs are chosen, use VALIDATION_SEED + k (never the reported ones).
EVALUATION_SEED = 10_000
VALIDATION_SEED = 20_000


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion (good at 0 and 1, unlike p +- z se)."""
    if n <= 0:
        raise ValueError(f"n must be > 0, got {n}")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_interval(
    values: np.ndarray, z: float = 1.96, bounds: tuple[float, float] = (-math.inf, math.inf)
) -> tuple[float, float, float]:
    """(mean, low, high): the normal-approximation 95% interval of the mean, cut to `bounds`, the
    values' own range (a spilled fraction's [0, 1]: a mean of such values cannot lie outside it)."""
    values = np.asarray(values, dtype=float)
    mean = float(values.mean())
    half = z * float(values.std(ddof=1)) / math.sqrt(len(values)) if len(values) > 1 else 0.0
    return mean, max(bounds[0], mean - half), min(bounds[1], mean + half)


def run_episodes(
    policy: Any, task: str, episodes: int = 100, seed: int = 0, num_envs: int = 50, **env_kwargs: Any
) -> dict[str, np.ndarray]:
    """Roll out `episodes` seeded episodes (episode k uses seed + k) of `policy` on `task`.

    Episodes run in batches of up to `num_envs` pans in one PanVectorEnv; success and the
    spilled fraction are read at each episode's last step. Returns arrays of length
    `episodes`: "success" (bool), "return", "spilled", "length".
    """
    from gymnasium.vector import AutoresetMode

    from granular_env import PanVectorEnv

    check_task(task)
    check_int("episodes", episodes, 1)
    if not hasattr(policy, "act"):
        raise TypeError(f"policy must have an act(obs) method, got {type(policy).__name__}")
    batch = int(min(num_envs, episodes))
    venv = PanVectorEnv(batch, task=task, autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
    results: dict[str, list] = {k: [] for k in ("success", "return", "spilled", "length")}
    try:
        for start in range(0, episodes, batch):
            n = min(batch, episodes - start)
            seeds = [seed + start + i for i in range(batch)]
            obs, _ = venv.reset(seed=seeds)
            if hasattr(policy, "reset"):
                policy.reset()
            returns = np.zeros(batch)
            lengths = np.zeros(batch, dtype=int)
            done = np.zeros(batch, dtype=bool)
            success = np.zeros(batch, dtype=bool)
            spilled = np.zeros(batch)
            while not done[:n].all():
                actions = np.asarray(policy.act(obs), dtype=np.float32).reshape(batch, ACTION_SIZE)
                obs, reward, terminated, truncated, info = venv.step(actions)
                live = ~done
                returns[live] += reward[live]
                lengths[live] += 1
                ended = live & (terminated | truncated)
                success[ended] = info["is_success"][ended]
                spilled[ended] = info["spilled_fraction"][ended]
                done |= ended
                if done.all():
                    break
                finished = terminated | truncated  # newly ended, and parked pans that ended again
                if finished.any():
                    # park the ended pans (their later steps are ignored) so stepping may go on
                    obs, _ = venv.reset(options={"reset_mask": finished})
            results["success"].append(success[:n])
            results["return"].append(returns[:n])
            results["spilled"].append(spilled[:n])
            results["length"].append(lengths[:n])
    finally:
        venv.close()
    return {k: np.concatenate(v) for k, v in results.items()}


def evaluate(policy: Any, task: str, episodes: int = 100, seed: int = 0, **kwargs: Any) -> dict[str, Any]:
    """Success rate, mean return and spilled fraction of `policy` over seeded episodes, with
    95% confidence intervals (Wilson for the rate, normal approximation for the means)."""
    runs = run_episodes(policy, task, episodes=episodes, seed=seed, **kwargs)
    n = len(runs["success"])
    successes = int(runs["success"].sum())
    returns, spilled = mean_interval(runs["return"]), mean_interval(runs["spilled"], bounds=(0.0, 1.0))
    return {
        "episodes": n,
        "success_rate": successes / n,
        "success_ci": wilson_interval(successes, n),
        "mean_return": returns[0],
        "return_ci": returns[1:],
        "spilled_fraction": spilled[0],
        "spilled_ci": spilled[1:],
    }


def markdown_table(rows: dict[str, dict], task: str | None = None) -> str:
    """A markdown table of `evaluate` results keyed by policy name."""
    head = "| task | policy | success rate (95% CI) | mean return (95% CI) | spilled fraction (95% CI) | episodes |"
    lines = [head, "|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(
            f"| {r.get('task', task or '')} | {name} | {r['success_rate']:.2f} "
            f"[{r['success_ci'][0]:.2f}, {r['success_ci'][1]:.2f}] | {r['mean_return']:.1f} "
            f"[{r['return_ci'][0]:.1f}, {r['return_ci'][1]:.1f}] | {r['spilled_fraction']:.3f} "
            f"[{r['spilled_ci'][0]:.3f}, {r['spilled_ci'][1]:.3f}] | {r['episodes']} |"
        )
    return "\n".join(lines)
