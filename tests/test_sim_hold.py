"""Hold (issue 11, Done when): a pan tilted slowly and held keeps what a liquid would keep.

V_fluid(theta) = the tilted pan's volume under the horizontal plane through its lowest wall
top (`Pan.liquid_bound`). Ramped at <= 0.5 rad/s to each tilt from 10 deg to the max tilt
(5 deg apart) and held 10 s: a pour of V0 <= 0.9 V_fluid spills at most 1% of V0; a pour over
V_fluid keeps at least 0.97 V_fluid; over the last 5 s the spill rate is under 0.1% of V0 per
second. Every material, pans r=13 and r=21, sim_dt 1/120 and 1/30 s, pitch and roll.
"""

import functools
import math

import numpy as np
import pytest
from sim_helpers import cone, ramp_rates

from granular_env import MATERIALS, Pan, PanSimulator
from granular_env.sim.params import SimParams

TRANSPORTS = ["rigid", "flow"]
# The spill-rate criterion's known shortfalls, (radius, sim_dt, axis, transport, material): (strict,
# why); strict: the case is deterministic, so a fix shows as an XPASS failure. MODEL.md s.2.1.
# None since 2026-12-25 (stew's four: below). The rigid body meets it since a shift that moves
# under 1% of the body onto bare bottom jams it (until 2026-12-25: one that blocks 99%) and
# the collapse's relaxation makes its passes per 1/120 s at any step (before, 1000 mL pours
# drained 0.1-0.8% of V0 per s over the last 5 s at 20-40 deg), two of them since 2026-12-25
# (with the jam that holds rice piled onto the pile, 1000 mL pours at 40 deg on r=21 kept a
# wedge at the relaxation's tolerance that one pass drained at 0.13-0.18% of V0 per s).
# The flow meets it for rice and sand since its rolling layer and per-sub-step spill (before,
# 2-5x V_fluid pours at 30-40 deg kept spilling 0.15-0.7% of V0 per s); and met it for stew
# (until the bore's advection below) since a wall takes the push into it (before, the
# rice at the wall crept along it and rolled over the wall top: 500 mL pours at 35-40 deg
# drained 0.10-0.15% of V0 per s in 6 cases, and a 100 mL pour rolled to 35 deg at 1/120 s
# surged over the wall and spilled 7.8%, failing the keep criterion) and, in its last case,
# since the rolling layer is a field that carries what rolls down a slope on (before, a 500 mL
# pour rolled to 40 deg on r=21 at 1/30 s kept a surface steeper than repose that the layer,
# shed face by face, drained at 0.32% of V0 per s).
# Since the flow's advection conserves momentum at a bore (MODEL.md s.2.1), stew's 500 mL pour
# (2.7-2.8 V_fluid) rolled or pitched to 40 deg keeps more than a surface at repose through the
# lowest wall top holds, on a bed that friction and the passive pressure hold, and the rolling
# layer sheds the excess over the rim; it meets the criterion since stew's layer rolls at its
# own speed (Material.rolling_speed 0.6 m/s; before, at fried rice's 0.14 m/s, it drained 0.14-0.25%
# of V0 per s over the last 5 s in 4 cases: r=13 roll and r=21 pitch at 1/30 s, r=21 roll at both).
RATE_SHORT: dict[tuple, tuple[bool, str]] = {}
# The boundary pours' known shortfalls (0.9 V_fluid spills over 1%), keyed as RATE_SHORT: none.
# The rigid body meets it since rice piling onto its stopped pile counts as held by the jam
# (MODEL.md s.2.2; before, fried rice just past its friction angle kept creeping into its pile,
# whose top the relaxation passed over the rim: 1.03-1.60% of V0 in 6 cases). The flow meets
# it: scripts/shallow_water_check.py steps the same pours with a textbook well-balanced
# shallow-water solver and the same Coulomb friction.
BOUNDARY_SHORT: dict[tuple, tuple[bool, str]] = {}
RAMP_RATE = 0.5  # rad/s
HOLD = 10.0  # s
VOLUMES = (1e-4, 5e-4, 1e-3)  # m^3: under, around and over the liquid bound at most tilts
# and, at each tilt, 0.9 of that tilt's liquid bound: the largest pour the first criterion
# covers, where the rice meets the wall with the least room under the rim
BOUNDARY_SHARE = 0.9


def simulator(pan, transport, materials, params, seed):
    return PanSimulator(pan, materials, num_envs=len(materials), seed=seed, params=params, transport=transport)


