"""The env's compiled calls: the action split, and a task's read-out kernels, built per task
from its compiled score (`task_kernels`).

An env step is two compiled calls: the simulator's step (sim/step.py's `step_serial` or
`step_parallel`, one compilation shared by every task and by PanSimulator), then the task's
read-out (`read_out`: volumes, the observation, the task's score and reward). The read-out
kernels are templates whose globals (`task_score`, `read_out_env`) are bound per task: numba
compiles a call to a global function into the caller, so each task gets kernels of its own
with no branch on the task. They are bound through a copy of their module's globals
(`_bound`), not a closure: numba's disk cache keys a closure by its pickled cells, and a
compiled function pickles with a fresh id in every process, so a closure over the score would
be compiled anew (and stored again) in every process. The step is not fused with the
read-out per task: numba optimises a kernel together with everything it calls, so each fused
copy of the whole simulator took about 25 s to compile (docs/PERFORMANCE.md).
"""

from __future__ import annotations

import hashlib
import inspect
import types
from typing import Any, NamedTuple

import numpy as np
from numba import njit, prange

from ._jit_cache import versioned_cache
from .actions import A_FLICK, ACTION, ACTION_SIZE, NUM_TILT
from .observation import OBSERVED_EXTRAS, V_INITIAL, observe_grid, observe_state
from .sim.readouts import TOTAL_AIRBORNE, TOTAL_PAN
from .sim.simulator import C_FLIGHT, C_LEDGER, C_SPILLED, C_TOTALS, serial_and_parallel, volume_column
from .sim.toss import F_ACTIVE, NUM_LEDGER
from .tasks.base import finish_score, inverse_volume

_TILT = ACTION.tilt  # the tilt's first entry (A_TILT's start), a compile-time constant


@njit(cache=True)
def split_action(action, max_rate, rates, flick, b, pose_mode, pose, to_rate, max_tilt, threshold):
    """Clip env b's action (ACTION_SIZE,) to [-1, 1] into its tilt rates and flick strength.

    Rates mode: rates = a[A_TILT] x max_rate. Pose mode: a[A_TILT] is the target (pitch,
    roll) / max_tilt, and the rates are those that reach it in one control step from pose[b],
    clipped to +-max_rate. Flick: none at a[A_FLICK] <= threshold, else strength
    (a[A_FLICK] - threshold) / (1 - threshold) in (0, 1].

    Parameters
    ----------
    action : (ACTION_SIZE,) float, input
        (pitch, roll, flick) in [-1, 1] (clipped), laid out as actions.ACTION.
    max_rate : float
        The maximum tilt rate, rad/s.
    rates : (B, 2) float64, output
        Row b: the tilt rates, rad/s.
    flick : (B,) float64, output
        Entry b: the flick strength in [0, 1].
    b : int
        The env.
    pose_mode : bool
        Pose mode (True) or rates mode.
    pose : (B, 2) float64, input
        The pans' (pitch, roll), rad.
    to_rate : float
        1 / the control step's duration, 1/s.
    max_tilt : float
        The maximum tilt, rad.
    threshold : float
        The flick threshold.

    Returns
    -------
    (finite, flicks): whether the action was finite, and whether env b flicks.
    """
    finite = True
    for k in range(ACTION_SIZE):
        if not np.isfinite(action[k]):
            finite = False
    for k in range(NUM_TILT):  # pitch, roll: rates[b]'s and pose[b]'s axes too
        v = min(max(action[_TILT + k], -1.0), 1.0)
        if pose_mode:
            rate = (v * max_tilt - pose[b, k]) * to_rate
            rates[b, k] = min(max(rate, -max_rate), max_rate)
        else:
            rates[b, k] = v * max_rate
    v = min(max(action[A_FLICK], -1.0), 1.0)
    flick[b] = (v - threshold) / (1.0 - threshold) if v > threshold else 0.0
    return finite, flick[b] > 0.0


@njit(cache=True)
def split_actions(actions, max_rate, rates, flick, pose_mode, pose, to_rate, max_tilt, threshold):
    """split_action for every row of (B, ACTION_SIZE) actions. Returns (all finite, any flick)."""
    finite = True
    any_flick = False
    for b in range(actions.shape[0]):
        row_finite, flicks = split_action(
            actions[b], max_rate, rates, flick, b, pose_mode, pose, to_rate, max_tilt, threshold
        )
        finite = finite and row_finite
        any_flick = any_flick or flicks
    return finite, any_flick


# --- templates: `task_score` is bound per task (task_kernels) ----------------------------
def task_score(b, sums, goal_sum, volumes, inv, consts, state, observed):  # pragma: no cover - replaced
    raise NotImplementedError("a template's score: bound per task by task_kernels")


