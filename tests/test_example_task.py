"""The example task of docs/TASKS.md (tests/example_task.py): one file and one registration
line make a task that both env checkers pass, in the single and the vector env."""

from __future__ import annotations

import os
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

from granular_env import ENV_IDS, PanVectorEnv, register_task
from granular_env.tasks import TASKS, unregister_task
from granular_env.tasks.base import X_SUCCESS

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from example_task import GOAL, Centre  # noqa: E402

ENV_ID = "granular_env_example/Centre-v0"
SB3_ACCEPTED = (  # the grid is a small float image (tests/test_env.py)
    "It seems that your observation grid is an image but its `dtype` is (float32)",
    "It seems that your observation space grid is an image but the upper and lower bounds are not in [0, 255]",
    "The minimal resolution for an image is 36x36",
)


@pytest.fixture(scope="module", autouse=True)
def centre():
    register_task(Centre, ENV_ID)  # the one registration line
    yield
    unregister_task(Centre.name)


def test_registration_makes_the_task_and_its_id():
    assert TASKS["centre"] is Centre and ENV_IDS["centre"] == ENV_ID
    assert gym.spec(ENV_ID).max_episode_steps == Centre.max_episode_steps
    with pytest.raises(ValueError, match="taken"):
        register_task(type("Other", (Centre,), {}), "granular_env_example/Other-v0")


def test_gymnasium_checker_passes():
    from gymnasium.utils.env_checker import check_env

    env = gym.make(ENV_ID, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_sb3_checker_passes_with_only_the_image_warnings():
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(ENV_ID)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, warn=True)
    messages = [str(w.message) for w in caught]
    assert [m for m in messages if not m.startswith(SB3_ACCEPTED)] == []


def test_the_score_observes_the_centre_of_mass_and_succeeds_at_the_centre():
    env = gym.make(ENV_ID).unwrapped
    task = env.task
    layer = np.where(task.inside, 1e-3, 0.0)  # an even layer: its centre of mass is the pan centre
    obs, info = env.reset(seed=0, options={"heights": layer})
    np.testing.assert_allclose(task.goal_state[0], 0.0, atol=1e-12)
    assert info["is_success"]
    _, reward, terminated, _, info = env.step(np.zeros(3, np.float32))
    assert terminated and info["reward_terms"]["success"] == task.success_bonus
    off_centre = np.where(task.inside & (task.grid_x > 0.4), 1e-3, 0.0)
    env.reset(seed=0, options={"heights": off_centre})
    assert task.goal_state[0, GOAL.x] > 0.5 and not task.extras[0, X_SUCCESS]


def test_the_vector_env_runs_it_and_renders_its_overlay():
    venv = PanVectorEnv(3, task="centre", render_mode="rgb_array")
    obs, _ = venv.reset(seed=1)
    for _ in range(5):
        obs, reward, *_ = venv.step(np.random.default_rng(0).uniform(-1, 1, (3, 3)).astype(np.float32))
    assert np.all(np.isfinite(reward)) and obs["state"].shape == (3, 16)
    frame = venv.render()[0]
    assert ((frame[..., 1] > 180) & (frame[..., 0] < 120)).sum() > 20  # the tolerance circle
