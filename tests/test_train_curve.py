"""scripts/train.py writes its learning curve from the evaluation callback when no training episode ended."""

from __future__ import annotations

import os
import re
import sys

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("matplotlib")

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))

import train  # noqa: E402

# Serve: no near-random policy lands 90% on the plate in 64 steps, so no training episode ends
# (episodes end on success since issue 12; a Gather pour can succeed by luck that early)
SHORT = ["--task", "serve", "--timesteps", "512", "--num-envs", "8", "--no-video", "--no-tensorboard", "--no-progress",
         "--hp", "n_steps=32", "batch_size=64", "n_epochs=1"]


def test_a_run_too_short_for_any_episode_still_has_a_curve(tmp_path, capsys):
    run = tmp_path / "run"
    assert train.main([*SHORT, "--run-dir", str(run), "--eval-freq", "256", "--eval-episodes", "2"]) == 0
    assert (run / "curve.csv").read_text() == "timesteps,mean_return,success_rate,episodes\n"  # 64 of 300 steps
    rows = [line.split(",") for line in (run / "eval_curve.csv").read_text().splitlines()[1:]]
    assert [int(r[0]) for r in rows] == [256, 512] and all(r[3] == "2" for r in rows)
    assert all(0.0 <= float(r[2]) <= 1.0 for r in rows)
    assert (run / "learning_curve.png").stat().st_size > 1000
    assert "evaluation at 512 env steps: success" in capsys.readouterr().out


def test_without_evaluation_train_txt_says_why_there_is_no_curve(tmp_path, capsys):
    run = tmp_path / "run"
    assert train.main([*SHORT, "--run-dir", str(run), "--eval-episodes", "0"]) == 0
    assert not (run / "learning_curve.png").exists() and not (run / "eval_curve.csv").exists()
    assert ("no learning_curve.png: no training episode ended in 512 env steps and evaluation is off"
            in capsys.readouterr().out)
    for argv, message in ((["--eval-freq", "0"], "--eval-freq must be >= 1 env step, got 0"),
                          (["--timesteps", "0"], "--timesteps must be >= 1 env step, got 0"),
                          (["--num-envs", "0"], "--num-envs must be >= 1, got 0"),
                          (["--checkpoint-freq", "0"], "--checkpoint-freq must be >= 1 env step, got 0"),
                          (["--hp", "bogus=1"], "--hp: hyperparameters ['bogus'] are not PPO's; allowed: ["),
                          (["--hp", "n_steps=0"], "--hp: hyperparameter n_steps must be an int >= 1, got 0"),
                          (["--hp", "n_epochs=2.5"], "--hp: hyperparameter n_epochs must be an int >= 1, got 2.5"),
                          (["--num-envs", "1", "--hp", "n_steps=1"],
                           "--hp: hyperparameter n_steps x num_envs must be >= 2 (SB3's rollout), got 1 x 1")):
        with pytest.raises(SystemExit) as exited:
            train.main([*SHORT, *argv])
        assert exited.value.code == 2 and message in capsys.readouterr().err


