"""The training hyperparameters per algorithm and task, each task's features extractor and its
curriculum, read from agents/hyperparameters.toml."""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import tomllib

from granular_env.checks import is_bool, is_int, is_real
from granular_env.tasks import DEFAULT_GAMMA

from .checks import ALGOS, check_task

HYPERPARAMETERS_FILE = Path(__file__).resolve().parent.parent / "hyperparameters.toml"
MIN_N_STEPS = 16  # PPO: env steps per env per update at the least


SCHEDULED = ("learning_rate", "clip_range")  # may be "lin_<start>", as in rl-zoo3's files


def _positive_start(value: str, head: str) -> bool:
    """Whether `value` is "<head>_<start>" with a finite start > 0 ("lin_3e-4", "auto_0.1")."""
    prefix, sep, start = value.partition("_")
    try:
        number = float(start)
    except ValueError:
        return False
    return prefix == head and bool(sep) and number > 0 and math.isfinite(number)


def linear_start(key: str, value: str) -> float:
    """The start of a "lin_<start>" schedule (linear from start to 0 over the run); ValueError
    naming `key` unless `value` is one with a finite start > 0."""
    if not _positive_start(value, "lin"):
        raise ValueError(f"{key} must be a number or 'lin_<start>' with a finite start > 0, got {value!r}")
    return float(value.partition("_")[2])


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


# The numeric hyperparameters' allowed values: (int?, low, low included, high); high is included.
# From SB3's documented meanings and its own checks (ppo.py asserts n_steps x num_envs > 1, and
# batch_size > 1 where it normalises advantages; clip_range_vf > 0): outside them SB3 or torch
# fails mid-construction or mid-run, or the run learns nothing (learning_rate nan). None is taken
# where SB3 takes it (TAKES_NONE), a function (a schedule) wherever SB3 calls one, and a whole
# number given as a float (1e4 from --hp) as that int (`constructor_arguments`).
_ANY = (False, -math.inf, False, math.inf)
_PROBABILITY = (False, 0.0, True, 1.0)
_NON_NEGATIVE = (False, 0.0, True, math.inf)
_POSITIVE = (False, 0.0, False, math.inf)
_COUNT = (True, 1, True, math.inf)
_FROM_MINUS_ONE = (True, -1, True, math.inf)
VALUE_RANGES = {
    "ppo": {"learning_rate": _NON_NEGATIVE, "n_steps": _COUNT, "batch_size": _COUNT, "n_epochs": _COUNT,
            "gamma": _PROBABILITY, "gae_lambda": _PROBABILITY, "clip_range": _POSITIVE, "clip_range_vf": _POSITIVE,
            "ent_coef": _NON_NEGATIVE, "vf_coef": _NON_NEGATIVE, "max_grad_norm": _POSITIVE, "target_kl": _POSITIVE,
            "sde_sample_freq": _FROM_MINUS_ONE, "stats_window_size": _COUNT, "rollout_samples": _COUNT},
    "sac": {"learning_rate": _NON_NEGATIVE, "buffer_size": _COUNT, "learning_starts": (True, 0, True, math.inf),
            "batch_size": _COUNT, "tau": (False, 0.0, False, 1.0), "gamma": _PROBABILITY, "train_freq": _COUNT,
            "gradient_steps": _FROM_MINUS_ONE, "ent_coef": _NON_NEGATIVE, "target_update_interval": _COUNT,
            "target_entropy": _ANY, "sde_sample_freq": _FROM_MINUS_ONE, "stats_window_size": _COUNT},
}  # fmt: skip
TAKES_NONE = frozenset({"clip_range_vf", "target_kl"})
INT_KEYS = frozenset(key for ranges in VALUE_RANGES.values() for key, (int_only, *_) in ranges.items() if int_only)


def _allowed(int_only: bool, low: float, low_in: bool, high: float) -> str:
    kind = "an int" if int_only else "a finite number"
    if low == -math.inf:
        return kind
    return f"{kind} {'>=' if low_in else '>'} {low:g}" + ("" if high == math.inf else f" and <= {high:g}")


def _is_whole(value: Any) -> bool:
    """An int, or a real number that is one (1e4 as --hp writes it), not a bool."""
    return is_int(value) or (is_real(value) and math.isfinite(value) and float(value).is_integer())


def _check_number(key: str, value: Any, int_only: bool, low: float, low_in: bool, high: float) -> None:
    allowed = _allowed(int_only, low, low_in, high)
    if is_bool(value) or not (_is_whole(value) if int_only else is_real(value)):
        got = type(value).__name__ if is_bool(value) or not is_real(value) else repr(value)
        raise TypeError(f"hyperparameter {key} must be {allowed}, got {got}")
    if not (math.isfinite(value) and (value >= low if low_in else value > low) and value <= high):
        raise ValueError(f"hyperparameter {key} must be {allowed}, got {value!r}")


def _check_sac_form(key: str, value: Any) -> bool:
    """Whether `value` is one of SAC's non-numeric forms of `key`, checked: ent_coef "auto" or
    "auto_<start>" (start > 0), target_entropy "auto", train_freq (n >= 1, "step" or "episode")."""
    if key == "ent_coef" and isinstance(value, str):
        if value != "auto" and not _positive_start(value, "auto"):
            raise ValueError(f"hyperparameter ent_coef must be a number >= 0, 'auto' or 'auto_<start>', got {value!r}")
        return True
    if key == "target_entropy" and isinstance(value, str):
        if value != "auto":
            raise ValueError(f"hyperparameter target_entropy must be a number or 'auto', got {value!r}")
        return True
    if key == "train_freq" and not is_real(value):
        if not (isinstance(value, tuple) and len(value) == 2 and is_int(value[0]) and value[0] >= 1
                and value[1] in ("step", "episode")):  # fmt: skip
            raise TypeError(f"hyperparameter train_freq must be an int >= 1 or a tuple (n >= 1, 'step' or 'episode'), "
                            f"got {value!r}")  # fmt: skip
        return True
    return False


def check_hyperparameter_values(algo: str, hyperparameters: dict) -> None:
    """ValueError naming the first of `hyperparameters` (SB3's `algo` constructor's, in the
    file's terms) whose value lies outside VALUE_RANGES, with the values allowed; TypeError
    where a number is expected and something else is given."""
    ranges = VALUE_RANGES[algo]
    for key, value in hyperparameters.items():
        if key not in ranges or (value is None and key in TAKES_NONE) or callable(value):
            continue
        if key in SCHEDULED and isinstance(value, str):
            linear_start(key, value)
        elif not (algo == "sac" and _check_sac_form(key, value)):
            _check_number(key, value, *ranges[key])
    if algo == "ppo" and hyperparameters.get("batch_size") == 1 and hyperparameters.get("normalize_advantage", True):
        raise ValueError("hyperparameter batch_size must be >= 2 where advantages are normalised "
                         "(normalize_advantage, SB3's default), got 1")  # fmt: skip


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
    params: dict[str, Any] = {k: int(v) if k in INT_KEYS and _is_whole(v) else v for k, v in table.items()}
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
