"""docs/MODEL.md s.2.1: the per-cell flow (transport="flow") against Newton's second law, Coulomb
friction, the granular column-collapse runout law (Lube, Huppert, Sparks & Hallworth 2004, J.
Fluid Mech. 508: 175-199), exact volume conservation, symmetry and step-size independence."""

import math

import numpy as np
import pytest
from sim_helpers import cone, ramp_rates

from granular_env import MATERIALS, Pan, PanSimulator, SimParams
from granular_env.sim.toss import F_TIME, Plate, advance_flight

GRAVITY = SimParams().gravity
GRANULAR = ["fried_rice", "dry_sand"]  # Lube et al.'s law is for dry granular columns; stew is a sauce


def flow_sim(pan, material, dt=1 / 120, **kwargs):
    return PanSimulator(pan, material, transport="flow", params=SimParams(sim_dt=dt), **kwargs)


def _row_centre(sim, mask):
    """The centre of mass (m along the rows) of the rice in `mask`."""
    h = sim.heights[0] * mask
    rows = np.arange(h.shape[0])[:, None]
    return (h * rows).sum() / h.sum() * sim.pan.cell


@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
def test_a_free_heap_accelerates_as_newton_and_coulomb_say(material):
    """A heap on a pan tilted 10 deg past its friction angle: the centre of mass accelerates at
    g (sin - mu_k cos) over the first 0.15 s (fitted), within 10%; a pile resting against the
    low wall elsewhere in the pan changes that by under 5%."""
    m = MATERIALS[material]
    pan = Pan.round(21)
    cy, cx = (int(c) for c in pan.centre[::-1])
    heap = cone(pan, (cy - 6, cx), 0.05, 0.5 * m.repose_slope)
    pitch = m.friction_angle + math.radians(10)
    expected = GRAVITY * (math.sin(pitch) - m.kinetic_friction * math.cos(pitch))
    rows = np.arange(pan.shape[0])[:, None]
    accelerations = []
    for wall_pile in (False, True):
        field = heap + (np.where(pan.inside & (rows > cy + 14), 0.01, 0.0) if wall_pile else 0.0)
        sim = flow_sim(pan, m)
        sim.reset(heights=field, pose=(pitch, 0.0))
        free = rows < cy + 12  # the free heap's part of the pan (it travels ~4 cells)
        start = _row_centre(sim, free)
        times, travel = [], []
        for k in range(18):
            sim.step(np.zeros((1, 2)))
            times.append((k + 1) * sim.dt)
            travel.append(_row_centre(sim, free) - start)
        accelerations.append(2 * np.polyfit(times, travel, 2)[0])
    print(f"{material}: a = {accelerations[0]:.3f} m/s^2, Newton {expected:.3f}; with a wall pile "
          f"{accelerations[1] / accelerations[0]:.3f}x")
    assert accelerations[0] == pytest.approx(expected, rel=0.10)
    assert accelerations[1] == pytest.approx(accelerations[0], rel=0.05)


@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
@pytest.mark.parametrize("axis", [0, 1])
def test_sliding_starts_at_the_friction_angle_and_nothing_creeps_below_it(material, axis):
    """An even layer: at atan(mu_s) - 0.1 deg not one face moves in 2 s; at + 0.1 deg it slides."""
    m = MATERIALS[material]
    pan = Pan.round(10)
    layer = np.where(pan.inside, 0.006, 0.0)
    for offset, slides in ((-0.1, False), (0.1, True)):
        pose = np.zeros(2)
        pose[axis] = m.friction_angle + math.radians(offset)
        sim = flow_sim(pan, m)
        sim.reset(heights=layer, pose=pose)
        start = sim.centre_of_mass()[0].copy()
        for _ in range(240):
            sim.step(np.zeros((1, 2)))
        moved = sim.centre_of_mass()[0] - start
        if slides:
            assert moved[axis] > 0.01 * pan.radius
        else:
            assert np.all(sim.flow_velocity == 0.0)
            assert np.array_equal(sim.heights[0], layer)


def _column(pan, centre, radius_cells, height):
    yy, xx = np.indices(pan.shape)
    r = np.hypot(yy - centre[0], xx - centre[1])
    return np.where(pan.inside & (r <= radius_cells), height, 0.0)


