"""Long commands show progress on stderr: evaluate, replay, record and behaviour cloning."""

from __future__ import annotations

import os
import re
import sys

import gymnasium as gym
import numpy as np
import pytest

import granular_env  # noqa: F401

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "scripts"))


def last_count(err: str, desc: str) -> str:
    counts = re.findall(rf"{desc}: .*?(\d+/\d+)", err.replace("\r", "\n"))
    assert counts, err[-500:]
    return counts[-1]


def test_evaluate_counts_every_batched_step_of_every_policy(capsys):
    from evaluate import evaluate_table

    table = evaluate_table("toss", ["zero", "random"], episodes=3, seed=0, num_envs=2, progress=True)
    assert table.count("| toss |") == 2
    assert last_count(capsys.readouterr().err, "evaluating toss") == "600/600"  # 2 batches x 150 steps x 2


def test_record_and_replay_count_episodes(datasets, capsys):
    pytest.importorskip("minari")
    from replay_dataset import replay_dataset

    from agents.heuristic import ZeroPolicy
    from agents.record import record_episodes

    env = gym.make("granular_env/Toss-v1", max_episode_steps=5)
    record_episodes(env, ZeroPolicy(), "test/toss/progress-v0", episodes=3, progress=True)
    assert last_count(capsys.readouterr().err, "recording") == "3/3"
    replay_dataset("test/toss/progress-v0", progress=True)
    assert last_count(capsys.readouterr().err, "replaying") == "3/3"


def test_behaviour_cloning_counts_epochs(capsys):
    pytest.importorskip("torch")
    from agents.bc import train_bc

    rng = np.random.default_rng(0)
    data = (rng.random((40, 3, 23, 23), dtype=np.float32), rng.random((40, 10), dtype=np.float32),
            rng.uniform(-1, 1, (40, 3)).astype(np.float32))
    train_bc(data, epochs=3, threads=1, progress=True)
    assert last_count(capsys.readouterr().err, "behaviour cloning") == "3/3"
    train_bc(data, epochs=2, threads=1)
    assert "behaviour cloning" not in capsys.readouterr().err  # off unless asked