@functools.cache  # the two tests share each run
def hold(radius, sim_dt, axis, transport, material):
    """(cases (tilt, volume), V0, V_fluid, spilled at the end, spilled 5 s before the end,
    whether the case is the tilt's BOUNDARY_SHARE pour), one pan per case: every tilt from 10
    deg to the max tilt (5 deg apart), every volume."""
    pan = Pan.round(radius)
    params = SimParams(sim_dt=sim_dt)
    max_tilt = params.max_tilt
    tilts = np.radians(np.arange(10.0, math.degrees(max_tilt) + 1e-9, 5.0))
    cases = [(t, v) for t in tilts for v in VOLUMES]
    cases += [(t, BOUNDARY_SHARE * liquid_bound(pan, t, axis)) for t in tilts]
    sim = simulator(pan, transport, [material] * len(cases), params, seed=radius)
    for i, (_, volume) in enumerate(cases):
        sim.reset(env_ids=[i], volume=volume)
    target = np.array([t for t, _ in cases])
    steps = round((max_tilt / RAMP_RATE + HOLD) / sim_dt)
    late = steps - round(5.0 / sim_dt)
    rates = np.zeros((len(cases), 2))
    spilled_late = None
    for n in range(steps):
        sim.step(ramp_rates(sim, target, axis, RAMP_RATE, rates))
        if n + 1 == late:
            spilled_late = sim.volumes()["spilled"].copy()
    assert np.allclose(sim.pose[:, axis], target)
    v = sim.volumes()
    np.testing.assert_allclose(v["pan"] + v["spilled"], v["initial"], rtol=1e-12)
    bound = [liquid_bound(pan, t, axis) for t in target]
    boundary = np.arange(len(cases)) >= len(tilts) * len(VOLUMES)
    return cases, v["initial"], np.array(bound), v["spilled"], spilled_late, boundary


def liquid_bound(pan, tilt, axis):
    pose = [0.0, 0.0]
    pose[axis] = tilt
    return pan.liquid_bound(*pose)


def label(case, v0, fluid):
    tilt, _ = case
    return f"{math.degrees(tilt):.0f} deg V0={1e6 * v0:.0f} mL V_fluid={1e6 * fluid:.0f} mL"


def hold_cases(test):
    """Parametrize `test` over every pan, step (1/120 s: slow), axis, material and transport."""
    for decorator in (
        pytest.mark.parametrize("radius", [13, 21]),
        pytest.mark.parametrize("sim_dt", [pytest.param(1 / 120, marks=pytest.mark.slow), 1 / 30],
                                ids=["dt120", "dt30"]),  # fmt: skip
        pytest.mark.parametrize("axis", [0, 1], ids=["pitch", "roll"]),
        pytest.mark.parametrize("material", list(MATERIALS)),
        pytest.mark.parametrize("transport", TRANSPORTS),
    ):
        test = decorator(test)
    return test


def expect_shortfall(request, short) -> None:
    """Mark the running case xfail when `short`, (strict, why) or None, names a known shortfall."""
    if short:
        request.applymarker(pytest.mark.xfail(strict=short[0], reason=short[1]))


def spill_failures(cases, v0, fluid, spilled, which):
    """The cases among `which` (a mask) with V0 <= BOUNDARY_SHARE V_fluid that spilled over 1% of V0."""
    return [f"{label(case, v0[i], fluid[i])}: spilled {spilled[i] / v0[i]:.1%} of V0"
            for i, case in enumerate(cases)
            if which[i] and v0[i] <= BOUNDARY_SHARE * fluid[i] * (1 + 1e-9)  # (the pour's rounding)
            and spilled[i] > 0.01 * v0[i]]  # fmt: skip


@hold_cases
def test_a_slowly_tilted_pan_keeps_what_a_liquid_would(radius, sim_dt, axis, material, transport):
    """The fixed pours: those under 0.9 V_fluid spill at most 1%, those over V_fluid keep 0.97 V_fluid."""
    cases, v0, fluid, spilled, _, boundary = hold(radius, sim_dt, axis, transport, material)
    kept = v0 - spilled
    failures = spill_failures(cases, v0, fluid, spilled, ~boundary)
    failures += [f"{label(case, v0[i], fluid[i])}: kept {kept[i] / fluid[i]:.1%} of V_fluid"
                 for i, case in enumerate(cases) if v0[i] > fluid[i] and kept[i] < 0.97 * fluid[i]]  # fmt: skip
    assert not failures, "\n".join(failures)