def collapse_column(material, aspect, radius_cells=8, cell=0.01, dt=1 / 120, seconds=4.0):
    """A column of radius R0 = radius_cells and height aspect x R0 on a level pan wide enough
    for its runout. Returns (sim, centre cell, R0 in m, time the flow came to rest)."""
    r = int(math.ceil(radius_cells * (2.0 + 1.6 * math.sqrt(aspect))))
    pan = Pan.round(r, diameter=(2 * r + 1) * cell)
    sim = flow_sim(pan, material, dt=dt)
    cx, cy = pan.centre
    centre = (cy, cx)
    column = _column(pan, centre, radius_cells, aspect * radius_cells * cell)
    sim.reset(heights=column)
    equivalent_r0 = math.sqrt(np.count_nonzero(column) / math.pi) * cell
    peak, rest = 0.0, None
    for k in range(int(round(seconds / dt))):
        sim.step(np.zeros((1, 2)))
        speed = np.abs(sim.flow_velocity).max()
        peak = max(peak, speed)
        if speed < 0.01 * peak and rest is None:
            rest = (k + 1) * dt
        elif speed >= 0.01 * peak:
            rest = None
    return sim, centre, equivalent_r0, rest


def runout_radius(sim, centre, share=0.99):
    """The radius (m) from `centre` that holds `share` of the rice."""
    h = sim.heights[0]
    yy, xx = np.indices(h.shape)
    r = (np.hypot(yy - centre[0], xx - centre[1]) * sim.pan.cell).ravel()
    order = np.argsort(r, kind="stable")
    held = np.cumsum(h.ravel()[order])
    return float(r[order][np.searchsorted(held, share * held[-1])])


@pytest.mark.parametrize("material", GRANULAR)
@pytest.mark.parametrize("aspect", [0.5, 1.0, 2.0, 4.0])
def test_a_column_runs_out_as_granular_columns_do(material, aspect):
    """Lube et al. 2004 (axisymmetric, rice among the materials): (R_inf - R0)/R0 = 1.24 a for
    a < 1.7 and 1.6 a^0.5 above; deposits at rest within about 3 sqrt(H0/g). Here: within
    0.7-1.3x of 1.24 a at a = 0.5 and 1; at a = 2 and 4 at least as far as the cone at the
    angle of repose holding the same rice; at rest within 3x (either way) of 3 sqrt(H0/g)."""
    sim, centre, r0, rest = collapse_column(material, aspect)
    m = MATERIALS[material]
    runout = (runout_radius(sim, centre) - r0) / r0
    h0 = aspect * r0
    t_lube = 3 * math.sqrt(h0 / GRAVITY)
    volume = sim.volumes()["pan"][0]
    cone_radius = (3 * volume / (math.pi * m.repose_slope)) ** (1 / 3)
    law = 1.24 * aspect if aspect < 1.7 else 1.6 * math.sqrt(aspect)
    print(f"{material} a={aspect}: runout {runout:.2f} (Lube {law:.2f}; repose cone "
          f"{cone_radius / r0 - 1:.2f}), at rest after {rest} s (3 sqrt(H0/g) = {t_lube:.2f} s)")
    if aspect < 1.7:
        assert 0.7 * law <= runout <= 1.3 * law
    else:
        assert runout >= cone_radius / r0 - 1
    assert rest is not None and t_lube / 3 <= rest <= 3 * t_lube


@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
@pytest.mark.parametrize("aspect", [1.0, 2.0, 4.0])
def test_a_symmetric_column_collapses_symmetrically(material, aspect):
    """No preferred cell or scan direction: the centre of mass moves < 0.5 cell and the deposit
    equals its quarter turns and mirror images within 3% (relative L1)."""
    sim, centre, _, _ = collapse_column(material, aspect, radius_cells=6, seconds=1.5)
    start = np.array(centre)
    h = sim.heights[0]
    yy, xx = np.indices(h.shape)
    com = np.array([(h * yy).sum(), (h * xx).sum()]) / h.sum()
    assert np.hypot(*(com - start)) < 0.5
    total = np.abs(h).sum()
    for image in (np.rot90(h), np.rot90(h, 2), np.fliplr(h), np.flipud(h), h.T):
        assert np.abs(image - h).sum() / total < 0.03


@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
def test_shaking_spreads_a_heap(material):
    """A central heap shaken +-(friction angle + 5 deg) at 1.5 Hz for 4 s, then levelled: its
    height CV drops by at least 30%, and under 2% spills."""
    m = MATERIALS[material]
    pan = Pan.round(13)
    cx, cy = pan.centre
    heap = cone(pan, (cy, cx), 0.06, 0.9 * m.repose_slope)
    dt = 1 / 30
    sim = flow_sim(pan, m, dt=dt)
    sim.reset(heights=heap)

    def cv():
        v = sim.heights[0][pan.inside]
        return v.std() / v.mean()

    before = cv()
    amplitude = m.friction_angle + math.radians(5)
    for k in range(int(round(4 / dt))):
        target = amplitude * math.sin(2 * math.pi * 1.5 * k * dt)
        sim.step(np.array([[(target - sim.pose[0, 0]) / dt, 0.0]]))
    for _ in range(60):
        sim.step(-sim.pose / dt)
    after = cv()
    spilled = sim.volumes()["spilled"][0] / sim.volumes()["initial"][0]
    print(f"{material}: CV {before:.2f} -> {after:.2f}, spilled {spilled:.3f}")
    assert after <= 0.7 * before
    assert spilled < 0.02


