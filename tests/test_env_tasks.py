"""Each task is solvable by a short scripted controller, not by doing nothing, and keeps its
rewards finite under random actions; reward terms and goals behave as documented."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from granular_env import PanVectorEnv, tasks
from granular_env.tasks import gather


def _rate_towards(sim, desired_pose):
    """Action [pitch rate, roll rate] that moves the pan's pose to `desired_pose` (rad)."""
    return np.clip((np.asarray(desired_pose) - sim.pose[0]) * 30.0 / sim.sim_params.max_tilt_rate, -1.0, 1.0)


SLIDE_TILT = math.radians(22.0)  # above the 19.3 deg friction angle of fried rice on steel


def _slide_towards(sim, target_m, tilt=SLIDE_TILT, brake=2.5, slack=0.01):
    """Tilt towards `target_m` (y, x) m until the rice would coast there, then level to brake
    (kinetic friction on a level pan decelerates by about mu_k g = 2.7 m/s^2)."""
    error = np.asarray(target_m) - sim.centre_of_mass()[0]
    distance = float(np.linalg.norm(error))
    closing = float(sim.velocity[0] @ error) / max(distance, 1e-9)
    coast = closing**2 / (2 * brake) if closing > 0 else 0.0
    return tilt * error / distance if distance - coast > slack else np.zeros(2)


def gather_controller(env, t):
    """Tilt 36 deg towards the goal's bearing: the rice slides to that rim and rests there, a
    wedge held by the wall (region="disk": slide the centre of mass onto the target)."""
    sim, task = env.unwrapped.sim, env.unwrapped.task
    if task.region == "segment":
        pose = math.radians(36.0) * task.target[0]
    else:
        pose = _slide_towards(sim, task.target[0] * sim.pan.radius)
    return np.array([*_rate_towards(sim, pose), -1.0], np.float32)


def spread_controller(env, t):
    """Rock the pan side to side (roll, 40 deg, 24-step period), dying down to level by step 290."""
    sim = env.unwrapped.sim
    amplitude = math.radians(40.0) * max(0.0, 1.0 - t / 290)
    return np.array([*_rate_towards(sim, (0.0, amplitude * math.sin(2 * math.pi * t / 24))), -1.0], np.float32)


def toss_controller(env, t):
    """Slide the rice to the far rim until it rests there (2 deg past the friction angle),
    level, then flick whenever the pan is level, still and nothing is in the air (the rice
    must rest at the rim when it is flicked, or the flick throws it over the wall)."""
    sim = env.unwrapped.sim
    friction = sim.material.friction_angle
    at_rim = t >= 20 or (t >= 6 and np.abs(sim.velocity[0]).max() < 1e-3)
    if not hasattr(env, "_toss_gathered"):
        env._toss_gathered = False
    env._toss_gathered |= at_rim
    pose = (0.0, 0.0) if env._toss_gathered else (friction + math.radians(2.0), 0.0)
    airborne = sim.volumes()["airborne"][0] > 0
    ready = env._toss_gathered and not airborne and np.abs(sim.pose[0]).max() < 0.02
    return np.array([*_rate_towards(sim, pose), 1.0 if ready else -1.0], np.float32)


def serve_controller(env, t):
    """Tilt the far rim 30 deg down over the plate and flick whenever nothing is in the air."""
    sim = env.unwrapped.sim
    plate_angle = env.unwrapped.task.plate_angle
    pose = math.radians(30.0) * np.array([math.sin(plate_angle), math.cos(plate_angle)])
    airborne = sim.volumes()["airborne"][0] > 0
    flick = 1.0 if not airborne and np.abs(sim.pose[0] - pose).max() < 0.02 else -1.0
    return np.array([*_rate_towards(sim, pose), flick], np.float32)


CONTROLLERS = {
    "granular_env/Gather-v1": gather_controller,
    "granular_env/Spread-v1": spread_controller,
    "granular_env/Toss-v1": toss_controller,
    "granular_env/Serve-v1": serve_controller,
}


def run_episode(env_id, seed, controller, **kwargs):
    env = gym.make(env_id, **kwargs)
    env.reset(seed=seed)
    t, done, info, total, terminated = 0, False, {}, 0.0, False
    while not done:
        _, reward, terminated, truncated, info = env.step(controller(env, t))
        total += reward
        done = terminated or truncated
        t += 1
    return info, total, t, terminated


