"""RLlib on the native vector env: the creators, the network, and PPO on a local 2-CPU Ray (about 40 s)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
ray = pytest.importorskip("ray")

from agents.rllib import (  # noqa: E402
    RLLIB_ENV_IDS,
    RLlibPolicy,
    env_runner_report,
    grid_state_module_class,
    make_env_creator,
    ppo_config,
    result_row,
    use_loopback_only,
)
from granular_env import PanVectorEnv  # noqa: E402


def test_creator_builds_one_native_vector_env_with_distinct_seeds_per_runner():
    env = make_env_creator("gather")({"num_envs": 4, "task_options": {"target_radius": 0.5}})
    assert isinstance(env.unwrapped, PanVectorEnv) and env.num_envs == 4 and env.unwrapped.sim.num_envs == 4
    assert env.unwrapped.task.target_radius == 0.5  # task options reach the task
    obs, _ = env.reset(seed=2)  # RLlib's seed for runner 2 of config seed 0
    reference = PanVectorEnv(4, task="gather", task_options={"target_radius": 0.5})
    expected, _ = reference.reset(seed=[8, 9, 10, 11])  # pans 2 * 4 + i: no two runners share one
    np.testing.assert_array_equal(obs["grid"], expected["grid"])
    assert make_env_creator("gather")({"num_envs": 2, "action_mode": "pose"}).unwrapped.core.action_mode == "pose"
    # every option PanVectorEnv takes from a user reaches it (these three were refused until 2026-12-24)
    other = make_env_creator("gather")({"num_envs": 2, "reward_mode": "sparse", "transport": "rigid",
                                        "flick_threshold": 0.9}).unwrapped.core  # fmt: skip
    assert (other.task.reward_mode, other.sim.transport, other.flick_threshold) == ("sparse", "rigid", 0.9)
    single = make_env_creator("toss")({})
    assert single.num_envs == 1 and single.unwrapped.task_name == "toss"
    with pytest.raises(ValueError, match=r"env_config: unknown key\(s\) \['colour'\]"):
        make_env_creator("gather")({"num_envs": 2, "colour": "red"})
    with pytest.raises(ValueError, match="task must be one of"):
        make_env_creator("stir")
    assert set(RLLIB_ENV_IDS) == {"gather", "spread", "toss", "serve"}


def test_module_uses_the_sb3_extractor_and_outputs_mean_and_log_std():
    import torch
    from ray.rllib.core.columns import Columns

    from agents.sb3 import _features_extractor_class

    env = PanVectorEnv(3)
    module = grid_state_module_class()(observation_space=env.single_observation_space,
                                       action_space=env.single_action_space, inference_only=False,
                                       model_config={"log_std_init": -1.5})
    assert isinstance(module.encoder, _features_extractor_class())
    obs, _ = env.reset(seed=0)
    batch = {Columns.OBS: {k: torch.as_tensor(v) for k, v in obs.items()}}
    out = module.forward_train(batch)
    inputs = out[Columns.ACTION_DIST_INPUTS]
    assert inputs.shape == (3, 6)
    np.testing.assert_allclose(inputs[:, 3:].detach().numpy(), -1.5)
    assert module.compute_values(batch).shape == (3,)
    actions = RLlibPolicy(module).act(obs)
    assert actions.shape == (3, 3) and actions.dtype == np.float32 and np.all(np.abs(actions) <= 1)
    np.testing.assert_allclose(RLlibPolicy(module).act({k: v[1] for k, v in obs.items()}), actions[1], atol=1e-6)
    with pytest.raises(TypeError, match="obs must be the env's observation dict"):
        RLlibPolicy(module).act(np.zeros(3))
    with pytest.raises(ValueError, match="num_envs_per_env_runner must be an int >= 1"):
        ppo_config("gather", num_envs_per_env_runner=0)


def test_ppo_trains_on_one_native_env_runner_and_its_checkpoint_acts(tmp_path):
    """Done-when of issue 14: local Ray, 2 CPUs, 2 iterations, 1 EnvRunner of 16 pans."""
    import torch

    use_loopback_only()
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        assert [node["NodeManagerAddress"] for node in ray.nodes()] == ["127.0.0.1"]  # loopback only
        # episodes run to the time limit, so the counts below are the sampler's alone (an
        # exploring policy meets Gather now and then, and a success would end its episode)
        keep_going = {"task_options": {"terminate_on_success": False}}
        algo = ppo_config("gather", num_env_runners=1, num_envs_per_env_runner=16, seed=0,
                          env_config=keep_going).build_algo()
        before = [p.detach().clone() for p in algo.get_module().parameters()]
        rows = [result_row(algo.train()) for _ in range(2)]
        (report,) = env_runner_report(algo)
        module = algo.get_module()
        after = [p.detach().clone() for p in module.parameters()]
        checkpoint = algo.save_to_path(str(tmp_path / "checkpoint"))
        algo.stop()
    finally:
        ray.shutdown()
    assert [r[0] for r in rows] == [1024, 2048]  # 1,024 env steps per iteration, as configured
    # the batches came from one PanVectorEnv: one simulator of 16 pans, every pan stepped in
    # each of the 128 batched steps (no episode of 300 steps ended yet)
    assert report["env_class"] == "PanVectorEnv" and report["num_envs"] == 16
    assert report["simulator_pans"] == 16 and report["simulators"] == 1
    assert report["batched_steps"] == 128 and report["env_steps_sampled"] == 2048
    assert report["steps_since_reset"] == [128] * 16
    assert any(not torch.equal(a, b) for a, b in zip(before, after))  # PPO updated the network
    policy = RLlibPolicy.load(checkpoint)
    obs, _ = PanVectorEnv(5).reset(seed=7)
    actions = policy.act(obs)
    assert actions.shape == (5, 3) and np.all(np.abs(actions) <= 1)
    np.testing.assert_array_equal(actions, RLlibPolicy(module).act(obs))  # the trained weights, restored


@pytest.mark.slow
def test_two_node_stand_in_samples_on_both_nodes(tmp_path):
    """scripts/ray_two_nodes.sh: a head and a worker node on 127.0.0.1, 2 EnvRunners (about 70 s)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    run = tmp_path / "run"
    subprocess.run(["bash", str(root / "scripts" / "ray_two_nodes.sh"), "4096", str(run)], check=True, cwd=root,
                   env={**os.environ, "PY": sys.executable}, timeout=600)
    lines = (run / "train.txt").read_text().splitlines()
    assert "num_env_runners=2" in lines[0] and "nodes=2" in lines[0]
    runners = [line for line in lines if line.startswith("env_runner ")]
    assert len(runners) == 2 and len({line.split()[1] for line in runners}) == 2  # one runner per node
    assert all("env=PanVectorEnv pans=16 batched_steps=128 env_steps_sampled=2048" in line for line in runners)