@hold_cases
def test_a_pour_of_0_9_v_fluid_spills_at_most_1_percent(radius, sim_dt, axis, material, transport, request):
    """The first criterion at its edge: 0.9 of each tilt's V_fluid, the least room under the rim."""
    expect_shortfall(request, BOUNDARY_SHORT.get((radius, sim_dt, axis, transport, material)))
    cases, v0, fluid, spilled, _, boundary = hold(radius, sim_dt, axis, transport, material)
    failures = spill_failures(cases, v0, fluid, spilled, boundary)
    assert not failures, "\n".join(failures)


@hold_cases
def test_a_held_pan_stops_spilling(radius, sim_dt, axis, material, transport, request):
    """Over the last 5 s of the hold the spill rate is under 0.1% of V0 per second."""
    expect_shortfall(request, RATE_SHORT.get((radius, sim_dt, axis, transport, material)))
    cases, v0, fluid, spilled, spilled_late, _ = hold(radius, sim_dt, axis, transport, material)
    rate = (spilled - spilled_late) / 5.0
    failures = [f"{label(case, v0[i], fluid[i])}: still spilling {rate[i] / v0[i]:.2%} of V0 per s"
                for i, case in enumerate(cases) if rate[i] >= 0.001 * v0[i]]
    assert not failures, "\n".join(failures)


def test_the_liquid_bound_of_a_level_pan_is_the_full_pan_and_falls_with_the_tilt():
    pan = Pan.round(13)
    full = pan.inside.sum() * pan.cell**2 * pan.wall_height
    assert pan.liquid_bound(0.0, 0.0) == pytest.approx(full, rel=1e-12)
    bounds = [pan.liquid_bound(math.radians(t), 0.0) for t in (5, 15, 25, 35)]
    assert all(a > b for a, b in zip(bounds, bounds[1:]))
    # symmetric pan: pitch and roll, either sign, give the same bound
    assert pan.liquid_bound(0.0, -math.radians(25)) == pytest.approx(bounds[2], rel=1e-9)
    # a tilt whose low wall top stands below the high rim's bottom keeps a wedge:
    # tan(theta) * diameter > wall height, so less than half the pan
    assert bounds[3] < 0.5 * full


def test_a_jammed_rigid_body_stays_stopped_until_the_tilt_turns():
    """The body slid against the low wall stops for good (the first version restarted it every
    step, pushing rice over the rim); tilting the other way frees it."""
    pan = Pan.round(13)
    sim = PanSimulator(pan, "fried_rice", seed=0, transport="rigid")
    sim.reset(volume=3e-4)
    tilt = math.radians(30.0)
    rates = np.zeros((1, 2))
    speeds, spilled = [], []
    for _ in range(round((tilt / RAMP_RATE + 4.0) / sim.dt)):
        sim.step(ramp_rates(sim, tilt, 0, RAMP_RATE, rates))
        speeds.append(np.hypot(*sim.velocity[0]))
        spilled.append(sim.volumes()["spilled"][0])
    last_second = round(1.0 / sim.dt)
    assert max(speeds[-last_second:]) == 0.0
    assert spilled[-1] == spilled[-last_second]
    assert sim.centre_of_mass()[0, 0] > 0.4 * pan.radius  # it rests against the +y wall
    for _ in range(round(2 * tilt / RAMP_RATE / sim.dt)):  # tilt back the other way
        sim.step(ramp_rates(sim, -tilt, 0, RAMP_RATE, rates))
    assert sim.centre_of_mass()[0, 0] < 0.0  # freed, it slid towards the new low wall


@pytest.mark.parametrize("material", ["fried_rice", "dry_sand"])
@pytest.mark.parametrize("sim_dt", [1 / 120, 1 / 30], ids=["dt120", "dt30"])
def test_a_rigid_body_eased_mid_pan_slides_on_to_the_wall_when_tilted_again(material, sim_dt):
    """A heap rolled to 25 deg, eased to 5 deg while it slides (it stops mid-pan), and rolled
    to 25 deg again slides on to the +x wall: the jam holds a pile, never a body on bare
    bottom. (A climb margin onto empty cells left a residue behind every cell along the gently
    tilted axis, which the jam took for rice piling onto a pile: the body stayed mid-pan at
    +0.08 R with the pan at 25 deg.)"""
    pan = Pan.round(13)
    sim = PanSimulator(pan, material, seed=0, transport="rigid", params=SimParams(sim_dt=sim_dt))
    cx, cy = pan.centre
    heap = cone(pan, (cy, cx - 0.6 * pan.radius / pan.cell), 0.35 * pan.radius, 1.0)  # at x = -0.6 R
    sim.reset(heights=heap * 2e-4 / (heap.sum() * pan.cell**2))
    rates = np.zeros((1, 2))
    for roll, seconds in ((25.0, 0.35), (5.0, 0.4), (25.0, 3.0)):
        for _ in range(round(seconds / sim.dt)):
            sim.step(ramp_rates(sim, math.radians(roll), 1, math.pi, rates))
    assert sim.centre_of_mass()[0, 1] > 0.5 * pan.radius