@pytest.mark.parametrize("env_id", list(CONTROLLERS))
def test_scripted_controller_succeeds_on_some_seed(env_id):
    results = []
    for seed in range(4):
        info, total, steps, terminated = run_episode(env_id, seed, CONTROLLERS[env_id])
        results.append(info["is_success"])
        if info["is_success"]:
            break
    assert any(results), f"{env_id}: no success in seeds 0-{len(results) - 1}"
    # the episode ends at the success (nothing in the air), with the bonus
    assert terminated and steps <= gym.spec(env_id).max_episode_steps
    assert info["reward_terms"]["success"] == tasks.DEFAULT_SUCCESS_BONUS and total > 9.0


def test_success_does_not_end_the_episode_without_terminate_on_success():
    env_id = "granular_env/Spread-v1"
    info, total, steps, terminated = run_episode(env_id, 0, CONTROLLERS[env_id],
                                                 task_options={"terminate_on_success": False})
    assert info["is_success"] and not terminated and steps == gym.spec(env_id).max_episode_steps
    # (1 - gamma) x bonus at every step in success: worth the bonus held forever
    assert info["reward_terms"]["success"] == pytest.approx((1 - tasks.DEFAULT_GAMMA) * tasks.DEFAULT_SUCCESS_BONUS)


@pytest.mark.parametrize("env_id", list(CONTROLLERS))
def test_doing_nothing_never_succeeds(env_id):
    num_envs = 16
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point")
    _, info = venv.reset(seed=100)
    assert not info["is_success"].any()
    ever = np.zeros(num_envs, dtype=bool)
    for _ in range(gym.spec(env_id).max_episode_steps):
        _, reward, terminated, truncated, info = venv.step(np.zeros((num_envs, 3), np.float32))
        ever |= info["is_success"]
    assert truncated.all() and not terminated.any()
    assert not ever.any()


@pytest.mark.parametrize("task", ["gather", "spread", "toss", "serve"])
def test_rewards_finite_and_bounded_under_random_actions_for_10000_steps(task):
    num_envs, steps = 100, 100
    venv = PanVectorEnv(num_envs, task=task)
    obs, _ = venv.reset(seed=7)
    rng = np.random.default_rng(7)
    rewards = []
    for _ in range(steps):
        obs, reward, _, _, info = venv.step(rng.uniform(-1, 1, (num_envs, 3)).astype(np.float32))
        rewards.append(reward)
        assert venv.single_observation_space["state"].contains(obs["state"][0])
    rewards = np.array(rewards)
    assert rewards.size == 10_000
    assert np.isfinite(rewards).all()
    # progress in [-gamma, 1] (a potential in [-1, 0]), success in [0, 10], spill in [-10, 0]
    assert rewards.min() >= -11 and rewards.max() <= 11
    volumes = info["volumes"]
    np.testing.assert_allclose(volumes["total"], volumes["initial"], rtol=1e-9)


def test_every_task_reports_a_spill_term_that_penalises_spilling():
    env = gym.make("granular_env/Spread-v1")
    env.reset(seed=0)
    spilled_any = False
    for _ in range(60):  # hard roll and flicks: the rice is thrown over the low wall
        _, reward, _, _, info = env.step(np.array([0.0, 1.0, 1.0], np.float32))
        assert set(info["reward_terms"]) == {"progress", "success", "spill"}
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
        if info["reward_terms"]["spill"] < 0:
            spilled_any = True
    assert spilled_any and info["spilled_fraction"] > 0
    for env_id in ("granular_env/Gather-v1", "granular_env/Toss-v1", "granular_env/Serve-v1"):
        _, info = gym.make(env_id).reset(seed=0)
        assert list(info["reward_terms"]) == ["progress", "success", "spill"]


