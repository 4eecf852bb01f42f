"""Seeding, reset and step validation of PanSimulator (the DESIGN.md contract)."""

import shutil
from pathlib import Path

import numpy as np
import pytest

import granular_env
from granular_env import MATERIALS, Pan, PanSimulator, SimParams
from granular_env._jit_cache import sources_digest
from granular_env.sim.params import P_ROLL


def run(seed, steps=300, num_envs=4):
    sim = PanSimulator(Pan.round(10), num_envs=num_envs, seed=seed)
    rng = np.random.default_rng(123)
    for _ in range(steps):
        sim.step(rng.uniform(-2, 2, size=(num_envs, 2)))
    return sim


def test_same_seed_same_trajectory_bit_for_bit():
    a, b = run(5), run(5)
    np.testing.assert_array_equal(a.heights, b.heights)
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.velocity, b.velocity)
    np.testing.assert_array_equal(a.spilled, b.spilled)


def test_different_seeds_give_different_pours():
    a = PanSimulator(Pan.round(10), num_envs=2, seed=1)
    b = PanSimulator(Pan.round(10), num_envs=2, seed=2)
    assert not np.array_equal(a.heights, b.heights)
    assert not np.array_equal(a.heights[0], a.heights[1])  # each pan of a batch pours its own


def test_pour_has_the_requested_volume_and_lies_inside_the_pan():
    pan = Pan.round(13)
    sim = PanSimulator(pan, num_envs=3, seed=0)
    sim.reset(volume=3e-4)
    np.testing.assert_allclose(sim.volumes()["pan"], 3e-4, rtol=1e-12)
    assert np.all(sim.heights[:, ~pan.inside] == 0)
    sim.reset()  # a random amount around the default
    assert np.all((sim.volumes()["pan"] > 0.79 * 5e-4) & (sim.volumes()["pan"] < 1.21 * 5e-4))


def test_reset_selected_envs_with_their_own_generators():
    sim = PanSimulator(Pan.round(10), num_envs=3, seed=0)
    before = sim.heights.copy()
    sim.reset(env_ids=[1], rngs=[np.random.default_rng(9)])
    np.testing.assert_array_equal(sim.heights[0], before[0])
    np.testing.assert_array_equal(sim.heights[2], before[2])
    other = PanSimulator(Pan.round(10), num_envs=1)
    other.reset(rngs=[np.random.default_rng(9)])
    np.testing.assert_array_equal(sim.heights[1], other.heights[0])


def test_tilt_is_clamped_and_rates_are_clipped():
    sim = PanSimulator(Pan.round(10))
    params = sim.sim_params
    sim.step(np.array([[100.0, -100.0]]))
    np.testing.assert_allclose(sim.rates[0], [params.max_tilt_rate, -params.max_tilt_rate])
    for _ in range(200):
        sim.step(np.array([[100.0, -100.0]]))
    np.testing.assert_allclose(sim.pose[0], [params.max_tilt, -params.max_tilt])
    np.testing.assert_allclose(sim.rates[0], [0.0, 0.0])


def test_substeps_equal_repeated_steps():
    a = PanSimulator(Pan.round(10), seed=4)
    b = PanSimulator(Pan.round(10), seed=4)
    rate = np.array([[0.7, -0.4]])
    a.step(rate, substeps=4)
    for _ in range(4):
        b.step(rate)
    np.testing.assert_array_equal(a.heights, b.heights)
    np.testing.assert_array_equal(a.pose, b.pose)


def test_per_pan_materials():
    sim = PanSimulator(Pan.round(10), material=["fried_rice", MATERIALS["stew"]], num_envs=2)
    assert [m.name for m in sim.materials] == ["fried_rice", "stew"]


