"""MODEL.md s.4: a column collapses into a cone at the angle of repose (the collapse rules, under
the one-object body; the flow's piles are tests/test_sim_flow_repose.py's)."""

import math

import numpy as np
import pytest
from sim_helpers import settle

from granular_env import MATERIALS, Pan, PanSimulator

COLUMN_HEIGHT = 0.15  # m


def settled_cone(material, collapse="proposed", surface="cone"):
    pan = Pan.round(10)
    sim = PanSimulator(pan, material, collapse=collapse, surface=surface, transport="rigid")
    column = np.zeros(pan.shape)
    cx, cy = (int(c) for c in pan.centre)
    column[cy, cx] = COLUMN_HEIGHT
    sim.reset(heights=column)
    steps = settle(sim, 1e-6, COLUMN_HEIGHT)
    return sim, steps, (cy, cx)


def flank_slope(sim, apex):
    """Least-squares slope of height against distance from the apex, over the rice."""
    h = sim.heights[0]
    ys, xs = np.nonzero(h > 1e-6)
    r = np.hypot(ys - apex[0], xs - apex[1]) * sim.pan.cell
    slope, _ = np.polyfit(r, h[ys, xs], 1)
    return -slope


@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
def test_column_settles_into_a_cone_at_the_angle_of_repose(material):
    sim, steps, apex = settled_cone(MATERIALS[material])
    assert steps is not None, "the column never settled"
    tan_repose = math.tan(MATERIALS[material].angle_of_repose)
    assert flank_slope(sim, apex) == pytest.approx(tan_repose, rel=0.20)
    h = sim.heights[0]
    assert h[apex] == h.max()  # the apex stays where the column stood
    assert h[apex] < COLUMN_HEIGHT / 3  # it really collapsed
    v = sim.volumes()
    assert v["pan"][0] == pytest.approx(v["initial"][0], rel=1e-12)


def test_steeper_material_gives_steeper_cone():
    steep = MATERIALS["fried_rice"].replace(name="steep", angle_of_repose=math.radians(40))
    shallow = MATERIALS["fried_rice"].replace(name="shallow", angle_of_repose=math.radians(25))
    slopes = {}
    for material in (steep, shallow):
        sim, steps, apex = settled_cone(material)
        assert steps is not None
        slopes[material.name] = flank_slope(sim, apex)
    assert slopes["steep"] > slopes["shallow"] * 1.3
    assert slopes["steep"] == pytest.approx(math.tan(math.radians(40)), rel=0.2)
    assert slopes["shallow"] == pytest.approx(math.tan(math.radians(25)), rel=0.2)


def test_paper_gaussian_surface_also_collapses_and_conserves_volume():
    sim, steps, apex = settled_cone(MATERIALS["fried_rice"], surface="gaussian")
    assert steps is not None
    h = sim.heights[0]
    assert h.max() < COLUMN_HEIGHT / 3
    assert flank_slope(sim, apex) <= math.tan(MATERIALS["fried_rice"].angle_of_repose) * 1.2
    v = sim.volumes()
    assert v["pan"][0] == pytest.approx(v["initial"][0], rel=1e-12)


def test_legacy_rule_never_collapses_a_heap_in_the_middle_of_a_level_pan():
    """MODEL.md s.3: the legacy rule moves rice only towards the centre."""
    sim, steps, apex = settled_cone(MATERIALS["fried_rice"], collapse="legacy")
    assert sim.heights[0][apex] == COLUMN_HEIGHT
