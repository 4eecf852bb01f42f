"""Bad arguments found by fuzzing the public entry points: each is a ValueError or TypeError
naming the argument (a usage error, exit status 2, on a command line), raised before any state
changes."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import granular_env  # noqa: F401
from granular_env import PanEnv, PanVectorEnv
from granular_env.pan import Pan
from granular_env.sim import PanSimulator


def _rng_states(sim):
    return [rng.bit_generator.state for rng in sim.rngs]


@pytest.mark.parametrize("pose", [(9.0, 0.0), (0.1,), np.zeros((3, 2))])
def test_a_refused_simulator_reset_pose_draws_nothing(pose):
    sim = PanSimulator(Pan.round(10), num_envs=2, seed=0)
    heights, states = sim.heights.copy(), _rng_states(sim)
    with pytest.raises(ValueError, match="pose must"):
        sim.reset(pose=pose)  # a pour: it would draw from the generators before the pose was checked
    np.testing.assert_array_equal(sim.heights, heights)
    assert _rng_states(sim) == states


@pytest.mark.parametrize(
    "rngs, error, message",
    [
        ([1, 2], TypeError, r"rngs must hold numpy Generators .*got int"),
        ([None, None], TypeError, r"rngs must hold numpy Generators .*got NoneType"),
        (5, TypeError, r"rngs must be a sequence of numpy Generators, one per pan, or None, got int"),
        (np.random.default_rng(0), TypeError, r"rngs must be a sequence .*got Generator"),
        ([np.random.default_rng(0)], ValueError, r"rngs: got 1 generators for 2 pans"),
    ],
)
def test_simulator_reset_rngs_are_checked(rngs, error, message):
    sim = PanSimulator(Pan.round(10), num_envs=2, seed=0)
    with pytest.raises(error, match=message):
        sim.reset(rngs=rngs)


@pytest.mark.parametrize("kind", [bool, str, complex, object])
def test_simulator_inputs_of_bools_text_or_complex_are_type_errors(kind):
    pan = Pan.round(10)
    sim = PanSimulator(pan, num_envs=1, seed=0)
    heights, pose = sim.heights.copy(), sim.pose.copy()
    zeros = np.zeros((1, 2)).astype(kind)
    with pytest.raises(TypeError, match="tilt_rate must hold real numbers"):
        sim.step(zeros)
    with pytest.raises(TypeError, match="flick must hold real numbers"):
        sim.step(np.zeros((1, 2)), flick=np.zeros(1).astype(kind))
    with pytest.raises(TypeError, match="heights must hold real numbers"):
        sim.reset(np.zeros(pan.shape).astype(kind))
    with pytest.raises(TypeError, match="pose must hold real numbers"):
        sim.reset(pose=np.zeros(2).astype(kind))
    np.testing.assert_array_equal(sim.heights, heights)
    np.testing.assert_array_equal(sim.pose, pose)


def test_env_reset_heights_of_bools_are_refused():
    env = PanEnv()
    env.reset(seed=0)
    with pytest.raises(TypeError, match=r"options\['heights'\] must hold real numbers"):
        env.reset(options={"heights": env.sim.pan.inside})  # True would have been 1 m of rice


@pytest.mark.parametrize(
    "seed, message",
    [(-1, "got -1"), (1.5, "got 1.5"), ("0", "got '0'"), (True, "got True"), ([1, 2], r"got \[1, 2\]")],
)
def test_pan_env_reset_seed_is_a_value_error_naming_it(seed, message):
    env = PanEnv()
    env.reset(seed=0)
    heights = env.sim.heights.copy()
    with pytest.raises(ValueError, match=rf"seed must be an int >= 0 or None, {message}"):
        env.reset(seed=seed)
    np.testing.assert_array_equal(env.sim.heights, heights)


def test_pan_env_reset_takes_a_numpy_int_seed_as_the_int():
    a, b = PanEnv(), PanEnv()
    np.testing.assert_array_equal(a.reset(seed=np.int64(3))[0]["grid"], b.reset(seed=3)[0]["grid"])


def test_vector_env_reset_seed_of_a_0d_array_is_named():
    venv = PanVectorEnv(2)
    with pytest.raises(TypeError, match=r"seed must be an int, a list of ints or None, got an array of shape \(\)"):
        venv.reset(seed=np.array(5))


def test_sb3_per_env_options_are_all_checked_before_any_env_resets():
    pytest.importorskip("stable_baselines3")
    from agents.sb3 import PanSB3VecEnv

    venv = PanSB3VecEnv("gather", num_envs=3, seed=0)
    venv.reset()
    venv.step(np.zeros((3, 3)))
    heights, elapsed = venv.venv.sim.heights.copy(), venv.venv.core.elapsed.copy()
    for options, error in (([{}, {"pose": [9.0, 9.0]}, {}], ValueError), ([{}, {"bogus": 1}, {}], ValueError),
                           ("xyz", TypeError)):  # fmt: skip
        venv.set_options(options)
        with pytest.raises(error):
            venv.reset()
        np.testing.assert_array_equal(venv.venv.sim.heights, heights)
        np.testing.assert_array_equal(venv.venv.core.elapsed, elapsed)


# should a check be missing, the run stays short and writes under the test's folder
DEMO = ["--out", "{tmp}/demo"]
TRAIN = ["--timesteps", "1", "--num-envs", "1", "--eval-episodes", "0", "--no-video", "--no-tensorboard",
         "--no-progress", "--run-dir", "{tmp}/run"]  # fmt: skip


@pytest.mark.parametrize(
    "script, argv, message",
    [
        ("bench", ["--section", "sim", "--seconds", "-1"], "--seconds must be a finite number of seconds > 0"),
        ("bench", ["--section", "sim", "--seconds", "nan"], "--seconds must be a finite number of seconds > 0"),
        ("sim_demo", ["--seconds", "nan"], "--seconds must be a finite number of seconds >= 0"),
        ("demo", ["--timesteps", "-5", *DEMO], "--timesteps must be >= 1, got -5"),
        ("demo", ["--timesteps", "1", "--episodes", "0", *DEMO], "--episodes must be >= 1, got 0"),
        ("demo", ["--timesteps", "1", "--seed", str(2**32), *DEMO], "--seed must be in 0..4294967295, got 4294967296"),
        ("train", ["--seed", "-1", *TRAIN], "--seed must be in 0..4294967295, got -1"),
        ("train", ["--device", "bogus", *TRAIN], "--device: "),
        ("teleop", ["--device", "keyboard", "--seed", "-1"], "--seed must be in 0..18446744073709551611 (episode i"),
        ("train", ["--warm-start", "heuristic", "--ws", "bogus=1", *TRAIN], "--ws: warm-start options ['bogus']"),
        ("train", [*TRAIN, "--run-dir", "{tmp}/file.txt"], "is a file, not a folder"),
    ],
)
def test_a_bad_flag_is_a_usage_error(script, argv, message, monkeypatch, capsys, tmp_path):
    from agents.cli import run_script

    (tmp_path / "file.txt").write_text("not a run folder")
    monkeypatch.chdir(tmp_path)  # nothing may be written, but if it were, not into the checkout
    monkeypatch.setattr(sys, "argv", [f"{script}.py", *(arg.replace("{tmp}", str(tmp_path)) for arg in argv)])
    with pytest.raises(SystemExit) as exited:
        run_script(script)
    assert exited.value.code == 2
    assert message in capsys.readouterr().err


def test_train_refuses_a_seed_numpy_cannot_take_before_making_its_folder(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents.sb3 import train

    with pytest.raises(ValueError, match=r"seed must be an int in 0\.\.4294967295 .*, got 4294967296"):
        train("gather", timesteps=1, seed=2**32, num_envs=1, run_dir=tmp_path / "run", video=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("flag", [np.True_, np.False_])
def test_numpy_bools_are_bools(flag):
    """np.True_ was refused as "must be a bool, got bool" (it is not a Python bool)."""
    assert PanEnv(randomize_material=flag).core.randomize_material is bool(flag)
    assert PanSimulator(Pan.round(5), track_tracer=flag).track_tracer is bool(flag)
    with pytest.raises(TypeError, match=r"randomize_material must be a bool \(True or False\), got int"):
        PanEnv(randomize_material=1)


@pytest.mark.parametrize("seed", [True, [1, True], np.array([True])])
def test_a_bool_simulator_seed_is_refused(seed):
    with pytest.raises(ValueError, match="seed must be None, an int >= 0"):
        PanSimulator(Pan.round(5), seed=seed)


def test_huge_substeps_and_pans_are_refused_by_name():
    sim = PanSimulator(Pan.round(5))
    with pytest.raises(ValueError, match=r"substeps must be an int in 1\.\.1000000"):
        sim.step(np.zeros((1, 2)), substeps=2**63)
    with pytest.raises(ValueError, match=r"radius_cells must be in \[2, 200\], got 1000"):
        PanEnv(radius_cells=1000)


def test_env_reset_heights_beyond_the_pans_volume_are_refused():
    env = PanEnv()
    env.reset(seed=0)
    heights = env.sim.heights.copy()
    with pytest.raises(ValueError, match=r"options\['heights'\] must hold at most .* m\^3 a pan"):
        env.reset(options={"heights": np.where(env.sim.pan.inside, 1e4, 0.0)})
    np.testing.assert_array_equal(env.sim.heights, heights)


@pytest.mark.parametrize("radius, dtype", [(3, np.float64), (10, np.float32)])
def test_env_reset_heights_filling_the_pan_to_its_max_volume_are_taken(radius, dtype):
    """Exactly at the cap (GRID_MAX wall heights in every cell): float32's 0.2 is a hair above
    0.2, and radius 3's float64 sum rounds above max_volume; both were refused."""
    from granular_env.core import GRID_MAX

    env = PanEnv(radius_cells=radius)
    pan = env.sim.pan
    full = np.where(pan.inside, GRID_MAX * pan.wall_height, 0.0).astype(dtype)
    env.reset(seed=0, options={"heights": full})
    np.testing.assert_array_equal(env.sim.heights[0], full.astype(np.float64))


