"""The console commands in pyproject's [project.scripts] each reach their script's command line."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
ROOT = Path(__file__).resolve().parents[1]
COMMANDS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def test_every_documented_command_is_declared():
    assert set(COMMANDS) == {"granular-train", "granular-train-rllib", "granular-evaluate", "granular-teleop",
                             "granular-replay", "granular-recover", "granular-bc", "granular-bench", "granular-demo",
                             "granular-serve-teleop"}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_command_prints_its_scripts_help(command, monkeypatch, capsys):
    module, _, name = COMMANDS[command].partition(":")
    entry = getattr(importlib.import_module(module), name)
    monkeypatch.setattr(sys, "argv", [command, "--help"])
    with pytest.raises(SystemExit) as exited:
        entry()
    assert exited.value.code == 0
    assert capsys.readouterr().out.startswith("usage: ")


def test_a_missing_script_is_a_clear_error(monkeypatch, tmp_path):
    from agents import cli

    monkeypatch.setattr(cli, "SCRIPTS", tmp_path)
    with pytest.raises(SystemExit, match=r"train.py is missing: the console commands run the source checkout"):
        cli.train()
