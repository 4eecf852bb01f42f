"""Train PPO with Ray RLlib on a granular-env task: thin CLI over agents.rllib.train.

One machine (starts a local Ray):
    python scripts/train_rllib.py --task gather --timesteps 300000 --num-env-runners 1 \\
        --num-envs-per-env-runner 32
A cluster (`ray start --head` on one node, `ray start --address=HEAD:6379` on the others,
granular-env installed on every node, or shipped with --ship-code):
    python scripts/train_rllib.py --task gather --address HEAD:6379 --num-env-runners 2

A run that dies keeps its checkpoints (every --checkpoint-freq env steps); `--resume
runs/<run>/checkpoints/checkpoint_<steps>_steps` (or a run's checkpoint/) trains --timesteps
more from one, with its run's curve and curriculum stage (and its task and action mode, unless
named); back into the run folder it came from only where that holds no later checkpoint.
`--action-mode pose` trains on target-pose actions; each checkpoint records its mode, and
scripts/evaluate.py scores it in it.

Each EnvRunner holds one native PanVectorEnv of --num-envs-per-env-runner pans. PPO's
settings and Toss's and Serve's curricula are agents/hyperparameters.toml's, as scripts/train.py
trains with. Writes runs/<task>-rllib-ppo-<seed>/ (checkpoint/, curve.csv, learning_curve.png,
checkpoints/ once the run passes --checkpoint-freq env steps (never with 0), eval.md, eval.mp4,
train.txt with the env steps/s and which nodes sampled, and curriculum.csv where the task has a
curriculum).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.video import VIDEO_FORMATS  # noqa: E402
from granular_env import ENV_IDS  # noqa: E402
from granular_env.actions import ACTION_MODES  # noqa: E402


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=tuple(ENV_IDS), default=None,
                   help="default: gather, or with --resume the checkpoint's task")
    p.add_argument("--timesteps", type=int, default=300_000, help="env steps (at least; whole iterations)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-env-runners", type=int, default=1, help="remote EnvRunners (0: sample in the driver)")
    p.add_argument("--num-envs-per-env-runner", type=int, default=32, help="pans in each EnvRunner's PanVectorEnv")
    p.add_argument("--address", default=None, help="a running Ray cluster, e.g. 127.0.0.1:6379 (default: local)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    p.add_argument("--ship-code", action="store_true",
                   help="with --address: upload granular_env/ and agents/ to the cluster's workers")
    p.add_argument("--run-dir", type=Path, default=None)
    p.add_argument("--resume", type=Path, default=None,
                   help="a checkpoint folder of an earlier run to go on from (--timesteps more env steps)")
    p.add_argument("--checkpoint-freq", type=int, default=50_000,
                   help="env steps between the checkpoints kept in checkpoints/ (0: only the final one)")
    file = "default: agents/hyperparameters.toml's, as scripts/train.py"
    p.add_argument("--train-batch-size", type=int, default=None, help=f"env steps per PPO update ({file})")
    p.add_argument("--minibatch-size", type=int, default=None, help=f"({file})")
    p.add_argument("--num-epochs", type=int, default=None, help=f"({file})")
    p.add_argument("--lr", type=float, default=None, help=f"a constant learning rate ({file})")
    p.add_argument("--grad-clip", type=float, default=None,
                   help="clip the gradient's global norm at this (default: none, or SB3's 0.5 with --scale-rewards)")
    p.add_argument("--no-curriculum", action="store_true",
                   help="train on the task as built (default: Toss and Serve through their "
                        "[curriculum.<task>] stages, agents/hyperparameters.toml)")
    p.add_argument("--randomize-material", action="store_true")
    p.add_argument("--scale-rewards", action="store_true",
                   help="scale the rewards as train.py's VecNormalize does, and clip the gradient at SB3's norm "
                        "0.5 (not the default: README); with --resume, as its checkpoint was")
    p.add_argument("--action-mode", choices=ACTION_MODES, default=None,
                   help="the env's action_mode (default: rates, or with --resume the checkpoint's own)")
    p.add_argument("--eval-episodes", type=int, default=100, help="seeded evaluation episodes at the end (0: none)")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--video-format", choices=VIDEO_FORMATS, default="mp4")
    p.add_argument("--quiet", action="store_true", help="no line per iteration")
    args = p.parse_args(argv)
    for name, low in (("timesteps", 1), ("num_env_runners", 0), ("num_envs_per_env_runner", 1),
                      ("train_batch_size", 1), ("minibatch_size", 1), ("num_epochs", 1), ("eval_episodes", 0),
                      ("checkpoint_freq", 0)):
        if getattr(args, name) is not None and getattr(args, name) < low:
            p.error(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(args, name)}")
    if args.num_cpus is not None and (args.num_cpus < 1 or args.address is not None):
        p.error("--num-cpus must be >= 1 and only applies without --address")
    if args.ship_code and args.address is None:
        p.error("--ship-code needs --address")
    for name in ("lr", "grad_clip"):
        if getattr(args, name) is not None and not getattr(args, name) > 0:
            p.error(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if args.resume is not None and not args.resume.is_dir():
        p.error(f"--resume: no such checkpoint folder {args.resume}")
    from agents.rllib.checkpoints import REWARD_SCALE, checkpoint_run, checkpoint_steps

    try:  # a resume goes on with its checkpoint's task, mode and reward scaling unless they are named
        run = checkpoint_run(args.resume) if args.resume is not None else {}
        args.task = args.task or run.get("task", "gather")
        args.action_mode = args.action_mode or run.get("action_mode", "rates")
        if args.resume is not None:
            args.scale_rewards = args.scale_rewards or REWARD_SCALE in run
            checkpoint_steps(args.resume, args.task, args.action_mode, args.scale_rewards)
    except ValueError as exc:
        p.error(f"--resume: {exc}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from agents.rllib import train
    from agents.sb3.curves import ResumeFolderError

    env_config = {"randomize_material": True} if args.randomize_material else {}
    if args.scale_rewards:
        env_config["normalize_reward"] = True
    if args.action_mode != "rates":
        env_config["action_mode"] = args.action_mode
    names = ("train_batch_size", "minibatch_size", "num_epochs", "lr", "grad_clip")
    settings = {name: getattr(args, name) for name in names}
    try:
        run_dir = train(args.task, args.timesteps, args.seed, num_env_runners=args.num_env_runners,
                        num_envs_per_env_runner=args.num_envs_per_env_runner, run_dir=args.run_dir,
                        address=args.address, num_cpus=args.num_cpus, ship_code=args.ship_code,
                        evaluation_episodes=args.eval_episodes, video=not args.no_video,
                        video_format=args.video_format, verbose=not args.quiet, env_config=env_config,
                        curriculum=not args.no_curriculum, resume=args.resume, checkpoint_freq=args.checkpoint_freq,
                        **{name: value for name, value in settings.items() if value is not None})
    except ResumeFolderError as exc:  # before Ray started
        print(f"train_rllib.py: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {run_dir}: " + ", ".join(sorted(p.name for p in run_dir.iterdir())))
    print((run_dir / "train.txt").read_text().strip())
    if (run_dir / "eval.md").exists():
        print((run_dir / "eval.md").read_text().strip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
