"""Learning curves: the callbacks that record them while SB3 trains (`make_callbacks`), their
CSV, their plot and train.txt's notes on them (agents/rllib/training.py writes the same files)."""

from __future__ import annotations

import os
import re
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from granular_env.checks import check_int

from .evaluation import VALIDATION_SEED, run_episodes
from .model import SB3Policy

Row = tuple[int, float, float, int]  # (timesteps, mean return, success rate, episodes)


class CurveRecorder(BaseCallback):
    """Records (timesteps, mean return, success rate) over the episodes ended in each rollout.
    With `path`, the CSV (`write_curve_csv`) is written again at every new row, so a run cut
    short keeps its curve. `rows`: a resumed run's earlier rows, to go on from."""

    def __init__(self, path: Path | None = None, rows: Sequence[Row] = ()) -> None:
        super().__init__()
        self.path = path
        self.rows: list[Row] = list(rows)
        self._returns: list[float] = []
        self._success: list[bool] = []

    def _on_training_start(self) -> None:
        _write_rows(self.rows, self.path)  # the file exists from the start, with any earlier rows

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done and "episode" in info:
                self._returns.append(float(info["episode"]["r"]))
                self._success.append(bool(info.get("is_success", False)))
        return True

    def _on_rollout_end(self) -> None:
        if self._returns:
            row = (self.num_timesteps, float(np.mean(self._returns)), float(np.mean(self._success)), len(self._returns))
            _add_row(self.rows, row, self.path)
            self._returns, self._success = [], []