@pytest.mark.parametrize("radius", [13, 21])
@pytest.mark.parametrize("material", ["fried_rice", "dry_sand", "stew"])
def test_the_envs_coarse_step_tracks_the_fine_one(material, radius):
    """Pour; tilt to 25 deg in 0.5 s; hold 1 s; level in 0.5 s; settle 3 s: at 1/30 s against
    1/120 s the final fields differ by < 10% (relative L1) and the spilled shares by < 2% of
    the pour."""
    pan = Pan.round(radius)
    finals = []
    for dt in (1 / 120, 1 / 30):
        sim = flow_sim(pan, material, dt=dt, seed=3)
        tilt = math.radians(25) / 0.5
        for k in range(int(round(5 / dt))):
            t = k * dt
            rate = tilt if t < 0.5 else (-tilt if 1.5 <= t < 2.0 else 0.0)
            sim.step(np.array([[rate, 0.0]]))
        v = sim.volumes()
        finals.append((sim.heights[0].copy(), v["spilled"][0] / v["initial"][0]))
    (fine, fine_spill), (coarse, coarse_spill) = finals
    difference = np.abs(fine - coarse).sum() / fine.sum()
    print(f"{material} r={radius}: relative L1 {difference:.3f}, spilled {fine_spill:.3f} vs {coarse_spill:.3f}")
    assert difference < 0.10
    assert abs(fine_spill - coarse_spill) < 0.02


@pytest.mark.parametrize("collapse", ["none", "proposed", "legacy"])
def test_volume_is_conserved_exactly_with_flicks_and_a_plate(collapse):
    """pan + airborne + spilled + plate == V0 to 1e-12 relative over 2,000 random steps with
    flicks, every material in one batch; heights never negative, never NaN."""
    pan = Pan.round(10)
    materials = ["fried_rice", "dry_sand", "stew"]
    sim = PanSimulator(pan, materials, num_envs=3, seed=5, transport="flow", collapse=collapse,
                       plate=Plate(angle=math.pi / 2), params=SimParams(sim_dt=1 / 30))
    rng = np.random.default_rng(0)
    for _ in range(2000):
        rates = rng.uniform(-1, 1, (3, 2)) * sim.sim_params.max_tilt_rate
        flick = np.where(rng.uniform(size=3) < 0.05, rng.uniform(size=3), 0.0)
        sim.step(rates, flick)
        assert np.all(np.isfinite(sim.heights)) and sim.heights.min() >= 0.0
    v = sim.volumes()
    total = v["pan"] + v["airborne"] + v["spilled"] + v["plate"]
    np.testing.assert_allclose(total, v["initial"], rtol=1e-12, atol=0)


def test_the_flow_is_the_mean_velocity_it_reports_and_rests_exactly():
    """sim.velocity under the flow is the rice's mean velocity (its volume flux); a pan at rest
    reports exactly 0 and leaves its field untouched."""
    pan = Pan.round(13)
    sim = flow_sim(pan, "fried_rice", seed=2)
    still = sim.heights.copy()
    for _ in range(30):
        sim.step(np.zeros((1, 2)))
    assert np.array_equal(sim.heights, still) and np.all(sim.velocity == 0.0)
    sim.reset(pose=(math.radians(30), 0.0))
    before = sim.centre_of_mass()[0, 0]
    sim.step(np.zeros((1, 2)))
    assert sim.velocity[0, 0] * sim.dt == pytest.approx(sim.centre_of_mass()[0, 0] - before, rel=1e-9)


def test_transport_and_collapse_options_are_checked():
    pan = Pan.round(10)
    with pytest.raises(ValueError, match="transport must be one of"):
        PanSimulator(pan, transport="fluid")
    assert PanSimulator(pan, transport="flow").collapse == "none"
    assert PanSimulator(pan, transport="rigid").collapse == "proposed"


