"""RLlib's EnvRunners scale rewards as agents.sb3's train does (agents/rllib/rewards.py): the
same numbers as SB3's VecNormalize, a NumPy reference where pans end apart, the unscaled
returns handed to the driver's curve, and the statistics combined over EnvRunners."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.rllib.rewards import EPSILON, REWARD_CLIP, RewardScale, check_reward_gamma, combined_state

PRIOR_COUNT = 1e-4  # SB3's RunningMeanStd starts at mean 0, var 1, count 1e-4


def _vecnormalize_rewards(rewards: np.ndarray, dones: np.ndarray, gamma: float):
    """SB3's own VecNormalize(norm_obs=False, norm_reward=True) over a scripted VecEnv."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize

    steps, num_envs = rewards.shape

    class Scripted(VecEnv):
        def __init__(self):
            super().__init__(num_envs, gym.spaces.Box(-1, 1, (1,)), gym.spaces.Box(-1, 1, (1,)))
            self.t = 0

        def reset(self):
            return np.zeros((num_envs, 1), dtype=np.float32)

        def step_async(self, actions):
            pass

        def step_wait(self):
            t, self.t = self.t, self.t + 1
            return np.zeros((num_envs, 1), np.float32), rewards[t].copy(), dones[t].copy(), [{}] * num_envs

        def close(self):
            pass

        def get_attr(self, name, indices=None):
            return [None] * num_envs

        def set_attr(self, name, value, indices=None):
            pass

        def env_method(self, name, *args, indices=None, **kwargs):
            return [None] * num_envs

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * num_envs

    venv = VecNormalize(Scripted(), norm_obs=False, norm_reward=True, gamma=gamma)
    venv.reset()
    scaled = np.array([venv.step(np.zeros((num_envs, 1)))[1] for _ in range(steps)])
    return scaled, venv.ret_rms


def test_the_scaled_rewards_are_sb3s_vecnormalize_ones():
    """Three episodes that end together in all four pans: VecNormalize sees them back to back
    (same-step reset); the RunnerEnv's envs reset a step later (NEXT_STEP: a step of reward 0
    that RLlib drops), and skipping that step the two agree to float32's rounding (VecNormalize
    hands its rewards on as float32)."""
    rng = np.random.default_rng(3)
    lengths, num_envs, gamma = [5, 7, 4], 4, 0.98
    rewards = rng.normal(0.4, 1.5, (sum(lengths), num_envs))
    dones = np.zeros_like(rewards, dtype=bool)
    dones[np.cumsum(lengths) - 1] = True
    expected, stats = _vecnormalize_rewards(rewards, dones, gamma)

    scale, got, t = RewardScale(num_envs, gamma), [], 0
    for length in lengths:
        for _ in range(length):
            got.append(scale(rewards[t], np.ones(num_envs, dtype=bool), dones[t]))
            t += 1
        resetting = scale(np.zeros(num_envs), np.zeros(num_envs, dtype=bool), np.zeros(num_envs, dtype=bool))
        assert np.all(resetting == 0)  # the reset step's 0 stays 0, and is not counted
    assert expected.dtype == np.float32
    np.testing.assert_allclose(np.array(got), expected, rtol=2e-7, atol=1e-12)
    assert scale.state() == pytest.approx({"mean": stats.mean, "var": stats.var, "count": stats.count}, rel=1e-12)


def test_pans_that_end_apart_match_a_numpy_reference():
    """Pan 0 ends every 4 steps, pan 1 every 6: the statistics are those of every live pan's
    discounted return (with SB3's prior of mean 0, var 1, count 1e-4), each reward divided by
    their std, then clipped."""
    gamma, rng = 0.9, np.random.default_rng(0)
    scale = RewardScale(2, gamma)
    seen, returns, resetting = [], np.zeros(2), np.zeros(2, dtype=bool)
    clipped = 0
    for t in range(120):
        # a late spike outweighs the returns before it enough to be clipped
        reward = np.where(resetting, 0.0, rng.normal(0.0, 1000.0 if t == 110 else 1.0, 2))
        ended = ~resetting & np.array([t % 4 == 2, t % 6 == 4])
        scaled = scale(reward, ~resetting, ended)
        live = ~resetting
        returns[live] = returns[live] * gamma + reward[live]
        seen += returns[live].tolist()
        n, data = len(seen), np.array(seen)
        mean = data.mean() * n / (n + PRIOR_COUNT)
        var = (PRIOR_COUNT + n * data.var() + data.mean() ** 2 * PRIOR_COUNT * n / (n + PRIOR_COUNT)) / (
            n + PRIOR_COUNT
        )
        np.testing.assert_allclose(scaled, np.clip(reward / math.sqrt(var + EPSILON), -REWARD_CLIP, REWARD_CLIP),
                                   rtol=1e-10)  # fmt: skip
        assert scale.state()["mean"] == pytest.approx(mean, rel=1e-10, abs=1e-14)
        returns[ended], resetting = 0.0, ended
        clipped += int(np.sum(np.abs(scaled) == REWARD_CLIP))
    assert clipped >= 1


