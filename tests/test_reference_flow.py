"""The flow's numba kernels (granular_env/sim/transport_flow.py) against the slow, readable
references in tests/reference.py, on random fields: heaps, piles against a wall, thin films about
the film thickness, an empty pan, bumpy layers; tracer on and off; faces at rest, creeping
(slower than one sub-step's friction) and moving; poses below and above the friction angle and
random tilt rates; several pan sizes and every material; the simulator's 1/120 s and the
envs' 1/30 s steps. The kernels are called as PanSimulator calls them (granular_env/sim/
simulator.py): the packed parameter row of params.py, the flow's grids of packed.FLOW_STATE
(face velocities and rolling layer) and a zeroed (FLOW_WORK.size, H, W) scratch.

Agreement is to 1e-12 (relative to the field's scale): the reference does the same arithmetic
in (mostly) the same order, so the two differ by rounding only (measured: under 1e-16); any
difference of an algorithm shows as a gross mismatch."""

import math

import numpy as np
import pytest
import reference

from granular_env import MATERIALS, Pan, SimParams
from granular_env.sim.packed import FLOW_STATE, FLOW_WORK
from granular_env.sim.params import P_DT, P_FILM, P_G, P_K_PASS, pack_params
from granular_env.sim.transport import gravity_in_pan_frame
from granular_env.sim.transport_flow import (
    FACE_PUSH_POS,
    _classify_faces,
    _largest_gn,
    _resolve_support,
    flow_speed,
    flow_step,
    rice_rows,
    rows_speed,
    substeps_left,
)

TOL = 1e-12
RADII = (3, 5, 8, 13)
KINDS = ("heap", "wall_pile", "crater", "thin_film", "bumpy", "empty")
STEPS = (SimParams(), SimParams(sim_dt=1 / 30))  # the simulator's default step and the envs'


def random_field(rng, pan, material, kind):
    """Heights (m) of one `kind` of field, zero outside the pan."""
    H, W = pan.shape
    yy, xx = np.indices(pan.shape)
    cx, cy = pan.centre
    r = pan.radius
    if kind == "heap":  # a cone at up to 1.5x the repose slope, somewhere in the pan
        c = (cy + rng.uniform(-0.5, 0.5) * r / pan.cell, cx + rng.uniform(-0.5, 0.5) * r / pan.cell)
        slope = rng.uniform(0.3, 1.5) * material.repose_slope
        h = np.maximum(slope * (rng.uniform(0.3, 0.9) * r - np.hypot(yy - c[0], xx - c[1]) * pan.cell), 0.0)
    elif kind == "wall_pile":  # a wedge leaning on the wall on one side
        angle = rng.uniform(0, 2 * math.pi)
        d = ((yy - cy) * math.sin(angle) + (xx - cx) * math.cos(angle)) * pan.cell  # towards that wall
        h = np.maximum(rng.uniform(0.3, 1.3) * material.repose_slope * (d - rng.uniform(-0.3, 0.5) * r), 0.0)
    elif kind == "crater":  # a layer with a conical pit: faces on either side push into it
        c = (cy + rng.uniform(-0.3, 0.3) * r / pan.cell, cx + rng.uniform(-0.3, 0.3) * r / pan.cell)
        slope = rng.uniform(0.5, 1.5) * material.repose_slope
        h = np.minimum(slope * np.hypot(yy - c[0], xx - c[1]) * pan.cell, rng.uniform(0.01, 0.03))
    elif kind == "thin_film":  # cells about the film thickness: some flow, some may not
        h = rng.uniform(0.0, 4.0, pan.shape) * SimParams().flow_film * (rng.random(pan.shape) < 0.7)
    elif kind == "bumpy":  # a layer with random columns on it
        h = rng.uniform(0.002, 0.01) + rng.exponential(0.004, pan.shape) * (rng.random(pan.shape) < 0.3)
    else:
        h = np.zeros(pan.shape)
    return np.where(pan.inside, h, 0.0)


