"""Warm start: behaviour cloning of a scripted teacher into an SB3 PPO policy, DAgger-style
(`pretrain_from_policy`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from granular_env.actions import A_FLICK, ACTION_SIZE
from granular_env.checks import keywords_not_taken

from .vec_env import PanSB3VecEnv

# pretrain_from_policy's arguments that train() sets itself (the rest are warm_start_kwargs)
SET_BY_TRAIN = frozenset({"model", "teacher", "task", "seed", "env_kwargs", "verbose"})


def check_warm_start_options(options: dict) -> None:
    """ValueError naming the warm-start options that are not pretrain_from_policy's own (less
    those train() sets), and the allowed ones."""
    unknown, allowed = keywords_not_taken(options, pretrain_from_policy, SET_BY_TRAIN)
    if unknown:
        raise ValueError(f"warm-start options {unknown} are not pretrain_from_policy's; allowed: {allowed}")


def pretrain_from_policy(
    model: Any,
    teacher: Any,
    task: str,
    *,
    samples: int = 40_000,
    iterations: int = 4,
    num_envs: int = 32,
    epochs: int = 4,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    seed: int = 0,
    log_std: float | None = None,
    env_kwargs: dict | None = None,
    verbose: int = 0,
) -> dict:
    """Regress `model`'s (SB3 PPO) action mean onto `teacher`'s actions, DAgger-style.

    `iterations` rounds each collect `samples / iterations` observations from a PanSB3VecEnv
    (seeded `seed`, its own seeds, not the evaluation ones) where each env's action is the
    teacher's with probability beta = 0.5**round (round 0: all teacher) and the student's
    deterministic action otherwise; every observation is labelled with the teacher's action,
    the data are aggregated and the policy trained `epochs` passes of MSE on the mean after
    each round. A teacher flick of 0 is taught as -1 (the env applies max(a[A_FLICK], 0)), so the
    policy's exploration noise does not flick. The teacher sees every observation, so a
    stateful teacher (Spread's, which reads the CV at each reset) keeps its state. With
    `log_std`, the policy's action log-std is then set to it (the exploration noise of the
    PPO fine-tuning that follows). The value head is not trained. Returns a dict of the
    per-round mean squared error and the number of samples.
    """
    if samples < iterations or iterations < 1:
        raise ValueError(f"need samples >= iterations >= 1, got {samples}, {iterations}")
    policy = model.policy
    venv = PanSB3VecEnv(task, num_envs=num_envs, seed=seed, **(env_kwargs or {}))
    rng = np.random.default_rng(seed)
    data = _Dataset()
    losses = []
    per_round = max(1, samples // iterations // num_envs)
    optimiser = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    try:
        obs = venv.reset()
        if hasattr(teacher, "reset"):
            teacher.reset()
        for rnd in range(iterations):
            beta = 0.5**rnd
            obs = _collect(venv, obs, model, teacher, data, steps=per_round, beta=beta, rng=rng)
            losses.append(_fit(policy, optimiser, data, epochs=epochs, batch_size=batch_size, rng=rng))
            if verbose:
                print(f"warm start round {rnd}: beta {beta:.2f}, {data.size} samples, mse {losses[-1]:.4f}")
    finally:
        venv.close()
    if log_std is not None and hasattr(policy, "log_std"):
        with torch.no_grad():
            policy.log_std.fill_(float(log_std))
    return {"mse": losses, "samples": len(data.labels) * num_envs}


class _Dataset:
    """The aggregated (grid, state, teacher label) batches, one entry per env step."""

    def __init__(self) -> None:
        self.grids: list[np.ndarray] = []
        self.states: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []

    @property
    def size(self) -> int:
        return sum(len(y) for y in self.labels)


def _collect(
    venv: Any, obs: Any, model: Any, teacher: Any, data: _Dataset, *, steps: int, beta: float, rng: np.random.Generator
) -> Any:
    """Step `venv` `steps` times under the teacher (probability beta per env) or the student,
    labelling every observation with the teacher's action; returns the last observation."""
    num_envs = venv.num_envs
    for _ in range(steps):
        target = np.asarray(teacher.act(obs), dtype=np.float32).reshape(num_envs, ACTION_SIZE)
        data.grids.append(obs["grid"].astype(np.float16))
        data.states.append(obs["state"].copy())
        label = target.copy()
        flick = label[:, A_FLICK]
        label[:, A_FLICK] = np.where(flick <= 0.0, -1.0, flick)  # no flick: -1, below the threshold
        data.labels.append(label)
        if beta < 1.0:
            student, _ = model.predict(obs, deterministic=True)
            use_teacher = rng.random(num_envs) < beta
            action = np.where(use_teacher[:, None], target, np.asarray(student, dtype=np.float32))
        else:
            action = target
        obs, _, _, _ = venv.step(action)
    return obs


def _fit(
    policy: Any, optimiser: Any, data: _Dataset, *, epochs: int, batch_size: int, rng: np.random.Generator
) -> float:
    """`epochs` passes of MSE between the policy's action mean and the labels; the mean loss."""
    g = np.concatenate(data.grids)
    s = np.concatenate(data.states)
    y = torch.as_tensor(np.concatenate(data.labels))
    n = len(y)
    policy.set_training_mode(True)
    total, count = 0.0, 0
    for _ in range(epochs):
        for idx in np.array_split(rng.permutation(n), max(1, n // batch_size)):
            batch = {"grid": torch.as_tensor(g[idx].astype(np.float32)), "state": torch.as_tensor(s[idx])}
            mean = policy.get_distribution(batch).distribution.mean
            loss = torch.nn.functional.mse_loss(mean, y[idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(idx)
            count += len(idx)
    policy.set_training_mode(False)
    return total / max(count, 1)
