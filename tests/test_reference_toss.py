"""The toss's kernels (granular_env/sim/toss.py: launch, flight, landing, the contact time)
against the readable references in tests/reference.py, on random states: heaps at the far rim
and elsewhere, layers, one cell at the rim, an empty pan; flicks of random strength, every
step in some cases (a flick while rice is airborne is ignored); the pan tilting during the
flight (the landing moves); with and without the serving plate (at the far rim, as Serve has
it, or beside another side); tracer on and off; the landed rice's momentum passed to the
flow's faces or not; two pan sizes, every material, 1/120 s and 1/30 s steps. The kernels are
called as PanSimulator calls them (toss_step with the packed parameter row, the flight row,
the ledger and the plate geometry of toss.py).

Agreement is to 1e-12 of each quantity's scale: the same arithmetic, summed in another order in
places (the launch centroid, the column centroids), so the two differ by rounding only
(measured: about 2e-15 of the scale); the landing test (the layer's height against the rice under it) sees
the same numbers."""

import math

import numpy as np
import pytest
import reference

from granular_env import MATERIALS, SimParams
from granular_env.sim.toss import (
    F_ACTIVE,
    F_DX,
    F_DY,
    F_FLIPPED,
    F_PX,
    F_STRENGTH,
    F_TIME,
    F_VX,
    F_X0,
    F_Y0,
    F_Z,
    G_COL,
    G_RADIUS,
    G_ROW,
    L_LANDED,
    L_LAUNCHED,
    L_PLATE,
    L_PLATE_TRACER,
    NUM_FLIGHT,
    NUM_LEDGER,
    Plate,
    add_contact_time,
    far_rim,
    pan_axes,
    plate_geometry,
    toss_step,
)
from granular_env.sim.transport import gravity_in_pan_frame, update_pose

RADII = (5, 10)
KINDS = ("far_heap", "heap", "layer", "rim_cell", "empty")
STEPS = (SimParams(), SimParams(sim_dt=1 / 30))


def random_field(rng, pan, kind):
    yy, xx = np.indices(pan.shape)
    cx, cy = pan.centre
    r = pan.radius / pan.cell
    if kind in ("far_heap", "heap"):  # far_heap: by the far rim (+y), where a flick takes rice
        c = (
            cy + (rng.uniform(0.4, 0.8) if kind == "far_heap" else rng.uniform(-0.8, 0.8)) * r,
            cx + rng.uniform(-0.4, 0.4) * r,
        )
        h = np.maximum(rng.uniform(0.01, 0.03) - 0.5 * pan.cell * np.hypot(yy - c[0], xx - c[1]), 0.0)
    elif kind == "layer":
        h = rng.uniform(0.002, 0.008) + rng.uniform(0, 0.003, pan.shape)
    elif kind == "rim_cell":  # one cell at the far rim
        h = np.zeros(pan.shape)
        x = int(round(cx)) + int(rng.integers(-1, 2))
        h[np.nonzero(pan.inside[:, x])[0].max(), x] = rng.uniform(0.002, 0.02)
    else:
        h = np.zeros(pan.shape)
    return np.where(pan.inside, h, 0.0)


def flight_row(f):
    """The reference's Flight as the kernel's flight row (toss.py's F_ columns)."""
    row = np.zeros(NUM_FLIGHT)
    row[F_ACTIVE], row[F_TIME] = float(f.active), f.time
    row[F_PX : F_PX + 3], row[F_VX : F_VX + 3] = f.p, f.v
    row[F_Y0], row[F_X0], row[F_DY], row[F_DX], row[F_Z] = f.y0, f.x0, f.dy, f.dx, f.z
    row[F_FLIPPED], row[F_STRENGTH] = float(f.flipped), f.strength
    return row