def random_velocities(rng, pan, h, scale):
    """Face velocities (m/s) on the faces between two pan cells where either holds rice (the
    simulator keeps every other face at 0)."""
    vel = rng.normal(0.0, scale, (2,) + pan.shape)
    rice = h > 0.0
    for axis in range(2):
        face = pan.inside & np.roll(pan.inside, -1, axis) & (rice | np.roll(rice, -1, axis))
        if axis == 0:
            face[-1, :] = False  # the last row and column have no + cell
        else:
            face[:, -1] = False
        vel[axis] *= face
    return vel


def random_layer(rng, h):
    """A rolling layer (m): none, or a random share of the rice of about half the cells."""
    if rng.random() < 0.3:
        return np.zeros_like(h)
    return h * rng.random(h.shape) * (rng.random(h.shape) < 0.5)


def flow_grids(vel, layer):
    """The kernel's flow state (packed.FLOW_STATE) from face velocities and a rolling layer."""
    flow = np.zeros((FLOW_STATE.size,) + layer.shape)
    flow[FLOW_STATE.slice("vel")] = vel
    flow[FLOW_STATE.rolling] = layer
    return flow


def work_grids(pan, fill=0.0):
    """The kernel's scratch (packed.FLOW_WORK) for `pan`, filled with `fill`."""
    return np.full((FLOW_WORK.size,) + pan.shape, fill)


def random_case(rng, material, kind, radius, params):
    pan = Pan.round(radius)
    pr = pack_params(params, material, pan.cell, pan.wall_height)
    h = random_field(rng, pan, material, kind)
    tracer = np.where(h > 0, rng.random(pan.shape), 0.0) if rng.random() < 0.5 else None
    # at rest, creeping (below one sub-step's friction, ~1e-3 m/s), moving, or (rarely) far
    # too fast, past what flow_max_substeps resolves: the Courant guard then caps the faces
    speeds = [0.0, 3e-4, 0.02, 0.3, 0.0, 3e-4, 0.02, 0.3, 40.0]
    vel = random_velocities(rng, pan, h, float(rng.choice(speeds)))
    # below the friction angle, or up to 1.6x it (within the max tilt), in a random direction
    tilt = rng.uniform(0.0, min(1.6 * material.friction_angle, params.max_tilt))
    # a random direction, or nearly along an axis (a tilt in pitch or roll alone: the faces
    # along the slide then feel a drive of almost 0)
    direction = rng.uniform(0, 2 * math.pi)
    if rng.random() < 0.5:
        direction = rng.integers(4) * math.pi / 2 + rng.normal(0, 1e-5)
    pose = np.array([tilt * math.cos(direction), tilt * math.sin(direction)])
    rate = rng.uniform(-1, 1, 2) * params.max_tilt_rate * rng.choice([0.0, 0.3, 1.0])
    return pan, pr, h, tracer, vel, pose, rate


def assert_close(kernel, ref, scale, what):
    np.testing.assert_allclose(kernel, ref, rtol=0, atol=TOL * max(scale, 1e-30), err_msg=what)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_flow_step_matches_the_reference(material, kind):
    """A few steps from random states (a rolling layer among them), each compared: heights,
    tracer, face velocities, rolling layer, the mean velocity and the returned moving flag."""
    m = MATERIALS[material]
    rng = np.random.default_rng([sorted(MATERIALS).index(material), KINDS.index(kind)])
    moved = rolled = 0
    for case in range(4):
        params = STEPS[case % 2]
        pan, pr, h, tracer, vel, pose, rate = random_case(rng, m, kind, RADII[case], params)
        H, W = pan.shape
        layer = random_layer(rng, h)
        kh, kt, kf = h.copy(), None if tracer is None else tracer.copy(), flow_grids(vel, layer)
        ref = (h, tracer, vel, layer)
        mean_vel, scratch = np.zeros(2), work_grids(pan)
        h_scale = max(h.max(), pr[P_FILM])
        for step in range(3):
            moving = flow_step(kh, kt, kf, pan.inside, pose, rate, pr, pan.cell, mean_vel, scratch)
            ref_moving, *ref, ref_mean = reference.flow_step(*ref, pan.inside, pose, rate, pr, pan.cell)
            what = f"{material} {kind} case {case} step {step}"
            assert moving == ref_moving, what
            assert_close(kh, ref[0], h_scale, what + ": heights")
            assert kh.min() >= 0.0, what
            if tracer is not None:
                assert_close(kt, ref[1], 1.0, what + ": tracer")
            v_scale = max(np.abs(ref[2]).max(), 1.0)
            assert_close(kf[FLOW_STATE.slice("vel")], ref[2], v_scale, what + ": face velocities")
            assert_close(kf[FLOW_STATE.rolling], ref[3], h_scale, what + ": rolling layer")
            assert np.all(ref[3] <= np.where(ref[0] > pr[P_FILM], ref[0], 0.0)), what  # within the rice
            assert_close(mean_vel, ref_mean, v_scale, what + ": mean velocity")
            moved += moving
            rolled += bool(np.any(ref[3] > 0.0))
            pose = np.clip(pose + rate * params.sim_dt, -params.max_tilt, params.max_tilt)
    if kind in ("heap", "wall_pile", "crater", "bumpy"):
        assert moved > 0  # the cases reach the moving branch
        assert rolled > 0  # and carry a rolling layer on