def test_material_arguments_name_what_is_wrong():
    from granular_env.materials import as_material

    sim = PanSimulator(Pan.round(5))
    with pytest.raises(TypeError, match="material must be a Material or one of .* got bytes"):
        sim.set_materials(b"stew")
    with pytest.raises(ValueError, match=r"material: missing Material field\(s\) \['angle_of_repose'"):
        as_material({"name": "x"})
    sim.reset(env_ids=[])  # no pan selected: nothing to do, no error
    with pytest.raises(TypeError, match="granular_env.sim.plate.Plate or None"):
        sim.plate = "plate"


def test_sb3_seed_and_indices_are_checked():
    pytest.importorskip("stable_baselines3")
    from agents.sb3 import PanSB3VecEnv

    venv = PanSB3VecEnv("gather", num_envs=3)
    with pytest.raises(ValueError, match="seed must be an int >= 0 or None, got '1'"):
        venv.seed("1")
    with pytest.raises(ValueError, match="seed must be an int >= 0 or None, got True"):
        PanSB3VecEnv("gather", num_envs=3, seed=True)
    for bad in ([99], [-4], "ab", 1.5, [True]):
        with pytest.raises(ValueError, match=r"indices must be None, an int or a sequence of ints in -3\.\.2"):
            venv.get_attr("num_envs", indices=bad)
    assert venv.env_is_wrapped(dict, indices=[-1, 0]) == [False, False]  # no env is wrapped in a dict
    assert venv.env_method("close", indices=2) == [None]  # one result per index