def run_toss(rng, material, kind, case, steps, pose=None, plate="random"):
    """One random case, `steps` steps of toss_step and its reference; returns (launches,
    landings, the reference's totals). pose, plate: fixed ones (then the pan holds still and
    only the first step flicks, at full strength) instead of the case's random ones."""
    fixed = pose is not None
    m = MATERIALS[material]
    params, pan, pr = reference.pan_case(case, m, RADII, STEPS)
    xs, ys = reference.grid_coordinates(pan)
    rim_y, facing = far_rim(pan, params.toss_lip_angle)
    # none; Serve's, beyond the far rim; one on the handle side, where the throw (-y) can land rice on it
    if plate == "random":
        plate = [None, Plate(angle=math.pi / 2), Plate(angle=-math.pi / 2 + rng.normal(0, 0.3), gap=0.0, radius=0.15)]
        plate = plate[case % 3]
    geom = plate_geometry(pan, plate)
    ref_plate = None if plate is None else (geom[G_ROW], geom[G_COL], geom[G_RADIUS])
    h = random_field(rng, pan, kind)
    track = case % 4 != 3
    tracer = np.where(h > 0, rng.random(pan.shape) * h, 0.0) if track else None
    carry = case % 2 == 0
    flow_vel = rng.normal(0, 0.05, (2,) + pan.shape) * (pan.inside & (h > 0))
    kh, kt, kv = h.copy(), None if tracer is None else tracer.copy(), flow_vel.copy()
    air_h, air_t = np.zeros(pan.shape), np.zeros(pan.shape) if track else None
    flight, ledger = np.zeros(NUM_FLIGHT), np.zeros(NUM_LEDGER)
    toss = reference.Toss(pan.shape, track)
    ref_ledger = dict.fromkeys(
        ("launched", "landed", "plate", "plate_tracer", "spilled", "spilled_tracer", "added"), 0.0
    )
    k_spilled = k_spilled_t = k_added = 0.0
    command = rng.uniform(-1, 1, 2) * params.max_tilt_rate * rng.choice([0.0, 0.5])
    if fixed:
        pose, command = np.array(pose, dtype=float), np.zeros(2)
    else:
        pose = rng.uniform(-0.3, 0.3, 2) * params.max_tilt
    flick_every_step = case % 5 == 1
    launches = landings = 0
    scale = max(h.max(), 1e-3)
    for step in range(steps):
        what = f"{material} {kind} case {case} step {step}"
        rate = np.zeros(2)
        update_pose(pose, rate, command, pr)  # the pan tilts during the flight (the pose is not under test)
        strength = rng.uniform(0.2, 1.0) if flick_every_step or step == 0 or rng.random() < 0.1 else 0.0
        if fixed:
            strength = 1.0 if step == 0 else 0.0
        was_flying = flight[F_ACTIVE] > 0.0
        changed, spilled, spilled_t = toss_step(
            kh,
            kt,
            air_h,
            air_t,
            pan.inside,
            xs,
            ys,
            rim_y,
            facing,
            flight,
            ledger,
            pose,
            strength,
            pr,
            geom,
            pan.cell,
            np.zeros(pan.shape[1]),
            kv,
            np.zeros(pan.shape),
            carry,
        )
        k_spilled += spilled
        k_spilled_t += spilled_t
        k_added += add_contact_time(kh, kt, pan.inside, pr)
        ref_changed, tally = reference.toss_step(
            h,
            tracer,
            toss,
            pan.inside,
            xs,
            ys,
            rim_y,
            facing,
            pose,
            strength,
            pr,
            ref_plate,
            pan.cell,
            flow_vel if carry else None,
        )
        for key, value in tally.items():
            ref_ledger[key] += value
        ref_ledger["added"] += reference.add_contact_time(h, tracer, pan.inside, pr)
        assert changed == ref_changed, what
        launches += changed and not was_flying
        landings += changed and was_flying
        reference.assert_close(kh, h, scale, what + ": heights")
        reference.assert_close(air_h, toss.air_h, scale, what + ": airborne")
        reference.assert_close(flight, flight_row(toss.flight), 1.0, what + ": flight")
        reference.assert_close(kv, flow_vel, 1.0, what + ": face velocities")
        area = pan.cell**2
        for column, key in ((L_LAUNCHED, "launched"), (L_LANDED, "landed"), (L_PLATE, "plate")):
            reference.assert_close(ledger[column], ref_ledger[key] * area, scale * area * h.size, what + ": " + key)
        reference.assert_close(k_spilled, ref_ledger["spilled"], scale * h.size, what + ": spilled")
        if track:
            t_scale = max(float(np.abs(tracer).max()), 1e-6)
            reference.assert_close(kt, tracer, t_scale, what + ": tracer")
            reference.assert_close(air_t, toss.air_t, t_scale, what + ": airborne tracer")
            reference.assert_close(
                ledger[L_PLATE_TRACER], ref_ledger["plate_tracer"] * area, t_scale * area * h.size, what
            )
            reference.assert_close(
                k_spilled_t, ref_ledger["spilled_tracer"], t_scale * h.size, what + ": spilled tracer"
            )
            reference.assert_close(k_added, ref_ledger["added"], t_scale * h.size, what + ": added")
        # nothing is lost: pan + airborne + spilled + plate is what the pan started with
        total = kh.sum() + air_h.sum() + k_spilled + ledger[L_PLATE] / area
        assert total == pytest.approx(
            h.sum() + toss.air_h.sum() + ref_ledger["spilled"] + ref_ledger["plate"], rel=1e-12, abs=1e-300
        )
    return launches, landings, ref_ledger


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_toss_step_matches_the_reference(material, kind):
    rng = np.random.default_rng([sorted(MATERIALS).index(material), KINDS.index(kind), 7])
    launches = landings = 0
    for case in range(6):
        steps = 12 if case % 2 else 45  # a flight lasts up to ~9 steps of 1/30 s (odd cases), ~35 of 1/120 s
        n_up, n_down, _ = run_toss(rng, material, kind, case, steps)
        launches += n_up
        landings += n_down
    if kind != "empty":
        assert launches > 0 and landings > 0
    else:
        assert launches == 0 and landings == 0  # an empty pan launches nothing


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_toss_step_matches_the_reference_long(material, kind):
    rng = np.random.default_rng([sorted(MATERIALS).index(material), KINDS.index(kind), 8])
    for case in range(30):
        run_toss(rng, material, kind, case, 120)


