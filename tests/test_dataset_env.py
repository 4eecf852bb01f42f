"""A dataset keeps the env it was recorded in: Minari's recover_environment and our replay rebuild
it from the recorded EnvSpec (keyword arguments in their JSON form, time limit, wrappers less the
recorder's), not from the id's defaults."""

from __future__ import annotations

import dataclasses
import os
import sys

import gymnasium as gym
import numpy as np
import pytest

import granular_env  # noqa: F401
from agents.datasets import recorded_env
from agents.heuristic import make_heuristic
from agents.record import record_episodes, recording_metadata
from granular_env import MATERIALS, SimParams

minari = pytest.importorskip("minari")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
from replay_dataset import DatasetError, replay_dataset  # noqa: E402


def test_a_dataset_recorded_on_stew_is_rebuilt_and_replayed_on_stew(datasets):
    env = gym.make("granular_env/Spread-v1", material="stew", radius_cells=7, max_episode_steps=40)
    record_episodes(env, make_heuristic("spread", env), "test/spread/stew-v0", episodes=2)
    dataset = minari.load_dataset("test/spread/stew-v0")
    recovered = dataset.recover_environment()
    assert recovered.spec.kwargs == {"task": "spread", "material": "stew", "radius_cells": 7}
    assert recovered.spec.max_episode_steps == 40
    assert recovered.unwrapped.core.sim.material.name == "stew"
    # the default material (fried rice) replays other rewards: the replay must read the spec's kwargs
    assert [match for *_, match in replay_dataset("test/spread/stew-v0")] == [True, True]


@pytest.mark.filterwarnings("ignore:.*precision lowered by casting to float32")  # RescaleAction's float bounds
def test_params_and_a_material_given_as_objects_and_a_users_wrapper_come_back(datasets):
    """The spec keeps SimParams and Material as dicts (EnvSpec.to_json); PanEnv reads them back.
    The user's RescaleAction stays (the stored actions are its inputs); the recorder's wrapper goes."""
    inner = gym.make("granular_env/Spread-v1", params=SimParams(sim_dt=1 / 60, flow_cfl=0.4),
                     material=MATERIALS["dry_sand"], max_episode_steps=25)  # fmt: skip
    env = gym.wrappers.RescaleAction(inner, -2.0, 2.0)  # floats: a spec with numpy scalars is not JSON
    record_episodes(env, make_heuristic("spread", inner), "test/spread/objects-v0", episodes=1)
    dataset = minari.load_dataset("test/spread/objects-v0")
    assert isinstance(dataset.spec.env_spec.kwargs["params"], dict)  # the JSON form
    for made in (recorded_env(dataset), dataset.recover_environment()):
        core = made.unwrapped.core
        assert (core.sim.sim_params.sim_dt, core.sim.sim_params.flow_cfl) == (1 / 60, 0.4)
        assert core.sim.material.name == "dry_sand" and made.spec.max_episode_steps == 25
    assert [w.name for w in recorded_env(dataset).spec.additional_wrappers] == ["RescaleAction"]
    assert [match for *_, match in replay_dataset("test/spread/objects-v0")] == [True]


def test_a_replay_sets_params_fields_over_the_recorded_ones(datasets):
    """A stew recording made at the rolling speed every material had before stew had its own
    (SimParams.flow_roll_speed 0.14) replays exactly; set back to stew's own speed it does not,
    so the override reaches the env, and the recorded fields it does not name (sim_dt) stay."""
    inner = gym.make("granular_env/Spread-v1", material="stew", radius_cells=7, max_episode_steps=40,
                     params=SimParams(sim_dt=1 / 60, flow_roll_speed=0.14))  # fmt: skip
    record_episodes(inner, make_heuristic("spread", inner), "test/spread/roll-v0", episodes=1)
    dataset = minari.load_dataset("test/spread/roll-v0")
    made = recorded_env(dataset, params={"flow_roll_speed": None}).unwrapped.core.sim.sim_params
    assert (made.sim_dt, made.flow_roll_speed) == (1 / 60, None)
    assert [match for *_, match in replay_dataset("test/spread/roll-v0")] == [True]
    assert [match for *_, match in replay_dataset("test/spread/roll-v0", params={"flow_roll_speed": None})] == [False]
    with pytest.raises(DatasetError, match="cannot be made again: .*wet"):
        replay_dataset("test/spread/roll-v0", params={"wet": 1.0})


