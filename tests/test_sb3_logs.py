"""train() writes nothing outside its run folder: SB3's learn() would make an empty
tempdir/SB3-<date> folder for its logger at every call when no TensorBoard folder is given."""

from __future__ import annotations

import tempfile

import pytest

pytest.importorskip("stable_baselines3")

from agents.sb3 import train  # noqa: E402

SMALL = {"n_steps": 32, "batch_size": 64, "n_epochs": 1}


@pytest.mark.parametrize("tensorboard", [False, True])
def test_a_training_run_makes_no_sb3_folder_in_the_temp_dir(tmp_path, monkeypatch, capsys, tensorboard):
    system_temp = tmp_path / "system_temp"
    system_temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(system_temp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)  # conftest's, which would hide the folder
    run = tmp_path / "run"
    train("serve", "ppo", 64, seed=0, num_envs=2, run_dir=run, tensorboard=tensorboard, video=False, verbose=1,
          eval_episodes=0, curriculum=False, hyperparameters=SMALL)  # fmt: skip
    assert list(system_temp.glob("SB3-*")) == []  # there was one
    out = capsys.readouterr().out
    assert "total_timesteps" in out  # verbose: SB3's table on the console, as before
    logged = [line for line in out.splitlines() if line.startswith("Logging to")]
    assert logged == ([f"Logging to {run / 'tb' / 'serve-ppo_1'}"] if tensorboard else [])