def test_a_flick_while_airborne_is_ignored_alike():
    """Flick every step: only the first launches, until the layer lands; then the next flick
    launches again (both the kernel and the reference; compared step by step in run_toss)."""
    rng = np.random.default_rng(9)
    launches, landings, _ = run_toss(rng, "fried_rice", "far_heap", 1, 90)  # case 1: a flick every step, 1/30 s
    assert landings >= 2 and launches in (landings, landings + 1)


@pytest.mark.parametrize("side", (-1, 1))
def test_a_toss_onto_the_plate_matches_the_reference(side):
    """A full flick from a pan pitched 0.3 rad towards a plate beside that rim (the handle
    side, -y, or the far side, +y: where a tilted throw carries the rice): some lands on the
    plate, some back in the pan or spilled, alike in both."""
    rng = np.random.default_rng(11)
    plate = Plate(angle=side * math.pi / 2, gap=0.0, radius=0.15)
    _, landings, totals = run_toss(rng, "fried_rice", "far_heap", 3, 15, pose=(0.3 * side, 0.0), plate=plate)
    assert landings == 1 and totals["plate"] > 0.0 and totals["landed"] + totals["spilled"] > 0.0


def test_pan_axes_match_the_reference_and_gravity():
    rng = np.random.default_rng(10)
    for pitch, roll in rng.uniform(-1.0, 1.0, (30, 2)):
        got = np.array(pan_axes(pitch, roll))
        ref = np.array(reference.pan_axes(pitch, roll))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-15)
        # gravity (0, 0, -g) in the pan frame, from the axes: as the transport has it
        g = np.array([0.0, 0.0, -9.81])
        gx, gy, gn = gravity_in_pan_frame(pitch, roll, 9.81)
        np.testing.assert_allclose([g @ ref[0], g @ ref[1], -(g @ ref[2])], [gx, gy, gn], rtol=0, atol=1e-14)