def test_a_named_sim_dt_of_1_120_comes_back_from_a_dataset(datasets):
    """The env docstring's own example, four physics steps of 1/120 s: its JSON spec read it as
    not named, so recover_environment() stepped once at 1/30 s and the replay missed rewards."""
    inner = gym.make("granular_env/Spread-v1", params=SimParams(sim_dt=1 / 120), max_episode_steps=10)
    record_episodes(inner, make_heuristic("spread", inner), "test/spread/fine-v0", episodes=1)
    dataset = minari.load_dataset("test/spread/fine-v0")
    for made in (recorded_env(dataset), dataset.recover_environment()):
        assert made.unwrapped.core.substeps == 4 and made.unwrapped.core.sim.sim_params.sim_dt == 1 / 120
    assert [match for *_, match in replay_dataset("test/spread/fine-v0")] == [True]


@pytest.mark.filterwarnings("error:env_spec is not serializable")
def test_numpy_scalars_in_the_kwargs_and_a_wrappers_arguments_keep_the_spec(datasets):
    """EnvSpec.to_json refuses numpy scalars; the recorder keeps them as the numbers they hold."""
    inner = gym.make("granular_env/Gather-v1", radius_cells=np.int64(7), max_episode_steps=12)
    env = gym.wrappers.RescaleAction(inner, np.float32(-2.0), np.float32(2.0))
    record_episodes(env, make_heuristic("gather", inner), "test/gather/numpy-v0", episodes=1,
                    device_info={"report_hz": np.int64(100), "calibrated": np.bool_(True)})  # fmt: skip
    dataset = minari.load_dataset("test/gather/numpy-v0")
    assert recording_metadata(dataset)["device_info"] == {"report_hz": 100, "calibrated": True}  # not "100", "True"
    spec = dataset.spec.env_spec
    assert spec is not None and spec.kwargs["radius_cells"] == 7 and type(spec.kwargs["radius_cells"]) is int
    assert spec.additional_wrappers[0].kwargs == {"min_action": -2.0, "max_action": 2.0}
    assert [match for *_, match in replay_dataset("test/gather/numpy-v0")] == [True]


def test_plain_spec_keeps_a_namedtuple_in_the_arguments():
    """A namedtuple among a wrapper's arguments stays that namedtuple, its numpy scalars numbers
    (rebuilding it from one iterable raised TypeError, and the recording with it)."""
    import collections

    from agents.datasets import jsonable, plain_spec

    Limits = collections.namedtuple("Limits", "low high")
    spec = gym.make("granular_env/Gather-v1", max_episode_steps=5).spec
    spec = dataclasses.replace(spec, kwargs={**spec.kwargs, "limits": Limits(np.float32(-1.0), np.int64(2))})
    plain = plain_spec(spec).kwargs["limits"]
    assert plain == Limits(-1.0, 2) and type(plain) is Limits and type(plain.high) is int
    assert jsonable({"limits": Limits(np.int64(1), 2)}) == {"limits": [1, 2]}


def test_default_params_in_json_keep_the_envs_own_step():
    """SimParams() names no sim_dt, so the envs step at 1/30 s; its dict (sim_dt 1/120) must too."""
    assert granular_env.PanEnv(params=SimParams().to_dict()).core.ctrl_dt == pytest.approx(1 / 30)
    assert granular_env.PanEnv(params=SimParams().to_dict()).core.sim.sim_params.sim_dt == pytest.approx(1 / 30)
    with pytest.raises(ValueError, match=r"params: unknown SimParams field\(s\) \['flow_speed'\]; allowed: "):
        granular_env.PanEnv(params={"flow_speed": 1.0})
    with pytest.raises(ValueError, match=r"material: unknown Material field\(s\) \['colour'\]"):
        granular_env.PanEnv(material={"colour": "brown"})
    assert np.isclose(granular_env.PanEnv(material=MATERIALS["stew"].__dict__).core.sim.material.static_friction,
                      MATERIALS["stew"].static_friction)  # fmt: skip


def test_a_dataset_without_an_env_spec_is_a_dataset_error(datasets):
    env = granular_env.PanEnv(task="gather", max_episode_steps=10)  # no gym.make: no spec
    record_episodes(env, make_heuristic("gather", env), "test/gather/bare-v0", episodes=1)
    with pytest.raises(DatasetError, match="the env it was recorded in cannot be made again"):
        replay_dataset("test/gather/bare-v0")
