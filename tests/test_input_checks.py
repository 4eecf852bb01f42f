"""Env and simulator inputs checked end to end: refused before any state changes, numpy scalars
and any real dtype or byte order accepted, physical ranges, the episode length in the time
feature, and the envs' 1/30 s step whatever SimParams field is given."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest

import granular_env  # noqa: F401
from granular_env import PanEnv, PanVectorEnv, SimParams
from granular_env.env import CTRL_DT
from granular_env.pan import Pan
from granular_env.sim import PanSimulator

GATHER = "granular_env/Gather-v1"
FLICK = np.array([0.3, -0.2, 0.8], dtype=np.float32)  # tilts and a flick: the step draws random numbers


def assert_same_step(env, twin, action=FLICK):
    a = env.step(action)
    b = twin.step(action)
    np.testing.assert_array_equal(a[0]["grid"], b[0]["grid"])
    np.testing.assert_array_equal(a[0]["state"], b[0]["state"])
    np.testing.assert_array_equal(a[1], b[1])


BAD_RESETS = [
    ({"target": (0.0, 0.0)}, ValueError, r"options\['target'\] must be a non-zero \(y, x\) bearing"),
    ({"target": "centre"}, ValueError, r"options\['target'\] must be real \(y, x\)"),
    ({"pose": (0.0, 2.0)}, ValueError, r"pose must be finite pitch, roll within \+-max_tilt"),
    ({"heights": np.full((3, 3), 0.01)}, ValueError, r"options\['heights'\] must have shape"),
    ({"volume": 1e200}, ValueError, r"options\['volume'\] must be a volume in \(0, 0.009718458\] m\^3"),
    ({"volume": True}, ValueError, r"options\['volume'\] must be a volume"),
    ({"amount": 1}, ValueError, r"unknown reset option\(s\) \['amount'\]"),
]


@pytest.mark.parametrize("options, error, message", BAD_RESETS)
@pytest.mark.parametrize("randomize", [False, True])
def test_a_refused_reset_leaves_the_env_as_it_was(options, error, message, randomize):
    env = gym.make(GATHER, randomize_material=randomize)
    twin = gym.make(GATHER, randomize_material=randomize)
    for e in (env, twin):
        e.reset(seed=0)
        e.step(FLICK)
    with pytest.raises(error, match=message):
        env.reset(seed=5, options=options)
    assert env.unwrapped.sim.materials[0] == twin.unwrapped.sim.materials[0]
    assert_same_step(env, twin)
    # its generator too: the next unseeded reset draws the same pour and goal as the twin's
    obs, _ = env.reset()
    obs_twin, _ = twin.reset()
    np.testing.assert_array_equal(obs["grid"], obs_twin["grid"])
    assert_same_step(env, twin)


@pytest.mark.parametrize("options, error, message", BAD_RESETS[:4])
def test_a_refused_vector_reset_leaves_every_env_as_it_was(options, error, message):
    venv = PanVectorEnv(3, randomize_material=True)
    twin = PanVectorEnv(3, randomize_material=True)
    for v in (venv, twin):
        v.reset(seed=1)
    with pytest.raises(error, match=message):
        venv.reset(seed=9, options={**options, "reset_mask": np.array([True, False, True])})
    actions = np.tile(FLICK, (3, 1))
    assert_same_step(venv, twin, actions)
    mask = {"reset_mask": np.array([False, True, True])}
    np.testing.assert_array_equal(venv.reset(options=mask)[0]["grid"], twin.reset(options=mask)[0]["grid"])


# --- actions -------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [">f8", ">f4", "<f2", np.longdouble, np.int8, np.uint16, np.int64])
def test_actions_of_any_real_dtype_or_byte_order_step_as_float64(dtype):
    value = np.array([1, 0, -1]) if np.dtype(dtype).kind in "iu" else np.array([0.5, -0.25, 0.75])
    if np.dtype(dtype).kind == "u":
        value = np.array([1, 0, 0])
    env, twin = gym.make(GATHER), gym.make(GATHER)
    env.reset(seed=2)
    twin.reset(seed=2)
    a = env.step(value.astype(dtype))
    b = twin.step(value.astype(np.float64))
    np.testing.assert_array_equal(a[0]["state"], b[0]["state"])
    assert a[1] == b[1]
    venv = PanVectorEnv(2)
    venv.reset(seed=0)
    venv.step(np.tile(value, (2, 1)).astype(dtype))


@pytest.mark.parametrize("action, kind", [
    (np.array([0.5, 0, 0], dtype=complex), "complex"),
    ([0.5 + 1j, 0, 0], "complex"),
    (np.array([True, False, False]), "bool"),
    (["0.5", "0", "0"], "text"),
    (np.array([0.5, None, 0], dtype=object), "object"),
])
def test_complex_bool_text_and_object_actions_are_type_errors(action, kind):
    env = gym.make(GATHER, disable_env_checker=True)
    env.reset(seed=0)
    with pytest.raises(TypeError, match=rf"action must hold real numbers \(an int or float dtype\), got {kind} dtype"):
        env.step(action)
    venv = PanVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(TypeError, match=rf"action must hold real numbers .*got {kind} dtype"):
        venv.step(np.stack([np.asarray(action)] * 2))


# --- numbers and ranges --------------------------------------------------------------------------
def test_numpy_scalars_are_accepted_where_numbers_are():
    params = SimParams(sim_dt=np.float32(1 / 60), gravity=np.int64(9), toss_throw=np.float64(0.12),
                       legacy_passes=np.int32(2))
    assert type(params.sim_dt) is float and params.sim_dt == pytest.approx(1 / 60) and params.gravity == 9.0
    assert type(params.legacy_passes) is int
    env = gym.make(GATHER, params=params, pour_volume=np.float32(2e-4),
                   task_options={"spill_penalty": np.float32(5.0), "target_radius": np.float64(0.5)})
    env.reset(seed=0, options={"volume": np.float32(2e-4), "target": np.array([0.1, 0.1], dtype=np.float32)})
    assert env.unwrapped.core.substeps == 2
    assert env.unwrapped.task.spill_penalty == 5.0
    env.reset(seed=0, options={"volume": np.float64(3e-4)})
    with pytest.raises(ValueError, match=r"must be a volume in \(0, 0.009718458\] .*got np.int64\(1\)$"):
        env.reset(seed=0, options={"volume": np.int64(1)})  # 1 m^3: refused for its size, not its type
    PanEnv(max_episode_steps=np.int64(50))


@pytest.mark.parametrize("field, value, message", [
    ("gravity", 1e300, r"SimParams.gravity must be in \(0, 100\] m/s\^2, got 1e\+300"),
    ("toss_throw", 1e300, r"SimParams.toss_throw must be in \(0, 1\] m"),
    ("toss_lift", float("inf"), r"SimParams.toss_lift must be in \(0, 1\] m"),
    ("sim_dt", 10.0, r"SimParams.sim_dt must be in \(0, 0.1\] s, got 10.0"),
    ("max_tilt_rate", 1e9, r"SimParams.max_tilt_rate must be in \(0, 100\] rad/s"),
    ("legacy_passes", 10 ** 7, r"SimParams.legacy_passes must be an int in 1..100, got 10000000"),
    ("max_regions_per_step", 0, r"SimParams.max_regions_per_step must be an int in 1..1000"),
    ("bisection_steps", True, r"SimParams.bisection_steps must be an int in 1..64"),
    ("gravity", np.bool_(True), r"SimParams.gravity must be a number, got bool"),
])
def test_simparams_have_physical_ranges(field, value, message):
    with pytest.raises((ValueError, TypeError), match=message):
        SimParams(**{field: value})


@pytest.mark.parametrize("kwargs, message", [
    (dict(pour_volume=1e200), r"pour_volume must be a volume in \(0, 0.009718458\] m\^3"),
    (dict(pour_volume=0.0), r"pour_volume must be a volume in \(0, "),
    (dict(params=SimParams(sim_dt=1e-300)), r"params.sim_dt must be the 1/30 s control step divided by a whole"),
    # a step that does not divide 1/30 s changed the control step (2 of 1/45: 0.044 s, render_fps 22)
    (dict(params=SimParams(sim_dt=1 / 45)), r"divided by a whole number n in 1..1000 .* \(1.5 steps a control step\)$"),
    (dict(params=SimParams(sim_dt=0.1)), r"got 0.1 \(0.3333333 steps a control step\)$"),
    (dict(params="fast"), r"params must be a SimParams, got str"),
    (dict(task_options={"spill_penalty": 1e300}), r"spill_penalty must be a number in \[0, 1e\+06\]"),
    (dict(task_options={"spill_penalty": np.float32("nan")}), r"spill_penalty must be a number in"),
    (dict(max_episode_steps=100.5), r"max_episode_steps must be an int >= 1 or None"),
    (dict(max_episode_steps=0), r"max_episode_steps must be an int >= 1 or None"),
])
def test_env_arguments_out_of_range_are_refused(kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        PanEnv(**kwargs)
    with pytest.raises((ValueError, TypeError), match=message):
        PanVectorEnv(2, **kwargs)


def test_the_envs_step_stays_one_30th_unless_sim_dt_is_named():
    for env in (gym.make(GATHER, params=SimParams(gravity=9.0)), PanVectorEnv(2, params=SimParams(toss_throw=0.2))):
        core = env.unwrapped.core if hasattr(env, "unwrapped") else env.core
        assert core.substeps == 1 and core.sim.sim_params.sim_dt == CTRL_DT and core.ctrl_dt == CTRL_DT
        assert env.metadata["render_fps"] == 30
    assert gym.make(GATHER, params=SimParams(gravity=9.0)).unwrapped.sim.sim_params.gravity == 9.0
    named = gym.make(GATHER, params=SimParams(sim_dt=1 / 120)).unwrapped.core
    assert named.substeps == 4 and named.sim.sim_params.sim_dt == 1 / 120 and named.ctrl_dt == pytest.approx(CTRL_DT)
    # the simulator itself keeps its own default step
    assert SimParams().sim_dt == 1 / 120 and not SimParams().names_sim_dt and SimParams(sim_dt=1 / 120).names_sim_dt
    assert gym.make(GATHER, params=SimParams(sim_dt=np.float32(1 / 60))).unwrapped.core.substeps == 2


@pytest.mark.parametrize("params, substeps", [(SimParams(sim_dt=1 / 120), 4), (SimParams(gravity=9.0), 1),
                                              (SimParams(sim_dt=1 / 60), 2)])
def test_an_env_made_again_from_its_json_spec_steps_as_the_recorded_one(params, substeps):
    """A named sim_dt of 1/120 s (the env docstring's own example) read as not named from JSON: an
    env made again from its spec, or by Minari's recover_environment(), stepped once at 1/30 s."""
    from gymnasium.envs.registration import EnvSpec

    def single(spec, **kwargs):
        return gym.make(spec, **kwargs)

    def vector(spec, **kwargs):
        return gym.make_vec(spec, 2, vectorization_mode="vector_entry_point", **kwargs)

    for make in (single, vector):
        recorded = make(GATHER, params=params)
        again = make(EnvSpec.from_json(recorded.spec.to_json()))
        for env in (recorded, again):
            core = env.unwrapped.core
            assert core.substeps == substeps and core.sim.sim_params == recorded.unwrapped.core.sim.sim_params


def test_a_params_dict_recorded_before_names_sim_dt_reads_1_120_as_not_named():
    old = {key: value for key, value in SimParams(gravity=9.0).to_dict().items() if key != "names_sim_dt"}
    assert old["sim_dt"] == 1 / 120
    assert gym.make(GATHER, params=old).unwrapped.core.substeps == 1  # as it was recorded: the envs' 1/30 s
    assert gym.make(GATHER, params={**old, "sim_dt": 1 / 60}).unwrapped.core.substeps == 2
    with pytest.raises(TypeError, match="^params: names_sim_dt must be a bool, got str$"):
        SimParams.from_dict({**old, "names_sim_dt": "yes"})


def test_a_time_limit_wrapped_around_gym_make_ends_the_time_feature_at_its_own_limit():
    """TimeLimit(gym.make(id), 7) truncated at 7 steps while state[9] counted to the registered 300."""
    keep_going = {"terminate_on_success": False}
    inner = gym.make(GATHER, max_episode_steps=50, task_options=keep_going)
    for env, steps in ((gym.wrappers.TimeLimit(gym.make(GATHER, task_options=keep_going), 7), 7),
                       (gym.wrappers.TimeLimit(inner, 400), 50),
                       (gym.wrappers.TimeLimit(PanEnv(max_episode_steps=50, task_options=keep_going), 7), 7),
                       (PanEnv(max_episode_steps=50, task_options=keep_going), 50)):
        env.reset(seed=0)
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(np.zeros(3, dtype=np.float32))
        assert truncated and not terminated and obs["state"][9] == 1.0


# --- the episode length --------------------------------------------------------------------------
def _run_to_the_end(env, steps, action):
    env.reset(seed=4)
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(action)
    return obs, terminated, truncated


def test_gym_make_max_episode_steps_reaches_the_time_feature_in_every_mode():
    steps = 100
    action = np.array([0.2, -0.1, 0.0], dtype=np.float32)
    keep_going = {"terminate_on_success": False}  # a tilt may gather the rice: run to the limit
    single, _, truncated = _run_to_the_end(gym.make(GATHER, max_episode_steps=steps, task_options=keep_going),
                                           steps, action)
    assert truncated and single["state"][9] == 1.0
    last = {}
    for mode in ("sync", "async", "vector_entry_point"):
        venv = gym.make_vec(GATHER, num_envs=2, vectorization_mode=mode, max_episode_steps=steps,
                            task_options=keep_going)
        obs, terminated, truncated = _run_to_the_end(venv, steps, np.tile(action, (2, 1)))
        venv.close()
        assert truncated.all() and not terminated.any(), mode
        np.testing.assert_array_equal(obs["state"][:, 9], [1.0, 1.0])
        last[mode] = obs
    for mode in ("async", "vector_entry_point"):
        np.testing.assert_array_equal(last[mode]["state"], last["sync"]["state"])
        np.testing.assert_array_equal(last[mode]["grid"], last["sync"]["grid"])
    np.testing.assert_array_equal(last["sync"]["state"][0], single["state"])


def test_an_unknown_keyword_names_the_env_and_the_keywords_it_takes():
    with pytest.raises(TypeError, match=r"^PanEnv got unexpected keyword argument\(s\) \['foo'\]; allowed: "
                                        r"\['action_mode', 'collapse', .*'render_mode', .*'task', 'task_options', "
                                        r"'transport'\]$"):
        PanEnv(foo=1)
    with pytest.raises(TypeError, match=r"^PanVectorEnv got .*\['reuse_outputs', 'spead'\]; allowed: .*'autoreset"):
        PanVectorEnv(2, spead=1, reuse_outputs=True)  # an internal PanCore argument is not the user's
    with pytest.raises(TypeError, match=r"PanEnv got unexpected keyword argument\(s\) \['foo'\]"):
        gym.make("granular_env/Gather-v1", foo=1)


@pytest.mark.parametrize("seed", ["x", -1, 1.5, [1, -2]])
def test_a_simulator_seed_that_numpy_would_refuse_is_named(seed):
    with pytest.raises(ValueError, match=r"seed must be None, an int >= 0 or a sequence of them \(numpy's "
                                         rf"SeedSequence\), got {re.escape(repr(seed))}$"):
        PanSimulator(Pan.round(10), seed=seed)


def test_a_simulator_takes_what_numpy_seeds_with():
    a, b = (PanSimulator(Pan.round(10), num_envs=2, seed=seed) for seed in ([1, 2], np.int64(7)))
    assert not np.array_equal(a.heights, b.heights)  # both seeded their pours


def test_a_bare_pan_env_honours_its_max_episode_steps():
    env = PanEnv(max_episode_steps=30)
    env.reset(seed=0)
    for k in range(1, 31):
        obs, _, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
        assert truncated == (k == 30) and not terminated
    assert obs["state"][9] == 1.0
    plain = PanEnv()  # without it, the registered TimeLimit truncates (the env never does)
    plain.reset(seed=0)
    assert not any(plain.step(np.zeros(3, np.float32))[3] for _ in range(301))