def _read_out_env(b, advance, heights, airborne, body, readout):
    """Everything env b's step reports: the step count (when `advance`), the volume table's
    column from the simulator's totals, the observation's grid, the task's score and reward
    (`finish_score`), then the observation's state (after the score, which may write the
    observed goal, and writes the extras).

    Parameters
    ----------
    b : int
        The env.
    advance : bool
        A step (count it, score its terms) or a reset's read-out.
    heights, airborne : (B, H, W) float64, input
        The rice's and the airborne rice's heights, m.
    body : (B, C) float64, input
        The simulator's per-pan state rows (its C_* layout).
    readout : tuple, in/out
        The read-out's arrays (PanCore._readout): initial (B,) the volumes at reset, m^3;
        sums (B, K, 3) the task's field sums; goal (B, H, W) the goal channel; observed
        (B, TASK_OBSERVED) the task's observed rows (in/out); consts the task's constants;
        task_state (B, task state) (in/out); elapsed (B,) int64 steps (in/out); obs_consts
        (OBS_CONSTS,); then the outputs: volumes (VOLUME_ROWS, B), values (REWARD_VALUES, B),
        success (B,) bool, terminated (B,) bool, grid (B, OBS_GRID, H, W) float32, state (B,
        OBS_STATE) float32.
    """
    # the read-out's arrays in PanCore._readout's order (one block, as the simulator's below)
    # fmt: off
    (initial, sums, goal, observed, consts, task_state, elapsed, obs_consts,
     volumes, values, success, terminated, grid, state) = readout
    # fmt: on
    row = body[b]
    if advance:
        elapsed[b] += 1
    in_pan, in_air = row[C_TOTALS + TOTAL_PAN], row[C_TOTALS + TOTAL_AIRBORNE]  # the step's totals (packed.TOTALS_ROW)
    volume_column(in_pan, in_air, row[C_SPILLED], row[C_LEDGER : C_LEDGER + NUM_LEDGER], initial[b], volumes, b)
    goal_sum = observe_grid(heights[b], airborne[b], row[C_FLIGHT + F_ACTIVE] > 0.0, goal[b], obs_consts, grid[b])
    inv = inverse_volume(volumes[V_INITIAL, b])
    progress, succeeded = task_score(b, sums[b], goal_sum, volumes, inv, consts, task_state[b], observed[b])
    extras = observed[b, OBSERVED_EXTRAS:]
    finish_score(
        b, progress, succeeded, inv, volumes, consts, task_state[b], advance, values, success, terminated, extras
    )
    observe_state(row, observed[b], volumes, b, elapsed[b], obs_consts, state[b])


def _read_out(advance, heights, airborne, body, readout):
    """read_out_env for every env, in one compiled call (after each step, and at reset).
    Arguments: read_out_env's."""
    for b in prange(heights.shape[0]):
        read_out_env(b, advance, heights, airborne, body, readout)


read_out_env: Any = None  # bound per task, like task_score


class TaskKernels(NamedTuple):
    """A task's compiled read-out kernels, serial and threaded."""

    read_out: Any
    read_out_parallel: Any


_KERNELS: dict[Any, TaskKernels] = {}  # task class -> its kernels


def task_kernels(task_cls: Any) -> TaskKernels:
    """The kernels of the task class `task_cls`, made once per class (numba compiles each on its
    first call, or loads it from the disk cache). Their names carry the task's name and a hash
    of its module's source: numba's cache checks only the kernels' own file (this one), so a
    changed score must give a new name."""
    if task_cls not in _KERNELS:
        tag = f"{task_cls.name}_{_source_hash(task_cls)}"
        scope = dict(globals(), task_score=task_cls.score)
        with versioned_cache():  # the package's cache folder, whichever module registers the task
            scope["read_out_env"] = njit(cache=True)(_bound(_read_out_env, scope, f"read_out_env_{tag}"))
            read_out = serial_and_parallel(_bound(_read_out, scope, f"read_out_{tag}"))
        _KERNELS[task_cls] = TaskKernels(*read_out)
    return _KERNELS[task_cls]


def _bound(template: Any, scope: dict, name: str) -> types.FunctionType:
    """`template` with the globals `scope`, named `name` (numba's cache keys by name)."""
    func = types.FunctionType(template.__code__, scope, name, template.__defaults__, template.__closure__)
    func.__qualname__ = name
    func.__doc__ = template.__doc__
    return func


def _source_hash(task_cls: Any) -> str:
    """A short hash of the source of the module defining `task_cls` (of its score's code when
    the source cannot be read)."""
    try:
        source = inspect.getsource(inspect.getmodule(task_cls)).encode()  # type: ignore[arg-type]
    except (OSError, TypeError):
        source = task_cls.score.py_func.__code__.co_code
    return hashlib.sha256(source).hexdigest()[:12]