def _kernel_codes(h, vel, inside, axis, gx, gy, gn, pr, cell, dts):
    H, W = h.shape
    code = np.full((H, W), -1.0)
    excess = np.zeros((H, W))  # the faces' rolling excess (the kernel's scratch flux[2 + axis])
    band, spans = visited_rows(h, vel, pr[P_FILM])
    waiting = np.full((H, W), np.nan)
    n = _classify_faces(h, vel, inside, axis, gx, gy, gn, pr, 1.0 / cell, dts, code, excess, waiting, band, spans)
    before = code.copy()
    # the waiting faces, listed in the order of the scan (row by row) as flat indices
    assert np.array_equal(waiting.ravel()[:n], np.flatnonzero(before >= FACE_PUSH_POS))
    _resolve_support(code, vel, h, inside, axis, pr[P_FILM], waiting, n)
    valid = span_mask(band, spans)  # the faces the kernel visits
    valid[H - 1 :] &= axis != 0  # (the last row's y-faces and the last column's x-faces are walls)
    valid[:, W - 1 :] &= axis != 1
    return before, code, excess, valid


def visited_rows(h, vel, film):
    """The kernel's rows around the rice (band, spans), from scratch filled with garbage."""
    spans, marks = np.full(h.shape, np.nan), np.full(h.shape, np.nan)
    return rice_rows(h, vel, film, spans, marks), spans


def span_mask(band, spans):
    """The cells in the rows' spans, as a bool mask."""
    mask = np.zeros(spans.shape, bool)
    for y in range(*band):
        mask[y, int(spans[y, 0]) : int(spans[y, 1])] = True
    return mask


