"""The envs' coarse physics step (one step of 1/30 s per control step) against the fine one
(four of 1/120 s): multi-cell transport, collapse rates per unit time, flights that land
where their path meets the bottom."""

import math

import numpy as np
import pytest
from sim_helpers import settle
from test_sim_collapse_speed import HEAP_HEIGHT, wall_heap

from granular_env import MATERIALS, Pan, PanSimulator, SimParams
from granular_env.sim.params import (
    P_LEGACY_PASSES,
    P_SPEED,
    P_TALUS_PASSES,
    P_TALUS_RATE,
    collapse_per_step,
    pack_params,
)

CTRL_DT = 1.0 / 30.0
FINE = SimParams()  # 1/120 s
COARSE = SimParams(sim_dt=CTRL_DT)


def test_collapse_speed_compounds_over_the_reference_step():
    rice = MATERIALS["fried_rice"]  # 0.35 per 1/120 s
    assert collapse_per_step(0.35, COARSE) == pytest.approx(1 - 0.65**4, abs=1e-15)
    assert collapse_per_step(0.35, FINE) == pytest.approx(0.35, abs=1e-15)
    assert collapse_per_step(1.0, COARSE) == 1.0
    row = pack_params(COARSE, rice, 0.012, 0.05)
    assert row[P_SPEED] == pytest.approx(0.82149375, abs=1e-12)
    assert row[P_LEGACY_PASSES] == 4
    assert pack_params(FINE, rice, 0.012, 0.05)[P_LEGACY_PASSES] == 1


def test_the_relaxation_makes_its_passes_per_reference_step_at_any_step():
    """A pass moves rice one cell, so a 1/30 s step makes the eight passes of four 1/120 s
    steps (talus_passes 2), each at the per-pass rate (talus_rate 2.0 x collapse_speed); a
    step shorter than half the reference makes one pass at the compounded-down rate."""
    rice = MATERIALS["fried_rice"]  # collapse_speed 0.35: 0.7 of the excess per pass
    coarse, fine = pack_params(COARSE, rice, 0.012, 0.05), pack_params(FINE, rice, 0.012, 0.05)
    assert (coarse[P_TALUS_PASSES], fine[P_TALUS_PASSES]) == (8, 2)
    assert coarse[P_TALUS_RATE] == fine[P_TALUS_RATE] == pytest.approx(0.7, abs=1e-15)
    finer = pack_params(SimParams(sim_dt=1 / 480), rice, 0.012, 0.05)
    assert finer[P_TALUS_PASSES] == 1
    assert finer[P_TALUS_RATE] == pytest.approx(1 - 0.3**0.5, abs=1e-15)
    once = pack_params(SimParams(sim_dt=CTRL_DT, talus_passes=1), rice, 0.012, 0.05)
    assert once[P_TALUS_PASSES] == 4 and once[P_TALUS_RATE] == pytest.approx(0.7, abs=1e-15)


def _run(params, schedule, seconds, seed, heights=None, transport="flow"):
    """Centre of mass (cells), spilled and landed volume at every control step."""
    pan = Pan.round(10)
    sim = PanSimulator(pan, "fried_rice", seed=seed, params=params, transport=transport)
    if heights is not None:
        sim.reset(heights=heights)
    substeps = int(round(CTRL_DT / params.sim_dt))
    rows = []
    for k in range(int(round(seconds / CTRL_DT))):
        rate, flick = schedule(k)
        sim.step(np.array([rate]), None if flick == 0 else np.array([flick]), substeps=substeps)
        v = sim.volumes()
        rows.append([*(sim.centre_of_mass()[0] / pan.cell), v["spilled"][0], v["landed"][0]])
    return np.array(rows), sim


def _tilt_and_hold(k):
    """Pitch up at 0.8 rad/s for 0.5 s (to 23 deg, past the friction angle), then hold."""
    return ([0.8, 0.0] if k < 15 else [0.0, 0.0]), 0.0


def _one_toss(k):
    return [0.0, 0.0], (1.0 if k == 6 else 0.0)


