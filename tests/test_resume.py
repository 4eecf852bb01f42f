"""train() writes its curves as they grow, and a resumed run goes on from the run it came from:
its curves, its curriculum stage and its step count."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")

from agents.sb3 import train  # noqa: E402
from agents.sb3 import training as training_module  # noqa: E402
from agents.sb3.curriculum import read_curriculum_csv, write_curriculum_csv  # noqa: E402
from agents.sb3.curves import earlier_run_dir, read_curve_csv, reward_scale_path  # noqa: E402

SMALL = {"n_steps": 64, "batch_size": 64, "n_epochs": 1}
STAGES = {"stages": [{"landed_fraction": 0.1}, {"landed_fraction": 0.2}], "advance": 1.0, "window": 1000}


def _train(run_dir, **kwargs):
    return train("toss", "ppo", 256, seed=0, num_envs=4, run_dir=run_dir, tensorboard=False, video=False,
                 eval_episodes=1, eval_freq=256, curriculum=STAGES, hyperparameters=SMALL, **kwargs)  # fmt: skip


def test_the_curves_are_written_as_they_grow_not_only_at_the_end(tmp_path, monkeypatch):
    monkeypatch.setattr(training_module, "_write_curves", lambda *args: None)  # as if the run died at its end
    _train(tmp_path / "run")
    assert [row[0] for row in read_curve_csv(tmp_path / "run" / "eval_curve.csv", 10**9)] == [256]
    assert [row[:2] for row in read_curriculum_csv(tmp_path / "run" / "curriculum.csv", 10**9)] == [(0, 0)]
    assert not list((tmp_path / "run").glob("*.part"))


def test_a_resumed_run_goes_on_from_its_runs_curves_and_curriculum_stage(tmp_path):
    _, first = _train(tmp_path / "first")
    rows = read_curriculum_csv(first / "curriculum.csv", 256)
    assert [row[:2] for row in rows] == [(0, 0)] and rows[0][2]["landed_fraction"] == 0.1
    # say the first run had reached the second stage at step 128, and had one more row after its end
    reached = (128, 1, {**rows[0][2], "landed_fraction": 0.2})
    write_curriculum_csv([*rows, reached, (999, 0, rows[0][2])], first / "curriculum.csv")
    model, second = _train(tmp_path / "second", resume=first / "checkpoints" / ".." / "model.zip")
    assert model.num_timesteps == 512
    assert model.get_env().unwrapped.venv.task.difficulty()["landed_fraction"] == 0.2
    resumed = read_curriculum_csv(second / "curriculum.csv", 10**9)
    assert [row[:2] for row in resumed] == [(0, 0), (128, 1), (256, 1)]  # the row after the model's steps is gone
    assert [row[0] for row in read_curve_csv(second / "eval_curve.csv", 10**9)] == [256, 512]
    # the reward scale goes on too: the first run's 256 returns, then the second's 256 (a fresh
    # estimate would have seen only the second's)
    assert model.get_env().ret_rms.count == pytest.approx(512, abs=1e-3)
    assert (second / "vecnormalize.pkl").is_file()


def test_a_checkpoints_run_is_the_folder_above_it(tmp_path):
    assert earlier_run_dir(tmp_path / "run" / "checkpoints" / "model_50000_steps.zip") == tmp_path / "run"
    assert earlier_run_dir(tmp_path / "run" / "model.zip") == tmp_path / "run"


def test_the_reward_scale_lies_beside_the_model_it_was_saved_with(tmp_path):
    checkpoint = tmp_path / "run" / "checkpoints" / "model_50000_steps.zip"
    assert reward_scale_path(checkpoint) == checkpoint.with_name("model_vecnormalize_50000_steps.pkl")
    assert reward_scale_path(tmp_path / "run" / "model.zip") == tmp_path / "run" / "vecnormalize.pkl"
    assert reward_scale_path(tmp_path / "elsewhere" / "my_model.zip") == tmp_path / "elsewhere" / "vecnormalize.pkl"


def test_a_resumed_checkpoint_takes_its_own_reward_scale_and_an_old_model_warns(tmp_path):
    _, first = _train(tmp_path / "first", checkpoint_freq=128)
    checkpoint = first / "checkpoints" / "model_128_steps.zip"
    assert reward_scale_path(checkpoint).is_file()
    model, _ = _train(tmp_path / "second", resume=checkpoint)
    assert model.get_env().ret_rms.count == pytest.approx(128 + 256, abs=1e-3)
    reward_scale_path(checkpoint).unlink()
    with pytest.warns(UserWarning, match="no reward scale at"):
        model, _ = _train(tmp_path / "third", resume=checkpoint)
    assert model.get_env().ret_rms.count == pytest.approx(256, abs=1e-3)


def test_a_zip_records_its_action_mode_and_the_evaluator_and_a_resume_keep_to_it(tmp_path, monkeypatch, capsys):
    """A model's actions mean something in one action mode: its zips (the model and each
    checkpoint) record it, the evaluator scores the model in it and refuses another, and a
    resumed run must train in it; a zip saved before the record acts in the mode asked for."""
    import sys
    from pathlib import Path

    from agents.sb3 import SB3Policy, saved_env_settings

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from evaluate import evaluate_table, make_policy

    model, run = _train(tmp_path / "pose", env_kwargs={"action_mode": "pose"}, checkpoint_freq=128)
    for path in (run / "model.zip", *(run / "checkpoints").glob("model_*_steps.zip")):
        assert saved_env_settings(path) == {"task": "toss", "action_mode": "pose"}, path
    assert SB3Policy.load(run / "model.zip").action_mode == "pose"
    assert make_policy(str(run / "model.zip"), "toss", 0)[2] == "pose"
    assert make_policy(str(run / "model.zip"), "toss", 0, action_mode="pose")[2] == "pose"
    with pytest.raises(ValueError, match="trained with action_mode='pose'; --action-mode rates"):
        make_policy(str(run / "model.zip"), "toss", 0, action_mode="rates")
    with pytest.warns(UserWarning, match="trained on toss, evaluated on gather"):
        make_policy(str(run / "model.zip"), "gather", 0)
    table = evaluate_table("toss", ["zero", str(run / "model.zip")], episodes=2, seed=0, num_envs=2)
    assert "| toss | zero |" in table and "| toss | model (pose) [pose] |" in table

    with pytest.raises(ValueError, match="action_mode='rates' .*, but the model at .* was trained with .*'pose"):
        _train(tmp_path / "resumed", resume=run / "model.zip")
    assert not (tmp_path / "resumed").exists()  # refused before the run's folder was made
    resumed, _ = _train(tmp_path / "resumed", resume=run / "model.zip", env_kwargs={"action_mode": "pose"})
    assert resumed.get_env().unwrapped.venv.core.action_mode == "pose"
    with pytest.raises(ValueError, match="trained on task 'toss', not 'gather'"):
        train("gather", "ppo", 256, run_dir=tmp_path / "other", resume=run / "model.zip",
              env_kwargs={"action_mode": "pose"})
    # back into its own folder from a checkpoint older than the folder's others: their history is not the new run's
    with pytest.raises(ValueError, match=r"holds checkpoints saved after it \(at \[256\] env steps\)"):
        _train(run, resume=run / "checkpoints" / "model_128_steps.zip", env_kwargs={"action_mode": "pose"})
    import train as train_script  # scripts/train.py: --resume goes on with the zip's task and mode

    with pytest.raises(SystemExit) as exited:  # the same refusal, from the command line: a usage error
        train_script.main(["--resume", str(run / "checkpoints" / "model_128_steps.zip"), "--run-dir", str(run)])
    assert exited.value.code == 2 and "error: resume: " in capsys.readouterr().err

    asked = []
    (tmp_path / "train.txt").write_text("a stand-in run\n")
    monkeypatch.setattr(train_script, "train", lambda *a, **kw: asked.append((a[0], kw["env_kwargs"])) or (0, tmp_path))
    resume = ["--resume", str(run / "model.zip")]
    cases = ((resume, "toss", "pose"), ([], "gather", "rates"), (["--action-mode", "pose"], "gather", "pose"))
    for argv, task, mode in cases:
        train_script.main(argv)
        assert asked.pop() == (task, {"action_mode": mode}), argv
    for argv, message in ((["--task", "gather"], "trained with task 'toss', not 'gather'"),
                          (["--action-mode", "rates"], "trained with action_mode 'pose', not 'rates'")):  # fmt: skip
        with pytest.raises(SystemExit):
            train_script.main(resume + argv)
        assert message in capsys.readouterr().err

    delattr(model, "granular_env_settings")  # as a zip saved before 2026-12-24
    model.save(tmp_path / "old.zip")
    assert saved_env_settings(tmp_path / "old.zip") == {}
    assert SB3Policy.load(tmp_path / "old.zip").action_mode is None
    assert make_policy(str(tmp_path / "old.zip"), "toss", 0)[2] == "rates"
    assert make_policy(str(tmp_path / "old.zip"), "toss", 0, action_mode="pose")[2] == "pose"
    (tmp_path / "broken.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="broken.zip is not a saved SB3 model zip"):
        saved_env_settings(tmp_path / "broken.zip")


def test_a_model_saved_over_stays_whole_until_the_new_one_is(tmp_path):
    """A run killed while saving over the model.zip it resumed from keeps the old one (and its
    reward scale) whole; the next save goes through."""
    from pathlib import Path

    class Saves:
        def __init__(self, text, dies=False):
            self.text, self.dies = text, dies

        def save(self, path):
            Path(path).write_text(self.text[:3])
            if self.dies:
                raise KeyboardInterrupt  # a signal in the middle of the write
            Path(path).write_text(self.text)

    model = tmp_path / "model.zip"
    training_module._save(Saves("old model"), Saves("old scale"), model)
    with pytest.raises(KeyboardInterrupt):
        training_module._save(Saves("new model", dies=True), Saves("new scale"), model)
    assert model.read_text() == "old model" and reward_scale_path(model).read_text() == "old scale"
    training_module._save(Saves("new model"), Saves("new scale"), model)
    assert model.read_text() == "new model" and reward_scale_path(model).read_text() == "new scale"


def test_a_fresh_run_into_a_used_folder_moves_the_earlier_runs_outputs_aside(tmp_path, capsys):
    """A second run into a run folder kept the first's learning_curve.png, eval_curve.csv and video
    beside its own, and listed them as its own. Its outputs (and only those) now move into
    earlier-<k>/ first; a resume into the folder it came from keeps them (it goes on with them)."""
    run = tmp_path / "run"
    _train(run)
    (run / "notes.txt").write_text("mine")
    first = sorted(path.name for path in run.iterdir())
    train("serve", "ppo", 64, seed=0, num_envs=4, run_dir=run, tensorboard=False, video=False, eval_episodes=0,
          hyperparameters=SMALL)  # fmt: skip
    assert f"{run} held an earlier run: its outputs moved to {run / 'earlier-1'}" in capsys.readouterr().out
    moved = sorted(path.name for path in (run / "earlier-1").iterdir())
    assert moved == [name for name in first if name != "notes.txt"]
    assert (run / "notes.txt").read_text() == "mine"
    assert not (run / "learning_curve.png").exists() and not (run / "eval_curve.csv").exists()  # no curve this time
    assert "no learning_curve.png" in (run / "train.txt").read_text()
    _train(run)
    assert (run / "earlier-2" / "model.zip").is_file() and (run / "earlier-1" / "learning_curve.png").is_file()
    kept = sorted(path.name for path in run.iterdir())
    _train(run, resume=run / "model.zip")  # back into its own folder: nothing moves
    assert not (run / "earlier-3").exists() and sorted(path.name for path in run.iterdir()) == kept
    assert [row[0] for row in read_curve_csv(run / "eval_curve.csv", 10**9)] == [256, 512]


def test_a_resume_through_a_link_to_a_runs_model_moves_nothing_of_that_run(tmp_path):
    """made_run_dir took a link's own folder for the run's: a resume from latest.zip -> run/model.zip
    into run/ moved run/model.zip aside, and SB3 then failed to load it."""
    from agents.sb3.curves import ResumeFolderError, made_run_dir

    run = tmp_path / "run"
    (run / "tb").mkdir(parents=True)
    for name in ("model.zip", "train.txt"):
        (run / name).write_text(name)
    (tmp_path / "latest.zip").symlink_to(run / "model.zip")
    assert made_run_dir(run, "x", tmp_path / "latest.zip", 100) == run
    assert sorted(path.name for path in run.iterdir()) == ["model.zip", "tb", "train.txt"]
    # a run whose own outputs are links (a model kept on another disk) resumes in its own folder
    store = tmp_path / "store"
    store.mkdir()
    (store / "model.zip").write_text("model")
    linked = tmp_path / "linked"
    linked.mkdir()
    (linked / "model.zip").symlink_to(store / "model.zip")
    assert made_run_dir(linked, "x", linked / "model.zip", 100) == linked and not (linked / "earlier-1").exists()
    # a model inside the outputs a run would move aside is refused before anything moves
    (run / "tb" / "old.zip").write_text("old")
    with pytest.raises(ResumeFolderError, match=r"lies among the earlier run's outputs in"):
        made_run_dir(run, "x", run / "tb" / "old.zip", 100)
    assert sorted(path.name for path in run.iterdir()) == ["model.zip", "tb", "train.txt"]
