"""Agents: the SB3 VecEnv adapter's contract, truncation bootstrapping, a PPO smoke run that
saves and reloads, reproducible evaluation, and the scripted controllers' success."""

from __future__ import annotations

import re

import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit

pytest.importorskip("stable_baselines3")
from stable_baselines3.common.monitor import Monitor  # noqa: E402

from agents.heuristic import RandomPolicy, ZeroPolicy, make_heuristic  # noqa: E402
from agents.sb3 import (  # noqa: E402
    PanSB3VecEnv,
    SB3Policy,
    evaluate,
    markdown_table,
    policy_kwargs,
    pretrain_from_policy,
    run_episodes,
    train,
    wilson_interval,
)
from granular_env.env import STATE_SIZE  # noqa: E402

SHORT = 5  # control steps per episode in the adapter tests


def _adapter(num_envs=3, seed=0, task="gather"):
    return PanSB3VecEnv(task, num_envs=num_envs, seed=seed, max_episode_steps=SHORT)


# --- the adapter -------------------------------------------------------------------------
def test_adapter_reset_and_step_shapes():
    venv = _adapter()
    obs = venv.reset()
    assert set(obs) == {"grid", "state"}
    assert obs["grid"].shape == (3, *venv.observation_space["grid"].shape)
    assert obs["state"].shape == (3, STATE_SIZE)
    assert venv.observation_space.contains({k: v[0] for k, v in obs.items()})
    obs, rewards, dones, infos = venv.step(np.zeros((3, 3), dtype=np.float32))
    assert rewards.shape == (3,) and dones.shape == (3,) and dones.dtype == bool
    assert isinstance(infos, list) and len(infos) == 3
    assert all(info["TimeLimit.truncated"] is False for info in infos)
    assert all("is_success" in info and "reward_terms" in info for info in infos)
    assert len(venv.reset_infos) == 3


def test_adapter_resets_in_the_same_step_with_terminal_observation():
    venv = _adapter()
    venv.reset()
    for step in range(SHORT):
        obs, rewards, dones, infos = venv.step(np.zeros((3, 3), dtype=np.float32))
        assert dones.all() == (step == SHORT - 1)
    for info, first in zip(infos, obs["state"]):
        assert info["TimeLimit.truncated"] is True
        terminal = info["terminal_observation"]
        assert terminal["state"][9] == pytest.approx(1.0)  # the last step of the old episode
        assert first[9] == pytest.approx(-1.0)  # obs is already the new episode's first
    # the next step continues the new episodes normally
    _, _, dones, infos = venv.step(np.zeros((3, 3), dtype=np.float32))
    assert not dones.any() and all("terminal_observation" not in i for i in infos)


def test_adapter_seeding_is_reproducible_and_distinct():
    a, b, c = _adapter(seed=7), _adapter(seed=7), _adapter(seed=8)
    obs_a, obs_b, obs_c = a.reset(), b.reset(), c.reset()
    np.testing.assert_array_equal(obs_a["grid"], obs_b["grid"])
    assert not np.array_equal(obs_a["grid"], obs_c["grid"])
    assert a.seed(3) == [3, 4, 5]
    again = a.reset()
    b.seed(3)
    np.testing.assert_array_equal(again["grid"], b.reset()["grid"])
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
    actions[:, 2] = 0.0
    out_a, out_b = a.step(actions), b.step(actions)
    np.testing.assert_array_equal(out_a[0]["grid"], out_b[0]["grid"])
    np.testing.assert_array_equal(out_a[1], out_b[1])


def test_adapter_get_attr_set_attr_env_method():
    venv = _adapter()
    venv.reset()
    assert venv.get_attr("task_name") == ["gather"] * 3
    assert venv.get_attr("_max_episode_steps", indices=[0, 2]) == [SHORT, SHORT]
    assert venv.get_attr("render_mode", indices=1) == [None]
    venv.set_attr("custom_flag", 5)
    assert venv.get_attr("custom_flag") == [5, 5, 5]
    assert venv.env_is_wrapped(Monitor) == [False] * 3  # as DummyVecEnv's over gym.make: no Monitor,
    assert venv.env_is_wrapped(TimeLimit) == [True] * 3  # but the time limit (test_sb3_vec_env.py)
    frames_free = venv.env_method("close", indices=[0, 1])
    assert frames_free == [None, None]
    with pytest.raises(AttributeError):
        venv.get_attr("no_such_attribute")


