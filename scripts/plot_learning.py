r"""Plot learning curves over training seeds: the evaluation success rate against env steps.

Reads each run's eval_curve.csv (written by scripts/train.py: deterministic episodes every
--eval-freq env steps) and draws the mean over the runs with the band from the lowest to the
highest, one panel per task.

    python scripts/plot_learning.py --runs gather=runs/gather-s0,runs/gather-s1,runs/gather-s2 \
        --runs spread=runs/spread-s0 --out docs/learning_curves.png
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def read_eval_curve(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, success rate) rows of a run's eval_curve.csv."""
    path = Path(run_dir) / "eval_curve.csv"
    if not Path(run_dir).is_dir():
        raise ValueError(f"{run_dir}: no such run folder")
    if not path.is_file():
        raise ValueError(f"{path}: no such file (a run trained with --eval-episodes 0 has no evaluation curve)")
    with open(path) as f:
        rows = [(int(r["timesteps"]), float(r["success_rate"])) for r in csv.DictReader(f)]
    if not rows:
        raise ValueError(f"{path} has no evaluation rows")
    steps, success = zip(*rows)
    return np.array(steps), np.array(success)


def seed_band(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(steps, mean, low, high) over runs, at the env steps every run evaluated at (runs of one
    command share their periodic evaluation steps; a run's final evaluation is left out where
    the others have none there)."""
    common = sorted(set.intersection(*(set(s.tolist()) for s, _ in curves)))
    if not common:
        raise ValueError("the runs share no evaluation step")
    values = np.stack([v[np.searchsorted(s, common)] for s, v in curves])
    return np.array(common), values.mean(axis=0), values.min(axis=0), values.max(axis=0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", action="append", required=True, metavar="TASK=DIR[,DIR...]",
                        help="a task and its run directories (one per training seed)")
    parser.add_argument("--out", type=Path, default=Path("docs/learning_curves.png"))
    args = parser.parse_args(argv)
    tasks = {}
    for spec in args.runs:
        task, _, dirs = spec.partition("=")
        if not task or not dirs:
            parser.error(f"--runs must look like TASK=DIR[,DIR...], got {spec!r}")
        try:
            tasks[task] = [read_eval_curve(Path(d)) for d in dirs.split(",")]
        except ValueError as exc:
            parser.error(f"--runs {task}: {exc}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.4), squeeze=False)
    for ax, (task, curves) in zip(axes[0], tasks.items()):
        steps, mean, low, high = seed_band(curves)
        ax.fill_between(steps, low, high, alpha=0.25, label=f"lowest to highest of {len(curves)} seeds")
        ax.plot(steps, mean, "o-", label="mean")
        ax.set_title(f"PPO from scratch, {task}")
        ax.set_xlabel("env steps")
        ax.set_ylabel("success rate (10 evaluation episodes)")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