def test_a_flight_lands_on_the_rice_under_it():
    """The layer comes down onto the rice surface, not the bottom: on a level pan a flick of
    lift L launches at v = sqrt(2 g L) and lands at T = (v + sqrt(v^2 - 2 g s)) / g on rice
    s deep (Ko & Hu 2020's 10 cm toss: 0.286 s onto the bare bottom)."""
    pan = Pan.round(10)
    sim = PanSimulator(pan, "fried_rice", seed=0)
    sim.step(np.zeros((1, 2)), np.ones(1))
    assert sim.airborne[0]
    lift = sim.sim_params.toss_lift
    v = math.sqrt(2 * GRAVITY * lift)
    for depth in (0.0, 0.03):
        flight = sim.flight[0].copy()
        while not advance_flight(flight, np.zeros(2), sim._params[0], depth):
            pass
        expected = (v + math.sqrt(v * v - 2 * GRAVITY * depth)) / GRAVITY
        assert flight[F_TIME] == pytest.approx(expected, abs=1e-3)


@pytest.mark.parametrize("transport", ["flow", "rigid"])
def test_a_full_flick_flies_lands_back_and_the_flow_takes_its_momentum(transport):
    """A full flick on a level pan: aloft 0.2-0.35 s, >= 90% lands back; under the flow the
    landed rice keeps sliding towards the handle (-y), the way it was thrown."""
    pan = Pan.round(13)
    sim = PanSimulator(pan, "fried_rice", seed=4, transport=transport)
    for _ in range(60):  # slide the pour to the far rim first, where a flick launches from
        sim.step(np.array([[0.6 if sim.pose[0, 0] < math.radians(25) else 0.0, 0.0]]))
    for _ in range(60):
        sim.step(np.array([[-sim.pose[0, 0] / sim.dt, 0.0]]))
    for _ in range(120):
        sim.step(np.zeros((1, 2)))
    sim.step(np.zeros((1, 2)), np.ones(1))
    steps = 0
    while sim.airborne[0]:
        sim.step(np.zeros((1, 2)))
        steps += 1
    v = sim.volumes()
    assert 0.2 <= steps * sim.dt <= 0.35
    assert v["landed"][0] >= 0.9 * v["launched"][0] > 0.0
    sim.step(np.zeros((1, 2)))
    if transport == "flow":
        assert sim.velocity[0, 0] < 0.0


# 250 mL is 1.38 V_fluid at 40 deg, under what a surface at stew's 12 deg repose through the
# lowest wall top holds (1.78 V_fluid on this pan); 500 mL is 2.75 V_fluid
@pytest.mark.parametrize("volume", [2.5e-4, 5e-4])
def test_rice_resting_against_the_wall_does_not_creep_over_it(volume):
    """The wall takes the push into it (MODEL.md s.2.1, "Walls take the push into them"):
    stew held at 40 deg against the curved low wall stops spilling. Before, the faces along
    the wall spent their friction on the push into it, crept along it and rolled rice over
    its lowest top: 0.15% of V0 per second 7-10 s into the hold. And rice leaning on rice
    that pushes back gets the same reaction, so the pool is still: before, the faces along
    its thin uphill edge crept at about 7 mm/s, and 7-10 s into the hold the field changed
    by up to 0.99 mm, 2.0e-3 of the rice (L1; then 0.026 mm and 4.2e-5). Since the advection
    conserves momentum at a bore the 500 mL pour keeps 2.2-2.3 V_fluid on a bed steeper than
    repose, whose excess the rolling layer sheds: at fried rice's rolling speed it still drained
    7-10 s in (1.3x the spill bound, 4.8x the stillness one); at stew's own (Material.rolling_speed)
    0 and 0.30x, and 250 mL 0 and 0.24x."""
    pan = Pan.round(13)
    sim = PanSimulator(pan, "stew", seed=13, params=SimParams(sim_dt=1 / 30))
    sim.reset(volume=volume)
    tilt = math.radians(40.0)
    rates = np.zeros((1, 2))

    def hold(seconds):
        for _ in range(round(seconds * 30)):
            sim.step(ramp_rates(sim, tilt, 1, 0.5, rates))

    hold(7.0)
    spilled = sim.volumes()["spilled"][0]
    before = sim.heights[0].copy()
    hold(3.0)
    assert sim.volumes()["spilled"][0] - spilled < 1e-4 * sim.volumes()["initial"][0]  # 0.0033% of V0 per s
    change = np.abs(sim.heights[0] - before)
    # no cell moves by a twentieth of a grain (contact_depth, 2 mm), the field by 2e-4 of itself
    assert change.max() < 1e-4 and change.sum() < 2e-4 * before.sum(), (change.max(), change.sum() / before.sum())
