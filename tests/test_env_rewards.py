"""No reward is won by a shortcut: for every task, the degenerate policies (zero, uniform
random in either action mode, dump everything, hold at max tilt, flick every step) return
less than a policy that succeeds, and less than any success could.

Returns are compared two ways (granular_env/tasks/base.py's reward design):
- discounted at the task's gamma, the return the agent maximises and the one potential-based
  shaping leaves the ranking of unchanged. The undiscounted sum of gamma-shaping terms adds
  (1 - gamma) x |Phi| a step, which pays a pan held far from its goal a little more than one
  held near it, so it is no ranking of failing policies; and
- undiscounted, against the least a success can collect: success_bonus - spill_penalty x the
  spill the task allows, which no failing episode reaches (its shaping sums to at most
  -Phi(s_0) + (1 - gamma) x T <= 6, its spill term is <= 0).

The reference policy per task is its scripted controller (agents.heuristic.make_heuristic),
which succeeds on every seed here (100 seeded episodes each: Gather 1.00, Spread 0.99, Toss
1.00, Serve 1.00).

A tilting degenerate policy can meet a task for real: holding the max tilt gathers the rice
at that rim (Gather's goal when the bearing is near it), and random tilts spread it now and
then; such episodes are paid as the successes they are, and only failing ones are held to
the success floor.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents.heuristic import make_heuristic
from granular_env import ENV_IDS

SEEDS = (0, 1, 2)
SUCCESS_WITHIN = 60  # steps (2 s): the success the discounted bound is for


REFERENCES = {task: (lambda env, task=task: make_heuristic(task, env))
              for task in ("gather", "spread", "toss", "serve")}


def _constant(action):
    return lambda rng: (lambda obs: np.array(action, np.float32))


DEGENERATE = {  # name: (action_mode, policy made from a seeded generator)
    "zero": ("rates", _constant([0.0, 0.0, 0.0])),
    "random": ("rates", lambda rng: (lambda obs: rng.uniform(-1, 1, 3).astype(np.float32))),
    "random_pose": ("pose", lambda rng: (lambda obs: rng.uniform(-1, 1, 3).astype(np.float32))),
    "dump": ("rates", _constant([1.0, 1.0, -1.0])),  # to the max tilt on both axes and held there
    "hold_max_tilt": ("rates", _constant([1.0, 0.0, -1.0])),  # the far rim at the max tilt, held
    "flick": ("rates", _constant([0.0, 0.0, 1.0])),  # a full flick every step, the pan level
}


def run_episode(task, seed, make_policy, action_mode="rates"):
    """One episode: (undiscounted return, discounted return, success at the end, steps, the
    potential at reset Phi(s_0) = obs state[14] - 1, the task)."""
    env = gym.make(ENV_IDS[task], transport="flow", action_mode=action_mode)
    obs, _ = env.reset(seed=seed)
    task_obj = env.unwrapped.task
    act = make_policy(env)
    phi0 = float(obs["state"][14]) - 1.0
    total, discounted, t, done, info = 0.0, 0.0, 0, False, {}
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs) if callable(act) else act.act(obs))
        total += reward
        discounted += task_obj.gamma ** t * reward
        t += 1
        done = terminated or truncated
    return total, discounted, bool(info["is_success"]), t, phi0, task_obj


def _degenerate_runs(task):
    runs = {}
    for name, (mode, make) in DEGENERATE.items():
        runs[name] = [run_episode(task, seed, lambda env, make=make, seed=seed: make(np.random.default_rng(seed)),
                                  mode) for seed in SEEDS]
    return runs


def _allowed_spill(task_obj):
    """The most a successful episode can have spilled (Gather: what leaves 90% for the disk)."""
    return getattr(task_obj, "max_spill", 1.0 - getattr(task_obj, "success_fraction", 0.0))


@pytest.fixture(scope="module", params=["gather", "spread", "toss", "serve"])
def measured(request):
    return request.param, _degenerate_runs(request.param)


def test_degenerate_policies_score_below_any_success(measured):
    """Every degenerate episode that does not succeed (on Spread, tilting to the max spreads
    the heap below its threshold now and then: a real success, paid as one) returns less than
    the least a success collects: undiscounted, success_bonus - spill_penalty x the allowed
    spill; discounted, -Phi(s_0) + gamma^(k-1) x success_bonus - the same spill cost for a
    success at step k = SUCCESS_WITHIN."""
    task, runs = measured
    for name, episodes in runs.items():
        for seed, (total, discounted, success, _steps, phi0, task_obj) in zip(SEEDS, episodes):
            if success:
                assert task in ("gather", "spread") and name in ("random", "random_pose", "dump", "hold_max_tilt"), \
                    f"{task} {name} seed {seed} succeeded"
                continue
            spill_cost = task_obj.spill_penalty * _allowed_spill(task_obj)
            floor = task_obj.success_bonus - spill_cost
            floor_discounted = -phi0 + task_obj.gamma ** (SUCCESS_WITHIN - 1) * task_obj.success_bonus - spill_cost
            assert total < floor, f"{task} {name} seed {seed}: return {total:.2f} >= a success's {floor:.2f}"
            assert discounted < floor_discounted, \
                f"{task} {name} seed {seed}: discounted {discounted:.3f} >= a success's {floor_discounted:.3f}"


def test_degenerate_policies_score_below_the_reference(measured):
    """The reference (module docstring) succeeds on every seed, and its mean discounted return
    beats each degenerate policy's."""
    task, runs = measured
    if task not in REFERENCES:
        pytest.skip(f"no reference policy succeeds at {task} on the flow transport yet (module docstring)")
    reference = [run_episode(task, seed, REFERENCES[task]) for seed in SEEDS]
    assert all(run[2] for run in reference), f"{task}: the reference failed on a seed: {reference}"
    best = float(np.mean([run[1] for run in reference]))
    for name, episodes in runs.items():
        mean = float(np.mean([run[1] for run in episodes]))
        assert mean < best, f"{task} {name}: discounted return {mean:.3f} >= the reference's {best:.3f}"


def test_sparse_reward_mode_pays_only_the_bonus_and_the_spill():
    env = gym.make(ENV_IDS["serve"], transport="flow", reward_mode="sparse")
    policy = make_heuristic("serve", env)
    obs, _ = env.reset(seed=0)
    done, total, info = False, 0.0, {}
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs))
        assert info["reward_terms"]["progress"] == 0.0
        total += reward
        done = terminated or truncated
    assert info["is_success"] and terminated
    assert total == pytest.approx(10.0 - 10.0 * info["spilled_fraction"])
