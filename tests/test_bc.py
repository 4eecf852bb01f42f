"""Behaviour cloning from the Gather heuristic, recorded through the teleop recording path."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("minari")

from agents.bc import BCPolicy, compare_with_heuristic, dataset_arrays, evaluate_success, heuristic_dataset, train_bc
from granular_env.env import STATE_SIZE


def test_bc_learns_the_heuristic_actions_quickly(datasets, tmp_path):
    dataset = heuristic_dataset("test/gather/heuristic-v0", episodes=4)
    grids, states, actions = dataset_arrays(dataset)
    n = sum(len(episode.actions) for episode in dataset.iterate_episodes())  # episodes end on success
    assert grids.shape == (n, 3, 23, 23) and states.shape == (n, STATE_SIZE) and actions.shape == (n, 3)
    policy = train_bc(dataset, epochs=12, seed=0, threads=1)
    (first_train, _), (last_train, last_val) = policy.history[0], policy.history[-1]
    assert last_train < first_train
    # Better than the best constant guess: the mean action of the data.
    constant = float(((actions - actions.mean(axis=0)) ** 2).mean())
    assert last_val < 0.8 * constant
    one = policy.act({"grid": grids[0], "state": states[0]})
    batch = policy.act({"grid": grids[:5], "state": states[:5]})
    assert one.shape == (3,) and batch.shape == (5, 3) and np.all(np.abs(batch) <= 1)
    np.testing.assert_allclose(batch[0], one, atol=1e-6)
    policy.save(tmp_path / "bc.pt")
    again = BCPolicy.load(tmp_path / "bc.pt")
    np.testing.assert_array_equal(again.act({"grid": grids[:5], "state": states[:5]}), batch)
    result = evaluate_success(policy, "gather", seeds=[1000, 1001])
    assert result["seeds"] == [1000, 1001] and 0 <= result["success_rate"] <= 1
    with pytest.raises(TypeError, match="obs must be the env's observation dict"):
        policy.act(np.zeros(3))
    with pytest.raises(ValueError, match="epochs must be an int >= 1"):
        train_bc(dataset, epochs=0)


def test_bc_reaches_70_percent_of_the_heuristic_success(datasets):
    """Issue 6's bar, run in CI: about a minute on 2 cores (seeded, so repeatable here)."""
    dataset = heuristic_dataset("test/gather/heuristic-v0", episodes=30)
    result = compare_with_heuristic(dataset, epochs=30, seeds=range(1000, 1040), seed=0)
    assert result["heuristic"]["success_rate"] > 0.3
    assert result["bc"]["success_rate"] >= 0.7 * result["heuristic"]["success_rate"], result["ratio"]
