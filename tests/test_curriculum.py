"""What a curriculum may change (Task.set_difficulty: success thresholds, the spill penalty)
and the SuccessCurriculum callback: a changed threshold acts as one set at construction, bad
input changes nothing, stages advance on the success rate, and train() writes the stages it
went through."""

from __future__ import annotations

import numpy as np
import pytest

from granular_env import PanVectorEnv

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecMonitor, VecNormalize  # noqa: E402

from agents.heuristic import make_heuristic  # noqa: E402
from agents.sb3 import PanSB3VecEnv, train  # noqa: E402
from agents.sb3.curriculum import SuccessCurriculum, check_curriculum  # noqa: E402
from agents.sb3.hyperparameters import default_curriculum  # noqa: E402


def _heuristic_run(env, steps):
    """Rewards and success flags of the Toss heuristic driving `env` for `steps` steps."""
    controller = make_heuristic("toss", env)
    obs, _ = env.reset(seed=[100, 101])
    controller.reset()
    rewards, success = [], []
    for _ in range(steps):
        obs, reward, _, _, info = env.step(controller.act(obs))
        rewards.append(reward)
        success.append(info["is_success"])
    return np.array(rewards), np.array(success)


def test_a_threshold_set_after_construction_acts_as_one_set_at_construction():
    built = PanVectorEnv(2, task="toss", task_options={"landed_fraction": 0.15, "max_spill": 0.5, "spill_penalty": 4.0})
    changed = PanVectorEnv(2, task="toss")
    changed.task.set_difficulty(landed_fraction=0.15, max_spill=0.5, spill_penalty=4.0)
    assert changed.task.difficulty() == {"landed_fraction": 0.15, "max_spill": 0.5, "spill_penalty": 4.0}
    np.testing.assert_array_equal(changed.task.consts, built.task.consts)
    rewards_built, success_built = _heuristic_run(built, 60)
    rewards_changed, success_changed = _heuristic_run(changed, 60)
    np.testing.assert_array_equal(rewards_changed, rewards_built)
    np.testing.assert_array_equal(success_changed, success_built)
    assert success_built.any()  # the lower bar is met within 60 steps (the full task takes ~100)


def test_set_difficulty_rejects_bad_input_before_changing_anything():
    env = PanVectorEnv(1, task="serve")
    before = env.task.consts.copy()
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['cv_ratio'\] for task 'serve'; allowed: "
                                         r"\['max_spill', 'spill_penalty', 'success_fraction'\]"):
        env.task.set_difficulty(success_fraction=0.5, cv_ratio=0.3)
    with pytest.raises(ValueError, match=r"max_spill must be in \[0, 1\], got 1.5"):
        env.task.set_difficulty(success_fraction=0.5, max_spill=1.5)
    with pytest.raises(ValueError, match=r"success_fraction must be in \(0, 1\], got 0"):
        env.task.set_difficulty(success_fraction=0)
    with pytest.raises(ValueError, match=r"spill_penalty must be a number in \[0, 1e\+06\], got -1"):
        env.task.set_difficulty(success_fraction=0.5, spill_penalty=-1)
    np.testing.assert_array_equal(env.task.consts, before)
    assert env.task.difficulty() == {"success_fraction": 0.9, "max_spill": 0.05, "spill_penalty": 10.0}
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['success_fraction'\] for task 'spread'"):
        PanVectorEnv(1, task="spread").task.set_difficulty(success_fraction=0.5)


def test_check_curriculum_names_the_bad_argument():
    with pytest.raises(ValueError, match="stages must be a non-empty list"):
        check_curriculum([], 0.5, 64)
    with pytest.raises(ValueError, match="stages must be a non-empty list"):
        check_curriculum({"landed_fraction": 0.1}, 0.5, 64)
    with pytest.raises(ValueError, match="option 'landed_fraction' must be a number, got 'low'"):
        check_curriculum([{"landed_fraction": "low"}], 0.5, 64)
    with pytest.raises(ValueError, match=r"advance must be a success rate in \(0, 1\], got 0"):
        check_curriculum([{"landed_fraction": 0.1}], 0, 64)
    with pytest.raises(ValueError, match="window must be an int >= 1"):
        check_curriculum([{"landed_fraction": 0.1}], 0.5, 2.5)
    with pytest.raises(ValueError, match=r"retreat must be None or a success rate in \[0, advance=0.5\), got 0.5"):
        check_curriculum([{"landed_fraction": 0.1}], 0.5, 64, 0.5)


def _started(curriculum, task="toss"):
    """`curriculum` attached to a two-env training stack, as SB3 starts a callback."""
    venv = VecNormalize(VecMonitor(PanSB3VecEnv(task, num_envs=2, seed=0)))

    class Model:  # what a callback reads of an SB3 model
        def get_env(self):
            return venv

    curriculum.init_callback(Model())
    curriculum.num_timesteps = 0
    curriculum._on_training_start()
    return venv.unwrapped.venv.task


def _episodes_end(curriculum, successes):
    for success in successes:
        curriculum.locals = {"infos": [{"is_success": success}, {}], "dones": np.array([True, False])}
        curriculum._on_step()


