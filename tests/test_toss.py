"""Toss, serve and tracer (issue 3): launch, flight, flipped landing, plate, contact-time
tracer and mixing index. Items refer to the issue's "Done when" list."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sim_helpers import settle

from granular_env import MATERIALS, Pan, PanSimulator, SimParams
from granular_env.sim.toss import (
    F_DY,
    F_Z,
    Plate,
    land,
    mixing_index,
    plate_facing_wall,
    plate_geometry,
    rim_distance,
)

PAN = Pan.round(10)
YS, XS = np.indices(PAN.shape, dtype=float)
CX, CY = PAN.centre
Y_REL = (YS - CY) * PAN.cell  # m from the centre, + towards the far rim
X_REL = (XS - CX) * PAN.cell
FAR = Y_REL[PAN.inside].max()


def far_wedge(top: float, depth: float) -> np.ndarray:
    """Rice slid against the far rim: `top` m deep at the rim, thinning to 0 over `depth` m."""
    return np.clip(top * (1.0 - (FAR - Y_REL) / depth), 0.0, None) * PAN.inside


def still(sim, steps: int, flick=None) -> None:
    zeros = np.zeros((sim.num_envs, 2))
    for _ in range(steps):
        sim.step(zeros, flick)
        flick = None


def launch_and_land(sim, strength: float, limit: int = 240) -> int:
    """Flick once from rest and step until the rice is down; returns the steps taken."""
    sim.step(np.zeros((sim.num_envs, 2)), np.full(sim.num_envs, strength))
    steps = 1
    while sim.airborne.any():
        sim.step(np.zeros((sim.num_envs, 2)))
        steps += 1
        assert steps < limit, "the rice never came down"
    return steps


def settled_sim(heights, params=None, plate=None, num_envs=1) -> PanSimulator:
    sim = PanSimulator(PAN, "fried_rice", num_envs=num_envs, seed=0, params=params, plate=plate)
    sim.reset(heights=heights)
    still(sim, 30)
    settle(sim, 0.0, 1.0, limit=2400)  # under the flow, until no cell changes (its rest is exact)
    return sim


def relative_error(v) -> np.ndarray:
    return np.abs(v["total"] - v["initial"]) / v["initial"]


# --- item 1: the invariant ---------------------------------------------------------------


@pytest.mark.parametrize("plate", [None, Plate(angle=0.7)])
def test_volume_invariant_over_random_steps_with_flicks(plate):
    """pan + airborne + spilled + plate == V0 to 1e-9 relative every step, B=8, all materials;
    and the flow's rolling layer (MODEL.md s.2.1) stays within the rice a launch, a landing or
    the spill leaves: at most the height, none where the height is within the film."""
    names = sorted(MATERIALS)
    B = 8
    sim = PanSimulator(PAN, [names[i % len(names)] for i in range(B)], num_envs=B, seed=7, plate=plate)
    rng = np.random.default_rng(11)
    max_rate = sim.sim_params.max_tilt_rate
    worst = 0.0
    flew = 0
    rolled = False
    last_plate = np.zeros(B)
    for step in range(2000):
        # a random walk of the pose that keeps coming back towards level
        rates = rng.uniform(-1.0, 1.0, (B, 2)) * max_rate - 2.0 * sim.pose / 0.5
        flick = np.where(rng.uniform(size=B) < 0.15, rng.uniform(size=B), 0.0)
        sim.step(rates, flick)
        v = sim.volumes()
        worst = max(worst, float(relative_error(v).max()))
        for key in ("pan", "airborne", "spilled", "plate"):
            assert np.all(v[key] >= 0.0), key
        held = np.where(sim.heights > sim.sim_params.flow_film, sim.heights, 0.0)
        assert np.all((sim.flow_rolling >= 0.0) & (sim.flow_rolling <= held)), step
        rolled |= bool(np.any(sim.flow_rolling > 0.0))
        assert np.all(v["plate"] >= last_plate)
        last_plate = v["plate"]
        flew += int(sim.airborne.sum())
        if step % 500 == 499:
            sim.reset(env_ids=np.arange(0, B, 2))
            last_plate = sim.volumes()["plate"]  # a reset pan starts a new plate
    assert worst <= 1e-9
    assert flew > 100  # the run really had rice in the air
    assert rolled  # and a rolling layer
    assert np.all(sim.volumes()["launched"] >= sim.volumes()["landed"])


# --- item 2: one full flick ---------------------------------------------------------------


def test_full_flick_flies_lands_in_time_mostly_in_pan_and_towards_the_handle():
    sim = settled_sim(far_wedge(0.03, 0.12), params=SimParams(contact_depth=0.0))
    sim.step(np.zeros((1, 2)), np.array([1.0]))
    v = sim.volumes()
    assert v["airborne"][0] > 0.0 and sim.airborne[0]
    assert v["launched"][0] == pytest.approx(v["airborne"][0], rel=1e-12)
    layer = sim.airborne_layer[0]
    launch_y = float((layer * Y_REL).sum() / layer.sum())
    # tag the flying rice: concentration 1 in the air, 0 in the pan
    sim.tracer[:] = 0.0
    sim.airborne_tracer[:] = sim.airborne_layer
    steps = 1
    while sim.airborne[0]:
        still(sim, 1)
        steps += 1
        assert steps < 240
    flight_time = (steps - 1) * sim.dt
    assert 0.15 <= flight_time <= 0.5
    v = sim.volumes()
    assert v["airborne"][0] == 0.0
    assert v["landed"][0] >= 0.9 * v["launched"][0]
    tag = sim.tracer[0]
    landed_y = float((tag * Y_REL).sum() / tag.sum())
    assert landed_y < launch_y - 0.05  # at least 5 cm nearer the handle


def test_flight_calibrated_to_a_home_toss():
    """Level pan, flick 1: lifts toss_lift (10 cm, Ko & Hu 2020) and is aloft 2 v / g = 0.29 s."""
    params = SimParams()
    sim = settled_sim(far_wedge(0.03, 0.12), params=params)
    sim.step(np.zeros((1, 2)), np.array([1.0]))
    apex = 0.0
    steps = 0
    while sim.airborne[0]:
        apex = max(apex, sim.flight[0, F_Z])
        still(sim, 1)
        steps += 1
    assert params.gravity == 9.81
    expected = 2.0 * math.sqrt(2.0 * 9.81 * params.toss_lift) / 9.81
    assert abs(steps * sim.dt - expected) <= sim.dt
    assert apex == pytest.approx(params.toss_lift, rel=0.02)


def test_flick_on_a_tilted_pan_changes_the_flight():
    """The pan's pose turns the launch velocity: a pan pitched towards the far rim drifts the
    flight that way, so the rice lands further from the handle than on a level pan."""
    heights = far_wedge(0.03, 0.12)
    ends = []
    for pitch in (0.0, 0.2):
        sim = PanSimulator(PAN, "dry_sand", seed=0)  # friction angle 24 deg: the wedge holds at 0.2 rad
        sim.reset(heights=heights, pose=(pitch, 0.0))
        sim.step(np.zeros((1, 2)), np.array([1.0]))
        while True:
            dy = sim.flight[0, F_DY]
            still(sim, 1)
            if not sim.airborne[0]:
                break
        ends.append(dy)
    assert ends[1] > ends[0] + 0.01


# --- item 3: strength ---------------------------------------------------------------------


def test_launched_volume_grows_with_strength():
    heights = far_wedge(0.03, 0.12)
    launched = []
    for s in (0.25, 0.5, 0.75, 1.0):
        sim = settled_sim(heights)
        sim.step(np.zeros((1, 2)), np.array([s]))
        launched.append(sim.volumes()["launched"][0])
    assert launched[0] > 0.0
    assert np.all(np.diff(launched) > 0.0)


def test_strong_flick_spills_from_a_full_pan_and_a_gentle_one_does_not():
    heights = far_wedge(0.045, 0.30)  # about 1.3 litres, the far half brim-full
    spilled = {}
    for s in (0.0, 0.25, 1.0):
        sim = settled_sim(heights)
        before = sim.volumes()["spilled"][0]
        if s > 0:
            launch_and_land(sim, s)
        still(sim, 120)
        spilled[s] = sim.volumes()["spilled"][0] - before
    assert spilled[0.0] == 0.0
    assert spilled[0.25] == 0.0
    assert spilled[1.0] > 0.0


# --- item 4: nothing to launch, flick in flight -------------------------------------------


@pytest.mark.parametrize("flick", [None, 0.0])
def test_no_flick_launches_nothing(flick):
    sim = settled_sim(far_wedge(0.03, 0.12))
    for _ in range(60):
        sim.step(np.zeros((1, 2)), None if flick is None else np.array([flick]))
        assert not sim.airborne[0]
    v = sim.volumes()
    assert v["launched"][0] == 0.0 and v["airborne"][0] == 0.0
    assert not sim.airborne_heights.any()


def test_empty_far_rim_launches_nothing():
    near_half = 0.02 * PAN.inside * (Y_REL < 0.0)
    sim = settled_sim(near_half)
    before = sim.heights.copy()
    sim.step(np.zeros((1, 2)), np.array([1.0]))
    assert sim.volumes()["launched"][0] == 0.0
    assert not sim.airborne[0]
    assert np.array_equal(sim.heights, before)


def test_flick_while_airborne_is_ignored_and_loses_nothing():
    heights = far_wedge(0.03, 0.12)
    reference = settled_sim(heights)
    steps_ref = launch_and_land(reference, 1.0)
    sim = settled_sim(heights)
    sim.step(np.zeros((1, 2)), np.array([1.0]))
    launched = sim.volumes()["launched"][0]
    steps = 1
    while sim.airborne[0]:
        sim.step(np.zeros((1, 2)), np.array([1.0]))  # keep flicking during the flight
        steps += 1
        assert sim.volumes()["launched"][0] == launched
        assert relative_error(sim.volumes())[0] <= 1e-12
    assert steps == steps_ref
    assert np.array_equal(sim.heights, reference.heights)


def test_flick_input_is_validated():
    sim = settled_sim(far_wedge(0.03, 0.12))
    with pytest.raises(ValueError, match="flick"):
        sim.step(np.zeros((1, 2)), np.array([1.5]))
    with pytest.raises(ValueError, match="flick"):
        sim.step(np.zeros((1, 2)), np.array([np.nan]))
    with pytest.raises(ValueError, match="flick"):
        sim.step(np.zeros((1, 2)), np.ones(3))


# --- landing: the flip, exactly -----------------------------------------------------------


def test_landing_reverses_each_strip_front_to_back_and_shifts_it():
    H, W = 12, 3
    inside = np.ones((H, W), dtype=bool)
    h = np.zeros((H, W))
    tracer = np.zeros((H, W))
    air = np.zeros((H, W))
    air_t = np.zeros((H, W))
    air[4, 1], air[6, 1] = 1.0, 3.0  # strip centroid at row 5.5: 4 -> 7, 6 -> 5
    air_t[4, 1], air_t[6, 1] = 0.25, 0.5
    flight = np.zeros(15)
    cell = 0.01
    flight[F_DY] = -2.0 * cell  # displaced two rows towards the handle
    out = land(h, tracer, air, air_t, inside, flight, np.zeros(4), cell, np.zeros(W), 0.0)
    expected = np.zeros((H, W))
    expected[3, 1], expected[5, 1] = 3.0, 1.0
    np.testing.assert_allclose(h, expected, atol=1e-15)
    assert tracer[3, 1] == pytest.approx(0.5) and tracer[5, 1] == pytest.approx(0.25)
    assert out[0] == pytest.approx(4.0) and out[1] == 0.0
    assert not air.any() and not flight.any()


def test_airborne_view_follows_the_flight_over_pan_cells_only():
    sim = settled_sim(far_wedge(0.03, 0.12))
    assert not sim.airborne_heights.any()
    sim.step(np.zeros((1, 2)), np.array([1.0]))
    total = sim.airborne_layer.sum()
    centroids = []
    while sim.airborne[0]:
        view = sim.airborne_heights[0]
        assert np.all(view >= 0.0)
        assert not view[~PAN.inside].any()
        assert view.sum() <= total * (1 + 1e-12)
        if view.sum() > 0:
            centroids.append((view * Y_REL).sum() / view.sum())
        still(sim, 1)
    assert len(centroids) > 10
    assert centroids[-1] < centroids[0] - 0.04  # it moves towards the handle


# --- item 5: serving ------------------------------------------------------------------------


def test_plate_validation():
    with pytest.raises(ValueError, match="gap"):
        Plate(gap=-0.01)
    with pytest.raises(ValueError, match="radius"):
        Plate(radius=0.0)
    with pytest.raises(ValueError, match="angle"):
        Plate(angle=float("nan"))
    with pytest.raises(TypeError, match="angle"):
        Plate(angle="east")
    sim = PanSimulator(PAN, seed=0)
    with pytest.raises(TypeError, match="plate"):
        sim.plate = 3
    with pytest.raises(TypeError, match="plate"):
        PanSimulator(PAN, seed=0, plate=(0.0, 0.03, 0.1))


def test_plate_geometry_sits_beyond_the_rim_and_faces_the_right_wall():
    plate = Plate(angle=0.0, gap=0.03, radius=0.10)
    rim = rim_distance(PAN, 0.0)
    assert rim == pytest.approx(10 * PAN.cell, rel=0.01)
    geom = plate_geometry(PAN, plate)
    assert geom[0] == 1.0
    assert geom[1] == pytest.approx(CY)
    assert (geom[2] - CX) * PAN.cell == pytest.approx(rim + 0.13)
    assert geom[3] * PAN.cell == pytest.approx(0.10)
    facing = plate_facing_wall(PAN, plate)
    assert facing.any() and not (facing & ~PAN.wall).any()
    half_width = math.asin(0.10 / (rim + 0.13))
    bearings = np.arctan2(Y_REL[facing], X_REL[facing])
    assert np.all(np.abs(bearings) <= half_width + 1e-12)
    assert not plate_facing_wall(PAN, None).any()


@pytest.mark.parametrize("transport", ["rigid", "flow"])
def test_serving_towards_the_plate_fills_it_and_the_plate_never_gives_back(transport):
    """Rice rests against the low wall of a tilted pan (both transports keep more than a liquid
    would, MODEL.md s.2), so it is served by flicks from the tilted pan, as a cook tosses rice
    onto a plate. The rigid body's one velocity throws less of it: at least 5% of the pour
    reaches the plate (the flow: 10%)."""
    runs = {}
    for plate in (None, Plate(angle=0.0)):
        sim = PanSimulator(PAN, "fried_rice", seed=5, plate=plate, transport=transport)
        plates = []
        target = np.array([0.0, math.radians(20.0 if transport == "rigid" else 30.0)])
        for step in range(480):
            if step == 360:
                target = np.zeros(2)  # tilt back: nothing may come back from the plate
            flick = np.ones(1) if step < 360 and step % 30 == 29 else None
            sim.step((target - sim.pose) / sim.dt, flick)
            v = sim.volumes()
            plates.append(v["plate"][0])
            assert relative_error(v)[0] <= 1e-12
        runs[plate is None] = (sim, np.array(plates))
    sim, plates = runs[False]
    assert plates[-1] > (0.05 if transport == "rigid" else 0.1) * sim.volumes()["initial"][0]
    assert np.all(np.diff(plates) >= 0.0)
    # the plate only re-labels spill: the pan evolves exactly as without it
    bare, _ = runs[True]
    np.testing.assert_array_equal(sim.heights, bare.heights)
    assert sim.volumes()["spilled"][0] + plates[-1] == pytest.approx(bare.volumes()["spilled"][0], rel=1e-12)


def test_an_overshooting_toss_lands_on_a_plate_by_the_handle():
    params = SimParams(toss_throw=0.30)  # thrown clean over the near rim
    heights = far_wedge(0.03, 0.12)
    results = {}
    for plate in (None, Plate(angle=-math.pi / 2, gap=0.0, radius=0.12)):
        sim = settled_sim(heights, params=params, plate=plate)
        launch_and_land(sim, 1.0)
        results[plate is None] = sim.volumes()
    with_plate, bare = results[False], results[True]
    assert with_plate["plate"][0] > 0.3 * with_plate["launched"][0]
    assert bare["plate"][0] == 0.0
    assert with_plate["spilled"][0] + with_plate["plate"][0] == pytest.approx(bare["spilled"][0], rel=1e-9)


# --- item 6: the tracer -------------------------------------------------------------------------


def test_tracer_is_carried_without_loss_by_transport_collapse_spill_and_flight():
    B = 4
    sim = PanSimulator(PAN, "fried_rice", num_envs=B, seed=2, params=SimParams(contact_depth=0.0),
                       plate=Plate(angle=1.0))
    rng = np.random.default_rng(3)
    sim.tracer[:] = sim.heights * rng.uniform(0.0, 2.0, sim.heights.shape)  # any concentration field
    start = sim.tracer_totals()["total"]
    flew = 0
    for _ in range(600):
        rates = rng.uniform(-1.0, 1.0, (B, 2)) * sim.sim_params.max_tilt_rate - 4.0 * sim.pose
        flick = np.where(rng.uniform(size=B) < 0.1, 1.0, 0.0)
        sim.step(rates, flick)
        totals = sim.tracer_totals()
        np.testing.assert_allclose(totals["total"], start, rtol=1e-9)
        assert np.all(totals["added"] == 0.0)
        flew += int(sim.airborne.sum())
    assert flew > 50
    assert np.all(sim.volumes()["spilled"] + sim.volumes()["plate"] > 0)  # spill and plate paths ran


def test_contact_time_model_adds_exactly_dt_per_grain_layer():
    depth = SimParams().contact_depth
    for thickness in (0.01, 0.001):  # thicker and thinner than one grain
        sim = PanSimulator(PAN, seed=0)
        sim.reset(heights=thickness * PAN.inside)
        sim.step(np.zeros((1, 2)))
        gain = sim.dt * min(thickness, depth)
        np.testing.assert_allclose(sim.tracer[0][PAN.inside], gain, rtol=1e-12)
        assert not sim.tracer[0][~PAN.inside].any()
        added = sim.tracer_totals()["added"][0]
        assert added == pytest.approx(PAN.num_cells * gain * PAN.cell**2, rel=1e-12)


@pytest.mark.parametrize(
    ("material", "transport", "sim_dt"),
    [("dry_sand", "flow", 1 / 120), ("stew", "flow", 1 / 30), ("stew", "rigid", 1 / 30)],
)
def test_tracer_total_is_what_the_model_added(material, transport, sim_dt):
    """Stew on the rigid body at 1/30 s swaps rice of unequal tracer between cells whose
    heights stay put in the slope relaxation: the tracer must move all the same."""
    sim = PanSimulator(
        Pan.round(13), material, num_envs=2, seed=4, transport=transport, params=SimParams(sim_dt=sim_dt), plate=Plate()
    )
    rng = np.random.default_rng(5)
    for _ in range(300):
        sim.step(rng.uniform(-1, 1, (2, 2)) * 2.0 - 4.0 * sim.pose, np.where(rng.uniform(size=2) < 0.1, 1.0, 0.0))
        totals = sim.tracer_totals()
        np.testing.assert_allclose(totals["total"], totals["initial"] + totals["added"], rtol=1e-12)
    assert np.all(totals["added"] > 0)


def test_mixing_index_values():
    h = np.zeros((3, 3))
    h[1, 1] = h[1, 2] = 0.01
    assert mixing_index(h, 0.0 * h) == 1.0  # no tracer: nothing to mix
    assert mixing_index(h, 5.0 * h) == pytest.approx(1.0)  # one concentration everywhere
    t = np.zeros((3, 3))
    t[1, 2] = 0.02  # concentrations 0 and 2: mean 1, variance 1, CV^2 = 1
    assert mixing_index(h, t) == pytest.approx(0.5)
    batch = mixing_index(np.stack([h, h]), np.stack([5.0 * h, t]))
    np.testing.assert_allclose(batch, [1.0, 0.5])
    with pytest.raises(ValueError, match="shape"):
        mixing_index(h, t[:2])
    with pytest.raises(ValueError, match="min_height"):
        mixing_index(h, t, min_height=0.0)


def test_tosses_mix_the_contact_tracer_and_resting_does_not():
    """Rice slid to the far rim cooks unevenly (thin rice gains contact time fast, deep rice
    slowly); pan 0 is tossed five times, pan 1 with the same rice is not."""
    sim = PanSimulator(PAN, "fried_rice", num_envs=2, seed=3)
    sim.reset(heights=far_wedge(0.03, 0.12))
    still(sim, 120)
    start = mixing_index(sim.heights, sim.tracer)
    assert start[0] == start[1] < 0.7
    for _ in range(5):
        still(sim, 60, flick=np.array([1.0, 0.0]))
    end = mixing_index(sim.heights, sim.tracer)
    assert end[0] > start[0] + 0.1
    assert end[1] == pytest.approx(start[1], abs=0.01)
    assert end[0] > end[1] + 0.1


def test_toss_is_deterministic():
    runs = []
    for _ in range(2):
        sim = PanSimulator(PAN, "fried_rice", num_envs=3, seed=9)
        rng = np.random.default_rng(1)
        for _ in range(200):
            sim.step(rng.uniform(-1, 1, (3, 2)) - 4.0 * sim.pose, np.where(rng.uniform(size=3) < 0.1, 1.0, 0.0))
        runs.append((sim.heights.copy(), sim.tracer.copy(), sim.volumes()["launched"]))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("collapse, surface", [("proposed", "cone"), ("proposed", "gaussian"), ("legacy", "cone")])
def test_untracked_tracer_leaves_the_heights_bit_for_bit(collapse, surface):
    """track_tracer=False (what the envs run) skips the tracer's work; the heights, volumes and
    flights are exactly those of a tracked run, and the tracer stays 0."""
    B = 3
    runs = []
    for track in (True, False):
        sim = PanSimulator(PAN, "fried_rice", num_envs=B, seed=5, collapse=collapse, surface=surface,
                           plate=Plate(angle=1.0), params=SimParams(sim_dt=1.0 / 30.0), track_tracer=track)
        rng = np.random.default_rng(8)
        record = []
        for t in range(240):
            rates = rng.uniform(-1.0, 1.0, (B, 2)) * sim.sim_params.max_tilt_rate
            sim.step(rates, np.where(rng.uniform(size=B) < 0.1, 1.0, 0.0))
            record.append((sim.heights.copy(), sim.airborne_heights, sim.last_volume_table()))
            if t == 120:
                sim.reset(env_ids=[1])
        runs.append(record)
        if not track:
            assert np.all(sim.tracer == 0.0) and np.all(sim.tracer_totals()["total"] == 0.0)
        else:
            assert sim.tracer_totals()["total"].min() > 0.0
    flew = 0
    for (h1, a1, v1), (h2, a2, v2) in zip(*runs):
        assert h1.tobytes() == h2.tobytes() and a1.tobytes() == a2.tobytes() and v1.tobytes() == v2.tobytes()
        flew += int(a1.any())
    assert flew > 20  # flights and landings were exercised


def test_track_tracer_must_be_a_bool():
    with pytest.raises(TypeError, match="track_tracer must be a bool"):
        PanSimulator(PAN, track_tracer="no")
