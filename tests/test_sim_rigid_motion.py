"""MODEL.md s.2.2: the rigid body moves as its own law says. While it slides,
dv/dt = g_along - mu_k g_n v/|v| - c v (c: bulk_damping); the field moves by whole cells and the
sub-cell offset keeps the rest, so the centre of mass is off the law's distance by the offset's
rounding only (at most half a cell), and the centre plus the offset is the law's distance.

Coasting on a level pan from v0 (g_along = 0, F = mu_k g): dv/dx = -(F + c v) / v gives
d = (1/c) [v0 - (F/c) ln(1 + c v0 / F)]. From rest down a pitch th past the friction angle
(a = g (sin th - mu_k cos th)): v = (a/c) (1 - e^(-c t)), x = (a/c) [t - (1 - e^(-c t)) / c].
Until the offset advanced by the step's displacement (before: by its end velocity times dt), a
fried-rice body pushed at 0.4 m/s coasted 2 cells of the law's 2.65 on r=13 and 3 of 4.21 on r=21
at 1/30 s, and slid 1.3 cells ahead of the law in 0.3 s from rest at 1/30 s.
"""

import math

import numpy as np
import pytest
from sim_helpers import cone

from granular_env import MATERIALS, Pan, PanSimulator, SimParams
from granular_env.sim.params import GRAVITY

V0 = 0.4  # m/s, along +y
CONE_RADIUS = 0.04  # m
SLIDE_TIME = 0.3  # s
# past each material's friction angle (atan(static_friction): 19.3, 24.2 and 8.5 deg)
TILTS = {"fried_rice": 25.0, "dry_sand": 30.0, "stew": 12.0}
DAMPING = SimParams().bulk_damping


def coasting_distance(v0, material):
    """The law's distance (m) to rest from v0 on a level pan."""
    f = material.kinetic_friction * GRAVITY
    c = DAMPING
    return (v0 - (f / c) * math.log1p(c * v0 / f)) / c


def slide_distance(t, tilt, material):
    """The law's distance (m) slid in t from rest down a pan tilted by `tilt` (rad) along one axis."""
    a = GRAVITY * (math.sin(tilt) - material.kinetic_friction * math.cos(tilt))
    c = DAMPING
    return (a / c) * (t + math.expm1(-c * t) / c)


def rigid_pan(radius, sim_dt, material, axis, pose):
    """A rigid-body simulator (no collapse: the transport alone moves the rice) at `pose`,
    holding a cone at half the repose slope 0.6 x the radius back along `axis` from the centre."""
    pan = Pan.round(radius)
    m = MATERIALS[material]
    sim = PanSimulator(pan, m, transport="rigid", collapse="none", params=SimParams(sim_dt=sim_dt))
    centre = [pan.centre[1], pan.centre[0]]  # (y, x)
    centre[axis] -= 0.6 * radius
    sim.reset(heights=cone(pan, centre, CONE_RADIUS, 0.5 * m.repose_slope), pose=pose)
    return sim, m


@pytest.mark.parametrize("material", sorted(MATERIALS))
@pytest.mark.parametrize("sim_dt", [1 / 30, 1 / 120])
@pytest.mark.parametrize("radius", [13, 21])
def test_a_pushed_body_coasts_the_law_s_distance(radius, sim_dt, material):
    sim, m = rigid_pan(radius, sim_dt, material, 0, np.zeros(2))
    start = sim.centre_of_mass()[0].copy()
    sim.velocity[0] = (V0, 0.0)
    for _ in range(round(1.0 / sim_dt)):  # it stops in 0.13-0.27 s
        sim.step(np.zeros((1, 2)))
    assert np.all(sim.velocity[0] == 0.0)
    cell = sim.pan.cell
    moved = (sim.centre_of_mass()[0] - start) / cell
    law = coasting_distance(V0, m) / cell
    assert abs(moved[0] - law) <= 0.5, (moved[0], law)
    assert moved[0] + sim.offset[0, 0] == pytest.approx(law, abs=1e-6)
    assert abs(moved[1]) < 1e-9 and sim.offset[0, 1] == 0.0


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("material", sorted(MATERIALS))
@pytest.mark.parametrize("sim_dt", [1 / 30, 1 / 120])
@pytest.mark.parametrize("radius", [13, 21])
def test_a_body_slides_from_rest_down_a_tilt_as_the_law_says(radius, sim_dt, material, axis):
    """Pitch (axis 0) slides the body to +y, roll (axis 1) to +x; the other axis stays put."""
    pose = np.zeros(2)
    pose[axis] = math.radians(TILTS[material])
    sim, m = rigid_pan(radius, sim_dt, material, axis, pose)
    start = sim.centre_of_mass()[0].copy()
    steps = round(SLIDE_TIME / sim_dt)
    for _ in range(steps):
        sim.step(np.zeros((1, 2)))
    cell = sim.pan.cell
    moved = (sim.centre_of_mass()[0] - start) / cell
    law = slide_distance(steps * sim_dt, pose[axis], m) / cell
    assert abs(moved[axis] - law) <= 1.0, (moved[axis], law)
    assert moved[axis] + sim.offset[0, axis] == pytest.approx(law, abs=1e-6)
    assert abs(moved[1 - axis]) < 1e-9
