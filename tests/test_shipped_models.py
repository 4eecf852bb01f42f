"""The shipped SB3 zips (agents/models/) record the task and the action mode they were trained in,
so the evaluator and a resume read them in that mode (agents/models/README.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.sb3 import saved_env_settings

MODELS = Path(__file__).resolve().parents[1] / "agents" / "models"


@pytest.mark.parametrize("task", ["gather", "spread", "toss", "serve"])
def test_each_shipped_zip_records_its_task_and_rates(task):
    assert saved_env_settings(MODELS / f"{task}-ppo.zip") == {"task": task, "action_mode": "rates"}
