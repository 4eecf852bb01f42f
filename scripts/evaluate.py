r"""Evaluate policies on a granular-env task and print a markdown table with 95% CIs.

    python scripts/evaluate.py --task gather --policies random zero heuristic \
        agents/models/gather-ppo.zip --episodes 100 --seed 0

A policy is "random", "zero", "heuristic", the path of a saved SB3 model zip or of an RLlib
checkpoint folder (train_rllib.py's checkpoint/ or checkpoints/checkpoint_<steps>_steps/).
Episode k of every policy uses seed + k, so rows compare on the same pours and goals. A
progress bar on stderr counts the batched steps of every policy (--no-progress hides it). A
model acts in the action mode its zip or checkpoint records (`--action-mode pose` at training
records pose; its actions read as rates would be another policy), and a row acting in pose
says so; random, zero and the heuristic act in --action-mode (default rates), which also sets
the mode of a model zip saved before 2026-12-24 (it records none), and is refused where a
model records another.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.heuristic import RandomPolicy, ZeroPolicy, make_heuristic  # noqa: E402
from granular_env.actions import ACTION_MODES  # noqa: E402

BUILTIN = ("random", "zero", "heuristic")


def make_policy(spec: str, task: str, seed: int, action_mode: str | None = None):
    """(name, policy, mode) for a policy spec: a builtin name, acting in `action_mode` (None:
    rates), or a model path, acting in the mode its zip records (`action_mode` where it records
    none; a ValueError where it records another)."""
    mode = action_mode or "rates"
    if spec == "random":
        return "random", RandomPolicy(seed), mode
    if spec == "zero":
        return "zero", ZeroPolicy(), mode
    if spec == "heuristic":
        from granular_env.core import PanCore

        return "heuristic", make_heuristic(task, PanCore(1, task=task, action_mode=mode)), mode
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"policy must be one of {BUILTIN}, an existing model zip or RLlib checkpoint, got {spec!r}")
    if path.is_dir():
        return rllib_policy(path, task, action_mode)
    from agents.sb3 import SB3Policy, saved_env_settings

    saved = recorded_mode(spec, saved_env_settings(path), task, action_mode)
    name = f"{path.stem} ({path.parent.name})" if path.stem == "model" else path.stem
    return name, SB3Policy.load(path), saved or mode


def rllib_policy(path: Path, task: str, action_mode: str | None):
    """(name, policy, mode) for an RLlib checkpoint folder, acting in the mode it records
    (agents/rllib/checkpoints.py: rates where it records none)."""
    if not (path / "rllib_checkpoint.json").is_file():
        raise ValueError(f"{path} is a folder but not an RLlib checkpoint (no rllib_checkpoint.json)")
    from agents.rllib import RLlibPolicy
    from agents.rllib.checkpoints import checkpoint_run
    from agents.sb3.curves import earlier_run_dir

    saved = recorded_mode(str(path), {"action_mode": "rates", **checkpoint_run(path)}, task, action_mode)
    run = earlier_run_dir(path).name
    name = f"{path.name} ({run})" if path.name != "checkpoint" else f"rllib ({run})"
    return name, RLlibPolicy.load(path), saved


def recorded_mode(spec: str, record: dict, task: str, action_mode: str | None) -> str | None:
    """The action mode a model's `record` (its task and mode) names, or None; a ValueError
    where `action_mode` names another, a warning where it was trained on another task."""
    saved = record.get("action_mode")
    if saved is not None and action_mode is not None and saved != action_mode:
        raise ValueError(f"{spec} was trained with action_mode={saved!r}; --action-mode {action_mode} would score "
                         f"another policy (leave --action-mode out, or name {saved})")  # fmt: skip
    if record.get("task", task) != task:
        warnings.warn(f"{spec} was trained on {record['task']}, evaluated on {task}", stacklevel=3)
    return saved


class CountedPolicy:
    """`policy` with every act() call (one batched step) counted on a progress bar."""

    def __init__(self, policy, bar):
        self.policy, self.bar = policy, bar

    def act(self, obs):
        self.bar.update(1)
        return self.policy.act(obs)

    def __getattr__(self, name):  # reset() and the rest, where the policy has them
        return getattr(self.policy, name)


def evaluate_table(task: str, specs, episodes: int, seed: int, num_envs: int = 50, progress: bool = False,
                   action_mode: str | None = None) -> str:  # fmt: skip
    """The markdown table of `specs` on `task` (`make_policy` sets each one's action mode)."""
    from tqdm import tqdm

    import granular_env
    from agents.sb3 import evaluate, markdown_table

    max_steps = granular_env.TASKS[task].max_episode_steps
    batch = min(num_envs, episodes)
    steps = -(-episodes // batch) * max_steps  # batched steps per policy
    policies = {}  # every policy is made (and its mode checked) before any is run
    for spec in specs:
        name, policy, mode = make_policy(spec, task, seed, action_mode)
        name += " [pose]" if mode == "pose" else ""
        if name in policies:  # the same spec twice, or two runs whose folders share a name
            name = f"{name} ({spec})" if f"{name} ({spec})" not in policies else f"{name} #{len(policies) + 1}"
        policies[name] = (policy, mode)
    rows = {}
    with tqdm(total=steps * len(specs), desc=f"evaluating {task}", unit="step", disable=not progress) as bar:
        for name, (policy, mode) in policies.items():
            bar.set_postfix(policy=name)
            rows[name] = evaluate(CountedPolicy(policy, bar), task, episodes=episodes, seed=seed, num_envs=num_envs,
                                  action_mode=mode)  # fmt: skip
    return markdown_table(rows, task)


def main(argv=None) -> int:
    from agents.sb3 import TASKS

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=TASKS, default="gather")
    parser.add_argument("--policies", nargs="+", default=list(BUILTIN))
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-envs", type=int, default=50, help="pans stepped together")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--action-mode", choices=ACTION_MODES, default=None,
                        help="the env's action_mode for random, zero, the heuristic and a model zip "
                             "that records none (default rates); a zip or RLlib checkpoint that records "
                             "one acts in it")  # fmt: skip
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.num_envs < 1:
        parser.error("--num-envs must be >= 1")
    try:
        print(evaluate_table(args.task, args.policies, args.episodes, args.seed, args.num_envs,
                             progress=not args.no_progress, action_mode=args.action_mode))
    except ValueError as exc:
        parser.error(str(exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
