"""The success-threshold curriculum: a schedule that raises the training task's thresholds and
spill penalty (Task.set_difficulty) stage by stage as the agent meets each, ending on the task
as built (`StageSchedule`), and SB3's callback that drives it (`SuccessCurriculum`;
agents/rllib/curriculum.py drives the same schedule from RLlib's training loop).

Why (issue 12, measured with PPO from scratch): Toss and Serve pay their success bonus only
for 60% landed / 90% on the plate with under 5% spilled, which random exploration never
reaches, and their potential-based shaping cannot stand in for it: with a learned critic it
cancels from the advantages (Ng et al. 1999), so the policy learns to keep still. Easier
stages first (Bengio et al. 2009, "Curriculum learning"; Narvekar et al. 2020, JMLR 21:181)
let the success bonus be found, and each stage moves the policy towards the next. Serve's
stages also lower the spill penalty at first: its flick lands on the plate only from a narrow
band of tilts (about 0.8 of the maximum; at 0.55 it spills 58%), and at the full penalty the
first flicks teach the policy never to flick.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from granular_env.checks import check_int, is_real

from .curves import write_lines_atomically
from .hyperparameters import default_curriculum

CurriculumRow = tuple[int, int, dict]  # (timesteps, stage, the task's values from then on)
CURRICULUM_CSV = "curriculum.csv"  # a run directory's stages (write_curriculum_csv)


def check_curriculum(stages: Any, advance: Any, window: Any, retreat: Any = None) -> None:
    """ValueError unless `stages` is a non-empty sequence of non-empty dicts of numbers,
    `advance` a success rate in (0, 1], `window` an int >= 1 (episodes) and `retreat` None or
    a success rate in [0, advance)."""
    if (
        isinstance(stages, (str, bytes, Mapping))
        or not isinstance(stages, Sequence)
        or not stages
        or not all(isinstance(s, Mapping) and s for s in stages)
    ):
        raise ValueError(f"stages must be a non-empty list of non-empty dicts of task options, got {stages!r}")
    for stage in stages:
        for name, value in stage.items():
            if not is_real(value) or not math.isfinite(value):
                raise ValueError(f"stages: option {name!r} must be a number, got {value!r}")
    if not is_real(advance) or not 0 < advance <= 1:
        raise ValueError(f"advance must be a success rate in (0, 1], got {advance!r}")
    check_int("window", window, 1, note=" (episodes)")
    if retreat is not None and (not is_real(retreat) or not 0 <= retreat < advance):
        raise ValueError(f"retreat must be None or a success rate in [0, advance={advance!r}), got {retreat!r}")


def training_task(venv: Any) -> Any:
    """The Task under an SB3 VecEnv stack whose innermost env is a PanSB3VecEnv."""
    inner = venv.unwrapped
    task = getattr(getattr(inner, "venv", None), "task", None)
    if task is None or not hasattr(task, "set_difficulty"):
        raise TypeError(f"a curriculum needs a PanSB3VecEnv under the training env, got {type(inner).__name__}")
    return task


class StageSchedule:
    """The stages of a success-threshold curriculum and when to change them, for any trainer:
    SB3's `SuccessCurriculum` drives one after each rollout, agents.rllib's training loop after
    each iteration.

    `stages`: dicts of task options (`Task.set_difficulty`, e.g. {"landed_fraction": 0.15}),
    easiest first; the task's own values, read by `begin`, are always the last stage (an
    option a stage leaves out keeps the stage before's value; every stage's values are checked
    by `begin`). `update`, once `window` training episodes have ended at the current stage
    (`record`) and at least `advance` of the last `window` succeeded, starts the next stage;
    with `retreat`, once fewer than `retreat` of them succeeded, the stage before starts again
    (a policy that has stopped trying at a harder stage, as Serve's did at the full spill
    penalty, relearns on the easier one instead of never succeeding again). `rows` records
    (timesteps, stage, the task's values) at the start and at each change, and with `path`
    they are written there (`write_curriculum_csv`) at each. `rows`: a resumed run's earlier
    rows (`read_curriculum_csv`): training goes on at the stage the last of them names.

    The task is passed in (anything with Task's `difficulty`, `check_difficulty` and
    `set_difficulty`), so one schedule can set the task of envs in other processes.
    """

    def __init__(
        self,
        stages: Sequence[Mapping[str, float]],
        advance: float = 0.5,
        window: int = 64,
        retreat: float | None = None,
        path: Any = None,
        rows: Sequence[CurriculumRow] = (),
    ) -> None:
        check_curriculum(stages, advance, window, retreat)
        self.stages = [dict(stage) for stage in stages]
        self.advance, self.window = float(advance), int(window)
        self.retreat = None if retreat is None else float(retreat)
        self.stage = 0
        self.path = path
        self.rows: list[CurriculumRow] = list(rows)
        self.started = False
        self._success: list[float] = []

    def begin(self, task: Any, timesteps: int) -> None:
        """Complete the stages from `task`'s own values (each checked first) and set the first,
        or a resumed run's stage; a second call changes nothing."""
        if self.started:
            return
        final = task.difficulty()
        complete, running = [], dict(final)
        for stage in self.stages:
            task.check_difficulty(**stage)
            running = {**running, **stage}  # an option a stage leaves out keeps the one before's
            complete.append(running)
        if complete[-1] != final:
            complete.append(final)
        self.stages = complete
        self.started = True
        self._enter(task, min(self.rows[-1][1], len(complete) - 1) if self.rows else 0, timesteps)

    def record(self, successes: Any) -> None:
        """Training episodes that ended since the last call: their success flags."""
        self._success.extend(float(s) for s in successes)

    def update(self, task: Any, timesteps: int) -> bool:
        """Change the stage if the last `window` episodes ask for it; whether it changed."""
        self._success = self._success[-self.window :]
        if len(self._success) < self.window:
            return False
        rate = np.mean(self._success)
        if rate >= self.advance and self.stage + 1 < len(self.stages):
            self._enter(task, self.stage + 1, timesteps)
        elif self.retreat is not None and rate < self.retreat and self.stage > 0:
            self._enter(task, self.stage - 1, timesteps)
        else:
            return False
        return True

    def _enter(self, task: Any, stage: int, timesteps: int) -> None:
        self.stage = stage
        task.set_difficulty(**self.stages[stage])
        self._success = []
        self.rows.append((int(timesteps), stage, task.difficulty()))
        if self.path is not None:
            write_curriculum_csv(self.rows, self.path)


class SuccessCurriculum(BaseCallback):
    """SB3's callback over a `StageSchedule` (its arguments; their meaning there): train on
    easier success thresholds first, then on the task as built. The training episodes that end
    are recorded at each step and the stage is decided after each rollout. `stage`, `stages`
    and `rows` are the schedule's. Evaluation (EvaluationRecorder) builds its own envs, so it
    always scores the task as built; the training episodes' success (curve.csv) is at the
    stage of their time.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:  # StageSchedule's (stages, advance, ...)
        self.schedule = StageSchedule(*args, **kwargs)
        super().__init__()
        self._task: Any = None

    stage = property(lambda self: self.schedule.stage)
    stages = property(lambda self: self.schedule.stages)
    rows = property(lambda self: self.schedule.rows)

    def _on_training_start(self) -> None:
        if self._task is None:  # a later learn() call goes on from the stage it is at
            self._task = training_task(self.training_env)
        self.schedule.begin(self._task, self.num_timesteps)

    def _on_step(self) -> bool:
        self.schedule.record(
            info.get("is_success", False) for info, done in zip(self.locals["infos"], self.locals["dones"]) if done
        )
        return True

    def _on_rollout_end(self) -> None:
        self.schedule.update(self._task, self.num_timesteps)


def curriculum_arguments(task: str, curriculum: bool | dict) -> dict | None:
    """The StageSchedule arguments a trainer's `curriculum` asks for (checked), or None: True
    the task's [curriculum.<task>] table where the file has one (Toss, Serve), False none, a
    dict the arguments themselves."""
    if isinstance(curriculum, bool):
        options = default_curriculum(task) if curriculum else None
    elif isinstance(curriculum, dict):
        options = curriculum
    else:
        raise TypeError(f"curriculum must be a bool or a dict of SuccessCurriculum arguments, got {curriculum!r}")
    if options is not None:
        StageSchedule(**options)  # its checks, before anything is made
    return options


def write_curriculum_csv(rows: Sequence[CurriculumRow], path: Any) -> None:
    """The curriculum's stages as a CSV: timesteps, stage, then one column per task option
    (written beside the file and renamed over it: never half a file)."""
    names = sorted({name for _, _, thresholds in rows for name in thresholds})
    lines = [",".join(["timesteps", "stage", *names])]
    for timesteps, stage, thresholds in rows:
        lines.append(",".join([str(timesteps), str(stage), *(str(thresholds.get(n, "")) for n in names)]))
    write_lines_atomically(path, lines)


def read_curriculum_csv(path: Any, up_to: int) -> list[CurriculumRow]:
    """The rows of a curriculum CSV (`write_curriculum_csv`) at or before `up_to` env steps; []
    when there is no such file."""
    path = Path(path)
    if not path.exists():
        return []
    header, *lines = path.read_text().splitlines()
    names = header.split(",")[2:]
    rows: list[CurriculumRow] = []
    for line in lines:
        steps, stage, *values = line.split(",")
        if int(steps) <= up_to:
            rows.append((int(steps), int(stage), {n: float(v) for n, v in zip(names, values) if v != ""}))
    return rows