def test_a_run_cut_short_keeps_the_curve_of_its_finished_iterations(tmp_path):
    """_run writes curve.csv after every iteration: an Algorithm that dies in its fourth
    train() leaves the three before it (the first, with no episode ended, not plotted). A
    row's return, success and count are those of the episodes the runner ended in its
    iteration, as SB3's of a rollout (RLlib's own episode_return_mean, of the scaled
    rewards, is not read)."""
    from agents.rllib import training as rllib_training
    from agents.sb3.curves import read_curve_csv

    results = [
        {"env_runners": {"num_env_steps_sampled_lifetime": 1024}},
        {"env_runners": {"num_env_steps_sampled_lifetime": 2048, "episode_return_mean": 9.0,
                         "num_episodes_lifetime": 8}},  # fmt: skip
        {"env_runners": {"num_env_steps_sampled_lifetime": 3072, "num_episodes_lifetime": 98}},
    ]
    ended = [[], [(True, -1.0)] * 2 + [(False, -1.5)] * 6, [(True, 4.0)] * 92]

    class Runner:
        class env:  # the RunnerEnv's hand-over, scripted
            take_episodes = staticmethod(lambda: ended.pop(0))

    class Group:
        def num_remote_env_runners(self):
            return 1

        def foreach_env_runner(self, fn, local_env_runner):
            return [fn(Runner)]

    class DiesOnItsFourthIteration:
        env_runner_group = Group()
        stopped = False

        def stop(self):
            self.stopped = True

        def train(self):
            if not results:
                raise RuntimeError("the cluster went away")
            return results.pop(0)

    algo = DiesOnItsFourthIteration()

    class Config:
        def build_algo(self):
            return algo

    with pytest.raises(RuntimeError, match="went away"):
        rllib_training._run(Config(), 10_000, tmp_path, verbose=False)
    assert algo.stopped  # its actors are stopped, also when training fails
    rows = [(2048, -1.375, 0.25, 8), (3072, 4.0, 1.0, 92)]
    curve = read_curve_csv(tmp_path / "curve.csv", 10**9)
    assert len(curve) == 2 and all(row == pytest.approx(expected) for row, expected in zip(curve, rows))


