"""scripts/bc.py: behaviour cloning on any task's dataset, evaluated on that dataset's own task."""

from __future__ import annotations

import os
import sys

import pytest

pytest.importorskip("torch")
pytest.importorskip("minari")

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))

import bc  # noqa: E402

from agents.bc import BCPolicy, dataset_task  # noqa: E402
from granular_env.env import STATE_SIZE  # noqa: E402


def test_bc_script_trains_and_evaluates_on_the_datasets_task(datasets, tmp_path, capsys):
    import minari

    save = tmp_path / "bc.pt"
    assert bc.main(["--dataset", "test/spread/heuristic-v0", "--record-heuristic", "1", "--task", "spread",
                    "--epochs", "2", "--eval-seeds", "2", "--save", str(save)]) == 0
    out = capsys.readouterr().out
    samples = sum(len(e.actions) for e in minari.load_dataset("test/spread/heuristic-v0").iterate_episodes())
    assert samples <= 300  # the episode ends on success
    assert f"test/spread/heuristic-v0 (spread): {samples} samples, 2 epochs" in out
    assert "success on 2 seeds of granular_env/Spread-v1: heuristic" in out
    assert dataset_task(minari.load_dataset("test/spread/heuristic-v0")) == "spread"
    assert BCPolicy.load(save).state_size == STATE_SIZE
    # an existing dataset: its task is read back, and a contradicting --task is refused
    assert bc.main(["--dataset", "test/spread/heuristic-v0", "--epochs", "1", "--eval-seeds", "1"]) == 0
    assert "of granular_env/Spread-v1" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exited:
        bc.main(["--dataset", "test/spread/heuristic-v0", "--task", "gather"])
    assert exited.value.code == 2
    assert capsys.readouterr().err == ("bc.py: error: --task gather but 'test/spread/heuristic-v0' was recorded "
                                       "on spread\n")


def test_bc_script_says_when_there_is_no_dataset(datasets, capsys):
    with pytest.raises(SystemExit) as exited:
        bc.main(["--dataset", "test/gather/missing-v0"])
    assert exited.value.code == 2
    assert capsys.readouterr().err.startswith("bc.py: error: no dataset 'test/gather/missing-v0'")
    with pytest.raises(SystemExit):
        bc.main(["--epochs", "0"])
    assert "--epochs must be >= 1, got 0" in capsys.readouterr().err
