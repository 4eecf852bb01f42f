"""The collapse has no preferred cell (issue 11, item 3; MODEL.md s.4): a symmetric column
collapses symmetrically, the order of the grid scan does not change the result, and no step
moves the centre of mass farther than gravity could."""

import functools
import math

import numpy as np
import pytest

from granular_env import MATERIALS, Pan
from granular_env import PanSimulator as _PanSimulator
from granular_env.sim.collapse import gravity_reach
from granular_env.sim.params import SimParams

# the collapse acts alone here: under the one-object body, which leaves a settled heap still
# (the flow's own symmetry is tests/test_sim_flow.py's)
PanSimulator = functools.partial(_PanSimulator, transport="rigid")
ASPECTS = (1, 2, 4)  # a = H0 / R0
R0 = 3.0  # cells


def discs(pan, centres, radius_cells, height):
    """Discs of `radius_cells` (cells) about the given (dy, dx) offsets from the pan's centre."""
    ys, xs = np.indices(pan.shape)
    cx, cy = pan.centre
    mask = np.zeros(pan.shape, dtype=bool)
    for dy, dx in centres:
        mask |= np.hypot(xs - cx - dx, ys - cy - dy) <= radius_cells
    return np.where(mask & pan.inside, height, 0.0)


def asymmetry(h):
    """The largest relative L1 between h and its quarter turns and mirror images (about the
    centre of a square grid)."""
    images = [np.rot90(h, k) for k in (1, 2, 3)] + [h[::-1], h[:, ::-1], h.T, np.rot90(h, 2).T]
    return max(np.abs(h - g).sum() / h.sum() for g in images)


def run(sim, steps):
    rates = np.zeros((sim.num_envs, 2))
    for _ in range(steps):
        sim.step(rates)


def com_shift_cells(sim, start):
    return np.hypot(*(sim.centre_of_mass() - start).T) / sim.pan.cell


@pytest.mark.parametrize("surface", ["cone", "gaussian"])
def test_a_symmetric_column_collapses_in_place_and_stays_symmetric(surface):
    pan = Pan.round(13)
    assert pan.shape[0] == pan.shape[1]
    cases = [(m, a) for m in MATERIALS for a in ASPECTS]
    sim = PanSimulator(pan, [m for m, _ in cases], num_envs=len(cases), surface=surface)
    columns = np.stack([discs(pan, [(0, 0)], R0, a * R0 * pan.cell) for _, a in cases])
    assert max(asymmetry(c) for c in columns) == 0.0
    sim.reset(heights=columns)
    start = sim.centre_of_mass()
    run(sim, 240)  # 2 s
    shift = com_shift_cells(sim, start)
    for i, (material, aspect) in enumerate(cases):
        h = sim.heights[i]
        label = f"{material} a={aspect}"
        spread = h[columns[i] == 0].sum() / h.sum()
        assert spread > 0.05, f"{label}: the column did not collapse ({spread:.3f} of it spread)"
        assert shift[i] < 0.5, f"{label}: centre of mass moved {shift[i]:.2f} cells"
        assert asymmetry(h) < 0.03, f"{label}: asymmetry {asymmetry(h):.3f}"
    v = sim.volumes()
    np.testing.assert_allclose(v["pan"], v["initial"], rtol=1e-12)


@pytest.mark.parametrize("collapse", ["legacy", "proposed"])
def test_four_symmetric_columns_collapse_symmetrically(collapse):
    """Four tied apexes (the legacy rule only moves rice towards the centre, so a column in
    the middle would not move under it at all)."""
    pan = Pan.round(13)
    corners = [(5, 5), (5, -5), (-5, 5), (-5, -5)]
    sim = PanSimulator(pan, list(MATERIALS), num_envs=len(MATERIALS), collapse=collapse)
    field = discs(pan, corners, 2.0, 6 * pan.cell)
    sim.reset(heights=field)
    start = sim.centre_of_mass()
    run(sim, 240)
    shift = com_shift_cells(sim, start)
    for i, material in enumerate(MATERIALS):
        h = sim.heights[i]
        assert h[field == 0].sum() > 0.05 * h.sum(), f"{material}: nothing collapsed"
        assert shift[i] < 0.5, f"{material}: centre of mass moved {shift[i]:.2f} cells"
        assert asymmetry(h) < 0.03, f"{material}: asymmetry {asymmetry(h):.3f}"


