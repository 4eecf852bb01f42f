"""PanVectorEnv against SyncVectorEnv where the step-for-step tests (test_env.py) do not reach:
a masked reset's info, the seeds (their checks before any state changes, np_random_seed) and
render without a render_mode."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from test_env import _vector_pair, assert_tree_equal

from granular_env import PanVectorEnv


def test_a_masked_reset_reports_only_the_envs_it_reset_as_sync_does():
    native, sync = _vector_pair("granular_env/Gather-v1", 3, AutoresetMode.DISABLED)
    for env in (native, sync):
        env.reset(seed=2)
    actions = np.tile(np.float32([0.8, -0.3, 0.0]), (3, 1))
    for _ in range(4):
        native.step(actions)
        sync.step(actions)
    mask = np.array([False, True, False])
    obs_n, info_n = native.reset(seed=[None, 7, None], options={"reset_mask": mask})
    obs_s, info_s = sync.reset(seed=[None, 7, None], options={"reset_mask": mask})
    assert_tree_equal(obs_n, obs_s)
    assert_tree_equal(info_n, info_s, "info")
    assert info_n["_is_success"].tolist() == [False, True, False]
    assert info_n["reward_terms"]["spill"][[0, 2]].tolist() == [0.0, 0.0]  # left out, not made up


def test_seeds_are_checked_before_any_env_changes():
    env, twin = PanVectorEnv(2, task="gather"), PanVectorEnv(2, task="gather")
    env.reset(seed=3)
    twin.reset(seed=3)
    for seed, error, message in (([5, -1], ValueError, r"seed\[1\] must be an int >= 0, got -1"),
                                 ([0, 2.7], ValueError, r"seed\[1\] must be an int >= 0, got 2.7"),
                                 ([0, "5"], ValueError, r"seed\[1\] must be an int >= 0, got '5'"),
                                 ([0], ValueError, "got 1 seeds for 2 envs"),
                                 (1.5, TypeError, "seed must be an int, a list of ints or None")):  # fmt: skip
        with pytest.raises(error, match=message):
            env.reset(seed=seed)
    # a refused list replaced no generator: the next unseeded resets are the twin's
    for _ in range(2):
        (obs, info), (twin_obs, twin_info) = env.reset(), twin.reset()
        assert_tree_equal(obs, twin_obs)
        assert_tree_equal(info, twin_info, "info")
    assert env.reset(seed=[np.int64(4), None])[0]["grid"].shape[0] == 2  # numpy ints are ints


def test_np_random_seed_is_each_envs_as_sync_reports_it():
    native, sync = _vector_pair("granular_env/Spread-v1", 3, AutoresetMode.NEXT_STEP)
    native.reset(seed=0)
    sync.reset(seed=0)
    assert native.unwrapped.np_random_seed == sync.unwrapped.np_random_seed == (0, 1, 2)
    native.reset(seed=[None, 9, None])
    sync.reset(seed=[None, 9, None])
    assert native.unwrapped.np_random_seed == sync.unwrapped.np_random_seed == (0, 9, 2)


def test_np_random_is_each_envs_generator_as_sync():
    native, sync = _vector_pair("granular_env/Gather-v1", 2, AutoresetMode.NEXT_STEP)
    native.reset(seed=[4, None])
    sync.reset(seed=[4, None])
    rngs = native.unwrapped.np_random
    assert isinstance(rngs, tuple) and len(rngs) == 2
    assert rngs[0].random() == sync.unwrapped.np_random[0].random()  # the generator env 0's reset left
    assert rngs[1] is native.unwrapped.core.sim.rngs[1]


def test_one_pans_batch_names_its_own_action_shape():
    venv = PanVectorEnv(1)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(1, 3\) .* got \(3,\)"):
        venv.step(np.zeros(3, np.float32))


def test_render_without_a_render_mode_gives_one_none_per_env_as_sync():
    native, sync = _vector_pair("granular_env/Gather-v1", 2, AutoresetMode.NEXT_STEP)
    native.reset(seed=0)
    sync.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert native.render() == sync.render() == (None, None)
    assert isinstance(native.unwrapped, gym.vector.VectorEnv)