def test_the_simulator_caps_every_pour_at_the_pans_max_volume():
    """The envs capped a pour at the pan filled MAX_FILL_WALL_HEIGHTS wall heights deep; the
    simulator took 1e300 m^3 (its sums overflow). Its constructor, a reset's volume and given
    heights now keep the same cap, Pan.max_volume, and a refused reset changes nothing."""
    from granular_env.pan import MAX_FILL_WALL_HEIGHTS

    pan = Pan.round(10)
    assert pan.max_volume == MAX_FILL_WALL_HEIGHTS * pan.num_cells * pan.cell**2 * pan.wall_height
    with pytest.raises(ValueError, match=r"^pour_volume must be a volume in \(0, 0.009718458\] m\^3 .* got 1e\+300$"):
        PanSimulator(pan, pour_volume=1e300)
    sim = PanSimulator(pan, num_envs=2, seed=0, pour_volume=pan.max_volume)  # the cap itself is a pour
    heights, states = sim.heights.copy(), _rng_states(sim)
    assert sim.volumes()["initial"].max() <= pan.max_volume * (1 + 1e-12)  # the random amount is capped too
    with pytest.raises(ValueError, match=r"^volume must be a volume in \(0, 0.009718458\]"):
        sim.reset(volume=pan.max_volume * 1.01)
    full = np.where(pan.inside, MAX_FILL_WALL_HEIGHTS * pan.wall_height, 0.0)
    cap = r"^heights must hold at most 0.009718458 m\^3 a pan .* got 0.0098156426 m\^3$"
    with pytest.raises(ValueError, match=cap):
        sim.reset(heights=full * 1.01)
    np.testing.assert_array_equal(sim.heights, heights)
    assert _rng_states(sim) == states
    sim.reset(heights=full)  # exactly at the cap is taken
    sim.reset(volume=pan.max_volume)
    assert sim.volumes()["initial"] == pytest.approx(pan.max_volume, rel=1e-12)


