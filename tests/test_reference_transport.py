"""The rigid one-object body's kernels (granular_env/sim/transport.py) against the readable
references in tests/reference.py, on random states: heaps, layers, piles against the wall, one
cell, an empty pan; the body at rest, creeping under the rest speed, sliding, fast enough to
shift several cells a step, jammed or not; poses below and above the friction angle and at the
max tilt; two pan sizes, every material, the simulator's 1/120 s and the envs' 1/30 s steps.
The kernels are called as PanSimulator calls them (the packed parameter row of params.py).

Agreement is to 1e-12 of each quantity's scale: the reference does the same arithmetic in the
same order (the shifts' order is part of the result and followed), so the two differ by
rounding only (measured: under 1e-15); a difference of algorithm shows as a gross mismatch."""

import math

import numpy as np
import pytest
import reference

from granular_env import MATERIALS, Pan, SimParams
from granular_env.sim.params import pack_params
from granular_env.sim.transport import shift_field, transport_step, update_pose

TOL = 1e-12
RADII = (5, 10)
KINDS = ("heap", "layer", "wall_pile", "one_cell", "empty")
STEPS = (SimParams(), SimParams(sim_dt=1 / 30))


def random_field(rng, pan, material, kind):
    """Heights (m) of one `kind` of field, zero outside the pan."""
    yy, xx = np.indices(pan.shape)
    cx, cy = pan.centre
    r = pan.radius / pan.cell
    if kind == "heap":
        c = (cy + rng.uniform(-0.5, 0.5) * r, cx + rng.uniform(-0.5, 0.5) * r)
        h = np.maximum(
            material.repose_slope * pan.cell * (rng.uniform(0.3, 0.9) * r - np.hypot(yy - c[0], xx - c[1])), 0
        )
    elif kind == "layer":
        h = rng.uniform(0.002, 0.01) + rng.uniform(0, 0.004, pan.shape)
    elif kind == "wall_pile":  # a wedge against the wall, up to above the wall height
        a = rng.uniform(0, 2 * math.pi)
        d = ((yy - cy) * math.sin(a) + (xx - cx) * math.cos(a)) / r
        h = np.maximum(rng.uniform(0.01, 0.06) * (d - rng.uniform(0.0, 0.6)), 0.0)
    elif kind == "one_cell":
        h = np.zeros(pan.shape)
        ys, xs = np.nonzero(pan.inside)
        i = rng.integers(len(ys))
        h[ys[i], xs[i]] = rng.uniform(0.001, 0.02)
    else:
        h = np.zeros(pan.shape)
    return np.where(pan.inside, h, 0.0)


def random_state(rng, pan, material, params):
    """(vel, offset, pose, command, jam) of the body."""
    speed = rng.choice([0.0, 1e-5, 0.05, 0.3, 1.5])
    vel = rng.normal(0.0, 1.0, 2) * speed
    offset = rng.uniform(-0.5, 0.5, 2)
    tilt = rng.choice([rng.uniform(0, 0.9), rng.uniform(1.0, 1.6), 10.0]) * material.friction_angle
    tilt = min(tilt, params.max_tilt)
    direction = rng.uniform(0, 2 * math.pi) if rng.random() < 0.6 else rng.integers(4) * math.pi / 2
    pose = np.array([tilt * math.cos(direction), tilt * math.sin(direction)])
    command = rng.uniform(-1.5, 1.5, 2) * params.max_tilt_rate * rng.choice([0.0, 1.0])
    jam = rng.choice([-1.0, 0.0, 0.0, 1.0], 2)
    return vel, offset, pose, command, jam


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_transport_step_matches_the_reference(material, kind):
    """Several steps from random states (pose updated as the simulator does), each compared:
    moved, heights, tracer, velocity, offset and jam."""
    m = MATERIALS[material]
    rng = np.random.default_rng([sorted(MATERIALS).index(material), KINDS.index(kind), 1])
    shifted = 0
    for case in range(6):
        params, pan, pr = reference.pan_case(case, m, RADII, STEPS)
        xs, ys = reference.grid_coordinates(pan)
        h = random_field(rng, pan, m, kind)
        tracer = np.where(h > 0, rng.random(pan.shape), 0.0) if case % 3 else None
        vel, offset, pose, command, jam = random_state(rng, pan, m, params)
        if case == 0:  # one sure slide: fast, free, down a pan tilted past the friction angle
            vel, jam, pose = np.array([0.8, -0.3]), np.zeros(2), np.array([1.3, -0.4]) * m.friction_angle
            if kind == "one_cell":  # at the centre, away from the wall it would meet
                cx, cy = pan.centre
                h = np.zeros(pan.shape)
                h[int(round(cy)), int(round(cx))] = 0.01
        k_state = [h.copy(), None if tracer is None else tracer.copy(), vel.copy(), offset.copy(), jam.copy()]
        r_state = [h, tracer, vel, offset, jam]
        scale = max(h.max(), 1e-3)
        for step in range(4):
            what = f"{material} {kind} case {case} step {step}"
            k_pose, k_rate = pose.copy(), np.zeros(2)
            k_changed = update_pose(k_pose, k_rate, command, pr)
            pose_ref, rate_ref, changed_ref = reference.update_pose(pose, command, pr)
            assert k_changed == changed_ref, what
            reference.assert_close(k_pose, pose_ref, 1.0, what + ": pose")
            reference.assert_close(k_rate, rate_ref, 1.0, what + ": rate")
            pose = pose_ref
            kh, kt, kv, ko, kj = k_state
            moved = transport_step(kh, kt, pan.inside, kv, ko, k_pose, pr, pan.cell, xs, ys, np.zeros(pan.shape), kj)
            ref_moved, *r_state = reference.transport_step(
                *r_state[:2], pan.inside, *r_state[2:4], pose, pr, pan.cell, xs, ys, r_state[4]
            )
            assert moved == ref_moved, what
            reference.assert_close(kh, r_state[0], scale, what + ": heights")
            if tracer is not None:
                reference.assert_close(kt, r_state[1], 1.0, what + ": tracer")
            reference.assert_close(kv, r_state[2], max(np.abs(r_state[2]).max(), 1.0), what + ": velocity")
            reference.assert_close(ko, r_state[3], 1.0, what + ": offset")
            np.testing.assert_array_equal(kj, r_state[4], err_msg=what + ": jam")
            assert kh.sum() == pytest.approx(h.sum(), rel=1e-12, abs=1e-300), what  # volume to rounding
            shifted += moved
    if kind != "empty":
        assert shifted > 0  # the cases reach the shifts