@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_face_states_and_support_match_the_recursion(material):
    """Every face's state, before and after the support sweep, against the reference's
    classification and its recursive support (not a sweep): the kernel's claim that its two
    sweeps give the recursion's result; and every face's rolling excess (0 where a face is
    not classified at rest). The cases reach every state, and the support both holds and
    releases faces."""
    m = MATERIALS[material]
    rng = np.random.default_rng(10 + sorted(MATERIALS).index(material))
    seen = set()
    pushes = {reference.BACKED: 0, reference.FREE: 0}
    for case in range(30):
        params = STEPS[case % 2]
        pan, pr, h, _, vel, pose, _ = random_case(rng, m, KINDS[case % 5], RADII[case % 3], params)
        gx, gy, gn = gravity_in_pan_frame(pose[0], pose[1], pr[P_G])
        dts = params.sim_dt / 8
        for axis in range(2):
            before, after, excess, visited = _kernel_codes(h, vel, pan.inside, axis, gx, gy, gn, pr, pan.cell, dts)
            hh, ua, uc, ins = reference.faces_of_axis(h, vel, pan.inside, axis)
            f = reference.Faces(hh, ua, uc, ins, pan.cell)
            g_along, g_across = (gy, gx) if axis == 0 else (gx, gy)
            ref_before = reference.classify(f, g_along, g_across, gn, pr, dts)
            ref_after = reference.resolve_support(ref_before, ua, hh, ins, pr[P_FILM])
            at_rest = reference.faces_at_rest(f, gn, pr, dts)[2]
            ref_excess = np.where(at_rest, reference.rolling_excess(f, g_along, g_across, gn, pr), 0.0)
            if axis == 1:
                ref_before, ref_after, ref_excess = ref_before.T, ref_after.T, ref_excess.T
            assert_close(excess[visited], ref_excess[visited], max(h.max(), pr[P_FILM]), "rolling excess")
            # outside the kernel's box every face is empty (the reference's NONE)
            assert np.all(ref_after[~visited] == 0.0)
            np.testing.assert_array_equal(before[visited], ref_before[visited])
            np.testing.assert_array_equal(after[visited], ref_after[visited])
            seen |= set(np.unique(ref_before).tolist())
            push = (ref_before == reference.PUSH_POS) | (ref_before == reference.PUSH_NEG)
            # a face is held "only if pushed back" when a pressure above the active one could
            # hold it, i.e. gravity along it outweighs the active pressure: it then pushes the
            # way gravity does, so on one axis all pushes share a sign, and two faces never
            # push against each other (the support's "pushing back" case cannot arise)
            assert not np.any(ref_before == (reference.PUSH_NEG if g_along > 0 else reference.PUSH_POS))
            for state in pushes:
                pushes[state] += int(np.count_nonzero(push & (ref_after == state)))
    assert {reference.HELD, reference.MOVING, reference.FREE} <= seen and seen & {
        reference.PUSH_POS,
        reference.PUSH_NEG,
    }
    assert pushes[reference.BACKED] > 0 and pushes[reference.FREE] > 0


def test_sub_steps_and_rice_rows_match_the_reference():
    rng = np.random.default_rng(20)
    for case in range(40):
        m = MATERIALS[sorted(MATERIALS)[case % 3]]
        params = STEPS[case % 2]
        pan, pr, h, _, vel, pose, _ = random_case(rng, m, KINDS[case % 6], RADII[case % 4], params)
        wave = math.sqrt(pr[P_K_PASS] * gravity_in_pan_frame(pose[0], pose[1], pr[P_G])[2])
        film = pr[P_FILM]
        speed, h_max, total = flow_speed(h, vel, wave, film)
        ref_speed = reference.signal_speed(h, vel, wave, film)
        assert speed == pytest.approx(ref_speed, rel=TOL, abs=1e-300)
        assert (h_max, total) == (h.max(), pytest.approx(h.sum(), rel=TOL, abs=1e-300))
        for left in (pr[P_DT], pr[P_DT] * rng.uniform(0.01, 1.0)):
            most = int(rng.integers(1, 80))
            assert substeps_left(speed, pr, pan.cell, left, most) == reference.substeps_left(ref_speed, pr, pan.cell,
                                                                                                left, most)
        band, spans = visited_rows(h, vel, film)
        # over the rows alone the same speed: every cell beyond holds at most the film and is at rest
        assert rows_speed(h, vel, wave, film, band, spans) == speed
        visited = reference.rice_rows(h, vel, film)
        np.testing.assert_array_equal(span_mask(band, spans), visited)
        rows = np.flatnonzero(visited.any(axis=1))
        assert band == ((rows[0], rows[-1] + 1) if len(rows) else (0, 0))


