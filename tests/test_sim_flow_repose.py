"""docs/MODEL.md s.2.1: rice poured slowly onto one spot of a level pan under the flow
(transport="flow") builds a cone whose flanks stand at the angle of repose, for every material,
centred and off-centre: the rolling layer runs down over rice that holds instead of setting the
whole heap sliding on the steel (Bouchaud, Cates, Ravi Prakash & Edwards 1994, J. Phys. I
France 4: 1383)."""

import math

import numpy as np
import pytest
from sim_helpers import pour_onto

from granular_env import MATERIALS, Pan, PanSimulator, SimParams

POUR_VOLUME = 1e-4  # m^3 (100 mL): a cone 5-8 cm across (stew's: 15 cm) on a 26 cm pan
POUR_RATE = 4e-6  # m^3/s: a slow trickle onto one cell
DT = 1 / 30  # s: the envs' step


def poured_pile(material, offset):
    """Pour POUR_VOLUME at POUR_RATE onto the cell `offset` (y, x) cells from the centre of a
    level r=21 pan (6 mm cells), then let it rest 3 s. Returns (sim, the pour cell)."""
    pan = Pan.round(21)
    sim = PanSimulator(pan, material, transport="flow", params=SimParams(sim_dt=DT))
    sim.reset(heights=np.zeros(pan.shape))
    cx, cy = pan.centre
    spot = (int(cy) + offset[0], int(cx) + offset[1])
    steps = int(round(POUR_VOLUME / POUR_RATE / DT))
    for _ in range(steps):
        pour_onto(sim, spot, POUR_VOLUME / steps)
        sim.step(np.zeros((1, 2)))
    for _ in range(int(round(3.0 / DT))):
        sim.step(np.zeros((1, 2)))
    return sim, spot


def flank_slope(sim, apex):
    """The flank's slope: the least-squares line of height against the distance from the
    pour cell's centre over the cells of the flank, i.e. every cell holding at least 10% of
    the apex height (the thin skirt at the foot, where the cone meets the bottom within a
    cell, is left out) except the apex cell itself (its height is the cone's tip, not a
    point on a flank)."""
    h = sim.heights[0]
    yy, xx = np.indices(h.shape)
    r = np.hypot(yy - apex[0], xx - apex[1]) * sim.pan.cell
    flank = (r > 0.0) & (h >= 0.1 * h[apex])
    slope, _ = np.polyfit(r[flank], h[flank], 1)
    return -slope, int(flank.sum())


# off-centre: 9 cells up and 9 across, so the foot of the sand's and the stew's cones meets the wall
@pytest.mark.parametrize("offset", [(0, 0), (-9, 9)], ids=["centred", "off-centre"])
@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
def test_a_slowly_poured_pile_stands_at_the_angle_of_repose(material, offset):
    """The flank's slope (`flank_slope`) is within 10% of tan(repose); the apex stays on the
    pour cell; 99% of the rice lies within 1.15x the radius of the cone at the angle of repose
    holding it (no wide skirt; a cone against the wall holds its rice nearer still); nothing
    is lost or spilled and the pile is at rest."""
    m = MATERIALS[material]
    sim, spot = poured_pile(m, offset)
    slope, cells = flank_slope(sim, spot)
    h = sim.heights[0]
    yy, xx = np.indices(h.shape)
    r = np.hypot(yy - spot[0], xx - spot[1]) * sim.pan.cell
    order = np.argsort(r.ravel(), kind="stable")
    held = np.cumsum(h.ravel()[order])
    r99 = r.ravel()[order][np.searchsorted(held, 0.99 * held[-1])]
    cone = (3 * POUR_VOLUME / (math.pi * m.repose_slope)) ** (1 / 3)
    print(f"{material} {offset}: flank {slope:.3f} = {slope / m.repose_slope:.3f} tan(repose) over {cells} "
          f"cells; 99% within {r99 / cone:.2f}x the repose cone's radius")
    assert slope == pytest.approx(m.repose_slope, rel=0.10)
    assert h[spot] == h.max()
    assert r99 <= 1.15 * cone
    v = sim.volumes()
    assert v["pan"][0] == pytest.approx(v["initial"][0], rel=1e-12)
    assert v["spilled"][0] == 0.0
    assert np.all(sim.flow_velocity == 0.0)
