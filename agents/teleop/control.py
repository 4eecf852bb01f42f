"""What every human policy shares: a target pan pose turned into the env's tilt-rate action.

A person shows the pose they want (the remote's tilt, or keys held); the env takes tilt
rates. `tilt_rate_action` closes that loop: the rate that reaches the target within one
control step, as a fraction of the max rate, so the pan follows the hand as fast as the
env allows and stops at the target without overshoot.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granular_env.checks import is_real
from granular_env.env import CTRL_DT
from granular_env.observation import OBS_POSE
from granular_env.sim import SimParams

# The env's defaults: the simulator's limits and the envs' control step.
DEFAULT_MAX_TILT = SimParams().max_tilt
DEFAULT_MAX_TILT_RATE = SimParams().max_tilt_rate
DEFAULT_CTRL_DT = CTRL_DT
# Every human policy's gain on the hand's pose: Plus / Minus multiply / divide it by GAIN_STEP,
# within GAIN_RANGE.
GAIN_STEP = 1.25
GAIN_RANGE = (0.25, 4.0)


class DeviceDisconnected(RuntimeError):
    """The input device went away (or a replayed session ran out) in the middle of a run."""


def check_control_params(max_tilt: float, max_tilt_rate: float, ctrl_dt: float) -> None:
    for name, value in (("max_tilt", max_tilt), ("max_tilt_rate", max_tilt_rate), ("ctrl_dt", ctrl_dt)):
        if not is_real(value) or not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if max_tilt >= math.pi / 2:
        raise ValueError(f"max_tilt must be < pi/2 rad, got {max_tilt!r}")


def check_gain(gain: float) -> float:
    if not (GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]):
        raise ValueError(f"gain must be in [{GAIN_RANGE[0]}, {GAIN_RANGE[1]}], got {gain!r}")
    return float(gain)


def step_gain(gain: float, up: bool, down: bool) -> float:
    """The gain after a Plus (`up`) and / or Minus (`down`) press, kept within GAIN_RANGE."""
    if up:
        gain = min(gain * GAIN_STEP, GAIN_RANGE[1])
    if down:
        gain = max(gain / GAIN_STEP, GAIN_RANGE[0])
    return gain


def current_pose(obs: Any, max_tilt: float) -> np.ndarray:
    """Pan (pitch, roll) in rad from a single env's observation (its state's OBS_POSE * max_tilt)."""
    if isinstance(obs, dict):
        if "state" not in obs:
            raise ValueError(f"obs must hold a 'state' entry (the env's Dict observation), got keys {sorted(obs)}")
        state = np.asarray(obs["state"], dtype=float)
    else:
        state = np.asarray(obs, dtype=float)
    if state.ndim != 1 or state.shape[0] < OBS_POSE.stop:
        raise ValueError(
            f"obs['state'] must be a 1-D vector of one env (teleop drives one pan), got shape {state.shape}"
        )
    return state[OBS_POSE] * max_tilt


def tilt_rate_action(target: Any, pose: Any, max_tilt: float, max_tilt_rate: float, ctrl_dt: float) -> np.ndarray:
    """The action's (pitch, roll) rates in [-1, 1]: the rate that moves `pose` to `target` (both rad) in one step."""
    target = np.clip(np.asarray(target, dtype=float), -max_tilt, max_tilt)
    rate = (target - np.asarray(pose, dtype=float)) / ctrl_dt
    return np.clip(rate / max_tilt_rate, -1.0, 1.0)


def apply_dead_zone(delta: Any, dead_zone: float) -> np.ndarray:
    """Zero inside +-dead_zone and continuous outside it (the zone is subtracted)."""
    delta = np.asarray(delta, dtype=float)
    return np.sign(delta) * np.maximum(np.abs(delta) - dead_zone, 0.0)
