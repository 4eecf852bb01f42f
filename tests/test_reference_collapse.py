"""The collapse kernels (granular_env/sim/collapse.py) against the readable references in
tests/reference.py: the legacy rule called directly, the proposed collapse (cone and Gaussian
surfaces) as PanSimulator runs it, on random states: steep heaps, tall columns, flat-topped
columns (a plateau is one apex region), several heaps (pruning, the per-step region limit),
piles above the wall (the spill), bumpy layers, one cell, an empty pan; level and tilted pans
(below the friction angle); two pan sizes, every material, 1/120 s and 1/30 s steps; tracer on
and off.

The proposed collapse runs through PanSimulator(transport="rigid"): with the pan held still
below the friction angle the rigid body does not move (its own agreement is
tests/test_reference_transport.py), so a step is the collapse, the spill over the wall and the
contact time, which is what the reference step does. (The kernel's scratch layout is the
simulator's business; going through it keeps this test off that layout.)

Agreement is to 1e-12 of the field's scale: the reference does the same arithmetic in (mostly)
the same order; where it sums in another order (the pan's centre-of-mass moment, the Gaussians'
exp, which NumPy and libm may round apart by an ulp), the difference is rounding (measured:
about 1e-15 of the scale), and the bisection and the thresholds see the same sums, so their decisions agree."""

import math

import numpy as np
import pytest
import reference

from granular_env import MATERIALS, Pan, PanSimulator, SimParams
from granular_env.sim.collapse import legacy_collapse, spill_over_wall

TOL = 1e-12
RADII = (5, 9)
KINDS = ("heap", "column", "plateau", "heaps", "wall_pile", "bumpy", "one_cell", "empty")
STEPS = (SimParams(), SimParams(sim_dt=1 / 30))


def cone(pan, centre, slope, top):
    """A cone of `slope` (rise per m) with its apex `top` m high at `centre` (y, x) cells."""
    yy, xx = np.indices(pan.shape)
    return np.maximum(top - slope * pan.cell * np.hypot(yy - centre[0], xx - centre[1]), 0.0)


def random_field(rng, pan, material, kind):
    """Heights (m) of one `kind` of over-steep (mostly) field, zero outside the pan."""
    cx, cy = pan.centre
    r = pan.radius / pan.cell
    inner = np.argwhere(pan.inside & ~pan.wall)

    def spot(spread=0.5):
        return cy + rng.uniform(-spread, spread) * r, cx + rng.uniform(-spread, spread) * r

    if kind == "heap":
        h = cone(pan, spot(), rng.uniform(1.2, 3.0) * material.repose_slope, rng.uniform(0.01, 0.05))
    elif kind == "column":
        h = np.zeros(pan.shape)
        y, x = inner[rng.integers(len(inner))]
        h[y, x] = rng.uniform(0.01, 0.08)
        h += rng.uniform(0, 0.003) * pan.inside
    elif kind == "plateau":  # a flat top of 2-4 cells: one apex region
        h = np.zeros(pan.shape)
        y, x = inner[rng.integers(len(inner))]
        top = rng.uniform(0.01, 0.05)
        h[y, x] = h[y, min(x + 1, pan.shape[1] - 1)] = top
        if rng.random() < 0.5:
            h[min(y + 1, pan.shape[0] - 1), x] = top
    elif kind == "heaps":  # two to four, some inside another's cone
        h = np.zeros(pan.shape)
        for _ in range(rng.integers(2, 5)):
            h = np.maximum(
                h, cone(pan, spot(0.7), rng.uniform(1.2, 3.0) * material.repose_slope, rng.uniform(0.005, 0.04))
            )
    elif kind == "wall_pile":  # against the wall and above its top: the spill
        a = rng.uniform(0, 2 * math.pi)
        centre = (cy + 0.8 * r * math.sin(a), cx + 0.8 * r * math.cos(a))
        h = cone(pan, centre, rng.uniform(1.5, 3.0) * material.repose_slope, pan.wall_height * rng.uniform(1.0, 2.0))
    elif kind == "bumpy":
        h = rng.uniform(0.002, 0.006) + rng.exponential(0.006, pan.shape) * (rng.random(pan.shape) < 0.25)
    elif kind == "one_cell":
        h = np.zeros(pan.shape)
        y, x = inner[rng.integers(len(inner))]
        h[y, x] = rng.uniform(0.001, 0.03)
    else:
        h = np.zeros(pan.shape)
    return np.where(pan.inside, h, 0.0)


