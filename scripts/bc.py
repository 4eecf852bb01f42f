"""Behaviour cloning on a Minari dataset, evaluated on the dataset's own task: thin CLI over agents/bc.py.

    python scripts/bc.py --dataset granular/spread/alice-v0 --epochs 30 --save bc.pt
    python scripts/bc.py --dataset granular/spread/heuristic-v0 --record-heuristic 30 --task spread

Trains the BC network on every (observation, action) of the dataset, then runs it and the
task's scripted controller on the same seeded episodes (seeds 1000 .. 1000 + N - 1) and
prints both success rates. The task is read from the dataset's env id; --record-heuristic N
first records N episodes of --task's scripted controller as --dataset.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from granular_env import ENV_IDS  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bc.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default="granular/gather/heuristic-v0",
                   help="a Minari dataset id (default: %(default)s)")
    p.add_argument("--record-heuristic", type=int, default=0, metavar="N",
                   help="first record N episodes of --task's scripted controller as --dataset (overwrites it)")
    p.add_argument("--task", choices=tuple(ENV_IDS), default=None,
                   help="with --record-heuristic: the task to record (default gather); otherwise the dataset's")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-seeds", type=int, default=40, help="evaluate on seeds 1000 .. 1000 + N - 1")
    p.add_argument("--save", type=Path, help="write the trained policy here (torch file)")
    args = p.parse_args(argv)
    for name in ("epochs", "eval_seeds"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.record_heuristic < 0:
        p.error(f"--record-heuristic must be >= 0, got {args.record_heuristic}")
    from agents.bc import compare_with_heuristic, dataset_task, heuristic_dataset
    from agents.record import _minari, dataset_exists

    minari = _minari()
    if args.record_heuristic:
        dataset = heuristic_dataset(args.dataset, args.record_heuristic, task=args.task or "gather", progress=True)
    elif not dataset_exists(args.dataset):
        p.exit(2, f"{p.prog}: error: no dataset {args.dataset!r} (MINARI_DATASETS_PATH; record one with "
                  f"scripts/teleop.py --record or --record-heuristic N)\n")
    else:
        dataset = minari.load_dataset(args.dataset)
    try:
        task = dataset_task(dataset)
    except ValueError as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    if args.task is not None and args.task != task:
        p.exit(2, f"{p.prog}: error: --task {args.task} but {args.dataset!r} was recorded on {task}\n")
    result = compare_with_heuristic(dataset, epochs=args.epochs, seeds=range(1000, 1000 + args.eval_seeds),
                                    seed=args.seed, task=task, progress=True)
    train_loss, val_loss = result["policy"].history[-1]
    print(f"{args.dataset} ({task}): {dataset.total_steps} samples, {args.epochs} epochs: train MSE "
          f"{train_loss:.4f}, validation {val_loss:.4f}")
    print(f"success on {args.eval_seeds} seeds of {ENV_IDS[task]}: heuristic "
          f"{result['heuristic']['success_rate']:.3f}, BC {result['bc']['success_rate']:.3f} "
          f"(ratio {result['ratio']:.2f}); mean return heuristic {result['heuristic']['mean_return']:.1f}, "
          f"BC {result['bc']['mean_return']:.1f}")
    if args.save:
        result["policy"].save(args.save)
        print(f"saved {args.save}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
