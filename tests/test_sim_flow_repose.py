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
    pour cell (for stew, within a cell of it: below); 99% of the rice lies within 1.15x the
    radius of the cone at the angle of repose holding it (no wide skirt; a cone against the
    wall holds its rice nearer still); nothing is lost or spilled and the pile is at rest."""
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
          f"cells; 99% within {r99 / cone:.2f}x the repose cone's radius; the pour cell "
          f"{1e3 * (h.max() - h[spot]):.2f} mm under the top")
    assert slope == pytest.approx(m.repose_slope, rel=0.10)
    if material == "stew":
        # A known error of the explicit sub-steps (MODEL.md s.2.1, known departures): each 1/30 s
        # slug (3.4 mm on a 6 mm cell) spreads on a bed of little friction and overshoots its
        # neighbours, and the last one's dip stays: 0.2-0.7 mm near the wall at flow_cfl 0.5,
        # under 0.05 mm at 0.125. The top is then a neighbour, above the pour cell by less than
        # one cell's step at repose. Rice and sand show none.
        top = np.unravel_index(np.argmax(h), h.shape)
        assert max(abs(top[0] - spot[0]), abs(top[1] - spot[1])) <= 1, (top, spot)
        assert h.max() - h[spot] < m.repose_slope * sim.pan.cell, (h.max() - h[spot], m.repose_slope * sim.pan.cell)
    else:
        assert h[spot] == h.max()
    assert r99 <= 1.15 * cone
    v = sim.volumes()
    assert v["pan"][0] == pytest.approx(v["initial"][0], rel=1e-12)
    assert v["spilled"][0] == 0.0
    assert np.all(sim.flow_velocity == 0.0)
    assert np.all(sim.flow_rolling == 0.0)  # at rest: nothing rolls


CONE_RADIUS = 0.07  # m: the steep cone's foot


@pytest.mark.parametrize("radius", [13, 21, 31], ids=["10mm", "6mm", "4mm"])
@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
def test_a_cone_steeper_than_repose_sheds_its_excess_in_about_its_length_over_the_rolling_speed(material, radius):
    """A cone standing steeper than repose, but within the angle of maximum stability (static
    friction holds its bed: MODEL.md s.2.1, atan(mu_s / mu_k tan(repose))), sheds its excess
    through the rolling layer alone. In BCRE's picture the rolling grains run down the flank at
    v_r, collecting the excess as they go, so the flank is back at repose within about the time
    the layer takes to cross it, CONE_RADIUS / v_r (0.5 s), whatever the cells: within 3% of
    tan(repose) by 2 CONE_RADIUS / v_r on 10, 6 and 4 mm cells. (A layer shed face by face, as
    the excess at each face alone, is a diffusion of coefficient v_r cell / 2: it took 1.2-1.8 s
    for rice on 10 and 6 mm cells and 2.5 s on 4 mm, the finer the slower.) The flank is the
    steep cone's at 80% of the way from repose to the maximum stability, at most 1.2x repose
    (rice and stew 1.2x, sand 1.1x); it ends at repose, not below it (the bed did not slide)."""
    m = MATERIALS[material]
    pan = Pan.round(radius)
    params = SimParams(sim_dt=DT)
    sim = PanSimulator(pan, material, transport="flow", params=params)
    steep = min(1.0 + 0.8 * (m.static_friction / m.kinetic_friction - 1.0), 1.2) * m.repose_slope
    yy, xx = np.indices(pan.shape)
    cx, cy = pan.centre
    r = np.hypot(yy - cy, xx - cx) * pan.cell
    sim.reset(heights=np.where(pan.inside, np.maximum(steep * (CONE_RADIUS - r), 0.0), 0.0))
    apex = (int(round(cy)), int(round(cx)))
    bound = 2.0 * CONE_RADIUS / m.rolling_speed
    slopes = []
    for _ in range(int(math.ceil(bound / DT))):
        sim.step(np.zeros((1, 2)))
        slopes.append(flank_slope(sim, apex)[0] / m.repose_slope)
    reached = next((k for k, s in enumerate(slopes) if s <= 1.03), None)
    print(f"{material} r={radius}: {steep / m.repose_slope:.2f}x tan(repose) -> {slopes[-1]:.3f}x after {bound:.1f} "
          f"s; within 3% after {None if reached is None else round((reached + 1) * DT, 2)} s")
    assert reached is not None, f"the flank still stands at {slopes[-1]:.3f}x tan(repose) after {bound:.1f} s"
    assert slopes[-1] >= 0.97
