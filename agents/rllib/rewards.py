"""SB3's reward scaling on RLlib's EnvRunners: each reward divided by the running standard
deviation of the discounted return, as agents.sb3's train scales them (VecNormalize with
norm_reward=True), with the statistics carried in the run's checkpoints."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from granular_env.checks import is_real

# VecNormalize's defaults (stable_baselines3.common.vec_env.VecNormalize: clip_reward, epsilon)
REWARD_CLIP = 10.0
EPSILON = 1e-8


def check_reward_gamma(value: Any) -> float | None:
    """env_config["normalize_reward"] as the creator reads it: None or False (the raw rewards),
    or the discount in (0, 1] of the return whose running std scales them (ppo_config puts the
    agent's for True); ValueError otherwise."""
    if value is None or value is False:
        return None
    if not is_real(value) or not 0 < value <= 1:
        raise ValueError(
            "env_config: normalize_reward must be None, False or a discount in (0, 1] (ppo_config reads True "
            f"as the agent's discount), got {value!r}"
        )
    return float(value)


class RewardScale:
    """VecNormalize's reward scaling for `num_envs` pans of one env under NEXT_STEP autoreset.

    Each step every live pan's discounted return takes its reward, the running statistics take
    those returns, and the rewards come back divided by sqrt(var + EPSILON) and clipped to
    +-REWARD_CLIP; a pan's return restarts when its episode ends. A pan being reset (it ended
    the step before: its reward is the reset's 0, which RLlib drops) is not live: it is left
    out of both, so the statistics see what VecNormalize's, over envs that reset in the same
    step, would see. The caller (the RunnerEnv) knows which pans are live."""

    def __init__(self, num_envs: int, gamma: float) -> None:
        from stable_baselines3.common.running_mean_std import RunningMeanStd

        self.gamma = gamma
        self.stats = RunningMeanStd(shape=())
        self.returns = np.zeros(num_envs)

    def __call__(self, reward: np.ndarray, live: np.ndarray, ended: np.ndarray) -> np.ndarray:
        """The scaled rewards of one step (`live`: the pans not being reset in it; `ended`: the
        pans whose episodes ended in it)."""
        self.returns[live] = self.returns[live] * self.gamma + reward[live]
        if live.any():
            self.stats.update(self.returns[live])
        scaled = np.clip(reward / np.sqrt(self.stats.var + EPSILON), -REWARD_CLIP, REWARD_CLIP)
        self.returns[ended] = 0.0
        return scaled.astype(np.asarray(reward).dtype, copy=False)

    def restart(self, pans: Any) -> None:
        """The returns of `pans` (an index: the pans the env resets) from zero, the statistics
        kept, as VecNormalize.reset does."""
        self.returns[pans] = 0.0

    def state(self) -> dict[str, float]:
        return {"mean": float(self.stats.mean), "var": float(self.stats.var), "count": float(self.stats.count)}

    def load(self, state: dict) -> None:
        self.stats.mean, self.stats.var = np.float64(state["mean"]), np.float64(state["var"])
        self.stats.count = float(state["count"])


def combined_state(states: Iterable[dict]) -> dict[str, float]:
    """The statistics of several EnvRunners' RewardScales as one (the parallel combination)."""
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    total, combined = RunningMeanStd(epsilon=0.0, shape=()), 0  # no prior: the first state is taken whole
    for state in states:
        total.update_from_moments(np.float64(state["mean"]), np.float64(state["var"]), float(state["count"]))
        combined += 1
    if not combined:
        raise ValueError("combined_state: no statistics to combine")
    return {"mean": float(total.mean), "var": float(total.var), "count": float(total.count)}


def runners_reward_scale(algo: Any) -> dict[str, float] | None:
    """The reward statistics of every sampling EnvRunner of `algo` as one (`combined_state`), or
    None where its envs' rewards are not scaled."""
    from .cluster import foreach_sampling_runner
    from .envs import runner_env_of

    def state(runner: Any) -> dict | None:
        scale = runner_env_of(runner.env).reward_scale
        return None if scale is None else scale.state()

    states = [s for s in foreach_sampling_runner(algo, state) if s is not None]
    return combined_state(states) if states else None


def set_runners_reward_scale(algo: Any, state: dict) -> None:
    """Give every sampling EnvRunner of `algo` the reward statistics `state` (a resumed run's,
    saved in its checkpoint), its count shared among them, so that the next save's combination
    counts each return once; a runner RLlib restarts later begins its own again."""
    from .cluster import foreach_sampling_runner, sampling_runner_count
    from .envs import runner_env_of

    share = {**state, "count": float(state["count"]) / sampling_runner_count(algo)}

    def load(runner: Any) -> None:
        scale = runner_env_of(runner.env).reward_scale
        if scale is not None:
            scale.load(share)

    foreach_sampling_runner(algo, load)
