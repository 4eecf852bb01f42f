"""Stored trajectories pin the behaviour (made by scripts/make_golden.py, which describes the
scenarios). tests/data/golden_trajectory.npz, the simulator: a fresh run of the same commands
from the same start, with transport="flow" and with transport="rigid" named explicitly, must
give the same volumes, poses, velocities, tracer totals and, every 20th step, height and tracer
fields. tests/data/golden_envs.npz, the tasks: a fresh run of each registered env (gym.make,
seeded reset, the same actions, flicks and resets) must give the same observations (state
every step, grid every 20th step and at every reset), rewards, reward terms, volumes, success,
terminated and truncated flags (the flags exactly).

Tolerance: 1e-9 of each quantity's own scale (its largest stored magnitude). A change that only
reorders floating-point sums moves results by about 1e-16; perturbing the start by 1e-15,
1e-13 and 1e-11 (relative) moved every recorded quantity by at most about the same relative
amount after the 240 steps (the flow and the rigid body are dissipative: friction stops the
rice, so rounding does not grow), so 1e-9 leaves six orders of margin for a faithful refactor
while any change of the physics (a parameter, a threshold, a scheme) moves them far more.

If this fails after a change that was meant to change the behaviour, regenerate the fixture
with scripts/make_golden.py (--only simulator or --only envs for one of the two) and say so in
the commit; otherwise the change is not the refactor it claims to be.

The envs' observations are float32 (rewards, terms and volumes float64): there 1e-9 of the
scale means the same float32 values, but for ones far below the scale. Measured on the envs'
scenario, perturbing the heights after every reset by 1e-15 and 1e-13 (relative) left every
observation the same and moved the float64 quantities by about as much (4e-13 at most); at 1e-11
one float32 rounding flipped (6e-8 of the grid's scale, one float32 step), which this test would
report. A faithful refactor moves values by about 1e-16, which flips a float32 rounding only for
a value within that distance of a rounding boundary (odds of about 1e-9 per value).
"""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
import make_golden  # noqa: E402

RTOL = 1e-9


def load(path):
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


@pytest.fixture(scope="module")
def golden():
    return load(make_golden.FIXTURE)


@pytest.fixture(scope="module")
def golden_envs():
    return load(make_golden.ENV_FIXTURE)


def assert_matches(got, ref, key):
    """|got - ref| <= RTOL x the largest |ref| of the key (every step, every cell)."""
    assert got.shape == ref.shape, key
    scale = max(float(np.abs(ref).max()), 1e-300)
    error = np.abs(got.astype(np.float64) - ref)
    if error.max() > RTOL * scale:
        first = int(np.argmax(error.reshape(len(error), -1).max(axis=1) > RTOL * scale))
        pytest.fail(f"{key}: differs by {error.max() / scale:.2e} of its scale (first at record {first})")


def test_the_scenario_is_the_stored_one(golden):
    """The script's commands, keys and seeded pour are those stored (a changed pour or script
    is a changed fixture: regenerate it)."""
    rates, flicks = make_golden.actions()
    np.testing.assert_array_equal(rates, golden["rates"])
    np.testing.assert_array_equal(flicks, golden["flicks"])
    assert golden["volume_keys"].tolist() == sorted(make_golden.VOLUME_KEYS)
    assert golden["tracer_keys"].tolist() == sorted(make_golden.TRACER_KEYS)
    assert_matches(make_golden.simulator("flow").heights[0], golden["initial"], "initial (the seeded pour)")


@pytest.mark.parametrize("transport", sorted(make_golden.RUNS))
def test_a_fresh_run_matches_the_golden_trajectory(golden, transport):
    run = make_golden.trajectory(transport, golden["initial"], golden["rates"], golden["flicks"])
    assert sorted(run) == sorted(key for key in golden if key.startswith(transport + "_"))
    for key, value in run.items():
        assert_matches(value, golden[key], key)


def test_the_env_scenario_is_the_stored_one(golden_envs):
    np.testing.assert_array_equal(make_golden.env_actions(), golden_envs["actions"])
    assert golden_envs["env_ids"].tolist() == sorted(make_golden.ENV_IDS.values())
    # the scenario reaches what it is meant to pin: flicks above the threshold, a reset in
    # every run, Toss's two time limits, Serve's plate
    assert np.count_nonzero(golden_envs["actions"][:, 2] > 0.5) == len(make_golden.ENV_FLICKS)
    for name in ("gather", "spread", "toss", "serve"):
        assert len(golden_envs[f"{name}_reset_steps"]) >= 2, name
    assert golden_envs["toss_truncated"].sum() == 2
    plate = golden_envs["serve_volume_keys"].tolist().index("plate")
    assert golden_envs["serve_volumes"][:, plate].max() > 0.0


FLAGS = ("terminated", "truncated", "success", "reset_steps", "term_keys", "volume_keys")


@pytest.mark.parametrize("env_id", sorted(make_golden.ENV_IDS.values()))
def test_a_fresh_env_run_matches_the_golden_trajectory(golden_envs, env_id):
    seed = int(golden_envs["seeds"][golden_envs["env_ids"].tolist().index(env_id)])
    run = make_golden.env_trajectory(env_id, seed, golden_envs["actions"])
    name = make_golden.task_name(env_id)
    assert sorted(run) == sorted(key for key in golden_envs if key.startswith(name + "_"))
    for key, value in run.items():
        if key[len(name) + 1 :] in FLAGS:
            np.testing.assert_array_equal(value, golden_envs[key], err_msg=key)
        else:
            assert_matches(value, golden_envs[key], key)
