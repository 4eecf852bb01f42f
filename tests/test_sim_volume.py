"""MODEL.md s.1/s.6: volume is conserved exactly; batched pans evolve like single ones."""

import numpy as np
import pytest

from granular_env import MATERIALS, Pan, PanSimulator, SimParams
from granular_env.sim import params as params_module


@pytest.mark.parametrize("collapse", ["proposed", "legacy"])
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_pan_plus_spilled_equals_initial_volume_over_2000_random_steps(collapse, material):
    sim = PanSimulator(Pan.round(10), MATERIALS[material], num_envs=8, seed=3, collapse=collapse)
    rng = np.random.default_rng(7)
    initial = sim.volumes()["initial"].copy()
    max_rate = sim.sim_params.max_tilt_rate
    rates = rng.uniform(-max_rate, max_rate, size=(8, 2))
    worst = 0.0
    for step in range(2000):
        if step % 15 == 0:  # hold a random rate for 1/8 s so the pan really tilts and the rice slides
            rates = rng.uniform(-max_rate, max_rate, size=(8, 2))
        sim.step(rates)
        v = sim.volumes()
        worst = max(worst, np.max(np.abs(v["pan"] + v["spilled"] - initial) / initial))
        assert np.all(sim.heights >= 0.0)
    assert worst < 1e-9
    assert np.all(sim.heights[:, ~sim.pan.inside] == 0.0)
    # the walk moved rice: the test exercised transport, collapse and (usually) spill
    assert np.any(sim.volumes()["spilled"] > 0) or collapse == "legacy"


@pytest.mark.parametrize("surface", ["cone", "gaussian"])
def test_each_pan_of_a_batch_evolves_exactly_like_a_single_pan(surface):
    """The parallel batched kernel against B single-pan runs of the serial kernel."""
    pan = Pan.round(10)
    batch = PanSimulator(pan, num_envs=8, seed=11, surface=surface)
    start = batch.heights.copy()
    rng = np.random.default_rng(0)
    rates = rng.uniform(-2, 2, size=(300, 8, 2))
    for k in range(300):
        batch.step(rates[k])
    for i in range(8):
        single = PanSimulator(pan, num_envs=1, surface=surface)
        single.reset(heights=start[i])
        for k in range(300):
            single.step(rates[k, i][None])
        np.testing.assert_array_equal(single.heights[0], batch.heights[i])
        np.testing.assert_array_equal(single.pose[0], batch.pose[i])


def _included_range_ends():
    """(field, value) for each included end of every SimParams range, floats and ints."""
    ends = []
    for key, (low, low_closed, high, high_closed) in params_module._RANGES.items():
        ends += [(key, low)] * low_closed + [(key, high)] * high_closed
    for key, high in params_module._INT_RANGES.items():
        ends += [(key, 1), (key, high)]
    return ends


@pytest.mark.parametrize("transport", ["flow", "rigid"])
def test_every_included_range_end_of_simparams_steps_and_conserves_volume(transport):
    """Each accepted extreme (rest_speed 0 once divided by zero on the rigid body) runs a tilt,
    a flick and a slide without an error, keeps every height finite and >= 0, and conserves the
    volume."""
    pan = Pan.round(5)
    for key, value in _included_range_ends():
        sim = PanSimulator(pan, "dry_sand", seed=1, transport=transport, params=SimParams(**{key: value}))
        rates = np.array([[0.0, sim.sim_params.max_tilt_rate]])
        for step in range(12):
            sim.step(rates if step < 8 else -rates, np.array([1.0 if step == 2 else 0.0]))
        v = sim.volumes()
        assert np.all(np.isfinite(sim.heights)) and sim.heights.min() >= 0.0, (key, value)
        total = v["pan"] + v["airborne"] + v["spilled"] + v["plate"]
        np.testing.assert_allclose(total, v["initial"], rtol=1e-12, atol=0, err_msg=f"{key}={value}")
