"""PanVectorEnv against SyncVectorEnv where the step-for-step tests (test_env.py) do not reach:
a masked reset's info, the seeds (their checks before any state changes, np_random_seed),
render without a render_mode, and the per-env attributes (call, get_attr, set_attr)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from test_env import _vector_pair, assert_tree_equal

from granular_env import PanEnv, PanVectorEnv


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


@pytest.mark.parametrize("call", ["step", "render", "call_render"])
def test_stepping_or_rendering_before_reset_raises_reset_needed_as_sync(call):
    """SyncVectorEnv's envs (gym.make's OrderEnforcing) raise gymnasium's ResetNeeded; so does
    the native env, whose error is also the RuntimeError it raised before."""
    native, sync = _vector_pair("granular_env/Gather-v1", 2, AutoresetMode.NEXT_STEP, render_mode="rgb_array")
    calls = {
        "step": lambda venv: venv.step(np.zeros((2, 3), np.float32)),
        "render": lambda venv: venv.render(),
        "call_render": lambda venv: venv.call("render"),
    }
    for venv in (native, sync):
        with pytest.raises(gym.error.ResetNeeded):
            calls[call](venv)
    with pytest.raises(RuntimeError, match=rf"call reset\(\) before {call.removeprefix('call_')}\(\)"):
        calls[call](native)
    native.reset(seed=0)
    assert len(native.render()) == 2
    bare = PanEnv()
    with pytest.raises(gym.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        bare.step(np.zeros(3, np.float32))


def test_render_without_a_render_mode_gives_one_none_per_env_as_sync():
    native, sync = _vector_pair("granular_env/Gather-v1", 2, AutoresetMode.NEXT_STEP)
    native.reset(seed=0)
    sync.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert native.render() == sync.render() == (None, None)
    assert isinstance(native.unwrapped, gym.vector.VectorEnv)


PER_ENV_NAMES = ("render_mode", "task_name", "spec", "observation_space", "action_space", "np_random_seed")


def test_get_attr_gives_each_envs_value_as_sync():
    native, sync = _vector_pair(
        "granular_env/Gather-v1", 3, AutoresetMode.NEXT_STEP, render_mode="rgb_array", max_episode_steps=40
    )
    native.reset(seed=[4, None, 6])
    sync.reset(seed=[4, None, 6])
    for name in PER_ENV_NAMES:
        got = native.get_attr(name)
        assert isinstance(got, tuple) and len(got) == 3, name
        if name == "np_random_seed":  # env 1's: the entropy each drew at construction
            assert got[0::2] == sync.get_attr(name)[0::2] == (4, 6)
        else:
            assert got == sync.get_attr(name), name
    assert native.get_attr("spec")[0].max_episode_steps == 40 and "num_envs" not in native.get_attr("spec")[0].kwargs
    assert native.get_attr("metadata")[0]["render_fps"] == sync.get_attr("metadata")[0]["render_fps"] == 30
    rngs, sync_rngs = native.get_attr("np_random"), sync.get_attr("np_random")
    assert rngs == native.unwrapped.np_random and rngs[0].random() == sync_rngs[0].random()
    frames, sync_frames = native.call("render"), sync.call("render")
    assert len(frames) == 3 and frames[1].shape == sync_frames[1].shape  # env 1's pour is unseeded
    for i in (0, 2):
        np.testing.assert_array_equal(frames[i], sync_frames[i])
    assert native.call("task_name", "ignored") == sync.call("task_name", "ignored")  # a value: as it is
    assert native.call("close") == sync.call("close") == (None, None, None)


def test_a_max_episode_steps_of_none_gives_each_env_the_registered_limit_in_its_spec_as_sync():
    native, sync = _vector_pair("granular_env/Toss-v1", 2, AutoresetMode.NEXT_STEP, max_episode_steps=None)
    assert native.get_attr("spec") == sync.get_attr("spec")  # its max_episode_steps was None: no TimeLimit
    assert native.get_attr("spec")[0].max_episode_steps == native.get_attr("_max_episode_steps")[0] == 150
    assert native.get_attr("_max_episode_steps") == sync.get_attr("_max_episode_steps")


def test_each_envs_metadata_is_panenvs_with_its_human_window_as_sync():
    native, sync = _vector_pair("granular_env/Gather-v1", 3, AutoresetMode.SAME_STEP)
    meta, sync_meta = native.get_attr("metadata"), sync.get_attr("metadata")
    assert [m["render_modes"] for m in meta] == [m["render_modes"] for m in sync_meta] == [["human", "rgb_array"]] * 3
    assert meta[1:] == sync_meta[1:] == (gym.make("granular_env/Gather-v1").unwrapped.metadata,) * 2
    # sync's env 0 shares its dict with the vector env, which adds its autoreset_mode to it
    assert meta[0] == {k: v for k, v in sync_meta[0].items() if k != "autoreset_mode"}
    meta[1]["label"] = "x"  # one dict per env, as sync's
    assert native.get_attr("metadata")[1]["label"] == "x" and "label" not in native.get_attr("metadata")[2]
    # the batch's own: it has no window, so render_mode="human" is refused
    assert native.metadata["render_modes"] == ["rgb_array"] and "label" not in native.metadata
    with pytest.raises(ValueError, match=r"render_mode must be one of \['rgb_array'\] or None, got 'human'"):
        PanVectorEnv(1, render_mode="human")


def test_the_time_limit_is_each_envs_timelimits_and_max_episode_steps_is_refused_as_sync():
    native, sync = _vector_pair("granular_env/Toss-v1", 2, AutoresetMode.NEXT_STEP, max_episode_steps=40)
    assert native.get_attr("_max_episode_steps") == sync.get_attr("_max_episode_steps") == (40, 40)
    with pytest.raises(AttributeError):
        sync.get_attr("max_episode_steps")
    with pytest.raises(AttributeError, match=r"'max_episode_steps'.*num_envs=2.*as _max_episode_steps"):
        native.get_attr("max_episode_steps")
    # sync's set_attr keeps max_episode_steps on each outer wrapper, to no effect, and sets each TimeLimit's
    # _max_episode_steps: here one limit holds for the batch, made with max_episode_steps=N
    for name in ("max_episode_steps", "_max_episode_steps"):
        with pytest.raises(AttributeError, match=rf"'{name}'.*num_envs=2"):
            native.set_attr(name, 10)
    assert native.max_episode_steps == native.get_attr("_max_episode_steps")[0] == 40  # the batch's own


def test_attributes_with_no_per_env_answer_are_refused_by_name():
    native, sync = _vector_pair("granular_env/Gather-v1", 3, AutoresetMode.NEXT_STEP)
    native.reset(seed=0)
    sync.reset(seed=0)
    with pytest.raises(AttributeError):
        sync.get_attr("no_such_thing")
    with pytest.raises(AttributeError, match=r"'no_such_thing'.*num_envs=3"):
        native.get_attr("no_such_thing")
    for name in ("sim", "task", "core"):  # one batched object here, one per env in sync
        with pytest.raises(AttributeError, match=rf"'{name}'.*num_envs=3.*env\.unwrapped\.{name}"):
            native.get_attr(name)
    state = native.unwrapped.sim.heights.copy()
    for name, args in (("step", (np.zeros((3, 3), np.float32),)), ("reset", ()), ("unwrapped", ())):
        with pytest.raises(AttributeError, match=rf"'{name}'.*num_envs=3"):
            native.call(name, *args)
    np.testing.assert_array_equal(native.unwrapped.sim.heights, state)  # nothing stepped nor reset
    with pytest.raises(TypeError, match=r"render\(\) takes no arguments"):
        native.call("render", 1)


def test_set_attr_stores_each_envs_value_as_sync():
    native, sync = _vector_pair("granular_env/Gather-v1", 3, AutoresetMode.NEXT_STEP)
    for env in (native, sync):
        env.set_attr("label", ["a", "b", "c"])
        env.set_attr("flag", 5)  # one value for all
    assert native.get_attr("label") == sync.get_attr("label") == ("a", "b", "c")
    assert native.get_attr("flag") == sync.get_attr("flag") == (5, 5, 5)
    with pytest.raises(ValueError, match=r"Got `2` values for 3"):
        sync.set_attr("label", ["x", "y"])
    with pytest.raises(ValueError, match=r"set_attr\('label'\): got 2 values for num_envs=3"):
        native.set_attr("label", ["x", "y"])
    assert native.get_attr("label") == ("a", "b", "c")


def test_set_attr_np_random_gives_the_envs_resets_new_generators_as_sync():
    native, sync = _vector_pair("granular_env/Spread-v1", 3, AutoresetMode.NEXT_STEP)
    for env in (native, sync):
        env.reset(seed=0)
        env.set_attr("np_random", [np.random.default_rng(10 + i) for i in range(3)])
    assert native.get_attr("np_random_seed") == sync.get_attr("np_random_seed") == (-1, -1, -1)
    assert_tree_equal(native.reset()[0], sync.reset()[0])  # drawn from the new generators
    kept = native.get_attr("np_random")
    with pytest.raises(TypeError, match=r"np_random\[2\] must be a numpy Generator, got int"):
        native.set_attr("np_random", [np.random.default_rng(1), np.random.default_rng(2), 3])
    assert native.get_attr("np_random") == kept  # no generator replaced


@pytest.mark.parametrize("name", ["render_mode", "spec", "np_random_seed", "sim"])
def test_set_attr_of_a_read_only_name_is_refused_as_sync(name):
    native, sync = _vector_pair("granular_env/Gather-v1", 3, AutoresetMode.NEXT_STEP)
    before = native.get_attr(name) if name != "sim" else None
    if name != "sim":  # sync's PanEnv takes its own
        with pytest.raises(AttributeError):
            sync.set_attr(name, None)
    with pytest.raises(AttributeError, match=rf"'{name}'.*num_envs=3"):
        native.set_attr(name, None)
    if before is not None:
        assert native.get_attr(name) == before


def test_set_attr_of_metadata_and_spaces_is_read_back_and_changes_nothing_else_as_sync():
    """Sync sets them on each env's outer wrapper, which keeps its own value: they read back, None
    gives the env's own again, and the envs' observations and the vector env's spaces stay."""
    native, sync = _vector_pair("granular_env/Gather-v1", 3, AutoresetMode.NEXT_STEP)
    single_spaces = native.single_observation_space, native.single_action_space
    values = {
        "observation_space": [gym.spaces.Discrete(2), None, gym.spaces.Discrete(4)],
        "action_space": gym.spaces.Discrete(5),
        "metadata": [{"render_fps": 15}, None, {"label": "x"}],
    }
    for env in (native, sync):
        for name, value in values.items():
            env.set_attr(name, value)  # were refused as read-only
    assert native.get_attr("observation_space") == sync.get_attr("observation_space")
    assert native.get_attr("observation_space")[1] == single_spaces[0]
    assert native.get_attr("action_space") == sync.get_attr("action_space") == (gym.spaces.Discrete(5),) * 3
    meta, sync_meta = native.get_attr("metadata"), sync.get_attr("metadata")
    assert meta[0::2] == sync_meta[0::2] == ({"render_fps": 15}, {"label": "x"})
    assert meta[1]["render_fps"] == sync_meta[1]["render_fps"] == native.metadata["render_fps"] == 30
    assert (native.single_observation_space, native.single_action_space) == single_spaces
    actions = np.tile(np.float32([0.5, 0.2, 0.0]), (3, 1))  # still the Box's actions, as sync's envs take
    assert_tree_equal(native.reset(seed=1)[0], sync.reset(seed=1)[0])
    assert_tree_equal(native.step(actions)[0], sync.step(actions)[0])
    for env in (native, sync):
        env.set_attr("action_space", [None, gym.spaces.Discrete(3), None])
    assert native.get_attr("action_space") == sync.get_attr("action_space")
    assert native.get_attr("action_space")[0::2] == (single_spaces[1],) * 2
    sync.set_attr("observation_space", [None, None, "a box"])  # Sync takes anything; here it is checked
    with pytest.raises(TypeError, match=r"set_attr: observation_space\[2\] must be a gymnasium Space or None, got str"):
        native.set_attr("observation_space", [None, None, "a box"])
    with pytest.raises(TypeError, match=r"set_attr: metadata\[0\] must be a dict or None, got int"):
        native.set_attr("metadata", 30)
    assert native.get_attr("observation_space")[0] == gym.spaces.Discrete(2)  # nothing set: env 0 kept its own
