"""RLlib PPO against SB3 PPO on the same task, steps and batch shape, in one run: env steps/s
with learning and the success rate each reaches (the project's evaluator, the same 100 seeds).

    python scripts/bench_rllib.py --task gather --timesteps 300000 --num-envs 32

Both train PPO with 1,024 env steps per update, minibatches of 256 and 5 epochs over one
native PanVectorEnv of --num-envs pans: SB3 in this process (agents.sb3 train, no
evaluation during training), RLlib with one remote EnvRunner on a local Ray of --num-cpus
(agents.rllib train). The seconds are the training loop's own (RLlib's include its first
iteration, which starts the EnvRunner's compiled code); evaluation comes after, untimed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def steps_seconds_rate(train_txt: Path) -> tuple[int, float, float]:
    """(env steps, seconds, env steps/s) from the first line of a run's train.txt."""
    fields = dict(item.split("=", 1) for item in train_txt.read_text().split("\n")[0].split() if "=" in item)
    return int(fields["timesteps"]), float(fields["seconds"]), float(fields["steps_per_s"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="gather")
    p.add_argument("--timesteps", type=int, default=300_000)
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--num-cpus", type=int, default=2)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs") / "bench-rllib")
    args = p.parse_args(argv)
    from agents import rllib, sb3

    rows = {}
    sb3_dir = args.out / "sb3"
    model, _ = sb3.train(
        args.task,
        "ppo",
        args.timesteps,
        args.seed,
        num_envs=args.num_envs,
        run_dir=sb3_dir,
        tensorboard=False,
        video=False,
        eval_episodes=0,
        checkpoint_freq=10**9,
    )
    result = sb3.evaluate(sb3.SB3Policy(model), args.task, episodes=args.episodes, seed=sb3.EVALUATION_SEED)
    rows["SB3 PPO"] = (*steps_seconds_rate(sb3_dir / "train.txt"), result)
    print(f"SB3 done: {rows['SB3 PPO'][:3]} success {result['success_rate']:.2f}", flush=True)
    rl_dir = rllib.train(
        args.task,
        args.timesteps,
        args.seed,
        num_env_runners=1,
        num_envs_per_env_runner=args.num_envs,
        run_dir=args.out / "rllib",
        num_cpus=args.num_cpus,
        evaluation_episodes=0,
        video=False,
    )
    result = sb3.evaluate(
        rllib.RLlibPolicy.load(rl_dir / "checkpoint"), args.task, episodes=args.episodes, seed=sb3.EVALUATION_SEED
    )
    rows["RLlib PPO (1 EnvRunner)"] = (*steps_seconds_rate(rl_dir / "train.txt"), result)
    reference = rows["SB3 PPO"][2]
    print(f"\n{args.task}, {args.num_envs} pans, 1,024 env steps per update, {args.episodes} evaluation episodes")
    print("| trainer | env steps | seconds | env steps/s | vs SB3 | success rate (95% CI) | mean return |")
    print("|---|---|---|---|---|---|---|")
    for name, (steps, seconds, rate, r) in rows.items():
        print(
            f"| {name} | {steps:,} | {seconds:.0f} | {rate:,.0f} | {rate / reference:.2f}x | "
            f"{r['success_rate']:.2f} [{r['success_ci'][0]:.2f}, {r['success_ci'][1]:.2f}] | "
            f"{r['mean_return']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
