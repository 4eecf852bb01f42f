"""The action encoding both envs share: its layout, the action modes and the flick threshold.

An action is Box(-1, 1, (ACTION_SIZE,)) laid out as `ACTION`: a[A_TILT] the (pitch, roll)
tilt (rates or a target pose, `ACTION_MODES`), a[A_FLICK] the flick. The flick acts only
above FLICK_THRESHOLD, with strength (a[A_FLICK] - t) / (1 - t) in (0, 1]; `flick_action` is
the inverse, for controllers and key maps that think in strengths.
"""

from __future__ import annotations

import numpy as np

from .checks import is_real
from .sim.layout import Layout

ACTION = Layout("action", tilt=2, flick=1)  # tilt: (pitch, roll)
A_TILT = ACTION.slice("tilt")
A_FLICK = ACTION.flick
ACTION_SIZE = ACTION.size
NUM_TILT = ACTION.width("tilt")

ACTION_MODES = ("rates", "pose")  # a[A_TILT]: tilt rates / max rate, or the target tilt / max tilt
# a[A_FLICK] flicks only above this: an exploring policy's noise around 0 does not flick (a Gaussian
# of std 0.37, SB3's PPO here at log-std -1, passes 0.5 on 9% of steps, against 50% for 0)
FLICK_THRESHOLD = 0.5


def check_action_mode(action_mode: object) -> str:
    """action_mode, or ValueError naming the allowed modes."""
    if not isinstance(action_mode, str) or action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {list(ACTION_MODES)}, got {action_mode!r}")
    return action_mode


def check_flick_threshold(threshold: object) -> float:
    """threshold as a float, or ValueError unless it is a real number (numpy scalars too) in [0, 1)."""
    if not is_real(threshold) or not 0.0 <= float(threshold) < 1.0:
        raise ValueError(f"flick_threshold must be a number in [0, 1), got {threshold!r}")
    return float(threshold)


def flick_action(strength: float, threshold: float = FLICK_THRESHOLD) -> float:
    """The action value a[A_FLICK] that flicks with `strength` in (0, 1] (0: no flick, 0.0) under
    `threshold`."""
    if not is_real(strength) or not 0.0 <= strength <= 1.0:
        raise ValueError(f"strength must be a number in [0, 1], got {strength!r}")
    return float(flick_actions(np.array([strength], dtype=float), threshold)[0])


def flick_actions(strengths: np.ndarray, threshold: float = FLICK_THRESHOLD) -> np.ndarray:
    """`flick_action` for an array of strengths in [0, 1] (0 gives 0.0: no flick, as
    a[A_FLICK] = 0 is for any threshold)."""
    return np.where(strengths > 0.0, threshold + strengths * (1.0 - threshold), 0.0)