def test_the_curriculum_sets_every_runners_task_from_the_episodes_they_ended(tmp_path):
    """Toss through one easier stage on two stand-in EnvRunners (the creator's real envs, the
    scripted controller driving them, no Ray): the stage is decided in the driver on the
    episodes both runners ended, every runner's task takes the next stage, and curriculum.csv
    records it. The stand-in dies in its third iteration (curriculum.csv is written at each
    change, as curve.csv after each iteration)."""
    from agents.heuristic import make_heuristic
    from agents.rllib import training as rllib_training

    class Runner:
        def __init__(self, seed):
            self.env = make_env_creator("toss")({"num_envs": 2})
            self.controller = make_heuristic("toss", self.env.unwrapped)
            self.obs, _ = self.env.reset(seed=seed)
            self.controller.reset()

        def sample(self, steps):
            for _ in range(steps):
                self.obs, *_ = self.env.step(self.controller.act(self.obs))

    class Group:
        runners = [Runner(0), Runner(1)]

        def num_remote_env_runners(self):
            return len(self.runners)

        def foreach_env_runner(self, fn, local_env_runner):
            assert not local_env_runner  # the remote runners sample
            return [fn(runner) for runner in self.runners]

    class Algo:
        env_runner_group = Group()
        steps = 0

        def stop(self):
            pass

        def train(self):
            if self.steps == 512:
                raise RuntimeError("the cluster went away")
            for runner in self.env_runner_group.runners:
                runner.sample(64)  # the easier stage's flick lands within 60 steps, the task's takes ~100
            self.steps += 256
            return {"env_runners": {"num_env_steps_sampled_lifetime": self.steps}}

    class Config:
        env, env_config = "granular_env_rllib/toss", {"num_envs": 2}

        def build_algo(self):
            return Algo()

    easier = {"landed_fraction": 0.15, "max_spill": 0.5, "spill_penalty": 4.0}
    with pytest.raises(RuntimeError, match="went away"):
        rllib_training._run(Config(), 10_000, tmp_path, False, {"stages": [easier], "advance": 0.5, "window": 4})
    built = {"landed_fraction": 0.6, "max_spill": 0.05, "spill_penalty": 10.0}
    assert [runner.env.unwrapped.task.difficulty() for runner in Group.runners] == [built, built]
    assert (tmp_path / "curriculum.csv").read_text().splitlines() == [
        "timesteps,stage,landed_fraction,max_spill,spill_penalty", "0,0,0.15,0.5,4.0", "256,1,0.6,0.05,10.0"]
    assert all(runner.env.take_episodes() == [] for runner in Group.runners)  # the driver took every episode