def test_gather_segment_terms_from_a_known_layout():
    env = gym.make("granular_env/Gather-v1")
    pan = env.unwrapped.sim.pan
    task = env.unwrapped.task
    cx, cy = pan.centre
    r = task.radius_cells
    heights = np.zeros(pan.shape)
    heights[int(cy), int(cx + round(0.5 * r))] = 0.02  # one cell 0.5 radii out along +x: inside
    obs, info = env.reset(seed=0, options={"heights": heights, "target": (0.0, 2.0)})
    assert obs["state"][6:8] == pytest.approx([0.0, 1.0])  # the bearing's rim point
    x = task.grid_x[int(cy), int(cx + round(0.5 * r))]
    assert x >= task.chord and obs["state"][14] == pytest.approx(1.0) and info["is_success"]
    # the same cell seen from the opposite bearing: outside, at x + chord from the segment
    obs, info = env.reset(seed=0, options={"heights": heights, "target": (0.0, -1.0)})
    assert obs["state"][14] == pytest.approx(0.5 * (1 - (x + task.chord) / 2)) and not info["is_success"]
    assert task.goal_channel[0].sum() == np.count_nonzero((-task.grid_x >= task.chord)[pan.inside])


def test_gather_disk_terms_from_a_known_layout():
    env = gym.make("granular_env/Gather-v1", task_options={"region": "disk"})
    pan = env.unwrapped.sim.pan
    task = env.unwrapped.task
    heights = np.zeros(pan.shape)
    cx, cy = pan.centre
    heights[int(cy), int(cx)] = 0.02  # one cell of rice at the pan centre
    obs, info = env.reset(seed=0, options={"heights": heights, "target": (0.0, 0.0)})
    # progress = 0.5 x min(inside / 0.9, 1) + 0.5 x (1 - distance / 2): all inside, at distance 0
    assert obs["state"][14] == pytest.approx(1.0) and obs["state"][15] == 1.0
    assert info["is_success"] and info["reward_terms"] == {"progress": 0.0, "success": 0.0, "spill": 0.0}
    obs, info = env.reset(seed=0, options={"heights": heights, "target": (0.0, 0.3)})
    assert obs["state"][14] == pytest.approx(0.5 + 0.5 * (1 - 0.3 / 2))
    assert task.goal_channel[0].sum() == np.count_nonzero(
        np.hypot(task.grid_y, task.grid_x - 0.3)[pan.inside] <= task.target_radius
    )


@pytest.mark.parametrize("region", ["segment", "disk"])
def test_gather_target_drawn_away_from_the_pour(region):
    env = gym.make("granular_env/Gather-v1", task_options={"region": region})
    task = env.unwrapped.task
    inside = []
    for seed in range(40):
        env.reset(seed=seed)
        heights = env.unwrapped.sim.heights[0]
        inside.append(float((heights * task.goal_channel[0]).sum() / heights.sum()))
        if region == "disk":
            assert np.hypot(*task.target[0]) <= 1 - task.target_radius + 1e-12
        else:
            assert np.hypot(*task.target[0]) == pytest.approx(1.0)  # a bearing's rim point
    inside = np.array(inside)
    assert inside.max() < task.success_fraction  # a redraw that finds no emptier disk keeps the emptiest
    assert np.median(inside) <= task.max_initial_inside


def _numpy_target(task, heights, total, rng):
    """Gather's target draw as the plain numpy pipeline: the reference the compiled draw matches."""
    reach = 1.0 - task.target_radius
    best, best_inside = None, np.inf
    for _ in range(tasks.MAX_TARGET_DRAWS):
        angle = rng.uniform(0.0, 2 * np.pi)
        r = reach * math.sqrt(rng.uniform())
        candidate = np.array([[r * math.sin(angle), r * math.cos(angle)]])
        inside = float((heights * task._regions(candidate)[1][0]).sum() / total)
        if inside < best_inside:
            best, best_inside = candidate[0], inside
        if inside <= task.max_initial_inside:
            break
    return best


