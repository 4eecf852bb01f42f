"""An RLlib run's checkpoints: each Algorithm checkpoint saved with the task, action mode and
env steps it was saved at, and read back (checked) to resume or evaluate it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

# Written into each checkpoint folder after RLlib's own files: a folder without it is one whose
# save did not finish (a run killed mid-save), or one not saved by agents.rllib's train.
RUN_JSON = "granular_env_run.json"
CHECKPOINTS = "checkpoints"


def checkpoint_path(run_dir: Path, steps: int) -> Path:
    """Where a run saves its checkpoint at `steps` env steps: run_dir/checkpoints/checkpoint_<steps>_steps
    (the final one is run_dir/checkpoint)."""
    return Path(run_dir) / CHECKPOINTS / f"checkpoint_{int(steps)}_steps"


def save_checkpoint(algo: Any, path: Path, run: dict, steps: int) -> Path:
    """Save `algo` (RLlib's `save_to_path`) at `path`, then its RUN_JSON (`run`: the task and
    action_mode, with the env steps); the folder saved."""
    from agents.sb3.curves import write_lines_atomically

    (Path(path) / RUN_JSON).unlink(missing_ok=True)  # a folder saved over is unfinished until its new one
    saved = Path(algo.save_to_path(Path(path).resolve()))
    write_lines_atomically(saved / RUN_JSON, [json.dumps({**run, "env_steps": int(steps)})])
    return saved


def checkpoint_run(path: str | Path) -> dict:
    """A checkpoint's RUN_JSON ({} where it has none); "action_mode" is "rates" where it names
    none (agents.rllib trained in rates only before 2026-12-24)."""
    record = Path(path) / RUN_JSON
    return {"action_mode": "rates", **json.loads(record.read_text())} if record.is_file() else {}


def checkpoint_steps(resume: str | Path, task: str, action_mode: str = "rates") -> int:
    """The env steps the checkpoint at `resume` was saved at, or a ValueError naming `resume`
    where it is not a finished checkpoint of agents.rllib's train on `task` in `action_mode`."""
    path = Path(resume)
    where = "run_dir/checkpoint or run_dir/checkpoints/checkpoint_<steps>_steps"
    if not (path / "rllib_checkpoint.json").is_file():
        raise ValueError(f"resume must be a checkpoint folder of agents.rllib's train ({where}), got {str(resume)!r}")
    if not (path / RUN_JSON).is_file():
        raise ValueError(
            f"resume: {str(resume)!r} has no {RUN_JSON}: its save did not finish, or it was saved before "
            "2026-12-24 or not by agents.rllib's train, so its env steps are unknown"
        )
    run = checkpoint_run(path)
    if run.get("task") != task:
        raise ValueError(f"resume: {str(resume)!r} was trained on {run.get('task')!r}, not on task {task!r}")
    if run["action_mode"] != action_mode:
        raise ValueError(f"resume: {str(resume)!r} was trained with action_mode={run['action_mode']!r}, and "
                         f"env_config asks for action_mode={action_mode!r}")  # fmt: skip
    return int(run["env_steps"])