def test_ppo_takes_the_hyperparameter_files_settings_as_sb3_does():
    """Serve's gamma 0.995 reaches the agent and the task's shaping, its "lin_3e-4" learning
    rate becomes RLlib's schedule to 0 at the run's end; bad settings are refused by name."""
    from agents.rllib.ppo import file_ppo_settings

    assert file_ppo_settings("gather") == {"train_batch_size": 1024, "minibatch_size": 256, "num_epochs": 5,
                                           "lr": 3e-4, "gamma": 0.98, "lambda_": 0.95, "clip_param": 0.2,
                                           "entropy_coeff": 0.0}  # fmt: skip
    config = ppo_config("serve", timesteps=120_000)
    assert config.gamma == 0.995 and config.lr == [[0, 3e-4], [120_000, 0.0]]
    assert config.env_config["task_options"]["gamma"] == 0.995
    built = (config.train_batch_size_per_learner, config.minibatch_size, config.num_epochs, config.lambda_,
             config.clip_param, config.entropy_coeff)  # fmt: skip
    assert built == (1024, 256, 5, 0.95, 0.2, 0.0)  # the file's, not RLlib's own defaults (e.g. 30 epochs)
    # a first sample that compiles the env's kernels (about 75 s) is waited for, not dropped at RLlib's 60 s
    assert config.sample_timeout_s == 900.0
    assert ppo_config("serve", lr=1e-3).lr == 1e-3  # a constant rate given needs no run length
    assert ppo_config("gather", lr="lin_1e-3", timesteps=10).lr == [[0, 1e-3], [10, 0.0]]
    assert ppo_config("gather", lr=1e-3, env_config={"task_options": {"gamma": 0.9}}).env_config == {
        "task_options": {"gamma": 0.9}}  # a shaping discount the caller set is kept; the rewards stay raw
    # True scales them at the agent's discount, as agents.sb3's VecNormalize does; a discount given is kept
    scaled = ppo_config("serve", timesteps=10, env_config={"normalize_reward": True}).env_config
    assert scaled["normalize_reward"] == 0.995 and scaled["task_options"]["gamma"] == 0.995
    # scaled rewards bring SB3's gradient clip (max_grad_norm 0.5); raw ones keep RLlib's none
    assert ppo_config("gather", env_config={"normalize_reward": True}).grad_clip == 0.5
    assert ppo_config("gather", env_config={"normalize_reward": True}, grad_clip=2.0).grad_clip == 2.0
    assert ppo_config("gather").grad_clip is None and ppo_config("gather", grad_clip=0.5).grad_clip == 0.5
    assert ppo_config("gather", env_config={"normalize_reward": False}).grad_clip is None
    assert ppo_config("gather", env_config={"normalize_reward": 0.9}).env_config["normalize_reward"] == 0.9
    with pytest.raises(ValueError, match=r"normalize_reward must be None, False or a discount in \(0, 1\] .*, got 2"):
        ppo_config("gather", env_config={"normalize_reward": 2})
    with pytest.raises(ValueError, match=r"'serve' learning rate 'lin_3e-4' is a schedule: timesteps"):
        ppo_config("serve")
    with pytest.raises(ValueError, match=r"unknown PPO setting\(s\) \['learning_rate'\]; allowed: "):
        ppo_config("gather", learning_rate=1e-3)
    with pytest.raises(ValueError, match="minibatch_size must be an int >= 1, got 0"):
        ppo_config("gather", minibatch_size=0)


def test_the_runner_env_hands_over_each_ended_episodes_success_and_return_once():
    """Pan 0 flicks (the scripted controller, at an easier bar it meets within 60 steps), pan 1
    keeps still until its 70-step limit: the flags handed over are the ending steps' own
    info["is_success"], successes and time-outs alike, none counted again on the reset step,
    each with its episode's return (the rewards' sum from its reset to its end)."""
    from agents.heuristic import make_heuristic

    easier = {"landed_fraction": 0.15, "max_spill": 0.5, "spill_penalty": 4.0}
    env = make_env_creator("toss")({"num_envs": 2, "max_episode_steps": 70, "task_options": easier})
    controller = make_heuristic("toss", env.unwrapped)
    obs, _ = env.reset(seed=0)
    controller.reset()
    expected, sums = [], np.zeros(2)
    for _ in range(150):
        actions = controller.act(obs)
        actions[1] = 0.0
        obs, reward, terminated, truncated, info = env.step(actions)
        ended = terminated | truncated
        sums += reward
        expected += [(bool(info["is_success"][i]), sums[i]) for i in np.nonzero(ended)[0]]
        sums[ended] = 0.0  # the reset step's reward is 0
    episodes = env.take_episodes()
    assert [flag for flag, _ in episodes] == [flag for flag, _ in expected]
    assert [r for _, r in episodes] == pytest.approx([r for _, r in expected], rel=1e-12)
    assert {flag for flag, _ in episodes} == {True, False}
    assert env.take_episodes() == []  # handed over once