@pytest.mark.parametrize("tolerance", [gather.FRACTION_TOLERANCE, 10.0])  # 10: numpy's fraction on every draw
def test_gather_target_draws_are_those_of_the_numpy_pipeline(monkeypatch, tolerance):
    monkeypatch.setattr(gather, "FRACTION_TOLERANCE", tolerance)
    # large pours: many redraws (the disk's: the segment's fractions are numpy's on every draw)
    env = PanVectorEnv(64, task="gather", pour_volume=4e-4, task_options={"region": "disk"})
    task = env.task
    for seed in (0, 1000):
        env.reset(seed=seed)
        heights = env.sim.heights.copy()
        total = np.maximum(heights.sum(axis=(1, 2)), 1e-300)
        for k in range(64):
            fast, reference = np.random.default_rng(seed + k), np.random.default_rng(seed + k)
            target = task._draw_target(heights[k], total[k], fast, 1.0 - task.target_radius)
            np.testing.assert_array_equal(target, _numpy_target(task, heights[k], total[k], reference))
            assert fast.bit_generator.state == reference.bit_generator.state


def test_disk_volume_flags_rice_on_the_disk_rim():
    task = gym.make("granular_env/Gather-v1").unwrapped.task
    heights = np.where(task.inside, 1.0, 0.0)
    y, x = 10, 14  # a pan cell; the disk's rim passes through it
    centre_y, centre_x = task.grid_y[y, x], task.grid_x[y, x] - task.target_radius
    args = (heights, task.grid_y, task.grid_x, task.inside, centre_y, centre_x)
    assert gather._disk_volume(*args, task.target_radius)[1]
    assert not gather._disk_volume(*args, task.target_radius * 0.99)[1]


def test_spread_success_for_an_even_layer_and_its_goal_channel():
    env = gym.make("granular_env/Spread-v1")
    pan = env.unwrapped.sim.pan
    layer = np.where(pan.inside, 0.01, 0.0)
    obs, info = env.reset(seed=0, options={"heights": layer})
    assert obs["state"][14] == pytest.approx(1.0, abs=1e-6)  # progress: CV 0 (up to rounding) is at the threshold
    assert not info["is_success"]  # relative threshold: 0.4 x a CV of 0 is never beaten
    fixed = gym.make("granular_env/Spread-v1", task_options={"cv_threshold": 0.5})
    _, info = fixed.reset(seed=0, options={"heights": layer})
    assert info["is_success"]
    np.testing.assert_allclose(obs["grid"][2][pan.inside], 0.01 / pan.wall_height, rtol=1e-6)
    np.testing.assert_allclose(obs["state"][6:8], [0.0, 0.0], atol=1e-6)  # threshold 0.4 x CV 0, CV 0


def test_spread_goal_state_carries_threshold_and_current_cv():
    env = gym.make("granular_env/Spread-v1")
    obs, _ = env.reset(seed=3)
    task = env.unwrapped.task
    cv0 = task.cv(env.unwrapped.sim)[0]
    np.testing.assert_allclose(obs["state"][6:8], [0.4 * cv0 / 3.0, cv0 / 3.0], rtol=1e-5)
    obs, *_ = env.step(np.array([0.5, -0.3, 0.0], dtype=np.float32))
    np.testing.assert_allclose(obs["state"][6], 0.4 * cv0 / 3.0, rtol=1e-5)
    np.testing.assert_allclose(obs["state"][7], task.cv(env.unwrapped.sim)[0] / 3.0, rtol=1e-5)


def test_serve_goal_points_at_the_plate():
    env = gym.make("granular_env/Serve-v1")
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs["state"][6:8], [1.0, 0.0], atol=1e-6)  # default plate at +y
    sim = env.unwrapped.sim
    assert sim.plate is not None and sim.plate.angle == pytest.approx(math.pi / 2)
    rim = obs["grid"][2]
    rows = np.nonzero(rim)[0]
    assert rim.sum() > 0 and rows.min() > sim.pan.centre[1]  # rim cells on the +y side only
    assert np.all(rim[~sim.pan.wall] == 0)


def test_spread_threshold_is_relative_to_the_pour_by_default():
    env = gym.make("granular_env/Spread-v1")
    env.reset(seed=3)
    task, sim = env.unwrapped.task, env.unwrapped.sim
    assert task.threshold[0] == pytest.approx(0.4 * task.cv(sim)[0])
    assert task.cv(sim)[0] >= 1.0  # a heap, not a layer
    with pytest.raises(ValueError, match=r"cv_ratio must be in \(0, 1\)"):
        gym.make("granular_env/Spread-v1", task_options={"cv_ratio": 1.5})