def test_the_runner_env_scales_the_rewards_and_hands_over_the_raw_returns():
    """The creator with env_config["normalize_reward"]: the same pans unwrapped give the raw
    rewards, scaled as RewardScale scales them, and the episodes handed to the driver carry
    the raw rewards' sums; without the key the rewards are the env's own."""
    from agents.rllib import make_env_creator
    from granular_env import PanVectorEnv

    options = {"num_envs": 2, "max_episode_steps": 6}
    scaled_env = make_env_creator("gather")({**options, "normalize_reward": 0.98})
    plain_env = make_env_creator("gather")(dict(options))
    reference = PanVectorEnv(2, task="gather", max_episode_steps=6)
    for env in (scaled_env, plain_env):
        env.reset(seed=5)
    reference.reset(seed=[10, 11])  # the RunnerEnv seeds pan i with 5 * 2 + i
    mirror, rng, sums, ended_returns = RewardScale(2, 0.98), np.random.default_rng(1), np.zeros(2), []
    differs, resetting = False, np.zeros(2, dtype=bool)
    for _ in range(16):
        actions = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
        _, raw, terminated, truncated, _ = reference.step(actions)
        _, reward, *_ = scaled_env.step(actions)
        _, plain, *_ = plain_env.step(actions)
        ended = terminated | truncated
        np.testing.assert_array_equal(plain, raw)
        differs |= not np.allclose(reward, raw)
        np.testing.assert_allclose(reward, mirror(raw, ~resetting, ended), rtol=1e-6)
        resetting = ended
        sums += raw
        ended_returns += [sums[i] for i in np.nonzero(ended)[0]]
        sums[ended] = 0.0
    assert differs and len(ended_returns) == 4  # both pans, twice (6 steps and a reset step each)
    for env in (scaled_env, plain_env):
        assert [r for _, r in env.take_episodes()] == pytest.approx(ended_returns, rel=1e-6)


@pytest.mark.parametrize("bad", [0, 1.5, -0.5, True, "0.98", math.nan])
def test_a_bad_discount_is_refused_by_name(bad):
    from agents.rllib import make_env_creator

    with pytest.raises(ValueError, match=r"normalize_reward must be None, False or a discount in \(0, 1\] .*, got"):
        check_reward_gamma(bad)
    with pytest.raises(ValueError, match="normalize_reward must be None, False or a discount"):
        make_env_creator("gather")({"num_envs": 1, "normalize_reward": bad})
    assert check_reward_gamma(None) is None and check_reward_gamma(False) is None
    assert check_reward_gamma(np.float32(0.5)) == 0.5


def test_runners_statistics_combine_as_one_stream():
    """Two runners' statistics combined are those of one RunningMeanStd fed both streams (each
    runner's prior of count 1e-4 counting once more: 1e-6 of these means)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    rng = np.random.default_rng(2)
    parts = [rng.normal(1.0, 2.0, 50), rng.normal(-0.5, 0.3, 20)]
    states, whole = [], RunningMeanStd(shape=())
    for part in parts:
        stats = RunningMeanStd(shape=())
        stats.update(part)
        states.append({"mean": stats.mean, "var": stats.var, "count": stats.count})
    whole.update(np.concatenate(parts))
    total = combined_state(states)
    assert total["mean"] == pytest.approx(whole.mean, rel=1e-5)
    assert total["var"] == pytest.approx(whole.var, rel=1e-5)
    assert total["count"] == pytest.approx(70 + 2e-4)
    assert combined_state(states[:1]) == pytest.approx(states[0], rel=1e-15)  # one runner's, as it is
    with pytest.raises(ValueError, match="no statistics to combine"):
        combined_state([])


def test_a_curve_row_reads_the_episodes_the_runners_ended_in_its_iteration():
    """A row's mean return, success rate and count are those of the episodes the RunnerEnvs
    handed over (their raw returns), not RLlib's episode_return_mean (of the scaled rewards)
    or lifetime count; NaN with none."""
    from agents.rllib import result_row

    runners = {"num_env_steps_sampled_lifetime": 64, "episode_return_mean": 1.5, "num_episodes_lifetime": 30}
    row = result_row({"env_runners": runners}, [(True, 9.0), (False, 3.0), (True, 6.0)])
    assert row == pytest.approx((64, 6.0, 2 / 3, 3))
    steps, mean_return, success, episodes = result_row({"env_runners": runners})
    assert (steps, episodes) == (64, 0) and math.isnan(mean_return) and math.isnan(success)


def test_a_reset_restarts_the_returns_of_the_pans_it_resets_and_keeps_the_statistics():
    from agents.rllib import make_env_creator

    env = make_env_creator("gather")({"num_envs": 2, "normalize_reward": 0.98})
    env.reset(seed=0)
    rng = np.random.default_rng(4)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, (2, 3)).astype(np.float32))
    scale = env.reward_scale
    kept_return, stats = scale.returns[1], scale.state()
    assert np.all(scale.returns != 0)
    env.reset(options={"reset_mask": np.array([True, False])})
    assert scale.returns[0] == 0 and scale.returns[1] == kept_return
    env.reset(seed=1)
    assert np.all(scale.returns == 0) and scale.state() == stats


def test_a_resume_shares_the_saved_count_among_the_runners_so_the_next_save_counts_each_return_once():
    """Two EnvRunners restored from one saved state each take half its count: combined again
    (the next checkpoint) they count the saved returns once, not twice."""
    from rllib_stand_ins import stand_in_algo

    from agents.rllib import make_env_creator
    from agents.rllib.rewards import runners_reward_scale, set_runners_reward_scale

    algo = stand_in_algo([make_env_creator("gather")({"num_envs": 1, "normalize_reward": 0.98}) for _ in range(2)])
    set_runners_reward_scale(algo, {"gamma": 0.98, "mean": 0.5, "var": 2.0, "count": 1200.0})
    assert [runner.env.reward_scale.state()["count"] for runner in algo.runners] == [600.0, 600.0]
    assert runners_reward_scale(algo) == pytest.approx({"mean": 0.5, "var": 2.0, "count": 1200.0})
