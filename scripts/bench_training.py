"""Training throughput: PPO env-steps/s with the native adapter (PanSB3VecEnv, one batched
simulator) versus SB3's DummyVecEnv over single PanEnvs, same settings, same run; with PPO,
three references in the same run: the native adapter under the extractor before its pooling
(issue 12's "today": convolutions on the full grid), under the pooled convolutions that were
the default from then until the linear grid layer, and SB3's PPO on CartPole-v1 (MlpPolicy)
with the same update sizes. A last line gives the native adapter's PPO figure over each.

    python scripts/bench_training.py [--task gather] [--num-envs 16] [--timesteps 8192]
    python scripts/bench_training.py --num-envs 16 256 --neighbour [--no-ppo]

Prints a markdown table. Each row first runs a short warm-up (numba compilation, torch
start-up) that is not timed. --repeats R measures every row R times, all rows in turn each
time (so a spell of the shared machine falls on every row), and prints medians.
--neighbour times every figure twice in turn: alone, and with a `python -c "while True:
pass"` process busy on one core (bench.py's busy_neighbour, started and stopped here), as a
learner or another job would be.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


# issue 12's reference: the extractor before its pooling (agents/sb3/extractor.py, pool=1),
# under SB3's own (unfused) Adam, as it was
UNPOOLED = {"pool": 1, "channels": (16, 32)}
# the extractor of 2026-12-15 to 2026-12-23: the same convolutions over the 2 x 2-averaged grid
POOLED_CONVOLUTIONS = {"channels": (16, 32)}


def ppo_steps_per_second(venv, timesteps: int, num_envs: int, task: str = "gather", extractor=None) -> float:
    """PPO env steps/s with learning, the task's hyperparameters and the grid+state extractor
    (`extractor`: its keyword arguments; None: the task's, agents/hyperparameters.toml);
    MlpPolicy for a venv without the grid (CartPole)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    from agents.sb3 import default_extractor, default_hyperparameters, policy_kwargs

    params = default_hyperparameters("ppo", num_envs, task)
    if extractor is None and not hasattr(venv.observation_space, "spaces"):
        model = PPO("MlpPolicy", venv, seed=0, **params)
    else:
        kwargs = policy_kwargs(**(default_extractor(task) if extractor is None else extractor))
        if extractor == UNPOOLED:
            del kwargs["optimizer_kwargs"]  # SB3's default for PPO: Adam, eps 1e-5, one op at a time
        model = PPO("MultiInputPolicy", venv, seed=0, policy_kwargs=kwargs, **params)
    model.set_logger(Logger(None, []))  # one of no outputs: learn()'s own makes a tempdir/SB3-<date> folder
    model.learn(total_timesteps=params["n_steps"] * num_envs)  # warm-up
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, reset_num_timesteps=False)
    return timesteps / (time.perf_counter() - start)


def env_steps_per_second(venv, steps: int, num_envs: int) -> float:
    """Env steps/s under two actions in turns: CartPole pushes left and right every step, a pan
    tilts at +-0.5 of the max pitch rate for 15 steps each."""
    import numpy as np

    venv.reset()
    if not hasattr(venv.action_space, "shape") or not venv.action_space.shape:  # CartPole (Discrete)
        turns, period = [np.zeros(num_envs, dtype=np.int64), np.ones(num_envs, dtype=np.int64)], 1
    else:
        turns, period = [np.zeros((num_envs, 3), dtype=np.float32) for _ in range(2)], 15
        turns[0][:, 0], turns[1][:, 0] = 0.5, -0.5
    venv.step(turns[0])
    start = time.perf_counter()
    for k in range(steps // num_envs):
        venv.step(turns[(k // period) % 2])
    return steps / (time.perf_counter() - start)


NATIVE = "native PanSB3VecEnv (one batched simulator)"


def _rows(task: str, env_id: str, n: int, with_references: bool) -> dict:
    """name -> (make a fresh venv, the extractor's keyword arguments or None): the native
    adapter and DummyVecEnv, and with PPO the references of the same run."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.sb3 import PanSB3VecEnv

    def native():
        return PanSB3VecEnv(task, num_envs=n, seed=0)

    rows = {
        NATIVE: (native, None),
        "SB3 DummyVecEnv over single PanEnvs": (lambda: DummyVecEnv([lambda: gym.make(env_id)] * n), None),
    }
    if with_references:
        rows[f"{NATIVE}, pooled convolutions (v1)"] = native, POOLED_CONVOLUTIONS
        rows[f"{NATIVE}, unpooled convolutions (before)"] = native, UNPOOLED
        cartpole = "CartPole-v1"
        rows[f"{cartpole}, SB3 DummyVecEnv, MlpPolicy"] = (lambda: DummyVecEnv([lambda: gym.make(cartpole)] * n), None)
    return rows


def main(argv=None) -> int:
    import torch

    import granular_env

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="gather", choices=sorted(granular_env.ENV_IDS))
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16])
    parser.add_argument("--timesteps", type=int, default=8192)
    parser.add_argument("--neighbour", action="store_true", help="also time every figure beside a busy process")
    parser.add_argument("--no-ppo", action="store_true", help="only the env steps/s without learning")
    parser.add_argument("--repeats", type=int, default=1, help="measurements per figure (median), in turns")
    args = parser.parse_args(argv)
    if min(args.num_envs) < 1 or args.timesteps < 1 or args.repeats < 1:
        parser.error(f"--num-envs, --timesteps and --repeats must be >= 1, got {args.num_envs}, {args.timesteps}, "
                     f"{args.repeats}")
    from bench import busy_neighbour

    torch.set_num_threads(1)
    env_id = granular_env.ENV_IDS[args.task]
    columns = ["env steps/s (no learning)"] + ([] if args.no_ppo else ["PPO env steps/s"])
    if args.neighbour:
        columns = [f"{c}{tail}" for c in columns for tail in ("", ", neighbour busy")]
    steps = args.timesteps
    for n in args.num_envs:
        rows = _rows(args.task, env_id, n, with_references=not args.no_ppo)
        measures = [lambda venv, extractor, n=n: env_steps_per_second(venv, steps, n)]
        if not args.no_ppo:
            measures.append(lambda venv, extractor, n=n: ppo_steps_per_second(venv, steps, n, args.task, extractor))
        cells = {(name, m): ([], []) for name in rows for m in range(len(measures))}
        for _ in range(args.repeats):  # every row in turn, each repeat: the machine's spells fall on all
            for (name, m), (quiet, busy) in cells.items():
                make, extractor = rows[name]
                quiet.append(measures[m](make(), extractor))
                if args.neighbour:
                    with busy_neighbour():
                        busy.append(measures[m](make(), extractor))
        print(f"| {env_id}, {n} envs | " + " | ".join(columns) + " |")
        print("|---|" + "---|" * len(columns))
        medians = {key: [statistics.median(v) for v in pair if v] for key, pair in cells.items()}
        for name in rows:
            figures = [f for m in range(len(measures)) for f in medians[(name, m)]]
            print(f"| {name} | " + " | ".join(f"{f:,.0f}" for f in figures) + " |")
        if not args.no_ppo:
            ppo = {name: medians[(name, 1)][0] for name in rows}
            now = ppo[NATIVE]
            against = [f"{name.removeprefix(NATIVE + ', ')} {now / ppo[name]:.2f}x" for name in rows if name != NATIVE]
            print("\nPPO env steps/s, the native adapter now against: " + ", ".join(against))
        print(flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
