"""The README's main job (`make demo`): watch an agent learn to gather fried rice.

1. trains PPO from scratch on granular_env/Gather-v1 (default 150,000 env steps, about a
   minute on 2 CPU cores once numba has compiled, three on a fresh clone) with the native
   vectorised env, evaluating it every 25,000 steps (seed 0's evaluations with the linear
   grid layer: 0.4 at 25,000 steps, 1.0 from 50,000);
2. evaluates that fresh model, the shipped model (agents/models/gather-ppo.zip), the
   scripted heuristic and the random policy on the same 100 seeded episodes, and the shipped
   models of the other tasks beside their heuristics;
3. writes under runs/demo/: the learning curve, a rollout video of the fresh model, the
   results table (results.md), and prints the table.

    python scripts/demo.py [--timesteps 150000] [--episodes 100] [--out runs/demo] [--video-format mp4|gif]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.heuristic import RandomPolicy, make_heuristic  # noqa: E402
from agents.sb3 import EVALUATION_SEED, MAX_SEED, TASKS, SB3Policy, evaluate, markdown_table, train  # noqa: E402
from agents.video import VIDEO_FORMATS, record_video  # noqa: E402

MODELS = ROOT / "agents" / "models"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=150_000)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "demo")
    parser.add_argument("--video-format", choices=VIDEO_FORMATS, default="mp4")
    args = parser.parse_args(argv)
    for flag, value, low in (("--timesteps", args.timesteps, 1), ("--episodes", args.episodes, 1)):
        if value < low:
            parser.error(f"{flag} must be >= {low}, got {value}")
    if not 0 <= args.seed <= MAX_SEED:
        parser.error(f"--seed must be in 0..{MAX_SEED}, got {args.seed}")
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    print(f"[1/3] training PPO from scratch on Gather for {args.timesteps} env steps ...", flush=True)
    model, run_dir = train(
        "gather",
        "ppo",
        args.timesteps,
        args.seed,
        num_envs=32,
        run_dir=out / "gather-ppo",
        progress_bar=sys.stdout.isatty(),
        video=False,
    )
    shutil.copy(run_dir / "learning_curve.png", out / "learning_curve.png")
    print(f"      {(run_dir / 'train.txt').read_text().strip()}", flush=True)

    print(f"[2/3] evaluating on {args.episodes} seeded episodes ...", flush=True)
    tables = []
    for task in TASKS:
        policies = {"ppo (this run, from scratch)": SB3Policy(model)} if task == "gather" else {}
        shipped = MODELS / f"{task}-ppo.zip"
        if shipped.exists():
            policies["ppo (shipped)"] = SB3Policy.load(shipped)
        policies["heuristic"] = make_heuristic(task)
        if task == "gather":
            policies["random"] = RandomPolicy(args.seed)
        rows = {}
        for name, policy in policies.items():
            rows[name] = evaluate(policy, task, episodes=args.episodes, seed=EVALUATION_SEED + args.seed)
            print(f"      {task}, {name}: success {rows[name]['success_rate']:.2f}", flush=True)
        tables.append(markdown_table(rows, task))
    table = tables[0] + "\n" + "\n".join("\n".join(t.splitlines()[2:]) for t in tables[1:])
    (out / "results.md").write_text(table + "\n")

    print("[3/3] recording a rollout of the fresh model ...", flush=True)
    video = record_video(
        SB3Policy(model), "gather", out / "gather", seed=EVALUATION_SEED + args.seed, format=args.video_format
    )
    print()
    print(table)
    print()
    print(
        f"wrote {out}: learning_curve.png, {video.name}, results.md, gather-ppo/ ({time.perf_counter() - start:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