def test_the_count_takes_the_largest_g_n_still_to_come():
    """The wave speed of a count of the sub-steps left is sqrt(k_pass g_n h) with g_n the largest
    over the time those sub-steps span (a pan levelling raises it as it goes): never below
    g_n anywhere in that time, exact where one angle moves or both reach their least together."""
    rng = np.random.default_rng(21)
    pr = pack_params(SimParams(sim_dt=1 / 30), MATERIALS["fried_rice"], 0.006, 0.05)
    g = pr[P_G]
    for _ in range(300):
        pose, rate = rng.uniform(-0.8, 0.8, 2), rng.uniform(-3.0, 3.0, 2) * (rng.random(2) < 0.7)
        left = pr[P_DT] * rng.uniform(0.01, 1.0)
        bound = _largest_gn(pose, rate, left, pr)
        assert bound == pytest.approx(reference.largest_gn(pose, rate, left, g), rel=1e-15)
        t = np.linspace(0.0, left, 2001)
        sampled = g * np.cos(pose[0] - rate[0] * t) * np.cos(pose[1] - rate[1] * t)
        assert sampled.max() <= bound * (1 + 1e-15) and bound <= g
        if rate[1] == 0.0 or rate[0] == 0.0:
            assert bound == pytest.approx(sampled.max(), rel=2e-6)  # the dense samples' own error
    # levelling from 40 deg pitch at the rate limit within a 1/30 s step: g cos(40 deg - rate dt)
    pose, rate = np.array([math.radians(40) - 1.0 / 30, 0.0]), np.array([-1.0, 0.0])
    assert _largest_gn(pose, rate, 1 / 30, pr) == pytest.approx(g * math.cos(pose[0]), rel=1e-15)
    assert _largest_gn(np.array([0.01, 0.0]), np.array([1.0, 0.0]), 1 / 30, pr) == g  # crosses level


def test_an_empty_pan_stops_every_face():
    pan = Pan.round(5)
    pr = pack_params(SimParams(), MATERIALS["fried_rice"], pan.cell, pan.wall_height)
    h = np.zeros(pan.shape)
    vel = np.random.default_rng(0).normal(0, 0.1, (2,) + pan.shape)
    mean_vel = np.ones(2)
    layer = np.full(pan.shape, 1e-4)  # stale: an empty pan has no rolling layer either
    kf = flow_grids(vel, layer)
    moving = flow_step(
        h, None, kf, pan.inside, np.array([0.3, 0.1]), np.zeros(2), pr, pan.cell, mean_vel, work_grids(pan)
    )
    ref_moving, _, _, ref_vel, ref_layer, ref_mean = reference.flow_step(
        h, None, vel, layer, pan.inside, np.array([0.3, 0.1]), np.zeros(2), pr, pan.cell
    )
    assert not moving and not ref_moving
    assert np.all(kf == 0.0) and np.all(ref_vel == 0.0) and np.all(ref_layer == 0.0)
    assert np.all(mean_vel == 0.0) and np.all(ref_mean == 0.0)


def test_gravity_in_pan_frame_matches_the_reference():
    rng = np.random.default_rng(30)
    for pitch, roll in rng.uniform(-1.2, 1.2, (50, 2)):
        got = gravity_in_pan_frame(pitch, roll, 9.81)
        ref = reference.gravity_in_pan_frame(pitch, roll, 9.81)
        np.testing.assert_allclose(got, ref, rtol=1e-15, atol=1e-15)
    # MODEL.md s.2: positive pitch lowers the +y rim (gravity along +y), positive roll the +x rim
    gx, gy, gn = reference.gravity_in_pan_frame(0.2, 0.0, 9.81)
    assert gx == 0.0 and gy > 0.0 and gn == pytest.approx(9.81 * math.cos(0.2))
    gx, gy, _ = reference.gravity_in_pan_frame(0.0, 0.2, 9.81)
    assert gx > 0.0 and gy == 0.0


@pytest.mark.parametrize("dt", [1 / 120, 1 / 30])
def test_a_step_ending_past_the_friction_angle_does_not_report_rest(dt):
    """flow_step's contract: False means "the pan is at rest, and stays so until its pose or
    field changes". A layer tilted in one step from 0.3 deg below the friction angle to 0.3 deg
    above: the step's first sub-step (at its mid-time pose, below the angle) is at rest and the
    step ends there, False; a step at the end pose, unchanged, then slides. (In PanSimulator
    the layer stays put for good: held at that pose, nothing moves in 4 s.)"""
    m = MATERIALS["fried_rice"]
    pan = Pan.round(10)
    pr = pack_params(SimParams(sim_dt=dt), m, pan.cell, pan.wall_height)
    h = np.where(pan.inside, 0.006, 0.0)
    vel, mean_vel, scratch = np.zeros((FLOW_STATE.size,) + pan.shape), np.zeros(2), work_grids(pan)
    end = np.array([m.friction_angle + math.radians(0.3), 0.0])
    rate = np.array([math.radians(0.6) / dt, 0.0])
    at_rest = not flow_step(h, None, vel, pan.inside, end, rate, pr, pan.cell, mean_vel, scratch)
    slides = flow_step(h, None, vel, pan.inside, end, np.zeros(2), pr, pan.cell, mean_vel, scratch)
    assert not (at_rest and slides)


