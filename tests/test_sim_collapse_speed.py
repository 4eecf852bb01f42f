"""The paper's claim (MODEL.md s.4): the proposed region collapse settles a steep heap in far
fewer steps than the legacy rule, at a speed set by the material alone, as far as gravity
allows (a collapse moves a heap's centre of mass no faster than free fall: at high speeds
that bound, not the material, sets the pace)."""

import numpy as np
import pytest
from sim_helpers import settle

from granular_env import MATERIALS, Pan, PanSimulator

HEAP_HEIGHT = 0.045  # m, under the 5 cm wall


def wall_heap(pan):
    """A steep flat-topped heap against the +x wall of a level pan."""
    ys, xs = np.indices(pan.shape)
    cx, cy = pan.centre
    radius_cells = (pan.inside.shape[1] - 3) / 2
    near_wall = np.hypot(xs - cx - radius_cells, ys - cy) <= 0.3 * radius_cells
    return np.where(near_wall & pan.inside, HEAP_HEIGHT, 0.0)


def steps_to_settle(pan, collapse, speed):
    material = MATERIALS["fried_rice"].replace(collapse_speed=speed)
    sim = PanSimulator(pan, material, collapse=collapse, transport="rigid")
    sim.reset(heights=wall_heap(pan))
    steps = settle(sim, 1e-4, HEAP_HEIGHT)
    assert steps is not None
    np.testing.assert_allclose(sim.volumes()["pan"], sim.volumes()["initial"], rtol=1e-12)
    return steps


@pytest.mark.parametrize("radius", [17, 21])
def test_proposed_settles_a_wall_heap_in_under_half_the_legacy_steps(radius):
    pan = Pan.round(radius)
    legacy = steps_to_settle(pan, "legacy", 1.0)
    proposed = steps_to_settle(pan, "proposed", 1.0)
    assert proposed * 2 <= legacy, (proposed, legacy)


@pytest.mark.parametrize("radius", [10, 17, 21])
def test_settling_steps_fall_as_the_collapse_speed_rises(radius):
    pan = Pan.round(radius)
    steps = [steps_to_settle(pan, "proposed", speed) for speed in (0.25, 0.5, 1.0)]
    assert steps[0] >= steps[1] > 2 * steps[2], steps
