"""An RLlib run's checkpoints: each Algorithm checkpoint saved with the task, action mode and
env steps it was saved at, and read back (checked) to resume or evaluate it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

# Written into each checkpoint folder after RLlib's own files: a folder without it is one whose
# save did not finish (a run killed mid-save), or one not saved by agents.rllib's train.
RUN_JSON = "granular_env_run.json"
CHECKPOINTS = "checkpoints"
REWARD_SCALE = "reward_scale"  # a run record's key for the EnvRunners' reward statistics (rewards.py)


def checkpoint_path(run_dir: Path, steps: int) -> Path:
    """Where a run saves its checkpoint at `steps` env steps: run_dir/checkpoints/checkpoint_<steps>_steps
    (the final one is run_dir/checkpoint)."""
    return Path(run_dir) / CHECKPOINTS / f"checkpoint_{int(steps)}_steps"


def save_checkpoint(algo: Any, path: Path, run: dict, steps: int) -> Path:
    """Save `algo` (RLlib's `save_to_path`) and then its RUN_JSON (`run`: the task and
    action_mode, with the env steps) beside `path`, then put it at `path`: a checkpoint saved
    over (a resumed run's final one, where it came from) stays whole until the new one is."""
    from agents.sb3.curves import write_lines_atomically

    final = Path(path).resolve()
    part, old = final.with_name(final.name + ".part"), final.with_name(final.name + ".old")
    shutil.rmtree(part, ignore_errors=True)
    saved = Path(algo.save_to_path(part))
    write_lines_atomically(saved / RUN_JSON, [json.dumps({**run, "env_steps": int(steps)})])
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    saved.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def checkpoint_run(path: str | Path) -> dict:
    """A checkpoint's RUN_JSON ({} where it has none), or a ValueError that names it where it
    cannot be read; "action_mode" is "rates" where it names none (agents.rllib trained in
    rates only before 2026-12-24)."""
    record = Path(path) / RUN_JSON
    if not record.is_file():
        return {}
    try:
        run = json.loads(record.read_text())
        steps = int(run["env_steps"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{record} is not a run record of agents.rllib's train ({exc!r})") from exc
    return {"action_mode": "rates", **run, "env_steps": steps}


def checkpoint_steps(resume: str | Path, task: str, action_mode: str = "rates", scaled: bool = False) -> int:
    """The env steps the checkpoint at `resume` was saved at, or a ValueError naming `resume`
    where it is not a finished checkpoint of agents.rllib's train on `task` in `action_mode`,
    with its rewards `scaled` (its record holds their statistics) or not."""
    path = Path(resume)
    where = "run_dir/checkpoint or run_dir/checkpoints/checkpoint_<steps>_steps"
    if not (path / "rllib_checkpoint.json").is_file():
        raise ValueError(f"resume must be a checkpoint folder of agents.rllib's train ({where}), got {str(resume)!r}")
    run = checkpoint_run(path)
    if not run:
        raise ValueError(
            f"resume: {str(resume)!r} has no {RUN_JSON}: its save did not finish, or it was saved before "
            "2026-12-24 or not by agents.rllib's train, so its env steps are unknown"
        )
    if run.get("task") != task:
        raise ValueError(f"resume: {str(resume)!r} was trained on {run.get('task')!r}, not on task {task!r}")
    if run["action_mode"] != action_mode:
        raise ValueError(f"resume: {str(resume)!r} was trained with action_mode={run['action_mode']!r}, and "
                         f"env_config (train_rllib.py --action-mode) asks for action_mode={action_mode!r}")  # fmt: skip
    if (REWARD_SCALE in run) != scaled:
        raw = "raw rewards (saved before 2026-12-24, or without scaling)"
        trained = "scaled rewards" if REWARD_SCALE in run else raw
        asked = "scales them" if scaled else "does not scale them"
        raise ValueError(
            f"resume: {str(resume)!r} was trained on {trained}, and env_config {asked} (normalize_reward; "
            "train_rllib.py --scale-rewards): its value function would read returns of another size"
        )
    return run["env_steps"]


def check_reward_discount(resume: str | Path, gamma: float | None) -> None:
    """ValueError where the checkpoint at `resume` scaled its rewards at another discount than
    `gamma` (a record without one, saved earlier on 2026-12-24, is not checked)."""
    saved = checkpoint_run(resume).get(REWARD_SCALE, {}).get("gamma")
    if saved is not None and gamma is not None and float(saved) != float(gamma):
        raise ValueError(f"resume: {str(resume)!r} scaled its rewards at discount {saved}, and env_config "
                         f"(normalize_reward) asks for {gamma}")  # fmt: skip
