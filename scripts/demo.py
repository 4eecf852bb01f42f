"""The README's main job (`make demo`): watch an agent learn to gather fried rice.

1. trains PPO on granular_env/Gather-v1 for a short run (default 50,000 env steps, a few
   minutes on 2 CPU cores) with the native vectorised env;
2. evaluates that fresh model, the shipped model (agents/models/gather-ppo.zip), the
   scripted heuristic and the random policy on the same 100 seeded episodes;
3. writes under runs/demo/: the learning curve, a rollout video of the shipped model, the
   results table (results.md), and prints the table.

    python scripts/demo.py [--timesteps 50000] [--episodes 100] [--out runs/demo] [--video-format mp4|gif]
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
from agents.sb3 import SB3Policy, evaluate, markdown_table, train  # noqa: E402
from agents.video import VIDEO_FORMATS, record_video  # noqa: E402

SHIPPED = ROOT / "agents" / "models" / "gather-ppo.zip"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=50_000)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "demo")
    parser.add_argument("--video-format", choices=VIDEO_FORMATS, default="mp4")
    args = parser.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()

    print(f"[1/3] training PPO on Gather for {args.timesteps} env steps ...", flush=True)
    model, run_dir = train("gather", "ppo", args.timesteps, args.seed, num_envs=32, run_dir=out / "gather-ppo",
                           progress_bar=sys.stdout.isatty(), video=False)
    shutil.copy(run_dir / "learning_curve.png", out / "learning_curve.png")
    print(f"      {(run_dir / 'train.txt').read_text().strip()}", flush=True)

    print(f"[2/3] evaluating on {args.episodes} seeded episodes ...", flush=True)
    policies = {"ppo (this run)": SB3Policy(model)}
    if SHIPPED.exists():
        policies["ppo (shipped)"] = SB3Policy.load(SHIPPED)
    policies["heuristic"] = make_heuristic("gather")
    policies["random"] = RandomPolicy(args.seed)
    rows = {}
    for name, policy in policies.items():
        rows[name] = evaluate(policy, "gather", episodes=args.episodes, seed=10_000 + args.seed)
        print(f"      {name}: success {rows[name]['success_rate']:.2f}", flush=True)
    table = markdown_table(rows, "gather")
    (out / "results.md").write_text(table + "\n")

    print("[3/3] recording a rollout ...", flush=True)
    best = policies.get("ppo (shipped)", policies["ppo (this run)"])
    video = record_video(best, "gather", out / "gather", seed=10_000 + args.seed, format=args.video_format)
    print()
    print(table)
    print()
    print(f"wrote {out}: learning_curve.png, {video.name}, results.md, gather-ppo/ "
          f"({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