def test_a_runner_restarted_on_the_task_as_built_is_set_back_and_its_episodes_left_out():
    """RLlib remakes a failed EnvRunner's env from env_config: its task is the task as built,
    not the curriculum's stage. The driver's next collection sets it back and leaves out the
    episodes it ended on the other task."""
    from rllib_stand_ins import stand_in_algo

    from agents.rllib.curriculum import RunnerTasks

    envs = [make_env_creator("toss")({"num_envs": 1}) for _ in range(2)]
    for env, outcomes in zip(envs, ([True, False], [True, True, True])):
        env.episodes.extend((flag, 1.0) for flag in outcomes)
    stage = {"landed_fraction": 0.15, "max_spill": 0.05, "spill_penalty": 10.0}
    tasks = RunnerTasks(stand_in_algo(envs), PanVectorEnv(1, task="toss").task)
    tasks.set_difficulty(**stage)
    envs[1].unwrapped.task.set_difficulty(landed_fraction=0.6)  # remade: the task as built
    assert tasks.take_episodes() == [(True, 1.0), (False, 1.0)]  # the first runner's only
    assert [env.unwrapped.task.difficulty() for env in envs] == [stage, stage]
    assert envs[1].take_episodes() == []


def test_a_stage_the_task_lacks_is_refused_before_ray_starts(tmp_path):
    from agents.rllib import train

    with pytest.raises(ValueError, match=r"unknown option\(s\) \['success_fraction'\] for task 'toss'"):
        train("toss", 100, run_dir=tmp_path / "run", curriculum={"stages": [{"success_fraction": 0.2}]})
    assert not ray.is_initialized() and not (tmp_path / "run").exists()