@pytest.mark.parametrize("collapse,surface", [("legacy", "cone"), ("proposed", "cone"), ("proposed", "gaussian")])
def test_the_scan_order_does_not_change_the_result(collapse, surface):
    """A field and its mirror images evolve into each other's mirror images: a scan that
    favoured its own direction (sequential passes, first tied apex wins) would not."""
    pan = Pan.round(13)
    rng = np.random.default_rng(3)
    base = np.zeros(pan.shape)
    for _ in range(6):
        dy, dx = rng.integers(-8, 9, size=2)
        base += discs(pan, [(dy, dx)], rng.uniform(1.0, 3.0), rng.uniform(0.01, 0.05))
    images = [lambda f: f, lambda f: f[:, ::-1], lambda f: f[::-1], lambda f: f.T]
    fields = np.stack([image(base) for image in images])
    sim = PanSimulator(pan, "fried_rice", num_envs=len(images), collapse=collapse, surface=surface)
    sim.reset(heights=fields)
    run(sim, 120)
    reference = sim.heights[0]
    assert np.abs(reference - base).sum() > 0.05 * base.sum()  # it did collapse
    for k, image in enumerate(images[1:], start=1):
        back = image(sim.heights[k])  # each image is its own inverse
        assert np.abs(back - reference).sum() <= 1e-6 * reference.sum(), k


def largest_jump_over_bound(sim, steps):
    """max over steps and pans of |COM move| / gravity_reach(dt, g, tallest column)."""
    g = sim.sim_params.gravity
    rates = np.zeros((sim.num_envs, 2))
    previous = sim.centre_of_mass()
    worst = 0.0
    for _ in range(steps):
        tallest = sim.heights.max(axis=(1, 2))
        sim.step(rates)
        com = sim.centre_of_mass()
        jump = np.hypot(*(com - previous).T)
        bound = np.array([gravity_reach(sim.dt, g, h) for h in tallest])
        worst = max(worst, float((jump / bound).max()))
        previous = com
    return worst


def held(material):
    """The material, unable to slide on the bottom: only the collapse moves it."""
    return MATERIALS[material].replace(static_friction=10.0, kinetic_friction=10.0)


@pytest.mark.parametrize("sim_dt", [1 / 120, 1 / 30])
@pytest.mark.parametrize("collapse,surface", [("legacy", "cone"), ("proposed", "cone"), ("proposed", "gaussian")])
def test_no_step_moves_the_centre_of_mass_farther_than_gravity_could(sim_dt, collapse, surface):
    """Tall columns on a level pan, a heap against the wall, and pours on pans tilted past
    the repose angle, every material."""
    pan = Pan.round(13)
    params = SimParams(sim_dt=sim_dt)
    tilts = (0.0, 0.0, 35.0, 35.0)
    materials = [held(m) for m in MATERIALS for _ in tilts]
    sim = PanSimulator(pan, materials, num_envs=len(materials), seed=1, collapse=collapse, surface=surface,
                       params=params)
    tower = discs(pan, [(0, 0)], R0, 4 * R0 * pan.cell)
    wall_heap = discs(pan, [(0, 9)], 3.0, 0.045)
    sim.reset()  # pours
    for i in range(0, len(materials), len(tilts)):
        sim.reset(heights=np.stack([tower, wall_heap]), env_ids=[i, i + 1])
        sim.reset(pose=np.array([[math.radians(tilts[2]), 0.0], [0.0, math.radians(tilts[3])]]),
                  env_ids=[i + 2, i + 3])
    assert largest_jump_over_bound(sim, round(1.0 / sim_dt)) <= 1.0 + 1e-9


def test_stew_on_a_tilted_pan_no_longer_jumps():
    """The issue measured 9.6 cm in one 1/120 s step (collapse alone, a pour on a pan at 35
    deg); gravity allows under a centimetre from the pour's height."""
    pan = Pan.round(13)
    sim = PanSimulator(pan, held("stew"), num_envs=4, seed=0)
    sim.reset(pose=(math.radians(35.0), 0.0))
    start = sim.centre_of_mass()
    assert largest_jump_over_bound(sim, 240) <= 1.0 + 1e-9
    moved = com_shift_cells(sim, start) * pan.cell
    assert np.all(moved > 0.02)  # it does flow downhill, only no faster than gravity
