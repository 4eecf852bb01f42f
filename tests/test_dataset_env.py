"""A dataset keeps the env it was recorded in: Minari's recover_environment rebuilds it, and the
replay steps the recorded env (its keyword arguments and time limit), not the id's defaults."""

from __future__ import annotations

import os
import sys

import gymnasium as gym
import pytest

import granular_env  # noqa: F401
from agents.heuristic import make_heuristic
from agents.record import record_episodes

minari = pytest.importorskip("minari")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
from replay_dataset import replay_dataset  # noqa: E402


def test_a_dataset_recorded_on_stew_is_rebuilt_and_replayed_on_stew(datasets):
    env = gym.make("granular_env/Spread-v1", material="stew", radius_cells=7, max_episode_steps=40)
    record_episodes(env, make_heuristic("spread", env), "test/spread/stew-v0", episodes=2)
    dataset = minari.load_dataset("test/spread/stew-v0")
    recovered = dataset.recover_environment()
    assert recovered.spec.kwargs == {"task": "spread", "material": "stew", "radius_cells": 7}
    assert recovered.spec.max_episode_steps == 40
    assert recovered.unwrapped.core.sim.material.name == "stew"
    # the default material (fried rice) replays other rewards: the replay must read the spec's kwargs
    assert [match for *_, match in replay_dataset("test/spread/stew-v0")] == [True, True]
