"""scripts/plot_learning.py: the seed band over training runs."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import plot_learning  # noqa: E402


def write_curve(path, rows):
    path.mkdir()
    lines = ["timesteps,mean_return,success_rate,episodes"] + [f"{t},0.0,{s},10" for t, s in rows]
    (path / "eval_curve.csv").write_text("\n".join(lines) + "\n")


def test_the_band_is_taken_at_the_steps_every_run_evaluated_at(tmp_path):
    write_curve(tmp_path / "a", [(25, 0.0), (50, 0.5), (75, 1.0), (80, 1.0)])
    write_curve(tmp_path / "b", [(25, 0.2), (50, 0.3), (60, 0.4)])
    curves = [plot_learning.read_eval_curve(tmp_path / d) for d in "ab"]
    steps, mean, low, high = plot_learning.seed_band(curves)
    np.testing.assert_array_equal(steps, [25, 50])
    np.testing.assert_allclose(mean, [0.1, 0.4])
    np.testing.assert_allclose(low, [0.0, 0.3])
    np.testing.assert_allclose(high, [0.2, 0.5])


def test_bad_runs_are_refused(tmp_path):
    write_curve(tmp_path / "a", [(25, 0.0)])
    write_curve(tmp_path / "b", [(30, 0.0)])
    with pytest.raises(ValueError, match="share no evaluation step"):
        plot_learning.seed_band([plot_learning.read_eval_curve(tmp_path / d) for d in "ab"])
    write_curve(tmp_path / "empty", [])
    with pytest.raises(ValueError, match="has no evaluation rows"):
        plot_learning.read_eval_curve(tmp_path / "empty")
    with pytest.raises(SystemExit):
        plot_learning.main(["--runs", "gather"])


def test_a_run_without_evaluations_is_a_usage_error(tmp_path, capsys):
    (tmp_path / "run").mkdir()  # trained with --eval-episodes 0: no eval_curve.csv
    with pytest.raises(SystemExit) as exited:
        plot_learning.main(["--runs", f"gather={tmp_path / 'run'}"])
    err = capsys.readouterr().err
    assert exited.value.code == 2
    assert "error: --runs gather: " in err and "no such file (a run trained with --eval-episodes 0" in err