@pytest.mark.parametrize("radius", RADII)
def test_shift_field_matches_the_reference_in_every_direction(radius):
    """One shift each way, onto rice, against the wall and into it, with climb limits from far
    below to above 0 and tilted frames: heights, tracer, the blocked share and the free share."""
    pan = Pan.round(radius)
    xs, ys = reference.grid_coordinates(pan)
    rng = np.random.default_rng(40 + radius)
    m = MATERIALS["fried_rice"]
    for case in range(24):
        h = random_field(rng, pan, m, KINDS[case % 4])
        tracer = np.where(h > 0, rng.random(pan.shape), 0.0) if case % 2 else None
        pitch, roll = rng.uniform(-0.6, 0.6, 2)
        cn, bx, by = reference.frame_terms(pitch, roll)
        b = reference.bottom_elevation(xs, ys, bx, by)
        climb = rng.choice([-0.01, -1e-3, 0.0, 2e-3])
        dy, dx = [(1, 0), (-1, 0), (0, 1), (0, -1)][case % 4]
        kh, kt = h.copy(), None if tracer is None else tracer.copy()
        blocked, free = shift_field(kh, kt, pan.inside, dy, dx, climb, cn, b, pan.wall_height)
        reference_shift = reference.shift_field(h, tracer, pan.inside, dy, dx, climb, cn, b, pan.wall_height)
        rh, rt, ref_blocked, ref_free = reference_shift
        what = f"r{radius} case {case} ({dy}, {dx})"
        reference.assert_close(kh, rh, max(h.max(), 1e-3), what)
        if tracer is not None:
            reference.assert_close(kt, rt, 1.0, what + ": tracer")
        assert blocked == pytest.approx(ref_blocked, rel=TOL, abs=TOL), what
        assert free == pytest.approx(ref_free, rel=TOL, abs=TOL), what


def test_a_body_slid_into_the_wall_jams_alike():
    """A layer sliding fast towards the +y wall on a steep pan: both shift it into the wall,
    jam, and then hold it (the velocity along the jammed axis stays 0)."""
    pan = Pan.round(10)
    m = MATERIALS["fried_rice"]
    params = SimParams(sim_dt=1 / 30)
    pr = pack_params(params, m, pan.cell, pan.wall_height)
    xs, ys = reference.grid_coordinates(pan)
    h = np.where(pan.inside, 0.004, 0.0)
    k = [h.copy(), None, np.array([1.5, 0.0]), np.zeros(2), np.zeros(2)]
    r = [h.copy(), None, np.array([1.5, 0.0]), np.zeros(2), np.zeros(2)]
    pose = np.array([params.max_tilt, 0.0])
    for step in range(30):
        moved = transport_step(
            k[0], None, pan.inside, k[2], k[3], pose, pr, pan.cell, xs, ys, np.zeros(pan.shape), k[4]
        )
        ref_moved, *r = reference.transport_step(r[0], None, pan.inside, r[2], r[3], pose, pr, pan.cell, xs, ys, r[4])
        assert moved == ref_moved, step
        reference.assert_close(k[0], r[0], 0.004, f"step {step}")
        reference.assert_close(k[2], r[2], 1.0, f"step {step}: velocity")
        np.testing.assert_array_equal(k[4], r[4])
    assert r[4][0] == 1.0 and r[2][0] == 0.0  # jammed against the +y wall, held there
    assert np.sum(r[0] > pan.wall_height) == 0  # not pushed over it