SETTLE = 6.0  # s into the hold (after the last pan's ramp): every pan at rest by then
# The pans that come to rest later, (radius, sim_dt, axis, material): (s into the hold, why). The
# hold runs SETTLE_AFTER s past it, so that staying exactly at rest is checked for as long.
LATE_SETTLE: dict[tuple, tuple[float, str]] = {
    (21, 1 / 120, 0, "stew"): (
        10.0,
        "stew's 500 mL pour pitched to 45 deg comes to rest 9.4 s into the hold: x-faces along the low wall slide at "
        "0.1-1.6 mm/s on a drive at mu_k g_n (the surface along the wall at the kinetic threshold), which the rest "
        "test frees through the push across them into backed rice (MODEL.md s.2.1, known departures)",
    ),
}
SETTLE_AFTER = HOLD - SETTLE  # s of the hold checked at rest


@pytest.mark.parametrize("radius", [13, 21])
@pytest.mark.parametrize("sim_dt", [pytest.param(1 / 120, marks=pytest.mark.slow), 1 / 30], ids=["dt120", "dt30"])
@pytest.mark.parametrize("axis", [0, 1], ids=["pitch", "roll"])
@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
def test_a_held_pan_comes_to_rest_and_stays_exactly_so(radius, sim_dt, axis, material):
    """Coulomb friction holds rice exactly at rest: the Hold pours (and 0.9 V_fluid) ramped to 40
    and 45 deg and held are all at rest (the flow's faces all at rest, the pan skipped) within
    SETTLE s of the hold's start (measured: within 4.7 s of their ramp's end; stew within 5.8 s
    but for LATE_SETTLE's), and their fields do not change by a bit over the next SETTLE_AFTER s.
    Before (until 2026-12-25), a face along the slope between rice and a cell holding no more
    than `flow_film` read that cell's push downhill, which its rice never follows, in its
    friction's direction, and crept along on a fraction of its friction at 1-200 um/s: 20 of
    these 64 sand pans and 1 of the 64 fried rice pans were at rest after 10 s, and over the
    last 5 s the field changed by up to 59 um (sand) and 138 um (rice), with no spill. And (until
    2026-12-25) a moving face took the push across it at its own earth pressure (k_pass where it
    moves into backed rice), which the rice across, at rest, never exerts: re-added to the
    friction's direction every sub-step, it turned the friction off the face by as much whatever
    the face's speed, and two stew pools (r=13 rolled to 45 deg with 500 mL, r=21 pitched to 40
    deg with 1000 mL, at 1/30 s) slid on at 2-5 mm/s on a drive within mu_k g_n, at rest only
    18-20 s into the hold (MODEL.md s.2.1)."""
    settle, _ = LATE_SETTLE.get((radius, sim_dt, axis, material), (SETTLE, ""))
    pan = Pan.round(radius)
    params = SimParams(sim_dt=sim_dt, max_tilt=math.radians(45.0))
    tilts = np.radians([40.0, 45.0])
    cases = [(t, v) for t in tilts for v in VOLUMES] + [(t, BOUNDARY_SHARE * liquid_bound(pan, t, axis)) for t in tilts]
    sim = simulator(pan, "flow", [material] * len(cases), params, seed=radius)
    for i, (_, volume) in enumerate(cases):
        sim.reset(env_ids=[i], volume=volume)
    target = np.array([t for t, _ in cases])
    rates = np.zeros((len(cases), 2))
    ramp = round(tilts.max() / RAMP_RATE / sim_dt)
    for _ in range(ramp + round(settle / sim_dt)):
        sim.step(ramp_rates(sim, target, axis, RAMP_RATE, rates))
    moving = [label(case, sim.initial_volume[i], liquid_bound(pan, case[0], axis))
              for i, case in enumerate(cases) if sim._settled[i] != 1.0]  # fmt: skip
    assert not moving, "not at rest: " + "; ".join(moving)
    at_rest = sim.heights.copy()
    for _ in range(round(SETTLE_AFTER / sim_dt)):
        sim.step(ramp_rates(sim, target, axis, RAMP_RATE, rates))
        assert (sim._settled == 1.0).all()
    np.testing.assert_array_equal(sim.heights, at_rest)