@pytest.mark.parametrize("seed", [1, 2])
def test_a_slide_into_the_wall_tracks_the_fine_step(seed):
    fine, f_sim = _run(FINE, _tilt_and_hold, 2.0, seed)
    coarse, c_sim = _run(COARSE, _tilt_and_hold, 2.0, seed)
    v0 = f_sim.volumes()["initial"][0]
    assert np.abs(fine[:, :2] - coarse[:, :2]).max() < 1.5  # cells, at every control step
    assert abs(fine[-1, 2] - coarse[-1, 2]) < 0.03 * v0  # spilled (about half of it)
    difference = np.abs(f_sim.heights - c_sim.heights).sum() / f_sim.heights.sum()
    assert difference < 0.1, difference


# relative L1 of the final fields: the rigid body lands its layer and stops; under the flow
# the landed layer keeps its momentum and slides on, so its bound is issue 11's 10% for
# step-size independence
TOSS_FIELD_BOUND = {"rigid": 0.01, "flow": 0.1}


@pytest.mark.parametrize("transport", ["rigid", "flow"])
@pytest.mark.parametrize("seed", [1, 2])
def test_a_toss_lands_as_in_the_fine_step(seed, transport):
    fine, f_sim = _run(FINE, _one_toss, 1.0, seed, transport=transport)
    coarse, c_sim = _run(COARSE, _one_toss, 1.0, seed, transport=transport)
    assert fine[-1, 3] > 0
    assert coarse[-1, 3] == pytest.approx(fine[-1, 3], rel=0.02)
    assert np.abs(fine[:, :2] - coarse[:, :2]).max() < 0.5
    difference = np.abs(f_sim.heights - c_sim.heights).sum() / f_sim.heights.sum()
    assert difference < TOSS_FIELD_BOUND[transport], difference


def test_a_steep_heap_settles_in_the_same_time():
    pan = Pan.round(10)
    seconds = {}
    for params in (FINE, COARSE):
        sim = PanSimulator(pan, "fried_rice", params=params)
        sim.reset(heights=wall_heap(pan))
        # the same change per second: a coarse step may change a cell 4x as much
        steps = settle(sim, 1e-4 * params.sim_dt / FINE.sim_dt, HEAP_HEIGHT)
        seconds[params.sim_dt] = steps * params.sim_dt
        np.testing.assert_allclose(sim.volumes()["pan"], sim.volumes()["initial"], rtol=1e-12)
        # settled means no slope is left much over the repose angle
        assert sim.heights.max() < 0.8 * HEAP_HEIGHT
    fine, coarse = seconds[FINE.sim_dt], seconds[COARSE.sim_dt]
    # at rest within 3x of 3 sqrt(H0 / g), granular columns' stopping time (issue 11's runout
    # criterion, after Lube et al. 2004): 0.61 s for this 4.5 cm heap
    bound = 3 * 3 * math.sqrt(HEAP_HEIGHT / 9.81)
    assert fine < bound and coarse < bound, seconds
    assert abs(coarse - fine) <= 3 * CTRL_DT, seconds


def test_a_fast_body_moves_several_cells_in_one_coarse_step_and_conserves_volume():
    pan = Pan.round(10)
    sim = PanSimulator(pan, "fried_rice", num_envs=2, seed=5, params=COARSE)
    heap = np.where(pan.inside & (np.indices(pan.shape)[0] < pan.centre[1] - 4), 0.004, 0.0)
    sim.reset(heights=heap)  # a layer on the near side, then the far rim is tipped down fast
    max_rate = sim.sim_params.max_tilt_rate
    largest_move = 0.0
    for _ in range(30):
        before = sim.centre_of_mass()
        sim.step(np.array([[max_rate, 0.0], [max_rate, 0.3 * max_rate]]))
        v = sim.volumes()
        np.testing.assert_allclose(v["total"], v["initial"], rtol=1e-12)
        largest_move = max(largest_move, np.abs(sim.centre_of_mass() - before).max())
    # the old transport moved at most one cell per step
    assert largest_move > 2.0 * pan.cell, largest_move / pan.cell