class EvaluationRecorder(BaseCallback):
    """Evaluates the deterministic policy on `task` every `eval_freq` env steps and at the end;
    `path` and `rows` as CurveRecorder's."""

    def __init__(
        self,
        task: str,
        eval_freq: int,
        eval_episodes: int,
        eval_seed: int,
        env_kwargs: dict | None,
        path: Path | None = None,
        rows: Sequence[Row] = (),
    ) -> None:
        super().__init__()
        self.task, self.eval_freq, self.eval_episodes, self.eval_seed = task, eval_freq, eval_episodes, eval_seed
        self.env_kwargs = env_kwargs or {}
        self.path = path
        self.rows: list[Row] = list(rows)
        self.seconds = 0.0  # spent evaluating (train() leaves it out of the training throughput)
        self._next = eval_freq

    def _on_training_start(self) -> None:
        # a resumed model's count goes on: the next evaluation is the next multiple of eval_freq
        self._next = max(self._next, (self.num_timesteps // self.eval_freq + 1) * self.eval_freq)
        _write_rows(self.rows, self.path)

    def _evaluate(self) -> None:
        start = time.perf_counter()
        runs = run_episodes(
            SB3Policy(self.model), self.task, episodes=self.eval_episodes, seed=self.eval_seed, **self.env_kwargs
        )
        row = (self.num_timesteps, float(runs["return"].mean()), float(runs["success"].mean()), self.eval_episodes)
        _add_row(self.rows, row, self.path)
        self.seconds += time.perf_counter() - start

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._evaluate()
            self._next += self.eval_freq * max(1, (self.num_timesteps - self._next) // self.eval_freq + 1)
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1][0] < self.num_timesteps:
            self._evaluate()


def make_callbacks(
    run_dir: Path,
    checkpoint_freq: int,
    num_envs: int,
    task: str | None = None,
    eval_freq: int = 25_000,
    eval_episodes: int = 10,
    eval_seed: int = VALIDATION_SEED,
    env_kwargs: dict | None = None,
    earlier: dict[str, list[Row]] | None = None,
) -> tuple:
    """(curve, checkpoint, evaluation) callbacks; evaluation is None without a task or with
    eval_episodes 0. curve.rows: (timesteps, mean return, success rate, episodes) of the
    training episodes ended in each rollout; evaluation.rows: the same for `eval_episodes`
    deterministic episodes (seeds eval_seed + k, `run_episodes`) every `eval_freq` env steps
    and once at the end of training, so even a run in which no training episode ended has a
    curve. Both write run_dir's curve.csv and eval_curve.csv when training starts and at each
    new row; `earlier`: a resumed run's rows by file name (`read_earlier_curves`), which they
    go on from."""
    check_callback_counts(checkpoint_freq, eval_freq, eval_episodes)
    checkpoint = CheckpointCallback(
        save_freq=max(1, checkpoint_freq // num_envs),
        save_path=str(run_dir / "checkpoints"),
        name_prefix="model",
        save_vecnormalize=True,  # the reward scale beside each checkpoint (`reward_scale_path`)
    )
    earlier = earlier or {}
    evaluation = None
    if task is not None and eval_episodes > 0:
        evaluation = EvaluationRecorder(task, eval_freq, eval_episodes, eval_seed, env_kwargs,
                                        run_dir / EVAL_CSV, earlier.get(EVAL_CSV, ()))  # fmt: skip
    return CurveRecorder(run_dir / CURVE_CSV, earlier.get(CURVE_CSV, ())), checkpoint, evaluation


def check_callback_counts(checkpoint_freq: Any, eval_freq: Any, eval_episodes: Any) -> None:
    """ValueError naming the first of `make_callbacks`' counts out of its range (train() checks
    them before it makes anything)."""
    check_int("checkpoint_freq", checkpoint_freq, 1, note=" (env steps)")
    check_int("eval_freq", eval_freq, 1, note=" (env steps)")
    check_int("eval_episodes", eval_episodes, 0)


CURVE_CSV, EVAL_CSV = "curve.csv", "eval_curve.csv"
CURVE_HEADER = "timesteps,mean_return,success_rate,episodes"


def _add_row(rows: list, row: tuple, path: Path | None) -> None:
    rows.append(row)
    _write_rows(rows, path)


def _write_rows(rows: list, path: Path | None) -> None:
    if path is not None:
        write_curve_csv(rows, path)


def write_curve_csv(rows: Any, path: Path) -> None:
    """rows of (timesteps, mean return, success rate, episodes) as a CSV with a header."""
    write_lines_atomically(path, [CURVE_HEADER, *(",".join(str(v) for v in row) for row in rows)])


def write_lines_atomically(path: Path, lines: Sequence[str]) -> None:
    """`lines` as the text file `path`, written beside it and then renamed over it: a reader
    (or a run killed mid-write) sees the old file or the new one, never half of one."""
    path = Path(path)
    part = path.with_name(path.name + ".part")
    part.write_text("".join(line + "\n" for line in lines))
    os.replace(part, path)


def read_curve_csv(path: Path, up_to: int) -> list[Row]:
    """The rows of a curve CSV (`write_curve_csv`) at or before `up_to` env steps; [] when there
    is no such file."""
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines()[1:]:
        steps, mean_return, success, episodes = line.split(",")
        if int(steps) <= up_to:
            rows.append((int(steps), float(mean_return), float(success), int(episodes)))
    return rows


def read_earlier_curves(run_dir: Path, up_to: int) -> dict[str, list[Row]]:
    """A run's curve.csv and eval_curve.csv rows at or before `up_to` env steps, by file name
    (`make_callbacks`'s `earlier`)."""
    return {name: read_curve_csv(Path(run_dir) / name, up_to) for name in (CURVE_CSV, EVAL_CSV)}


REWARD_SCALE = "vecnormalize.pkl"


def reward_scale_path(model_zip: str | Path) -> Path:
    """Where the VecNormalize statistics (the reward scale) saved with a model lie: beside a
    run's model.zip as vecnormalize.pkl, beside checkpoint model_N_steps.zip as
    model_vecnormalize_N_steps.pkl (SB3's CheckpointCallback names)."""
    path = Path(model_zip)
    prefix, suffix = "model_", "_steps.zip"
    if path.parent.name == "checkpoints" and path.name.startswith(prefix) and path.name.endswith(suffix):
        return path.with_name(f"model_vecnormalize_{path.name[len(prefix) : -len(suffix)]}_steps.pkl")
    return path.with_name(REWARD_SCALE)


# What the trainers (this package's and agents/rllib's) write into a run folder
RUN_OUTPUTS = (
    "model.zip", "vecnormalize.pkl", "checkpoint", "checkpoints", "tb", "curve.csv", "eval_curve.csv", "curriculum.csv",
    "learning_curve.png", "eval.mp4", "eval.gif", "eval.md", "train.txt", "warm_start.txt",
)  # fmt: skip


def made_run_dir(run_dir: str | Path | None, name: str, resume: str | Path | None = None, steps: int = 0) -> Path:
    """run_dir (default runs/<name>/), made where it is missing, for a run resumed from `resume`
    (saved at `steps` env steps) or a fresh one (None). A resume into the folder it came from goes
    on with that run's history (`check_resume_folder` first refuses one holding a later one).
    Anywhere else an earlier run's outputs there (RUN_OUTPUTS; nothing else is touched) first
    move into run_dir/earlier-<k>/, k the first free, so the folder holds this run's alone and
    nothing of the earlier one is lost."""
    path = Path(run_dir) if run_dir is not None else Path("runs") / name
    if resume is not None:
        # the folder it came from, as named (a run's own outputs may be links) or through a link
        # to a run's model
        named_as = (Path(resume), Path(resume).resolve())
        own = [given for given in named_as if earlier_run_dir(given).resolve() == path.resolve()]
        resume = own[0] if own else Path(resume).resolve()
        check_resume_folder(resume, path, steps)
        if own:
            path.mkdir(parents=True, exist_ok=True)
            return path
    earlier = [path / item for item in RUN_OUTPUTS if (path / item).exists() or (path / item).is_symlink()]
    if resume is not None and any(Path(resume).is_relative_to(item.resolve()) for item in earlier):
        raise ResumeFolderError(f"resume: {str(resume)!r} lies among the earlier run's outputs in {str(path)!r}, "
                                "which this run would move aside: resume into that run's own folder, or another")
    if earlier:
        k = 1
        while (path / f"earlier-{k}").exists():
            k += 1
        aside = path / f"earlier-{k}"
        aside.mkdir()
        for item in earlier:
            item.rename(aside / item.name)
        print(f"{path} held an earlier run: its outputs moved to {aside}", flush=True)
    path.mkdir(parents=True, exist_ok=True)
    return path


def earlier_run_dir(model_zip: str | Path) -> Path:
    """The run directory a saved model came from: its folder, or the run's for a checkpoint."""
    folder = Path(model_zip).parent
    return folder.parent if folder.name == "checkpoints" else folder


class ResumeFolderError(ValueError):
    """A resume into the run folder it came from, which holds a later history (`check_resume_folder`);
    raised before anything trains, so the command lines report it as a usage error."""


def check_resume_folder(resume: str | Path, run_dir: str | Path, steps: int) -> None:
    """ResumeFolderError where a run resumed from `resume` (saved at `steps` env steps) would write into
    the run folder it came from while that holds checkpoints saved after those steps: their
    history is not the new run's, which would rewrite the folder's curves and keep them."""
    folder = Path(run_dir) / "checkpoints"
    if Path(run_dir).resolve() != earlier_run_dir(resume).resolve() or not folder.is_dir():
        return
    names = (re.fullmatch(r"(?:model|checkpoint)_(\d+)_steps(?:\.zip)?", path.name) for path in folder.iterdir())
    later = sorted(int(m.group(1)) for m in names if m is not None and int(m.group(1)) > steps)
    if later:
        raise ResumeFolderError(
            f"resume: {str(resume)!r} was saved at {steps} env steps, but run_dir {str(run_dir)!r} holds checkpoints "
            f"saved after it (at {later} env steps): resume into another run_dir, or remove those"
        )


def curve_notes(eval_rows: Any, plotted: bool, timesteps: int) -> str:
    """train.txt's lines on the curve: the last evaluation, and why there is no plot if none."""
    notes = ""
    if eval_rows:
        steps, mean_return, success, episodes = eval_rows[-1]
        notes += (
            f"evaluation at {steps} env steps: success {success:.2f}, mean return {mean_return:.1f} "
            f"({episodes} episodes)\n"
        )
    if not plotted:
        notes += f"no learning_curve.png: no training episode ended in {timesteps} env steps and evaluation is off\n"
    return notes


def plot_learning_curve(rows: Any, path: Path, title: str, eval_rows: Any = ()) -> bool:
    """Mean return and success rate against env steps: `rows` from the training episodes
    (solid lines), `eval_rows` from evaluations (dashed, with markers). Writes nothing and
    returns False when both are empty."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows and not eval_rows:
        return False
    fig, left = plt.subplots(figsize=(6, 3.5), dpi=100)
    right = left.twinx()
    for series, style, label in ((rows, "-", "training episodes"), (eval_rows, "--o", "evaluation")):
        if not series:
            continue
        steps, returns, success = (np.array([r[i] for r in series]) for i in range(3))
        left.plot(steps, returns, style, color="tab:blue", markersize=3, label=f"return, {label}")
        right.plot(steps, success, style, color="tab:orange", markersize=3, label=f"success, {label}")
    left.set_xlabel("environment steps")
    left.set_ylabel("mean episode return", color="tab:blue")
    right.set_ylim(-0.02, 1.02)
    right.set_ylabel("success rate", color="tab:orange")
    handles = left.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    left.legend(handles, [h.get_label() for h in handles], fontsize="x-small", loc="lower right")
    left.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True