def test_a_run_keeps_checkpoints_and_a_resumed_one_goes_on_from_its_state_curve_and_stage(tmp_path):
    """Toss through a one-stage curriculum on a local Ray, sampling in the driver: a checkpoint
    each time the env steps pass a multiple of checkpoint_freq, each with the steps it was saved
    at; a run resumed from one trains `timesteps` more from the restored weights, with the
    first run's curve and curriculum stage up to those steps."""
    import json
    import sys
    from pathlib import Path

    from agents.rllib import RLlibPolicy, train
    from agents.rllib.checkpoints import RUN_JSON
    from agents.rllib.ppo import file_ppo_settings
    from agents.sb3.curriculum import read_curriculum_csv, write_curriculum_csv
    from agents.sb3.curves import ResumeFolderError, read_curve_csv

    small = {"train_batch_size": 256, "minibatch_size": 128, "num_epochs": 1}
    stages = {"stages": [{"landed_fraction": 0.15}], "advance": 1.0, "window": 10_000}
    common = {"num_env_runners": 0, "num_envs_per_env_runner": 4, "num_cpus": 2, "evaluation_episodes": 0,
              "video": False, "curriculum": stages, "checkpoint_freq": 512, "env_config": {"normalize_reward": True},
              **small}  # fmt: skip
    first = train("toss", 1024, run_dir=tmp_path / "first", **common)
    saved = sorted((first / "checkpoints").iterdir(), key=lambda path: int(path.name.split("_")[1]))
    steps = [json.loads((path / RUN_JSON).read_text())["env_steps"] for path in saved]
    assert [path.name for path in saved] == [f"checkpoint_{n}_steps" for n in steps] and len(steps) == 2
    assert steps[0] >= 512 and steps[1] >= 1024 > steps[0]  # the first past each multiple of 512
    record = json.loads((first / "checkpoint" / RUN_JSON).read_text())
    scale = record.pop("reward_scale")  # the runner's reward statistics: a return for each pan's step
    assert record == {"task": "toss", "action_mode": "rates", "env_steps": steps[1]}
    assert steps[1] / 2 < scale["count"] <= steps[1] + 1 and scale["var"] > 0
    assert scale["gamma"] == file_ppo_settings("toss")["gamma"]  # the agent's discount, for True
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from evaluate import evaluate_table, make_policy  # the evaluator takes a checkpoint folder

    assert make_policy(str(saved[0]), "toss", 0)[::2] == (f"checkpoint_{steps[0]}_steps (first)", "rates")
    table = evaluate_table("toss", [str(first / "checkpoint")], episodes=2, seed=0, num_envs=2)
    assert "| toss | rllib (first) |" in table
    with pytest.raises(ValueError, match="was trained with action_mode='rates'; --action-mode pose would score"):
        make_policy(str(first / "checkpoint"), "toss", 0, action_mode="pose")
    # say the first run had reached the task as built at 300 env steps
    rows = read_curriculum_csv(first / "curriculum.csv", 10**9)
    write_curriculum_csv([*rows, (300, 1, {**rows[0][2], "landed_fraction": 0.6})], first / "curriculum.csv")

    # another seed: a network built afresh would start from other weights
    resumed = train("toss", 256, seed=1, run_dir=tmp_path / "second", resume=saved[1], **common)
    earlier = read_curve_csv(first / "curve.csv", steps[1])
    assert earlier and read_curve_csv(resumed / "curve.csv", 10**9)[: len(earlier)] == earlier
    stage_rows = read_curriculum_csv(resumed / "curriculum.csv", 10**9)
    assert [row[:2] for row in stage_rows] == [(0, 0), (300, 1), (steps[1], 1)]
    assert stage_rows[-1][2]["landed_fraction"] == 0.6
    assert f"timesteps={steps[1] + 256} " in (resumed / "train.txt").read_text()  # the lifetime count went on
    assert f"resumed_at={steps[1]}" in (resumed / "train.txt").read_text()
    assert "batched_steps=64 " in (resumed / "train.txt").read_text()  # one iteration: 256 env steps of 4 pans
    # one more PPO update moved the weights on from the checkpoint's, not from a fresh network
    before = RLlibPolicy.load(saved[1]).module.state_dict()
    after = RLlibPolicy.load(resumed / "checkpoint").module.state_dict()
    drift = max(float((before[k] - after[k]).abs().max()) for k in before)
    assert 0 < drift < 0.05
    # and its reward scale went on from the checkpoint's statistics, not from a fresh start
    assert json.loads((saved[1] / RUN_JSON).read_text())["reward_scale"] == scale
    resumed_scale = json.loads((resumed / "checkpoint" / RUN_JSON).read_text())["reward_scale"]
    assert scale["count"] + 128 < resumed_scale["count"] <= scale["count"] + 257

    # back into its own folder: from its final checkpoint it goes on (the checkpoint saved over stays whole
    # until the new one is), from an older one it is refused (the folder's later checkpoints are another history)
    train("toss", 256, run_dir=first, resume=first / "checkpoint", **common)
    assert json.loads((first / "checkpoint" / RUN_JSON).read_text())["env_steps"] == steps[1] + 256
    assert sorted(path.name for path in first.iterdir() if "checkpoint" in path.name) == ["checkpoint", "checkpoints"]
    with pytest.raises(ResumeFolderError, match=rf"holds checkpoints saved after it \(at \[{steps[1]}\] env steps"):
        train("toss", 256, run_dir=first, resume=saved[0], **common)  # train_rllib.py's usage error (test below)
    with pytest.raises(ValueError, match="was trained on 'toss', not on task 'gather'"):
        train("gather", 256, run_dir=tmp_path / "third", resume=saved[0])
    with pytest.raises(ValueError, match="was trained with action_mode='rates', and env_config .* asks for .*'pose'"):
        train("toss", 256, run_dir=tmp_path / "third", resume=saved[0], env_config={"action_mode": "pose"})
    with pytest.raises(ValueError, match="was trained on scaled rewards, and env_config does not scale them"):
        train("toss", 256, run_dir=tmp_path / "third", resume=saved[0])
    with pytest.raises(ValueError, match=r"scaled its rewards at discount 0.98, and env_config .* asks for 0.5"):
        train("toss", 256, run_dir=tmp_path / "third", resume=saved[0], env_config={"normalize_reward": 0.5})
    with pytest.raises(ValueError, match="resume must be a checkpoint folder of agents.rllib's train"):
        train("toss", 256, run_dir=tmp_path / "third", resume=tmp_path)
    (saved[0] / RUN_JSON).unlink()  # as if the run had died while saving it
    with pytest.raises(ValueError, match="has no granular_env_run.json: its save did not finish"):
        train("toss", 256, run_dir=tmp_path / "third", resume=saved[0])
    assert not (tmp_path / "third").exists()