def test_adapter_rejects_unknown_task():
    with pytest.raises(ValueError, match="task must be one of"):
        PanSB3VecEnv("juggle", num_envs=2)


def test_truncation_bootstraps_with_the_terminal_value():
    """SB3 adds gamma * V(terminal_observation) to the reward of a truncated step."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from agents.sb3 import policy_kwargs

    venv = _adapter(num_envs=2, seed=1)
    model = PPO("MultiInputPolicy", venv, n_steps=SHORT, batch_size=SHORT * 2, n_epochs=1, gamma=0.9, seed=0,
                policy_kwargs=policy_kwargs())

    class Spy(BaseCallback):
        def _on_step(self):
            self.rewards = np.array(self.locals["rewards"], copy=True)
            self.infos = self.locals["infos"]
            return True

    spy = Spy()
    model._setup_learn(SHORT * 2, callback=None)
    spy.init_callback(model)
    model.collect_rollouts(model.env, spy, model.rollout_buffer, n_rollout_steps=SHORT)
    raw = spy.rewards  # the last step's rewards as the env returned them (the episodes end there)
    assert all(info["TimeLimit.truncated"] for info in spy.infos)
    terminal = {k: np.stack([info["terminal_observation"][k] for info in spy.infos]) for k in ("grid", "state")}
    with torch.no_grad():
        obs_tensor, _ = model.policy.obs_to_tensor(terminal)
        values = model.policy.predict_values(obs_tensor).numpy().ravel()
    stored = model.rollout_buffer.rewards[-1]
    np.testing.assert_allclose(stored, raw + 0.9 * values, rtol=1e-5, atol=1e-6)


# --- train, save, reload ---------------------------------------------------------------------
def test_ppo_smoke_run_saves_and_reloads_to_the_same_actions(tmp_path):
    model, run_dir = train("gather", "ppo", 2_000, seed=0, num_envs=4, run_dir=tmp_path / "run",
                           checkpoint_freq=1_000, tensorboard=False, video=False,
                           hyperparameters={"n_steps": 125, "batch_size": 100, "n_epochs": 1})
    assert model.num_timesteps >= 2_000
    for name in ("model.zip", "curve.csv", "train.txt"):
        assert (run_dir / name).exists(), name
    assert list((run_dir / "checkpoints").glob("model_*_steps.zip"))
    venv = _adapter(num_envs=4, seed=5)
    obs = venv.reset()
    for _ in range(3):
        obs, *_ = venv.step(np.random.default_rng(0).uniform(-1, 1, (4, 3)).astype(np.float32) * [1, 1, 0])
    reloaded = SB3Policy.load(run_dir / "model.zip")
    np.testing.assert_array_equal(SB3Policy(model).act(obs), reloaded.act(obs))
    single = {k: v[0] for k, v in obs.items()}
    np.testing.assert_allclose(reloaded.act(single), reloaded.act(obs)[0], atol=1e-6)  # batch vs single matmul


def test_warm_start_moves_the_policy_mean_towards_the_heuristic():
    from stable_baselines3 import PPO

    task = "spread"
    teacher = make_heuristic(task)
    model = PPO("MultiInputPolicy", _adapter(num_envs=4, task=task), seed=0, n_steps=16, batch_size=32,
                policy_kwargs=policy_kwargs())
    venv = PanSB3VecEnv(task, num_envs=8, seed=123)
    obs = venv.reset()
    teacher.reset()
    for _ in range(5):
        obs, *_ = venv.step(teacher.act(obs))
    target = teacher.act(obs)[:, :2]  # tilt rates; the flick is taught as -1 when 0

    def error():
        return float(np.mean((SB3Policy(model).act(obs)[:, :2] - target) ** 2))

    before = error()
    stats = pretrain_from_policy(model, make_heuristic(task), task, samples=768, iterations=2, num_envs=16,
                                 epochs=12, batch_size=64, seed=7, log_std=-1.5)
    assert stats["samples"] == 768 and len(stats["mse"]) == 2
    assert stats["mse"][-1] < stats["mse"][0]
    assert error() < 0.6 * before
    np.testing.assert_allclose(model.policy.log_std.detach().numpy(), -1.5)
    with pytest.raises(ValueError, match="warm_start"):
        train("gather", "sac", 10, run_dir=None, warm_start="heuristic")


def test_train_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="algo must be one of"):
        train("gather", "dqn", 10, run_dir=tmp_path)
    with pytest.raises(ValueError, match="task must be one of"):
        train("juggle", "ppo", 10, run_dir=tmp_path)
    with pytest.raises(ValueError, match="timesteps must be an int >= 1"):
        train("gather", "ppo", 0, run_dir=tmp_path)


# --- evaluate ------------------------------------------------------------------------------
def test_evaluate_table_is_reproducible_on_a_fixed_seed():
    def table():
        rows = {
            "random": evaluate(RandomPolicy(3), "gather", episodes=6, seed=11, num_envs=3, max_episode_steps=20),
            "heuristic": evaluate(make_heuristic("gather"), "gather", episodes=6, seed=11, num_envs=3,
                                  max_episode_steps=20),
        }
        return markdown_table(rows, "gather")

    first, second = table(), table()
    assert first == second
    assert first.count("\n") == 3 and "| gather | random |" in first


def test_run_episodes_seeds_each_episode_by_its_index():
    """Episode k uses seed + k whatever the batch size."""
    one_batch = run_episodes(ZeroPolicy(), "gather", episodes=4, seed=2, num_envs=4, max_episode_steps=3)
    two_batches = run_episodes(ZeroPolicy(), "gather", episodes=4, seed=2, num_envs=2, max_episode_steps=3)
    np.testing.assert_allclose(one_batch["return"], two_batches["return"])
    assert (one_batch["length"] == 3).all()


def test_evaluate_rejects_bad_input():
    with pytest.raises(ValueError, match="episodes must be an int >= 1"):
        evaluate(ZeroPolicy(), "gather", episodes=0)
    with pytest.raises(TypeError, match="act"):
        evaluate(object(), "gather", episodes=1)
    with pytest.raises(ValueError, match="task must be one of"):
        evaluate(ZeroPolicy(), "juggle", episodes=1)


def test_wilson_interval_known_values():
    low, high = wilson_interval(50, 100)
    assert low == pytest.approx(0.4038, abs=1e-3) and high == pytest.approx(0.5962, abs=1e-3)
    low, high = wilson_interval(0, 100)
    assert low == 0.0 and high == pytest.approx(0.0370, abs=1e-3)
    with pytest.raises(ValueError, match="n must be > 0"):
        wilson_interval(0, 0)


def test_mean_interval_known_values_and_a_fraction_kept_in_its_range():
    from agents.sb3.evaluation import mean_interval

    # 1 spill of 0.5 in 10 episodes: mean 0.05, sd 0.1581, half-width 1.96 x 0.05 = 0.098
    mean, low, high = mean_interval(np.array([0.5] + [0.0] * 9))
    assert mean == pytest.approx(0.05)
    assert low == pytest.approx(-0.048, abs=1e-3) and high == pytest.approx(0.148, abs=1e-3)
    assert mean_interval(np.array([0.5] + [0.0] * 9), bounds=(0.0, 1.0))[1:] == (0.0, pytest.approx(0.148, abs=1e-3))


# --- the scripted controllers --------------------------------------------------------------
# 100 seeds (10000-10099) measured on the flow (2026-12-25): gather 0.97, spread 0.99, toss
# 1.00, serve 0.99. Under the rigid body (its jam holding the rice piled onto its pile,
# 2026-12-25): the segment Gather 1.00; v0's disk Gather 0.91 (0.77 before; 0.00 under the
# flow: a slid heap spreads); v0's Spread (cv_ratio 0.8) 0.99
V0_GATHER = {"transport": "rigid", "task_options": {"region": "disk"}}
V0_SPREAD = {"transport": "rigid", "task_options": {"cv_ratio": 0.8}}


@pytest.mark.parametrize("task, env_kwargs, floor", [
    ("gather", {}, 0.8), ("spread", {}, 0.8), ("toss", {}, 0.8), ("serve", {}, 0.8),
    ("gather", {"transport": "rigid"}, 0.8), ("gather", V0_GATHER, 0.6), ("spread", V0_SPREAD, 0.8),
], ids=["gather", "spread", "toss", "serve", "gather-rigid", "gather-rigid-disk", "spread-rigid-0.8"])
def test_heuristic_succeeds_on_most_of_20_seeds(task, env_kwargs, floor):
    from granular_env.env import PanCore

    policy = make_heuristic(task, PanCore(1, task=task, **env_kwargs))
    runs = run_episodes(policy, task, episodes=20, seed=100, num_envs=20, **env_kwargs)
    assert runs["success"].mean() >= floor, runs["success"]
    assert runs["spilled"].mean() < 0.05


def test_heuristic_beats_doing_nothing_on_gather():
    zero = run_episodes(ZeroPolicy(), "gather", episodes=10, seed=100, num_envs=10)
    assert zero["success"].mean() < 0.2


def test_controllers_accept_single_and_batched_obs():
    import gymnasium as gym

    import granular_env  # noqa: F401

    env = gym.make("granular_env/Gather-v1")
    obs, _ = env.reset(seed=0)
    for policy in (make_heuristic("gather", env), make_heuristic("spread"), make_heuristic("toss"),
                   make_heuristic("serve"), ZeroPolicy(), RandomPolicy(0)):
        single = policy.act(obs)
        assert single.shape == (3,) and single.dtype == np.float32
        assert env.action_space.contains(single)
        batched = policy.act({k: np.stack([v, v]) for k, v in obs.items()})
        assert batched.shape == (2, 3)
    with pytest.raises(ValueError, match="task must be one of"):
        make_heuristic("juggle")
    with pytest.raises(TypeError, match="observation dict"):
        ZeroPolicy().act(np.zeros(3))
    with pytest.raises(ValueError, match=r"obs\['grid'\] must be"):
        ZeroPolicy().act({"grid": np.zeros((3, 4)), "state": np.zeros(10)})


def test_the_extractor_pools_any_grid_and_names_a_bad_pool():
    import torch

    from agents.sb3 import PanFeaturesExtractor
    from agents.sb3.extractor import block_mean

    grid = torch.arange(2 * 1 * 5 * 5, dtype=torch.float32).reshape(2, 1, 5, 5)
    pooled = block_mean(grid, 2)
    assert pooled.shape == (2, 1, 3, 3)
    assert float(pooled[0, 0, 0, 0]) == (0 + 1 + 5 + 6) / 4  # a whole block
    assert float(pooled[0, 0, 2, 2]) == 24 / 4  # the far corner: one cell and three padded zeros
    for radius in (10, 13):
        venv = PanSB3VecEnv("gather", num_envs=1, radius_cells=radius)
        features = PanFeaturesExtractor(venv.observation_space)
        obs = {k: torch.as_tensor(v) for k, v in venv.reset().items()}
        assert features(obs).shape == (1, 128)
    for bad in (0, 2.5, "2", True):
        with pytest.raises(ValueError, match=f"pool must be an int >= 1 .*, got {bad!r}"):
            PanFeaturesExtractor(venv.observation_space, pool=bad)


def test_the_default_grid_layer_is_linear_and_the_convolutions_run_channels_last_to_the_same_result():
    """By default no convolution: one linear layer over the 2 x 2-averaged grid (3 x 12 x 12 on
    the default 23 x 23 grid). With `channels`, the convolutions take a channels-last input
    (oneDNN's faster backward); their features equal the same modules on the plain layout."""
    import torch
    from torch import nn

    from agents.sb3 import PanFeaturesExtractor
    from agents.sb3.extractor import block_mean

    venv = PanSB3VecEnv("gather", num_envs=3, seed=0)
    obs = {k: torch.as_tensor(v) for k, v in venv.reset().items()}
    linear = PanFeaturesExtractor(venv.observation_space)
    assert not any(isinstance(m, nn.Conv2d) for m in linear.modules())
    assert linear.grid_head[0].in_features == 3 * 12 * 12
    expected = linear.grid_head(block_mean(obs["grid"], 2).flatten(1))
    torch.testing.assert_close(linear.grid_head(linear.cnn(block_mean(obs["grid"], 2))), expected)
    convolved = PanFeaturesExtractor(venv.observation_space, channels=(16, 32))
    assert [m.out_channels for m in convolved.modules() if isinstance(m, nn.Conv2d)] == [16, 32]
    seen = []
    convolved.cnn.register_forward_hook(lambda module, inputs, output: seen.append((inputs[0], output)))
    with torch.no_grad():
        assert convolved(obs).shape == (3, 128)
        plain = torch.cat([block_mean(obs["grid"], 2), convolved.pooled_coords.expand(3, -1, -1, -1)], 1)
        assert plain.is_contiguous() and seen[0][0].is_contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(seen[0][0], plain)
        torch.testing.assert_close(seen[0][1], convolved.cnn(plain), rtol=1e-5, atol=1e-6)
    for bad in ((0, 8), (8.0,), "16", None, (True,)):
        message = r"channels must be a list or tuple of ints >= 1 .*, got " + re.escape(repr(bad))
        with pytest.raises(ValueError, match=message):
            PanFeaturesExtractor(venv.observation_space, channels=bad)


def test_training_builds_each_tasks_extractor_from_the_file():
    """agents/hyperparameters.toml's [extractor] tables: the linear grid layer for Gather, the
    pooled convolutions for Toss."""
    from torch import nn

    from agents.sb3.training import _make_model

    for task, widths in (("gather", []), ("toss", [16, 32])):
        params = {"n_steps": SHORT, "batch_size": 2 * SHORT}
        model = _make_model("ppo", task, _adapter(num_envs=2, task=task), 0, "cpu", None, 0, None, params, {})
        convs = [m.out_channels for m in model.policy.features_extractor.modules() if isinstance(m, nn.Conv2d)]
        assert convs == widths


def test_policy_kwargs_give_sb3s_adam_settings_fused_and_name_a_bad_algo():
    """PPO keeps SB3's own eps 1e-5 and SAC torch's default; both run Adam fused. A fused step
    is the same update as the one-op-at-a-time step, to float rounding."""
    import torch
    from stable_baselines3 import PPO

    from agents.sb3 import policy_kwargs

    assert policy_kwargs()["optimizer_kwargs"] == {"eps": 1e-5, "fused": True}
    assert policy_kwargs(log_std_init=None, algo="sac")["optimizer_kwargs"] == {"fused": True}
    with pytest.raises(ValueError, match="algo must be 'ppo' or 'sac', got 'dqn'"):
        policy_kwargs(algo="dqn")
    fused = PPO("MultiInputPolicy", _adapter(num_envs=2), n_steps=SHORT, batch_size=SHORT * 2, n_epochs=1, seed=0,
                policy_kwargs=policy_kwargs())
    group = fused.policy.optimizer.param_groups[0]
    assert group["fused"] and group["eps"] == 1e-5
    # the same steps as SB3's default Adam on the policy's own parameters and one set of gradients
    params = [[p.detach().clone().requires_grad_() for p in fused.policy.parameters()] for _ in range(2)]
    optimizers = [torch.optim.Adam(params[0], lr=3e-4, eps=1e-5, fused=True)]
    optimizers.append(torch.optim.Adam(params[1], lr=3e-4, eps=1e-5))
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        grads = [torch.randn(p.shape, generator=generator) for p in params[0]]
        for copies, optimizer in zip(params, optimizers):
            for p, g in zip(copies, grads):
                p.grad = g.clone()
            optimizer.step()
    for a, b in zip(*params):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_the_evaluator_runs_every_policy_in_the_action_mode_it_is_given(monkeypatch):
    """A model trained on target poses is scored on target poses (`--action-mode pose`): the
    scripted controller steers in either mode, and the same actions read as rates or as poses
    are different policies."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from evaluate import evaluate_table, main, make_policy

    _, heuristic, mode = make_policy("heuristic", "gather", 0, action_mode="pose")
    assert heuristic.action_mode == mode == "pose"
    rates = evaluate_table("gather", ["heuristic"], episodes=4, seed=10, num_envs=4)
    pose = evaluate_table("gather", ["heuristic"], episodes=4, seed=10, num_envs=4, action_mode="pose")
    assert "| gather | heuristic [pose] | 1.00" in pose and "| gather | heuristic | 1.00" in rates
    assert evaluate_table("gather", ["random"], episodes=4, seed=10, num_envs=4, action_mode="pose") != \
        evaluate_table("gather", ["random"], episodes=4, seed=10, num_envs=4)  # fmt: skip
    with pytest.raises(SystemExit):
        main(["--action-mode", "torque", "--episodes", "1"])
    twice = evaluate_table("gather", ["zero", "zero"], episodes=2, seed=10, num_envs=2)
    assert "| gather | zero |" in twice and "| gather | zero (zero) |" in twice  # two rows, not one over the other
    import agents.sb3

    ran = []
    monkeypatch.setattr(agents.sb3, "evaluate", lambda *args, **kwargs: ran.append(args))
    with pytest.raises(ValueError, match="policy must be one of"):
        evaluate_table("gather", ["zero", "no/such/model.zip"], episodes=2, seed=10, num_envs=2)
    assert ran == []  # a bad policy is refused before any policy has run
