"""A stored trajectory pins the simulator's behaviour (tests/data/golden_trajectory.npz, made by
scripts/make_golden.py, which describes the scenario): a fresh run of the same commands from the
same start, with transport="flow" and with transport="rigid" named explicitly, must give the
same volumes, poses, velocities, tracer totals and, every 20th step, height and tracer fields.

Tolerance: 1e-9 of each quantity's own scale (its largest stored magnitude). A change that only
reorders floating-point sums moves results by about 1e-16; perturbing the start by 1e-15,
1e-13 and 1e-11 (relative) moved every recorded quantity by at most about the same relative
amount after the 240 steps (the flow and the rigid body are dissipative: friction stops the
rice, so rounding does not grow), so 1e-9 leaves six orders of margin for a faithful refactor
while any change of the physics (a parameter, a threshold, a scheme) moves them far more.

If this fails after a change that was meant to change the behaviour, regenerate the fixture
with scripts/make_golden.py and say so in the commit; otherwise the change is not the
refactor it claims to be.
"""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
import make_golden  # noqa: E402

RTOL = 1e-9


@pytest.fixture(scope="module")
def golden():
    with np.load(make_golden.FIXTURE) as data:
        return {key: data[key] for key in data.files}


def assert_matches(got, ref, key):
    """|got - ref| <= RTOL x the largest |ref| of the key (every step, every cell)."""
    assert got.shape == ref.shape, key
    scale = max(float(np.abs(ref).max()), 1e-300)
    error = np.abs(got - ref)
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