def test_the_curriculum_advances_on_the_success_rate_and_ends_on_the_task_as_built():
    curriculum = SuccessCurriculum([{"landed_fraction": 0.2}, {"landed_fraction": 0.4, "max_spill": 0.3}],
                                   advance=0.5, window=4)
    task = _started(curriculum)
    assert task.difficulty() == {"landed_fraction": 0.2, "max_spill": 0.05, "spill_penalty": 10.0}
    _episodes_end(curriculum, [True, True, False])  # three episodes: fewer than the window
    curriculum._on_rollout_end()
    assert curriculum.stage == 0
    _episodes_end(curriculum, [False])  # 2 of the last 4 succeeded: 0.5
    curriculum.num_timesteps = 1000
    curriculum._on_rollout_end()
    assert curriculum.stage == 1
    assert task.difficulty() == {"landed_fraction": 0.4, "max_spill": 0.3, "spill_penalty": 10.0}
    _episodes_end(curriculum, [True, False, False, False, True])  # the last 4: 1 of 4
    curriculum._on_rollout_end()
    assert curriculum.stage == 1
    _episodes_end(curriculum, [True, True])  # the last 4: F T T T, 3 of 4
    curriculum.num_timesteps = 2000
    curriculum._on_rollout_end()
    assert curriculum.stage == 2
    assert task.difficulty() == {"landed_fraction": 0.6, "max_spill": 0.05, "spill_penalty": 10.0}
    _episodes_end(curriculum, [True] * 8)
    curriculum._on_rollout_end()
    assert curriculum.stage == 2  # the last stage is the task as built, and stays
    assert [(t, s) for t, s, _ in curriculum.rows] == [(0, 0), (1000, 1), (2000, 2)]


def test_the_curriculum_retreats_a_stage_when_the_policy_stops_succeeding():
    curriculum = SuccessCurriculum([{"landed_fraction": 0.2}, {"landed_fraction": 0.4}], advance=0.5, window=2,
                                   retreat=0.25)
    task = _started(curriculum)
    _episodes_end(curriculum, [True, True])
    curriculum._on_rollout_end()
    assert curriculum.stage == 1
    _episodes_end(curriculum, [False, True])  # 1 of 2 = advance
    curriculum._on_rollout_end()
    assert curriculum.stage == 2 and task.difficulty()["landed_fraction"] == 0.6
    _episodes_end(curriculum, [False])  # fewer than the window: no decision
    curriculum._on_rollout_end()
    assert curriculum.stage == 2
    _episodes_end(curriculum, [False])  # 0 of 2 < 0.25: back to the stage before
    curriculum._on_rollout_end()
    assert curriculum.stage == 1 and task.difficulty()["landed_fraction"] == 0.4
    _episodes_end(curriculum, [False, False])
    curriculum._on_rollout_end()
    _episodes_end(curriculum, [False, False])
    curriculum._on_rollout_end()
    assert curriculum.stage == 0  # and never below the first
    _episodes_end(curriculum, [False, False])
    curriculum._on_rollout_end()
    assert curriculum.stage == 0 and [s for _, s, _ in curriculum.rows] == [0, 1, 2, 1, 0]


def test_a_stage_that_leaves_an_option_out_keeps_the_stage_befores_and_the_task_still_ends_it():
    curriculum = SuccessCurriculum([{"landed_fraction": 0.3, "spill_penalty": 2.0}, {"landed_fraction": 0.6}],
                                   advance=1.0, window=1, retreat=0.5)
    task = _started(curriculum)
    built = {"landed_fraction": 0.6, "max_spill": 0.05, "spill_penalty": 10.0}
    assert curriculum.stages == [{"landed_fraction": 0.3, "max_spill": 0.05, "spill_penalty": 2.0},
                                 {"landed_fraction": 0.6, "max_spill": 0.05, "spill_penalty": 2.0}, built]
    for success, expected in ((True, 1), (True, 2), (False, 1)):  # then a retreat to stage 1's exact values
        _episodes_end(curriculum, [success])
        curriculum._on_rollout_end()
        assert curriculum.stage == expected and task.difficulty() == curriculum.stages[expected]
    curriculum._on_training_start()  # a second learn() call: no new stage, the same one
    assert len(curriculum.stages) == 3 and curriculum.stage == 1


def test_a_stage_out_of_range_is_refused_before_training():
    with pytest.raises(ValueError, match=r"landed_fraction must be in \(0, 1\], got 1.5"):
        _started(SuccessCurriculum([{"landed_fraction": 0.3}, {"landed_fraction": 1.5}]))


def test_the_curriculum_rejects_a_threshold_the_task_lacks_before_training():
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['success_fraction'\] for task 'toss'"):
        _started(SuccessCurriculum([{"success_fraction": 0.2}]))


def test_the_file_gives_toss_a_curriculum_and_gather_none():
    toss = default_curriculum("toss")
    check_curriculum(toss["stages"], toss["advance"], toss["window"])
    fractions = [stage["landed_fraction"] for stage in toss["stages"]]
    assert fractions == sorted(fractions) and fractions[-1] < 0.6  # easier than the task, easiest first
    assert default_curriculum("gather") is None


def test_train_writes_the_stages_shapes_with_the_agents_discount_and_rejects_a_bad_curriculum(tmp_path):
    with pytest.raises(TypeError, match="curriculum must be a bool or a dict"):
        train("toss", "ppo", 10, run_dir=tmp_path / "bad", curriculum="yes")
    assert not (tmp_path / "bad").exists()  # rejected before anything was made
    stages = {"stages": [{"landed_fraction": 0.1}], "advance": 1.0, "window": 1000}
    model, run_dir = train("toss", "ppo", 256, seed=0, num_envs=4, run_dir=tmp_path / "run", tensorboard=False,
                           video=False, eval_episodes=0, curriculum=stages,
                           hyperparameters={"n_steps": 64, "batch_size": 64, "n_epochs": 1, "gamma": 0.99})
    lines = (run_dir / "curriculum.csv").read_text().splitlines()
    assert lines == ["timesteps,stage,landed_fraction,max_spill,spill_penalty", "0,0,0.1,0.05,10.0"]
    assert model.get_env().unwrapped.venv.task.gamma == 0.99  # the shaping's discount is the agent's