def still_pose(rng, material):
    """Level, or tilted below the friction angle in a random direction (the rigid body holds)."""
    if rng.random() < 0.4:
        return np.zeros(2)
    tilt = rng.uniform(0.0, 0.85) * material.friction_angle
    a = rng.uniform(0, 2 * math.pi)
    return np.array([tilt * math.cos(a), tilt * math.sin(a)])


def reference_step(h, tracer, pan, pr, pose, xs, ys, surface):
    """The simulator's step of a still pan: the collapse, the spill over the wall, the contact time."""
    changed, h, tracer = reference.proposed_collapse(
        h, tracer, pan.inside, pr, pose[0], pose[1], xs, ys, pan.cell, surface
    )
    spilled, _ = reference.spill_over_wall(h, tracer, pan.wall, pr[reference.P_WALL])
    reference.add_contact_time(h, tracer, pan.inside, pr)
    return changed, h, tracer, spilled * pan.cell**2


def run_proposed(material, kind, surface, cases, steps, seed):
    """Compare `steps` simulator steps with the reference's from `cases` random states; return
    how many steps changed the field (so a test can check it reached the collapse)."""
    m = MATERIALS[material]
    rng = np.random.default_rng(seed)
    changed_steps = 0
    for case in range(cases):
        params, pan, pr = reference.pan_case(case, m, RADII, STEPS)
        xs, ys = reference.grid_coordinates(pan)
        h = random_field(rng, pan, m, kind)
        pose = still_pose(rng, m)
        track = case % 3 != 2
        sim = PanSimulator(
            pan, material, transport="rigid", collapse="proposed", surface=surface, params=params, track_tracer=track
        )
        sim.reset(heights=h, pose=pose)
        tracer = None
        if track:
            tracer = np.where(h > 0, rng.random(pan.shape) * h, 0.0)
            sim.tracer[0] = tracer
        scale = max(h.max(), 1e-3)
        spilled = 0.0
        for step in range(steps):
            before = h.copy()
            sim.step(np.zeros((1, 2)))
            _, h, tracer, spill = reference_step(h, tracer, pan, pr, pose, xs, ys, surface)
            spilled += spill
            what = f"{material} {kind} {surface} case {case} step {step}"
            reference.assert_close(sim.heights[0], h, scale, what + ": heights")
            if track:
                reference.assert_close(sim.tracer[0], tracer, max(float(np.abs(tracer).max()), 1e-6), what + ": tracer")
            assert sim.spilled[0] == pytest.approx(spilled, rel=1e-12, abs=1e-18), what
            np.testing.assert_array_equal(sim.velocity[0], 0.0)  # the body held still
            changed_steps += int(np.any(h != before))
    return changed_steps


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_proposed_cone_collapse_matches_the_reference(material, kind):
    changed = run_proposed(
        material, kind, "cone", cases=4, steps=3, seed=[sorted(MATERIALS).index(material), KINDS.index(kind), 2]
    )
    if kind not in ("empty", "one_cell", "bumpy"):
        assert changed > 0


@pytest.mark.parametrize("kind", ("heap", "column", "plateau", "heaps", "wall_pile"))
def test_proposed_gaussian_collapse_matches_the_reference(kind):
    run_proposed("fried_rice", kind, "gaussian", cases=4, steps=3, seed=[KINDS.index(kind), 3])