def test_the_rllib_script_names_a_bad_resume_or_checkpoint_frequency(tmp_path, capsys):
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from train_rllib import parse_args

    assert parse_args([]).checkpoint_freq == 50_000 and parse_args([]).resume is None
    assert (parse_args([]).task, parse_args([]).action_mode) == ("gather", "rates")
    (tmp_path / "rllib_checkpoint.json").write_text("{}")  # a stand-in checkpoint folder
    (tmp_path / "granular_env_run.json").write_text('{"task": "toss", "action_mode": "pose", "env_steps": 9}')
    args = parse_args(["--resume", str(tmp_path), "--checkpoint-freq", "0"])
    assert args.resume == tmp_path and args.checkpoint_freq == 0
    assert (args.task, args.action_mode) == ("toss", "pose")  # a resume goes on with its own task and mode
    assert not args.scale_rewards and parse_args(["--scale-rewards"]).scale_rewards  # a record with no statistics
    raw_record = (tmp_path / "granular_env_run.json").read_text()
    scaled = {"task": "toss", "action_mode": "pose", "env_steps": 9, "reward_scale": {"mean": 0, "var": 1, "count": 9}}
    (tmp_path / "granular_env_run.json").write_text(json.dumps(scaled))
    assert parse_args(["--resume", str(tmp_path)]).scale_rewards  # goes on scaling
    (tmp_path / "granular_env_run.json").write_text(raw_record)
    resume = ["--resume", str(tmp_path)]
    for argv, message in ((["--resume", str(tmp_path / "nope")], "--resume: no such checkpoint folder"),
                          (["--checkpoint-freq", "-1"], "--checkpoint-freq must be >= 0, got -1"),
                          (["--grad-clip", "0"], "--grad-clip must be > 0, got 0.0"),
                          ([*resume, "--task", "gather"], "was trained on 'toss', not on task 'gather'"),
                          ([*resume, "--action-mode", "rates"], "--action-mode) asks for"),
                          ([*resume, "--scale-rewards"], "was trained on raw rewards (saved before")):  # fmt: skip
        with pytest.raises(SystemExit):
            parse_args(argv)
        assert message in capsys.readouterr().err


def test_the_rllib_script_reports_a_resume_into_a_later_history_as_a_usage_error(monkeypatch, capsys):
    import sys
    from pathlib import Path

    import agents.rllib
    from agents.sb3.curves import ResumeFolderError

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from train_rllib import main

    def refused(*args, **kwargs):  # what agents.rllib.train raises before Ray starts (tests above: the real one)
        raise ResumeFolderError("resume: 'c' was saved at 9 env steps, but run_dir 'r' holds checkpoints "
                                "saved after it")

    monkeypatch.setattr(agents.rllib, "train", refused)
    assert main(["--no-video"]) == 2
    assert capsys.readouterr().err == ("train_rllib.py: error: resume: 'c' was saved at 9 env steps, but run_dir 'r' "
                                       "holds checkpoints saved after it\n")
    asked = []
    monkeypatch.setattr(agents.rllib, "train", lambda *a, **kw: asked.append(kw) or refused())
    main(["--grad-clip", "0.5", "--lr", "1e-4"])  # the settings reach train(), RLlib's names
    assert (asked[0]["grad_clip"], asked[0]["lr"]) == (0.5, 1e-4) and "minibatch_size" not in asked[0]