def test_the_heights_cap_message_tells_a_value_just_above_the_cap_from_the_cap():
    """At three significant figures a field 1e-5 above the cap read 'at most 0.00972 m^3, got
    0.00972 m^3'."""
    env = PanEnv()
    env.reset(seed=0)
    pan = env.sim.pan
    over = np.where(pan.inside, 4 * pan.wall_height * (1 + 1e-5), 0.0)
    with pytest.raises(ValueError, match=r"at most 0.009718458 m\^3 a pan .* got 0.0097185552 m\^3$"):
        env.reset(options={"heights": over})


def test_pan_and_material_names_and_sizes_are_checked():
    from granular_env.materials import MATERIALS

    triangle = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0]])
    with pytest.raises(TypeError, match="^name must be a str, got int$"):
        Pan(triangle, 0.01, 0.05, name=5)
    with pytest.raises(TypeError, match="^Material.name must be a str, got NoneType$"):
        MATERIALS["stew"].replace(name=None)
    # a 5,003-cell-wide grid took gigabytes before it was refused for anything
    with pytest.raises(ValueError, match=r"^polygon spans a grid of 5003 x 5003 cells .*; at most 403 a side$"):
        Pan(triangle * 1000, 0.01, 0.05)
    assert Pan.round(200).shape == (403, 403) and Pan.rectangle(401, 3).shape == (5, 403)
    with pytest.raises(ValueError, match="^width_cells must be in 3..401, got 402$"):
        Pan.rectangle(402, 3)


def test_simparams_from_a_dict_with_a_key_that_is_not_text_names_the_key():
    from granular_env.sim.params import SimParams

    with pytest.raises(TypeError, match=r"^params: the field names must be str, got \[1\]$"):
        SimParams.from_dict({1: 2, "gravity": 9.8})
    for step in ("0.01", None, [0.01], True):  # the constructor's own check, not a float() of it
        with pytest.raises(TypeError, match="^SimParams.sim_dt must be a number, got "):
            SimParams.from_dict({"sim_dt": step, "names_sim_dt": True})
    with pytest.raises(TypeError, match="^SimParams.sim_dt must be a number, got str$"):
        SimParams.from_dict({"sim_dt": "0.01"})


def test_a_small_pan_takes_the_default_pour_up_to_its_max_volume():
    """The default pour (5e-4 m^3) is more than a 3 x 3 pan's cap: PanSimulator(Pan.rectangle(3, 3))
    was refused for a pour_volume it was never given."""
    pan = Pan.rectangle(3, 3)
    sim = PanSimulator(pan, seed=0)
    assert sim.pour_volume == pan.max_volume < 5e-4
    assert sim.volumes()["initial"][0] == pytest.approx(pan.max_volume, rel=1e-12)
    assert PanSimulator(Pan.round(10)).pour_volume == 5e-4


def test_simparams_pickled_before_names_sim_dt_was_a_field_keep_whether_sim_dt_was_named():
    """A pickle made before the field holds no names_sim_dt (pickle sets the instance's dict, as
    here): it read the class default False, and an env stepped once at 1/30 s for a named 1/120 s."""
    import pickle

    from granular_env.sim.params import SimParams

    for params, named in ((SimParams(sim_dt=1 / 120), True), (SimParams(), False), (SimParams(sim_dt=1 / 60), True)):
        state = dict(params.__dict__)
        del state["names_sim_dt"]
        old = SimParams.__new__(SimParams)
        old.__setstate__(state)
        assert old.names_sim_dt is named and pickle.loads(pickle.dumps(params)).names_sim_dt is named
        assert PanEnv(params=old).core.substeps == (4 if params.sim_dt == 1 / 120 and named else 2 if named else 1)
