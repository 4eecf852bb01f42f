"""Train an SB3 agent on a granular-env task: thin CLI over agents.sb3.train.

    python scripts/train.py --task gather --timesteps 200000 --seed 0

Writes runs/<task>-<algo>-<seed>/ (model.zip, vecnormalize.pkl, checkpoints/, tb/, curve.csv,
eval_curve.csv, curriculum.csv, learning_curve.png, eval.mp4 (--video-format gif: eval.gif),
train.txt); an earlier run's outputs there move into earlier-<k>/ first, unless this run resumes
one of that folder's own models. The curve
has the training episodes that ended and a deterministic evaluation every --eval-freq env
steps and at the end, so a run too short for any episode to end still has one; train.txt
says why when there is none (--eval-episodes 0). `--resume PATH` continues a saved model, with
the reward scale saved beside it (vecnormalize.pkl, or a checkpoint's own); `--warm-start
heuristic` (PPO) first clones the task's scripted controller into the policy (options via `--ws
KEY=VALUE`, see agents/sb3/warm_start.py pretrain_from_policy); `--ship` also copies the final
model to agents/models/<task>-<algo>.zip. Toss and Serve train through their success-threshold
curricula (curriculum.csv; `--no-curriculum` turns it off);
`--action-mode pose` trains on target-pose actions (the zips record the mode, and a resumed
model goes on in its own).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.sb3 import ALGOS, MAX_SEED, TASKS, saved_env_settings, train  # noqa: E402
from agents.sb3.curves import ResumeFolderError  # noqa: E402
from agents.sb3.training import check_hyperparameters  # noqa: E402
from agents.sb3.warm_start import check_warm_start_options  # noqa: E402
from agents.video import VIDEO_FORMATS  # noqa: E402
from granular_env.actions import ACTION_MODES  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=TASKS, default=None, help="default: gather, or with --resume its task")
    parser.add_argument("--algo", choices=ALGOS, default="ppo")
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, auto")
    parser.add_argument("--run-dir", type=Path, default=None)
    parser.add_argument("--resume", type=Path, default=None, help="a model zip to continue training")
    parser.add_argument("--checkpoint-freq", type=int, default=50_000, help="env steps between checkpoints")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-tensorboard", action="store_true")
    parser.add_argument("--no-video", action="store_true")
    parser.add_argument("--video-format", choices=VIDEO_FORMATS, default="mp4")
    parser.add_argument("--eval-freq", type=int, default=25_000, help="env steps between evaluations")
    parser.add_argument(
        "--eval-episodes", type=int, default=10, help="episodes per evaluation (seeds 20000 + k; 0: no evaluation)"
    )
    parser.add_argument(
        "--hp",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="algorithm hyperparameters, e.g. learning_rate=1e-4 n_epochs=5",
    )
    parser.add_argument(
        "--warm-start",
        choices=("heuristic",),
        default=None,
        help="PPO: first clone the task's scripted controller into the policy (DAgger)",
    )
    parser.add_argument(
        "--ws",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="warm-start options, e.g. samples=40000 iterations=4 epochs=4 log_std=-1.5",
    )
    parser.add_argument("--action-mode", choices=ACTION_MODES, default=None,
                        help="the env's action_mode (default: rates, or with --resume the model's own)")  # fmt: skip
    parser.add_argument(
        "--no-curriculum",
        action="store_true",
        help="train on the task as built from the start (Toss and Serve otherwise go through their "
        "[curriculum.<task>] stages, agents/hyperparameters.toml)",
    )
    parser.add_argument("--ship", action="store_true", help="copy the model to agents/models/<task>-<algo>.zip")
    args = parser.parse_args(argv)
    for flag, value, unit in (("--timesteps", args.timesteps, " env step"), ("--num-envs", args.num_envs, ""),
                              ("--checkpoint-freq", args.checkpoint_freq, " env step"),
                              ("--eval-freq", args.eval_freq, " env step")):  # fmt: skip
        if value < 1:
            parser.error(f"{flag} must be >= 1{unit}, got {value}")
    if args.eval_episodes < 0:
        parser.error(f"--eval-episodes must be >= 0, got {args.eval_episodes}")
    if not 0 <= args.seed <= MAX_SEED:
        parser.error(f"--seed must be in 0..{MAX_SEED}, got {args.seed}")
    if args.device != "auto":  # SB3's own name; torch.device parses the rest
        import torch

        try:
            torch.device(args.device)
        except RuntimeError as exc:
            parser.error(f"--device: {exc}")
    if args.resume is not None and not args.resume.exists():
        parser.error(f"--resume: no such file {args.resume}")
    try:  # a resume goes on with its zip's task and action mode unless they are named, and only with them
        saved = saved_env_settings(args.resume) if args.resume is not None else {}
    except ValueError as exc:
        parser.error(f"--resume: {exc}")
    args.task = args.task or saved.get("task", "gather")
    args.action_mode = args.action_mode or saved.get("action_mode", "rates")
    for name in ("task", "action_mode"):
        asked = getattr(args, name)
        if saved.get(name, asked) != asked:
            parser.error(f"--resume: {args.resume} was trained with {name} {saved[name]!r}, not {asked!r}")

    def numbers(items, flag):
        out = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep or not key:
                parser.error(f"{flag}: expected KEY=VALUE, got {item!r}")
            try:
                out[key] = int(value) if value.lstrip("-").isdigit() else float(value)
            except ValueError:
                parser.error(f"{flag} {key}: value must be a number, got {value!r}")
        return out

    hyperparameters = numbers(args.hp, "--hp")
    try:
        check_hyperparameters(args.algo, hyperparameters, args.num_envs)
    except (TypeError, ValueError) as exc:
        parser.error(f"--hp: {exc}")
    warm_start_kwargs = numbers(args.ws, "--ws")
    if warm_start_kwargs and args.warm_start is None:
        parser.error("--ws needs --warm-start")
    try:
        check_warm_start_options(warm_start_kwargs)
    except ValueError as exc:
        parser.error(f"--ws: {exc}")
    if args.run_dir is not None and args.run_dir.exists() and not args.run_dir.is_dir():
        parser.error(f"--run-dir: {args.run_dir} is a file, not a folder")
    try:
        _, run_dir = train(
            args.task,
            args.algo,
            args.timesteps,
            args.seed,
            num_envs=args.num_envs,
            device=args.device,
            run_dir=args.run_dir,
            resume=args.resume,
            checkpoint_freq=args.checkpoint_freq,
            progress_bar=not args.no_progress,
            tensorboard=not args.no_tensorboard,
            video=not args.no_video,
            hyperparameters=hyperparameters,
            warm_start=args.warm_start,
            warm_start_kwargs=warm_start_kwargs,
            verbose=1 if args.warm_start else 0,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
            video_format=args.video_format,
            env_kwargs={"action_mode": args.action_mode},
            curriculum=not args.no_curriculum,
        )
    except ResumeFolderError as exc:  # before anything trained
        parser.error(str(exc))
    print(f"wrote {run_dir}: " + ", ".join(sorted(p.name for p in run_dir.iterdir())))
    print((run_dir / "train.txt").read_text().strip())
    if args.ship:
        target = Path(__file__).resolve().parents[1] / "agents" / "models" / f"{args.task}-{args.algo}.zip"
        shutil.copy(run_dir / "model.zip", target)
        print(f"shipped {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