PAN = Pan.round(10)
H, W = PAN.shape


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda s: s.reset(heights=np.zeros((5, 5))), ValueError, r"heights must have shape \(23, 23\)"),
        (lambda s: s.reset(heights=np.full((H, W), np.nan)), ValueError, "heights must be finite"),
        (lambda s: s.reset(heights=-np.ones((H, W)) * PAN.inside), ValueError, "heights must be >= 0"),
        (lambda s: s.reset(heights=np.ones((H, W))), ValueError, "heights must be 0 outside the pan"),
        (lambda s: s.reset(pose=[0.0]), ValueError, r"pose must have shape \(2,\)"),
        (lambda s: s.reset(pose=[2.0, 0.0]), ValueError, "within"),
        (lambda s: s.reset(volume=-1.0), ValueError, r"^volume must be a volume in \(0, 0.009718458\] m\^3"),
        (lambda s: s.reset(volume="x"), ValueError, r"^volume must be a volume in \(0, 0.009718458\] m\^3"),
        (lambda s: s.reset(env_ids=[3]), ValueError, r"env_ids must lie in \[0, 2\)"),
        (lambda s: s.step(np.zeros((3, 2))), ValueError, r"tilt_rate must have shape \(2, 2\)"),
        (lambda s: s.step(np.full((2, 2), np.nan)), ValueError, "tilt_rate must be finite"),
        (lambda s: s.step(np.zeros((2, 2)), flick=np.array([0.5])), ValueError, r"flick must have shape \(2,\)"),
        (lambda s: s.step(np.zeros((2, 2)), flick=np.array([1.5, 0.0])), ValueError,
         r"flick must be finite and in \[0, 1\]"),
        (lambda s: s.step(np.zeros((2, 2)), substeps=0), ValueError, r"substeps must be an int in 1\.\.1000000"),
        (lambda s: s.set_materials("lava"), ValueError, "material must be one of"),
    ],
)
def test_bad_input_raises_with_a_clear_message(call, error, message):
    sim = PanSimulator(PAN, num_envs=2)
    with pytest.raises(error, match=message):
        call(sim)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(collapse="fast"), ValueError, r"collapse must be one of \['legacy', 'none', 'proposed'\]"),
        (dict(surface="cubic"), ValueError, r"surface must be one of \['cone', 'gaussian'\]"),
        (dict(num_envs=0), ValueError, "num_envs must be an int >= 1"),
        (dict(material=3), TypeError, "material must be a Material"),
        (dict(params={"sim_dt": 0.01}), TypeError, "params must be a SimParams"),
        (dict(surface=[]), ValueError, "surface must be one of"),
        (dict(pour_volume="x"), ValueError, r"pour_volume must be a volume in \(0, "),
    ],
)
def test_bad_constructor_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        PanSimulator(PAN, **kwargs)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("sim_dt", 0.0, r"SimParams.sim_dt must be in \(0, 0.1\] s, got 0.0"),
        ("max_tilt", 2.0, r"SimParams.max_tilt must be in \(0, 1.5708\)"),
        ("rest_speed", -1.0, r"SimParams.rest_speed must be in \[0, 10\] m/s"),
        ("bulk_damping", float("nan"), "SimParams.bulk_damping must be in"),
        ("collapse_tolerance", 1.0, r"SimParams.collapse_tolerance must be in \[0, 1\)"),
        ("min_height", -1e-9, "SimParams.min_height must be in"),
        ("toss_share", 1.5, r"SimParams.toss_share must be in \(0, 1\]"),
        ("bisection_steps", 0, "SimParams.bisection_steps must be an int in 1..64"),
        ("legacy_passes", 1.5, "SimParams.legacy_passes must be an int in 1..100"),
    ],
)
def test_bad_params(field, value, message):
    with pytest.raises(ValueError, match=message):
        SimParams(**{field: value})


def test_params_must_be_numbers():
    with pytest.raises(TypeError, match="SimParams.gravity must be a number, got str"):
        SimParams(gravity="9.81")
    with pytest.raises(TypeError, match="SimParams.flow_roll_speed must be a number or None, got str"):
        SimParams(flow_roll_speed="fast")
    allowed = r"SimParams.flow_roll_speed must be in \[0, 10\] m/s or None \(each material's own\), got -1.0"
    with pytest.raises(ValueError, match=allowed):
        SimParams(flow_roll_speed=-1.0)


def test_each_material_rolls_at_its_own_speed_unless_the_params_name_one():
    """The packed row's rolling speed is the material's (Material.rolling_speed), or
    SimParams.flow_roll_speed for every pan where that is given (a dict recorded when the
    speed was a SimParams field keeps it, and steps as it did)."""
    sim = PanSimulator(PAN, material=["fried_rice", "stew"], num_envs=2)
    assert list(sim._params[:, P_ROLL]) == [0.14, 0.6]
    sim = PanSimulator(PAN, material=["fried_rice", "stew"], num_envs=2, params=SimParams(flow_roll_speed=0.3))
    assert list(sim._params[:, P_ROLL]) == [0.3, 0.3]
    assert SimParams.from_dict({**SimParams().to_dict(), "flow_roll_speed": 0.14}).flow_roll_speed == 0.14


def test_the_compiled_cache_is_keyed_by_every_module_of_the_package(tmp_path):
    """The env's step kernel compiles the simulator's step into itself, and numba checks only
    a function's own file: the cache folder must change when any module changes."""
    copy = tmp_path / "granular_env"
    shutil.copytree(Path(granular_env.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__"))
    original = sources_digest(copy)
    assert sources_digest(Path(granular_env.__file__).parent) == original
    for module in ("sim/collapse.py", "env.py", "tasks/base.py"):
        path = copy / module
        text = path.read_text()
        path.write_text(text + "\n# edited\n")
        assert sources_digest(copy) != original, module
        path.write_text(text)
    assert sources_digest(copy) == original
