"""The training hyperparameters per algorithm and task, each task's features extractor and its
curriculum, read from agents/hyperparameters.toml."""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import tomllib

from granular_env.tasks import DEFAULT_GAMMA

from .checks import ALGOS, check_task

HYPERPARAMETERS_FILE = Path(__file__).resolve().parent.parent / "hyperparameters.toml"
MIN_N_STEPS = 16  # PPO: env steps per env per update at the least


SCHEDULED = ("learning_rate", "clip_range")  # may be "lin_<start>", as in rl-zoo3's files


def linear_start(key: str, value: str) -> float:
    """The start of a "lin_<start>" schedule (linear from start to 0 over the run); ValueError
    naming `key` unless `value` is one with a finite start > 0."""
    head, _, start = value.partition("_")
    try:
        number = float(start)
    except ValueError:
        number = float("nan")
    if head != "lin" or not (number > 0 and math.isfinite(number)):
        raise ValueError(f"{key} must be a number or 'lin_<start>' with a finite start > 0, got {value!r}")
    return number


def _schedule(key: str, value: str) -> Any:
    """"lin_<start>": linear from start to 0 over the run (SB3's progress_remaining 1 -> 0):
    SB3's LinearSchedule (2.6+), else its get_linear_fn."""
    number = linear_start(key, value)
    try:
        from stable_baselines3.common.utils import LinearSchedule
    except ImportError:  # stable-baselines3 < 2.6
        from stable_baselines3.common.utils import get_linear_fn

        return get_linear_fn(number, 0.0, 1.0)
    return LinearSchedule(number, 0.0, 1.0)


@functools.cache
def _table() -> dict[str, Any]:
    with HYPERPARAMETERS_FILE.open("rb") as handle:
        return tomllib.load(handle)


def _over_defaults(table: dict, task: str | None) -> dict:
    """A table's own keys (its sub-tables left out), then its [<task>] sub-table over them."""
    values = {key: value for key, value in table.items() if not isinstance(value, dict)}
    if task is not None:
        values.update(table.get(check_task(task), {}))
    return values


def default_hyperparameters(algo: str, num_envs: int, task: str | None = None) -> dict:
    """The SB3 constructor arguments for `algo` on `task` (None: the algorithm's defaults) with
    `num_envs` envs: the file's [algo] table, then [algo.task] over it, gamma DEFAULT_GAMMA
    unless set (`constructor_arguments`)."""
    return constructor_arguments(file_hyperparameters(algo, task), num_envs)


def constructor_arguments(table: dict, num_envs: int) -> dict:
    """A table in the file's terms (the file's own, or train()'s `hyperparameters=`) as SB3's
    constructor takes it: "lin_<start>" schedules as functions, and PPO's `rollout_samples` as
    n_steps = max(16, rollout_samples // num_envs)."""
    params = dict(table)
    for key in SCHEDULED:
        if isinstance(params.get(key), str):
            params[key] = _schedule(key, params[key])
    samples = params.pop("rollout_samples", None)
    if samples is not None:
        params["n_steps"] = max(MIN_N_STEPS, int(samples) // num_envs)
    return params


def file_hyperparameters(algo: str, task: str | None = None) -> dict:
    """The file's [algo] table, then [algo.task] over it, as written (schedules as
    "lin_<start>", PPO's `rollout_samples`), gamma DEFAULT_GAMMA unless set: what
    `default_hyperparameters` makes SB3's arguments of, and agents.rllib RLlib's."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    params = _over_defaults(_table()[algo], task)
    params.setdefault("gamma", DEFAULT_GAMMA)
    return params


def with_shaping_discount(env_kwargs: dict, gamma: float) -> dict:
    """env_kwargs with the task's shaping discount set to the agent's (task_options["gamma"]),
    so the shaping stays potential-based for the discount the agent optimises (Ng et al. 1999);
    a gamma the caller set in task_options is kept."""
    options = dict(env_kwargs.get("task_options") or {})
    options.setdefault("gamma", gamma)
    return {**env_kwargs, "task_options": options}


def params_gamma(algo: str, num_envs: int, hyperparameters: dict | None, task: str | None = None) -> float:
    """The discount training uses: an explicit hyperparameter, else the file's."""
    return float((hyperparameters or {}).get("gamma", default_hyperparameters(algo, num_envs, task)["gamma"]))


def default_extractor(task: str | None = None) -> dict:
    """The features extractor's keyword arguments for `task` (None: the defaults): the file's
    [extractor] table, then [extractor.<task>] over it, arrays as tuples (`policy_kwargs(**it)`)."""
    kwargs = _over_defaults(_table().get("extractor", {}), task)
    return {key: tuple(value) if isinstance(value, list) else value for key, value in kwargs.items()}


def default_curriculum(task: str) -> dict | None:
    """The file's [curriculum.<task>] table as SuccessCurriculum's arguments (stages, advance,
    window, retreat), or None where the task trains without one."""
    table = _table().get("curriculum", {}).get(check_task(task))
    return None if table is None else dict(table)
