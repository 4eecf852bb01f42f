"""PanSB3VecEnv against SB3's DummyVecEnv over the same single envs, where the adapter tests
(test_agents.py) do not reach: the reset infos after an autoreset, per-env reset options,
float64 actions, a wrong action shape, get_attr/set_attr/env_method per env and index, each
env's spec, and env_is_wrapped."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

import granular_env  # noqa: E402, F401
from agents.sb3 import PanSB3VecEnv  # noqa: E402
from granular_env import PanEnv  # noqa: E402

SHORT = 4


def _pair(num_envs=3, seed=5, **kwargs):
    ours = PanSB3VecEnv("gather", num_envs=num_envs, seed=seed, max_episode_steps=SHORT, **kwargs)
    dummy = DummyVecEnv([lambda: gym.make("granular_env/Gather-v1", max_episode_steps=SHORT, **kwargs)] * num_envs)
    dummy.seed(seed)
    return ours, dummy


def _assert_same(a, b, path):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for key in a:
            _assert_same(a[key], b[key], f"{path}.{key}")
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)


def test_reset_infos_after_an_autoreset_are_the_new_episodes():
    ours, dummy = _pair()
    for env in (ours, dummy):
        env.reset()
    actions = np.tile([0.6, -0.2, 0.0], (3, 1))  # float64: no cast, the same steps as DummyVecEnv's
    for _ in range(SHORT):
        out_ours, out_dummy = ours.step(actions), dummy.step(actions)
        _assert_same(out_ours[0], out_dummy[0], "obs")
        np.testing.assert_array_equal(out_ours[1], out_dummy[1])
    assert out_ours[2].all()
    for i in range(3):
        _assert_same(ours.reset_infos[i], dummy.reset_infos[i], f"reset_infos[{i}]")
        assert "TimeLimit.truncated" not in ours.reset_infos[i]


def test_per_env_reset_options_reach_their_own_env():
    ours, dummy = _pair()
    options = [{"volume": 1.0e-4}, {"volume": 2.0e-4}, {}]
    for env in (ours, dummy):
        env.set_options(options)
    obs_ours, obs_dummy = ours.reset(), dummy.reset()
    _assert_same(obs_ours, obs_dummy, "obs")
    for i in range(3):
        _assert_same(ours.reset_infos[i], dummy.reset_infos[i], f"reset_infos[{i}]")
    initial = [info["volumes"]["initial"] for info in ours.reset_infos]
    assert initial[0] == pytest.approx(1.0e-4) and initial[1] == pytest.approx(2.0e-4) and initial[2] > 2.0e-4
    ours.set_options({"volume": 1.5e-4})  # one dict for every env: one reset
    ours.reset()
    assert [info["volumes"]["initial"] for info in ours.reset_infos] == pytest.approx([1.5e-4] * 3)


def test_a_flat_or_short_action_array_is_refused_by_shape():
    ours, _ = _pair()
    ours.reset()
    with pytest.raises(ValueError, match=r"actions must have shape \(3, 3\) \(one row per env\), got \(9,\)"):
        ours.step(np.zeros(9))
    with pytest.raises(ValueError, match=r"got \(2, 3\)"):
        ours.step(np.zeros((2, 3)))


def test_unseeded_per_env_options_draw_each_envs_generator_once_as_dummy():
    """After a seeded reset, an unseeded reset with per-env options resets each env once (a
    reset of all with env 0's options first made the others draw twice)."""
    ours, dummy = _pair()
    for env in (ours, dummy):
        env.reset()
        env.set_options([{"volume": 1.0e-4}, {}, {"volume": 2.0e-4}])
    _assert_same(ours.reset(), dummy.reset(), "obs")
    for i in range(3):
        _assert_same(ours.reset_infos[i], dummy.reset_infos[i], f"reset_infos[{i}]")
    actions = np.tile([0.3, 0.5, 0.0], (3, 1))
    _assert_same(ours.step(actions)[0], dummy.step(actions)[0], "obs after a step")


def test_too_few_per_env_options_are_refused_naming_set_options():
    ours, _ = _pair()
    ours.reset()
    ours.set_options([{"volume": 1.0e-4}])
    with pytest.raises(ValueError, match=r"set_options: got 1 option dicts for 3 envs"):
        ours.reset()


def test_get_attr_and_env_method_answer_per_env_and_index_as_dummy():
    ours, dummy = _pair(render_mode="rgb_array")
    for env in (ours, dummy):
        env.reset()
    for name, indices in (("np_random_seed", [2, 0]), ("observation_space", None), ("action_space", 1),
                          ("render_mode", [-1])):  # fmt: skip
        got = ours.get_attr(name, indices=indices)
        assert isinstance(got, list) and got == dummy.get_attr(name, indices=indices), name
    assert ours.get_attr("np_random_seed", indices=[2, 0]) == [7, 5]
    frames = ours.env_method("render", indices=[2, 0])
    for frame, dummy_frame in zip(frames, dummy.env_method("render", indices=[2, 0]), strict=True):
        np.testing.assert_array_equal(frame, dummy_frame)
    assert ours.has_attr("render") and callable(ours.get_attr("render", indices=1)[0])  # uncalled, as dummy's
    np.testing.assert_array_equal(ours.get_attr("render", indices=1)[0](), ours.env_method("render", indices=1)[0])


def test_set_attr_sets_only_the_indexed_envs_as_dummy():
    ours, dummy = _pair()
    for env in (ours, dummy):
        env.set_attr("label", "x", indices=[1])
        assert env.get_attr("label", indices=1) == ["x"]
        with pytest.raises(AttributeError):
            env.get_attr("label")  # envs 0 and 2 have none
        env.set_attr("label", "y")
        assert env.get_attr("label") == ["y", "y", "y"]
        env.reset()
    kept = ours.get_attr("np_random")
    ours.set_attr("np_random", np.random.default_rng(1), indices=[0, 2])
    dummy.set_attr("np_random", np.random.default_rng(1), indices=[0, 2])
    assert ours.get_attr("np_random_seed") == dummy.get_attr("np_random_seed") == [-1, 6, -1]
    assert ours.get_attr("np_random", indices=1) == [kept[1]]


def test_a_name_set_on_some_envs_stays_theirs_through_a_pickle():
    ours, _ = _pair()
    ours.set_attr("label", "x", indices=[1])
    copy = pickle.loads(pickle.dumps(ours))
    assert copy.get_attr("label", indices=1) == ["x"]
    with pytest.raises(AttributeError, match=r"'label' was not set on envs \[0, 2\] of num_envs=3"):
        copy.get_attr("label")


def test_bad_indices_are_refused_before_anything_changes():
    ours, _ = _pair()
    ours.reset()
    with pytest.raises(ValueError, match=r"indices must be None, an int or a sequence of ints in -3\.\.2"):
        ours.set_attr("label", "x", indices=[0, 9])
    with pytest.raises(AttributeError):
        ours.get_attr("label", indices=0)  # env 0 was not set either
    with pytest.raises(ValueError, match=r"indices must be"):
        ours.env_method("close", indices=[5])


@pytest.mark.parametrize("kwargs", [{}, {"render_mode": "rgb_array", "transport": "rigid"}])
def test_get_attr_spec_is_each_envs_gym_make_spec_as_dummy(kwargs):
    ours, dummy = _pair(**kwargs)
    specs = ours.get_attr("spec")
    assert specs == dummy.get_attr("spec")  # it was [None, None, None]
    assert specs[1].id == "granular_env/Gather-v1" and specs[1].max_episode_steps == SHORT
    assert specs[1].kwargs == {"task": "gather", **kwargs}
    remade = gym.make(specs[1])  # the spec makes the env again, time limit and all
    assert remade.spec == specs[1] and remade.get_wrapper_attr("_max_episode_steps") == SHORT


def test_a_max_episode_steps_of_none_gives_the_registered_limit_in_the_spec_as_dummy():
    ours = PanSB3VecEnv("toss", num_envs=2, max_episode_steps=None)
    dummy = DummyVecEnv([lambda: gym.make("granular_env/Toss-v1", max_episode_steps=None)] * 2)
    assert ours.get_attr("spec") == dummy.get_attr("spec")
    assert ours.get_attr("spec", indices=0)[0].max_episode_steps == ours.get_attr("_max_episode_steps")[0] == 150
    assert ours.get_attr("_max_episode_steps") == dummy.get_attr("_max_episode_steps")
    assert ours.has_attr("max_episode_steps") is dummy.has_attr("max_episode_steps") is False  # it was True


def test_get_images_without_rgb_array_gives_nones_even_before_a_reset_as_dummy():
    for env in _pair():  # ours raised ResetNeeded
        with pytest.warns(UserWarning, match=r"The render mode is None, but this method assumes it is `rgb_array`"):
            assert env.get_images() == [None] * 3


@pytest.mark.parametrize("kwargs", [{}, {"render_mode": "rgb_array"}])
def test_the_metadata_is_the_first_envs_panenv_metadata_as_dummy(kwargs):
    ours, dummy = _pair(**kwargs)
    assert ours.metadata == dummy.metadata == PanEnv(**kwargs).metadata  # was {"render_modes": [...]} alone
    assert ours.get_attr("metadata") == dummy.get_attr("metadata")


def test_keywords_of_gym_make_vec_itself_are_refused_by_name():
    for name, value in (("vectorization_mode", "sync"), ("wrappers", [])):
        with pytest.raises(TypeError, match=rf"PanSB3VecEnv got unexpected keyword argument\(s\) \['{name}'\]"):
            PanSB3VecEnv("gather", num_envs=2, **{name: value})


def test_env_is_wrapped_answers_as_dummy_for_the_wrappers_whose_work_the_batch_does():
    ours, dummy = _pair(render_mode="rgb_array")  # rgb_array: dummy's get_images renders
    for cls in (TimeLimit, OrderEnforcing, gym.Wrapper, gym.Env, object, Monitor, PanEnv, dict, (Monitor, TimeLimit)):
        assert ours.env_is_wrapped(cls, indices=[2, 0]) == dummy.env_is_wrapped(cls, indices=[2, 0]), cls
    assert ours.env_is_wrapped(TimeLimit) == [True] * 3  # it was False
    # the one difference: gym.make's checker of the outputs, which nothing here runs
    assert ours.env_is_wrapped(PassiveEnvChecker) == [False] * 3
    assert dummy.env_is_wrapped(PassiveEnvChecker) == [True] * 3
    refusal = r"^env_is_wrapped: wrapper_class must be a class or a tuple of classes, got 'x'$"
    with pytest.raises(TypeError, match=refusal):
        ours.env_is_wrapped("x")
    # what the answers promise: OrderEnforcing's ResetNeeded before a reset ...
    actions = np.zeros((3, 3))
    for env in (ours, dummy):
        with pytest.raises(gym.error.ResetNeeded):
            env.step(actions)
        with pytest.raises(gym.error.ResetNeeded):
            env.get_images()
        env.reset()
    # ... TimeLimit's truncation at max_episode_steps, flagged for bootstrapping ...
    for _ in range(SHORT):
        (_, _, dones, infos), (_, _, dummy_dones, dummy_infos) = ours.step(actions), dummy.step(actions)
    assert dones.all() and dummy_dones.all()
    assert [i["TimeLimit.truncated"] for i in infos] == [i["TimeLimit.truncated"] for i in dummy_infos] == [True] * 3


class _Still:
    """A policy for evaluate_policy: the zero action."""

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.zeros((len(obs["state"]), 3), np.float32), state


def test_evaluate_policy_warns_of_no_monitor_and_scores_as_over_dummy():
    """... and no Monitor: SB3's evaluate_policy counts the episodes itself (said True, it would
    wait for Monitor's info["episode"], which never comes)."""
    scores = []
    for env in _pair():
        with pytest.warns(UserWarning, match="not wrapped with a ``Monitor`` wrapper"):
            scores.append(evaluate_policy(_Still(), env, n_eval_episodes=3, return_episode_rewards=True))
    assert scores[0] == scores[1] and scores[0][1] == [SHORT] * 3


def test_set_attr_of_metadata_and_spaces_on_some_envs_reads_back_as_dummy():
    ours, dummy = _pair()
    for env in (ours, dummy):
        env.set_attr("metadata", {"render_fps": 15}, indices=[1])
        env.set_attr("observation_space", gym.spaces.Discrete(2), indices=[0, 2])
    assert ours.get_attr("metadata", indices=1) == dummy.get_attr("metadata", indices=1) == [{"render_fps": 15}]
    assert ours.get_attr("metadata", indices=0)[0]["render_fps"] == 30
    assert ours.get_attr("observation_space") == dummy.get_attr("observation_space")
    assert ours.get_attr("observation_space", indices=1) == [ours.observation_space]  # the VecEnv's own: unchanged