@pytest.mark.parametrize("field", ["layer", "steep_cone"])
def test_flow_step_does_not_read_its_scratch(field):
    """scratch is documented as work space: what it held before the call should not matter,
    on a sliding layer and on a cone steeper than repose whose rolling layer rolls (the
    faces' excess grids are scratch, written only inside the rice's box)."""
    m = MATERIALS["fried_rice"]
    pan = Pan.round(8)
    pr = pack_params(SimParams(sim_dt=1 / 30), m, pan.cell, pan.wall_height)
    yy, xx = np.indices(pan.shape)
    cone = np.maximum(1.2 * m.repose_slope * (0.05 - np.hypot(yy - pan.centre[1], xx - pan.centre[0]) * pan.cell), 0)
    h0 = np.where(pan.inside, 0.01 if field == "layer" else cone, 0.0)
    pose = np.array([0.5, 0.3]) if field == "layer" else np.zeros(2)
    results = []
    for fill in (0.0, 1.0, -1e-3, np.nan):
        h, flow, mean_vel = h0.copy(), np.zeros((FLOW_STATE.size,) + pan.shape), np.zeros(2)
        scratch = work_grids(pan, fill)
        for _ in range(3):
            flow_step(h, None, flow, pan.inside, pose, np.zeros(2), pr, pan.cell, mean_vel, scratch)
        results.append((h, flow))
    assert field == "layer" or np.any(results[0][1][FLOW_STATE.rolling] > 0.0)  # the layer rolled
    for h, flow in results[1:]:
        np.testing.assert_array_equal(h, results[0][0])
        np.testing.assert_array_equal(flow, results[0][1])


@pytest.mark.parametrize("dt", [1 / 120, 1 / 180, 1 / 240])
def test_a_thin_front_fed_by_a_faster_flow_does_not_overshoot_it(dt):
    """A 0.05 mm front cell fed through a 0.4 mm cell at 0.5 m/s, pitched past the friction
    angle, one sub-step of dt: the bore's advecting speed (the flux over the front's mean
    height, 4 m/s: a Courant number of 1.7-3.5 here) is held to a Courant number of 1, so the
    front face ends within the forces' difference of the face behind it (without the hold 1.7x
    it at 1/240 s, 2.2x at 1/120 s: MODEL.md s.2.1 step 3), and the kernel matches the
    reference."""
    m = MATERIALS["fried_rice"]
    pan = Pan.round(13)
    pr = pack_params(SimParams(sim_dt=dt, flow_max_substeps=1), m, pan.cell, pan.wall_height)
    y, x = 14, 14
    h = np.zeros(pan.shape)
    h[y - 1, x], h[y, x] = 4e-4, 5e-5
    vel = np.zeros((2,) + pan.shape)
    vel[0, y - 1, x], vel[0, y, x] = 0.5, 0.02
    layer = np.zeros(pan.shape)
    kf, mean_vel = flow_grids(vel, layer), np.zeros(2)
    pose = np.array([math.radians(30.0), 0.0])
    flow_step(h.copy(), None, kf, pan.inside, pose, np.zeros(2), pr, pan.cell, mean_vel, work_grids(pan))
    _, _, _, ref_vel, _, _ = reference.flow_step(h, None, vel, layer, pan.inside, pose, np.zeros(2), pr, pan.cell)
    assert_close(kf[FLOW_STATE.slice("vel")], ref_vel, 1.0, "face velocities")
    front, behind = ref_vel[0, y, x], ref_vel[0, y - 1, x]
    assert 0.0 < front <= 1.01 * behind < pan.cell / dt