def test_the_runs_own_evaluation_and_video_use_the_env_runners_env_options(tmp_path, monkeypatch):
    """A pose-mode run is scored and filmed in pose mode (it had been scored in rates: another
    policy), with the EnvRunners' other options, less their pan count."""
    import agents.sb3
    import agents.video
    from agents.rllib import training as rllib_training

    config = ppo_config("gather", num_envs_per_env_runner=4, env_config={"action_mode": "pose", "material": "sand"})
    options = rllib_training._env_options(config)
    assert options["action_mode"] == "pose" and options["material"] == "sand" and "num_envs" not in options
    seen = {}

    def fake_evaluate(policy, task, **kwargs):
        seen["evaluate"] = kwargs
        return {"mean_return": 1.0, "success_rate": 0.5, "episodes": kwargs["episodes"], "success_ci": (0.1, 0.9),
                "return_ci": (0.5, 1.5), "spilled_fraction": 0.0, "spilled_ci": (0.0, 0.0)}  # fmt: skip

    monkeypatch.setattr(agents.sb3, "evaluate", fake_evaluate)
    monkeypatch.setattr(agents.video, "record_video", lambda policy, task, path, **kwargs: seen.update(video=kwargs))
    # train() itself, with the training stood in for (no Ray): what it hands the evaluation and the video
    monkeypatch.setattr(rllib_training, "_start_ray", lambda *args: False)
    monkeypatch.setattr(rllib_training, "_run", lambda *args: ([(1024, 1.0, 0.5, 3)], 2.0, [], tmp_path / "checkpoint"))
    monkeypatch.setattr(rllib_training.RLlibPolicy, "load", classmethod(lambda cls, path: "a policy"))
    rllib_training.train("gather", 1024, run_dir=tmp_path, evaluation_episodes=2, video_format="gif",
                         env_config={"action_mode": "pose", "material": "sand"})  # fmt: skip
    assert seen["evaluate"]["action_mode"] == "pose" and seen["evaluate"]["material"] == "sand"
    assert seen["evaluate"]["episodes"] == 2 and "num_envs" not in seen["evaluate"]
    assert seen["video"]["action_mode"] == "pose" and seen["video"]["format"] == "gif"
    assert "steps_per_s=512 " in (tmp_path / "train.txt").read_text()


def test_a_checkpoint_saved_over_stays_whole_until_the_new_one_is(tmp_path):
    """A run killed while saving over its checkpoint (a resumed run's final save, where it came
    from) leaves the old checkpoint as it was, and the next save goes through."""
    from agents.rllib.checkpoints import checkpoint_run, checkpoint_steps, save_checkpoint

    class Algo:
        def __init__(self, dies=False):
            self.dies = dies

        def save_to_path(self, path):
            path.mkdir(parents=True)
            (path / "rllib_checkpoint.json").write_text("{}")
            if self.dies:
                raise KeyboardInterrupt  # a signal in the middle of RLlib's files
            return str(path)

    run = {"task": "toss", "action_mode": "rates"}
    save_checkpoint(Algo(), tmp_path / "checkpoint", run, 100)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(Algo(dies=True), tmp_path / "checkpoint", run, 200)
    assert checkpoint_steps(tmp_path / "checkpoint", "toss") == 100
    assert save_checkpoint(Algo(), tmp_path / "checkpoint", run, 300) == (tmp_path / "checkpoint").resolve()
    assert checkpoint_run(tmp_path / "checkpoint")["env_steps"] == 300
    assert sorted(path.name for path in tmp_path.iterdir()) == ["checkpoint"]
    (tmp_path / "checkpoint" / "granular_env_run.json").write_text('{"task": "toss"}')
    with pytest.raises(ValueError, match="granular_env_run.json is not a run record of agents.rllib's train"):
        checkpoint_steps(tmp_path / "checkpoint", "toss")