@pytest.mark.slow
@pytest.mark.parametrize("surface", ("cone", "gaussian"))
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_proposed_collapse_matches_the_reference_long(material, kind, surface):
    """More cases, 12 steps each: a heap collapsing over many steps."""
    run_proposed(
        material,
        kind,
        surface,
        cases=8,
        steps=12,
        seed=[sorted(MATERIALS).index(material), KINDS.index(kind), 4, surface == "cone"],
    )


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_legacy_collapse_matches_the_reference(material, kind):
    m = MATERIALS[material]
    rng = np.random.default_rng([sorted(MATERIALS).index(material), KINDS.index(kind), 5])
    moved = 0
    for case in range(4):
        params, pan, pr = reference.pan_case(case, m, RADII, STEPS)
        h = random_field(rng, pan, m, kind)
        tracer = np.where(h > 0, rng.random(pan.shape) * h, 0.0) if case % 2 else None
        cx, cy = pan.centre
        for step in range(3):
            kh, kt = h.copy(), None if tracer is None else tracer.copy()
            k_changed = legacy_collapse(
                kh, kt, pan.inside, pr, float(cy), float(cx), pan.cell, np.zeros(pan.shape), np.zeros(pan.shape)
            )
            changed, h, tracer = reference.legacy_collapse(h, tracer, pan.inside, pr, float(cy), float(cx), pan.cell)
            what = f"{material} {kind} case {case} step {step}"
            assert k_changed == changed, what
            reference.assert_close(kh, h, max(h.max(), 1e-3), what + ": heights")
            if tracer is not None:
                reference.assert_close(kt, tracer, max(float(np.abs(tracer).max()), 1e-6), what + ": tracer")
            moved += changed
    if kind in ("heap", "column", "heaps"):
        assert moved > 0


def test_spill_over_wall_matches_the_reference():
    rng = np.random.default_rng(6)
    pan = Pan.round(9)
    cells = np.argwhere(pan.wall)
    for case in range(10):
        h = np.where(pan.inside, rng.uniform(0, 2.0 * pan.wall_height, pan.shape), 0.0)
        tracer = rng.random(pan.shape) * h if case % 2 else None
        kh, kt = h.copy(), None if tracer is None else tracer.copy()
        spilled, spilled_t = spill_over_wall(kh, kt, cells, pan.wall_height)
        ref_spilled, ref_t = reference.spill_over_wall(h, tracer, pan.wall, pan.wall_height)
        reference.assert_close(kh, h, pan.wall_height, f"case {case}")
        assert spilled == pytest.approx(ref_spilled, rel=TOL)
        if tracer is not None:
            reference.assert_close(kt, tracer, 1.0, f"case {case}: tracer")
            assert spilled_t == pytest.approx(ref_t, rel=TOL)


def test_the_cut_levels_are_the_connected_cut():
    """The reference's own claim (cut_levels): a footprint cell is cut at apex a (level > a)
    exactly when cells standing above the cone of apex a, with rice, connect it to the region
    (a flood fill from the region's boundary cells, run here for a few apexes)."""
    rng = np.random.default_rng(12)
    m = MATERIALS["fried_rice"]
    checked = 0
    for case in range(12):
        params, pan, pr = reference.pan_case(case, m, RADII, STEPS)
        xs, ys = reference.grid_coordinates(pan)
        h = random_field(rng, pan, m, ("heap", "heaps", "plateau", "wall_pile")[case % 4])
        pose = still_pose(rng, m)
        cn, bx, by = reference.frame_terms(*pose)
        e = np.where(pan.inside, cn * h + reference.bottom_elevation(xs, ys, bx, by), 0.0)
        tan_r, min_h = pr[reference.P_TAN_REPOSE], pr[reference.P_MIN_H]
        limits = reference.steep_drops(tan_r, pr[reference.P_REGION_TRIGGER], pan.cell, bx, by)
        cand = reference.slope_scan(h, None, e, pan.inside, pr, cn, bx, by, pan.cell, limits)[0]
        for region in reference.apex_regions(h, e, pan.inside, cand, min_h)[:3]:
            foot, dist, _, _, a_lo = reference.footprint(region, h, pan.inside, tan_r, cn, bx, by, xs, ys, pan.cell)
            level = reference.cut_levels(region, foot, h, e, dist, tan_r, min_h)
            index = {c: i for i, c in enumerate(foot)}
            for a in rng.uniform(a_lo, region.top, 4):
                above = {c for i, c in enumerate(foot) if e[c] + tan_r * dist[i] > a and (h[c] > min_h)}
                cut = {c for c in region.boundary if c in above}
                todo = list(cut)
                while todo:
                    y, x = todo.pop()
                    for dy, dx in reference.NEIGHBOURS_8:
                        n = (y + dy, x + dx)
                        if n in above and n not in cut:
                            cut.add(n)
                            todo.append(n)
                assert cut == {c for c in foot if level[index[c]] > a}
                checked += 1
    assert checked > 20