def test_train_refuses_bad_arguments_before_making_its_run_folder(tmp_path):
    from agents.sb3 import train as train_api

    run = tmp_path / "run"
    for kwargs, message in ((dict(checkpoint_freq=0), r"checkpoint_freq must be an int >= 1 \(env steps\), got 0"),
                            (dict(eval_freq=0), r"eval_freq must be an int >= 1 \(env steps\), got 0"),
                            (dict(eval_episodes=-1), "eval_episodes must be an int >= 0, got -1"),
                            (dict(num_envs=0), "num_envs must be an int >= 1, got 0"),
                            (dict(hyperparameters={"bogus": 1}), r"\['bogus'\] are not PPO's"),
                            (dict(num_envs=1, hyperparameters={"n_steps": 1}), "n_steps x num_envs")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            train_api("gather", "ppo", 256, run_dir=run, **kwargs)
        assert not run.exists()


def test_the_files_own_ppo_keys_are_accepted_as_hyperparameters():
    """rollout_samples is the file's (agents/hyperparameters.toml) and an explicit one wins as the file's does."""
    from agents.sb3.hyperparameters import constructor_arguments, file_hyperparameters
    from agents.sb3.training import check_hyperparameters

    check_hyperparameters("ppo", file_hyperparameters("ppo", "serve"))  # no error: the file's keys are PPO's
    assert constructor_arguments({"rollout_samples": 2048, "gamma": 0.9}, 32) == {"n_steps": 64, "gamma": 0.9}
    assert constructor_arguments({"rollout_samples": 100}, 32) == {"n_steps": 16}  # at least MIN_N_STEPS
    with pytest.raises(ValueError, match=r"hyperparameters \['rollout_samples'\] are not SAC's"):
        check_hyperparameters("sac", {"rollout_samples": 1024})


def test_hyperparameter_values_outside_what_sb3_takes_are_refused_by_name():
    """n_steps=0 or learning_rate=nan ended in SB3's or torch's own errors mid-construction; the
    file's own tables and the forms SB3 takes besides numbers (None, schedules, SAC's 'auto')
    still pass."""
    from agents.sb3.hyperparameters import constructor_arguments, file_hyperparameters
    from agents.sb3.training import check_hyperparameters

    for algo in ("ppo", "sac"):
        for task in (None, "gather", "spread", "toss", "serve"):
            check_hyperparameters(algo, file_hyperparameters(algo, task))
    check_hyperparameters("ppo", {"target_kl": None, "clip_range": lambda progress: 0.1 * progress, "gamma": 1,
                                  "learning_rate": 0, "batch_size": 1, "normalize_advantage": False})
    check_hyperparameters("sac", {"ent_coef": "auto_0.1", "train_freq": (1, "episode"), "gradient_steps": -1})
    check_hyperparameters("ppo", {"n_steps": 1, "batch_size": 1, "normalize_advantage": False}, num_envs=1)  # SB3 runs
    check_hyperparameters("sac", {"ent_coef": 0.0, "gradient_steps": 0, "learning_starts": 1e4, "target_entropy": -2})
    # a whole number written as a float (--hp learning_starts=1e4) reaches SB3 as that int
    assert constructor_arguments({"learning_starts": 1e4, "rollout_samples": 2e3, "learning_rate": 1.0}, 32) == {
        "learning_starts": 10000, "n_steps": 62, "learning_rate": 1.0}
    for algo, given, error, message in (
        ("ppo", {"n_steps": 0}, ValueError, "n_steps must be an int >= 1, got 0"),
        ("ppo", {"learning_rate": float("nan")}, ValueError, "learning_rate must be a finite number >= 0, got nan"),
        ("ppo", {"learning_rate": "lin_x"}, ValueError, "learning_rate must be a number or 'lin_<start>'"),
        ("ppo", {"batch_size": 1}, ValueError, "batch_size must be >= 2 where advantages are normalised"),
        ("ppo", {"n_epochs": 2.5}, TypeError, "n_epochs must be an int >= 1, got 2.5"),
        ("ppo", {"ent_coef": "auto"}, TypeError, "ent_coef must be a finite number >= 0, got str"),  # SAC's form
        ("sac", {"ent_coef": "bogus"}, ValueError, "ent_coef must be a number >= 0, 'auto' or 'auto_<start>'"),
        ("sac", {"ent_coef": "auto_"}, ValueError, "ent_coef must be a number >= 0, 'auto' or 'auto_<start>'"),
        ("sac", {"train_freq": [1, "step"]}, TypeError, "train_freq must be an int >= 1 or a tuple (n >= 1, 'step'"),
        ("ppo", {"gamma": 1.5}, ValueError, "gamma must be a finite number >= 0 and <= 1, got 1.5"),
        ("ppo", {"n_steps": True}, TypeError, "n_steps must be an int >= 1, got bool"),
        ("ppo", {"clip_range_vf": 0.0}, ValueError, "clip_range_vf must be a finite number > 0, got 0.0"),
        ("sac", {"tau": 0}, ValueError, "tau must be a finite number > 0 and <= 1, got 0"),
        ("sac", {"gradient_steps": -2}, ValueError, "gradient_steps must be an int >= -1, got -2"),
        ("sac", {"buffer_size": "big"}, TypeError, "buffer_size must be an int >= 1, got str"),
    ):
        full = message if "lin_<start>" in message else f"hyperparameter {message}"
        with pytest.raises(error, match="^" + re.escape(full)):
            check_hyperparameters(algo, given)
