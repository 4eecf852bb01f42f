"""The Gymnasium API of the envs: both checkers, native vs sync vector envs, determinism,
pickling, and errors for bad input."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import granular_env
from granular_env import PanEnv, PanVectorEnv

IDS = list(granular_env.ENV_IDS.values())

# SB3's checker takes any 3-D Box for an image; the grid is metric heights, not a picture.
SB3_ACCEPTED = (
    "It seems that your observation grid is an image but its `dtype` is (float32)",
    "It seems that your observation space grid is an image but the upper and lower bounds are not in [0, 255]",
    "The minimal resolution for an image is 36x36",
)


def assert_tree_equal(a, b, path="obs"):
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for key in a:
            assert_tree_equal(a[key], b[key], f"{path}[{key!r}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert a.shape == b.shape, path
        for i, (x, y) in enumerate(zip(a, b)):
            if x is None or y is None:
                assert x is None and y is None, f"{path}[{i}]"
            else:
                assert_tree_equal(x, y, f"{path}[{i}]")
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)


@pytest.mark.parametrize("kwargs", [{}, {"render_mode": "rgb_array", "randomize_material": True}])
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_checker_passes_without_warnings(env_id, kwargs):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_checker_passes_in_pose_mode(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, action_mode="pose", transport="flow")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


def test_the_rigid_transport_runs_the_envs_and_the_gather_heuristic_wins_on_it():
    """README, "Speed over fidelity": transport="rigid" through gym.make passes the checker and
    the Gather heuristic succeeds on it (on 30 of 30 seeds there; 5 here)."""
    from gymnasium.utils.env_checker import check_env

    from agents.heuristic import make_heuristic

    env = gym.make("granular_env/Gather-v1", transport="rigid")
    assert env.unwrapped.core.sim.transport == "rigid"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    policy = make_heuristic("gather", env)
    wins = []
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        policy.reset()
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
        wins.append(bool(info["is_success"]))
    assert wins == [True] * 5


@pytest.mark.parametrize("action_mode", ["rates", "pose"])
@pytest.mark.parametrize("env_id", IDS)
def test_sb3_checker_passes_with_only_the_image_warnings(env_id, action_mode):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id, action_mode=action_mode)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, warn=True)
    messages = [str(w.message) for w in caught]
    unexplained = [m for m in messages if not m.startswith(SB3_ACCEPTED)]
    assert unexplained == []
    assert len(messages) == len(SB3_ACCEPTED)


def test_ids_registered_with_both_entry_points_and_lengths():
    expected = {"Gather": 300, "Spread": 300, "Toss": 150, "Serve": 300}
    for name, steps in expected.items():
        spec = gym.spec(f"granular_env/{name}-v1")
        assert spec.max_episode_steps == steps
        assert spec.entry_point == "granular_env.env:PanEnv"
        assert spec.vector_entry_point == "granular_env.vector:PanVectorEnv"


def test_spaces_follow_the_contract():
    env = gym.make("granular_env/Gather-v1")
    H, W = env.unwrapped.sim.pan.shape
    space = env.observation_space
    assert space["grid"].shape == (3, H, W) and space["grid"].dtype == np.float32
    assert space["grid"].low.min() == 0 and space["grid"].high.max() == 4
    assert space["state"].shape == (16,) and space["state"].low.min() == -1 and space["state"].high.max() == 1
    assert env.action_space == gym.spaces.Box(-1, 1, (3,), np.float32)
    obs, info = env.reset(seed=0)
    assert set(info) == {"is_success", "reward_terms", "spilled_fraction", "volumes"}
    pan = env.unwrapped.sim.pan
    np.testing.assert_array_equal(obs["grid"][:, ~pan.inside], 0.0)
    # ch0 is heights / wall height; the Gather goal channel is the target disk
    np.testing.assert_allclose(obs["grid"][0], env.unwrapped.sim.heights[0] / pan.wall_height, rtol=1e-6)
    assert obs["grid"][2].sum() > 0 and set(np.unique(obs["grid"][2])) <= {0.0, 1.0}
    np.testing.assert_allclose(obs["state"][6:8], env.unwrapped.task.target[0], rtol=1e-6)
    assert obs["state"][9] == -1.0


def test_positive_pitch_action_tilts_and_reports_pose_in_state():
    env = gym.make("granular_env/Gather-v1")
    env.reset(seed=0)
    obs, *_ = env.step(np.array([1.0, -0.5, 0.0], np.float32))
    sim = env.unwrapped.sim
    max_tilt, max_rate = sim.sim_params.max_tilt, sim.sim_params.max_tilt_rate
    ctrl_dt = env.unwrapped.core.ctrl_dt
    np.testing.assert_allclose(sim.pose[0], [max_rate * ctrl_dt, -0.5 * max_rate * ctrl_dt], rtol=1e-9)
    np.testing.assert_allclose(obs["state"][0:2], sim.pose[0] / max_tilt, rtol=1e-6)
    np.testing.assert_allclose(obs["state"][2:4], [1.0, -0.5], rtol=1e-6)


def _vector_pair(env_id, num_envs, mode, **kwargs):
    native = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                          autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": mode}, **kwargs)
    return native, sync


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_native_vector_env_agrees_with_sync_step_for_step(mode):
    # Toss: the shortest episodes (150 steps), so the run crosses an autoreset
    native, sync = _vector_pair("granular_env/Toss-v1", 3, mode)
    assert isinstance(native.unwrapped, PanVectorEnv)
    assert native.metadata["autoreset_mode"] == mode
    obs_n, info_n = native.reset(seed=11)
    obs_s, info_s = sync.reset(seed=11)
    assert_tree_equal(obs_n, obs_s)
    assert_tree_equal(info_n, info_s, "info")
    rng = np.random.default_rng(0)
    for t in range(153):
        actions = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        actions[:, 2] = np.where(rng.uniform(size=3) < 0.2, 1.0, -1.0)  # some flicks
        out_n = native.step(actions)
        out_s = sync.step(actions)
        for name, a, b in zip(("obs", "reward", "terminated", "truncated", "info"), out_n, out_s):
            assert_tree_equal(a, b, f"step {t} {name}")
    native.close()
    sync.close()


def test_vector_env_reset_mask_resets_only_selected_envs():
    venv = PanVectorEnv(3, task="gather")
    obs, _ = venv.reset(seed=1)
    for _ in range(3):
        obs, *_ = venv.step(np.tile([0.8, 0.0, 0.0], (3, 1)).astype(np.float32))
    fresh, _ = venv.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(fresh["state"][[0, 2]], obs["state"][[0, 2]])
    assert fresh["state"][1, 9] == -1.0 and fresh["state"][1, 0] == 0.0
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": np.array([1, 0, 1])})
    states = [rng.bit_generator.state for rng in venv.np_random]
    with pytest.raises(ValueError, match=r"^options\['reset_mask'\] must reset at least one env"):
        venv.reset(seed=5, options={"reset_mask": np.zeros(3, dtype=bool)})  # SyncVectorEnv asserts it
    assert [rng.bit_generator.state for rng in venv.np_random] == states


def _rollout(env, seed, steps, vector=False):
    obs, info = env.reset(seed=seed)
    record = [(obs, info)]
    rng = np.random.default_rng(seed)
    shape = (env.num_envs, 3) if vector else (3,)
    for _ in range(steps):
        record.append(env.step(rng.uniform(-1, 1, shape).astype(np.float32)))
    return record


def test_same_seed_same_200_steps_single_env():
    first = _rollout(gym.make("granular_env/Toss-v1"), 5, 200)
    second = _rollout(gym.make("granular_env/Toss-v1"), 5, 200)
    for a, b in zip(first, second):
        for x, y in zip(a, b):
            assert_tree_equal(x, y)


def test_same_seed_same_200_steps_vector_env():
    first = _rollout(PanVectorEnv(4, task="spread"), 3, 200, vector=True)
    second = _rollout(PanVectorEnv(4, task="spread"), 3, 200, vector=True)
    for a, b in zip(first, second):
        for x, y in zip(a, b):
            assert_tree_equal(x, y)


def test_different_seeds_differ():
    a = gym.make("granular_env/Gather-v1").reset(seed=1)[0]
    b = gym.make("granular_env/Gather-v1").reset(seed=2)[0]
    assert not np.array_equal(a["grid"], b["grid"])


@pytest.mark.parametrize("vector", [False, True])
def test_env_pickles_mid_episode_and_continues_identically(vector):
    env = PanVectorEnv(2, task="toss") if vector else gym.make("granular_env/Toss-v1")
    shape = (2, 3) if vector else (3,)
    env.reset(seed=4)
    rng = np.random.default_rng(9)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, shape).astype(np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(30):
        action = rng.uniform(-1, 1, shape).astype(np.float32)
        for x, y in zip(env.step(action), clone.step(action)):
            assert_tree_equal(x, y)


def test_bad_actions_raise_value_error():
    env = gym.make("granular_env/Gather-v1").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(3,\)"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0], np.float32))
    venv = PanVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(2, 3\)"):
        venv.step(np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.array([[0, 0, 0], [0, np.inf, 0]], np.float32))


def test_out_of_range_actions_are_clipped():
    env = gym.make("granular_env/Gather-v1").unwrapped
    env.reset(seed=0)
    obs, *_ = env.step(np.array([5.0, -7.0, -3.0], np.float32))
    np.testing.assert_allclose(obs["state"][2:4], [1.0, -1.0], rtol=1e-6)


def test_any_form_of_the_same_action_gives_the_same_step():
    """float32 and float64 arrays go to the compiled split uncast; lists, ints and strided
    views must step exactly as they do."""
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (40, 3)).astype(np.float32)
    actions[::5, 2] = 1.0  # flicks too
    wide = np.zeros((40, 6), np.float32)
    wide[:, ::2] = actions
    forms = {
        "float32": list(actions),
        "float64": [a.astype(np.float64) for a in actions],
        "list": [a.tolist() for a in actions],
        "strided view": [row[::2] for row in wide],
    }
    runs = {}
    for name, sequence in forms.items():
        env = gym.make("granular_env/Toss-v1")
        env.reset(seed=2)
        runs[name] = [env.step(a) for a in sequence]
    for name, run in runs.items():
        for t, (x, y) in enumerate(zip(runs["float32"], run)):
            for i, (u, v) in enumerate(zip(x, y)):  # obs, reward, terminated, truncated, info
                assert_tree_equal(u, v, f"{name} step {t} item {i}")
    env = gym.make("granular_env/Toss-v1")
    env.reset(seed=2)
    obs, *_ = env.step(np.array([1, -1, 0]))  # an int array is cast
    np.testing.assert_allclose(obs["state"][2:4], [1.0, -1.0], rtol=1e-6)


def test_a_step_with_the_read_out_weights_replaced_reports_the_same_bits():
    """The simulator's step sums the task's weight fields while each pan is in cache; with its
    read-out weights replaced by hand, the task's read-out sums them itself (Task.field_sums).
    Both report the same bits."""
    kept, split = PanEnv(task="gather"), PanEnv(task="gather")
    split.sim.set_readout_weights(split.task.weights.copy())
    rng = np.random.default_rng(4)
    for episode in range(2):
        for env in (kept, split):
            env.reset(seed=episode)
        for _ in range(60):
            action = rng.uniform(-1, 1, 3).astype(np.float32)
            for i, (u, v) in enumerate(zip(kept.step(action), split.step(action))):
                assert_tree_equal(u, v, f"item {i}")


def test_unknown_names_raise_with_the_allowed_values():
    with pytest.raises(ValueError, match=r"task must be one of \['gather', 'serve', 'spread', 'toss'\]"):
        PanEnv(task="stir")
    with pytest.raises(ValueError, match=r"material must be one of \['dry_sand', 'fried_rice', 'stew'\]"):
        gym.make("granular_env/Gather-v1", material="lava")
    # neither a name nor a Material: materials.as_material's TypeError (the env's own check said ValueError)
    with pytest.raises(TypeError, match=r"material must be a Material or one of \['dry_sand', 'fried_rice', 'stew'\]"):
        PanEnv(material=3)
    with pytest.raises(ValueError, match="collapse must be one of"):
        gym.make("granular_env/Gather-v1", collapse="fast")
    with pytest.raises(ValueError, match=r"allowed: \['heights', 'pose', 'target', 'volume'\]"):
        gym.make("granular_env/Gather-v1").reset(seed=0, options={"amount": 1})
    with pytest.raises(ValueError, match=r"allowed: \['heights', 'pose', 'volume'\]"):
        gym.make("granular_env/Spread-v1").reset(seed=0, options={"target": (0, 0)})
    with pytest.raises(ValueError, match="reset_mask"):
        PanVectorEnv(2).reset(seed=0, options={"bogus": 1})
    with pytest.raises(ValueError, match=r"task_options: unknown option\(s\) \['radius'\].*allowed"):
        gym.make("granular_env/Gather-v1", task_options={"radius": 0.5})
    with pytest.raises(ValueError, match="render_mode must be one of"):
        PanEnv(render_mode="ascii")
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        PanVectorEnv(2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match=r"action_mode must be one of \['rates', 'pose'\], got 'angles'"):
        gym.make("granular_env/Gather-v1", action_mode="angles")
    with pytest.raises(ValueError, match=r"action_mode must be one of \['rates', 'pose'\]"):
        PanVectorEnv(2, action_mode=None)
    with pytest.raises(ValueError, match=r"reward_mode must be one of \['dense', 'sparse'\], got 'shaped'"):
        gym.make("granular_env/Serve-v1", reward_mode="shaped")
    with pytest.raises(ValueError, match=r"task_options: unknown option\(s\) \['reward_mode'\]"):
        gym.make("granular_env/Serve-v1", task_options={"reward_mode": "sparse"})


def test_bad_option_values_raise():
    env = gym.make("granular_env/Gather-v1")
    with pytest.raises(ValueError, match=r"non-zero \(y, x\) bearing for region='segment'"):
        env.reset(seed=0, options={"target": (0.0, 0.0)})
    disk = gym.make("granular_env/Gather-v1", task_options={"region": "disk"})
    with pytest.raises(ValueError, match="within 0.400 pan radii"):
        disk.reset(seed=0, options={"target": (0.0, 0.9)})
    with pytest.raises(ValueError, match=r"region must be one of \('segment', 'disk'\), got 'ring'"):
        gym.make("granular_env/Gather-v1", task_options={"region": "ring"})
    with pytest.raises(ValueError, match=r"chord must be a number in \[0, 0.8\] pan radii"):
        gym.make("granular_env/Gather-v1", task_options={"chord": 0.9})
    with pytest.raises(ValueError, match=r"options\['volume'\] must be a volume in \(0, 0.009718458\] m\^3"):
        env.reset(seed=0, options={"volume": -1.0})
    with pytest.raises(ValueError, match="target_radius must be"):
        gym.make("granular_env/Gather-v1", task_options={"target_radius": 2.0})
    with pytest.raises(ValueError, match=r"flick_threshold must be a number in \[0, 1\)"):
        gym.make("granular_env/Toss-v1", flick_threshold=1.0)
    with pytest.raises(ValueError, match=r"gamma must be a number in \(0, 1\]"):
        gym.make("granular_env/Toss-v1", task_options={"gamma": 0.0})
    with pytest.raises(ValueError, match="success_bonus must be a number"):
        gym.make("granular_env/Toss-v1", task_options={"success_bonus": -1})
    with pytest.raises(ValueError, match="terminate_on_success must be a bool"):
        gym.make("granular_env/Toss-v1", task_options={"terminate_on_success": 1})


def test_reset_options_set_volume_target_and_heights():
    env = gym.make("granular_env/Gather-v1")
    obs, info = env.reset(seed=0, options={"volume": 2e-4, "target": (0.3, -0.4)})
    assert info["volumes"]["initial"] == pytest.approx(2e-4)
    np.testing.assert_allclose(env.unwrapped.task.target[0], [0.6, -0.8])  # the bearing's rim point
    np.testing.assert_allclose(obs["state"][6:8], [0.6, -0.8], rtol=1e-6)
    task = env.unwrapped.task
    beyond = (task.grid_y * 0.6 - task.grid_x * 0.8 >= 0.3) & task.inside  # the 0.3 chord's segment
    np.testing.assert_array_equal(obs["grid"][2] > 0, beyond)
    disk = gym.make("granular_env/Gather-v1", task_options={"region": "disk"})
    disk.reset(seed=0, options={"target": (0.1, -0.2)})
    np.testing.assert_allclose(disk.unwrapped.task.target[0], [0.1, -0.2])
    pan = env.unwrapped.sim.pan
    layer = np.where(pan.inside, 0.01, 0.0)
    obs, info = env.reset(seed=0, options={"heights": layer})
    assert info["volumes"]["initial"] == pytest.approx(0.01 * pan.area)
    np.testing.assert_allclose(obs["grid"][0][pan.inside], 0.01 / pan.wall_height, rtol=1e-6)


def test_material_randomisation_is_opt_in_and_seeded():
    plain = gym.make("granular_env/Gather-v1")
    plain.reset(seed=0)
    assert plain.unwrapped.sim.materials[0] == granular_env.MATERIALS["fried_rice"]
    env = gym.make("granular_env/Gather-v1", randomize_material=True)
    env.reset(seed=0)
    first = env.unwrapped.sim.materials[0]
    env.reset(seed=0)
    assert env.unwrapped.sim.materials[0] == first
    env.reset(seed=1)
    assert env.unwrapped.sim.materials[0] != first
    base = granular_env.MATERIALS["fried_rice"]
    assert 0.85 * base.angle_of_repose <= first.angle_of_repose <= 1.15 * base.angle_of_repose
    assert first.kinetic_friction / first.static_friction == pytest.approx(base.kinetic_friction / base.static_friction)


def test_options_reach_the_simulator():
    env = gym.make("granular_env/Spread-v1", material="dry_sand", radius_cells=13, collapse="legacy")
    env.reset(seed=0)
    sim = env.unwrapped.sim
    assert sim.material.name == "dry_sand" and sim.pan.num_cells == 529 and sim.collapse == "legacy"
    assert env.observation_space["grid"].shape == (3, *sim.pan.shape)


def test_pose_mode_reaches_the_target_tilt_at_most_at_the_max_rate():
    env = gym.make("granular_env/Gather-v1", action_mode="pose").unwrapped
    env.reset(seed=0)
    sim, core = env.sim, env.core
    max_tilt, step = sim.sim_params.max_tilt, sim.sim_params.max_tilt_rate * core.ctrl_dt
    target = np.array([0.5, -0.25]) * max_tilt  # 20 deg and -10 deg: 3.3 and 1.7 steps of pi / 30 rad
    poses = []
    for _ in range(5):
        obs, *_ = env.step(np.array([0.5, -0.25, 0.0], np.float32))
        poses.append(sim.pose[0].copy())
    np.testing.assert_allclose(poses[0], [step, -step], rtol=1e-9)  # both axes at the max rate
    np.testing.assert_allclose(poses[1], [2 * step, target[1]], rtol=1e-9)  # roll arrives, pitch goes on
    np.testing.assert_allclose(poses[3], target, rtol=1e-9)
    np.testing.assert_allclose(poses[4], target, rtol=1e-9)  # and is held
    np.testing.assert_allclose(obs["state"][0:2], [0.5, -0.25], rtol=1e-6)
    np.testing.assert_allclose(obs["state"][2:4], [0.0, 0.0], atol=1e-6)
    obs, *_ = env.step(np.array([0.0, 0.0, 0.0], np.float32))  # zero: back towards level
    np.testing.assert_allclose(sim.pose[0], [target[0] - step, target[1] + step], atol=1e-12)


def test_flick_only_above_the_threshold_with_the_strength_above_it():
    from granular_env.actions import FLICK_THRESHOLD, flick_action

    core = PanVectorEnv(4, task="toss").core
    core.check_actions(np.array([[0, 0, 0.0], [0, 0, FLICK_THRESHOLD], [0, 0, 0.75], [0, 0, 1.0]]))
    np.testing.assert_allclose(core._flick, [0.0, 0.0, (0.75 - FLICK_THRESHOLD) / (1 - FLICK_THRESHOLD), 1.0])
    assert flick_action(0.0) <= FLICK_THRESHOLD and flick_action(1.0) == 1.0
    core.check_actions(np.array([[0, 0, flick_action(s)] for s in (0.0, 0.2, 0.5, 1.0)]))
    np.testing.assert_allclose(core._flick, [0.0, 0.2, 0.5, 1.0])
    old = PanVectorEnv(1, task="toss", flick_threshold=0.0).core  # the mapping before the threshold
    old.check_actions(np.array([[0, 0, 0.3]]))
    np.testing.assert_allclose(old._flick, [0.3])
    env = gym.make("granular_env/Toss-v1")
    env.reset(seed=0)
    for _ in range(10):  # the noise an exploring policy makes around 0 does not flick
        _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.45], np.float32))
    assert info["volumes"]["launched"] == 0.0
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 1.0], np.float32))
    assert info["volumes"]["launched"] > 0.0


def test_native_vector_env_agrees_with_sync_in_pose_mode():
    native, sync = _vector_pair("granular_env/Serve-v1", 2, AutoresetMode.NEXT_STEP, action_mode="pose",
                                transport="flow")
    obs_n, _ = native.reset(seed=5)
    obs_s, _ = sync.reset(seed=5)
    assert_tree_equal(obs_n, obs_s)
    rng = np.random.default_rng(1)
    for t in range(40):
        actions = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
        for name, a, b in zip(("obs", "reward", "terminated", "truncated", "info"), native.step(actions),
                              sync.step(actions)):
            assert_tree_equal(a, b, f"step {t} {name}")


def test_state_extras_carry_what_success_depends_on():
    """state[10:16]: spilled fraction, spilled / the task's spill limit, landed, plate, progress,
    success (granular_env/observation.py's OBS_STATE); the first ten entries keep their places."""
    env = gym.make("granular_env/Serve-v1", transport="flow")
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (16,) and obs["state"][10:14].tolist() == [0.0, 0.0, 0.0, 0.0]
    pose = np.radians(30.0)
    for t in range(60):  # tilt the far rim down over the plate and flick: rice lands, spills, plates
        rate = np.clip((pose - env.unwrapped.sim.pose[0, 0]) * 30 / np.pi, -1, 1)
        obs, _, terminated, _, info = env.step(np.array([rate, 0.0, 1.0 if t % 6 == 5 else -1.0], np.float32))
    volumes = info["volumes"]
    fractions = {k: volumes[k] / volumes["initial"] for k in ("spilled", "landed", "plate")}
    assert fractions["plate"] > 0 and fractions["spilled"] > 0
    state = obs["state"]
    np.testing.assert_allclose(state[10], fractions["spilled"], rtol=1e-5)
    np.testing.assert_allclose(state[11], min(fractions["spilled"] / 0.05, 1.0), rtol=1e-5)
    np.testing.assert_allclose(state[12], min(fractions["landed"], 1.0), rtol=1e-5)
    np.testing.assert_allclose(state[13], fractions["plate"], rtol=1e-5)
    assert 0.0 < state[14] <= 1.0 and state[15] == float(info["is_success"])
    np.testing.assert_allclose(state[8], volumes["airborne"] / volumes["initial"], rtol=1e-5, atol=1e-7)
