"""The keyboard's bindings, one table for both keyboard players: `gymnasium.utils.play` (through
`PanEnv.get_keys_to_action`) and the keyboard teleop policy (agents/teleop/keyboard.py).

Keys are pygame key names (`pygame.key.key_code(name)` gives the code). Leaning keys, by the
direction the rice slides:
  Up / W     far rim down (positive pitch: rice slides to +y)      Down / S   near rim down
  Right / D  right side down (positive roll: rice slides to +x)    Left / A   left side down
  Shift      full rate (or full tilt) instead of the usual fraction
  Space      flick
The keyboard policy turns held keys into a target lean (released: back to level); `play` maps
each held combination to one constant action (`keys_to_action`): pitch and roll rates of
PLAY_RATE (Shift: 1) of the max tilt rate, flick PLAY_FLICK (strength 0.7); no key is the zero action
(`play(..., noop=NOOP)`), which holds the pan where it is.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from .actions import A_FLICK, A_TILT, ACTION_SIZE, flick_action

# (pitch sign, roll sign) -> the keys that lean that way
LEAN_KEYS: dict[tuple[int, int], tuple[str, ...]] = {
    (1, 0): ("up", "w"),
    (-1, 0): ("down", "s"),
    (0, 1): ("right", "d"),
    (0, -1): ("left", "a"),
}
FULL_KEYS = ("left shift", "right shift")
FLICK_KEY = "space"
PLAY_RATE = 0.5  # play(): pitch/roll rate per held key, a fraction of the max tilt rate
PLAY_FLICK_STRENGTH = 0.7  # play(): flick strength while Space is held (the gamepad's default flick)
PLAY_FLICK = flick_action(PLAY_FLICK_STRENGTH)  # its action value a[A_FLICK] (above FLICK_THRESHOLD)
NOOP = np.zeros(3, dtype=np.float32)


def lean_from_keys(pressed: Callable[[str], bool]) -> tuple[int, int]:
    """(pitch, roll) in {-1, 0, 1} from the held keys; `pressed(name)` says whether a key is down.
    Opposite keys cancel."""
    pitch = roll = 0
    for (dp, dr), names in LEAN_KEYS.items():
        if any(pressed(name) for name in names):
            pitch += dp
            roll += dr
    return max(-1, min(1, pitch)), max(-1, min(1, roll))


def keys_to_action(key_code: Callable[[str], int]) -> dict[tuple[int, ...], np.ndarray]:
    """Every combination of held keys that `play` should act on -> its action (3,) float32.

    A combination is up to two leaning directions that are not opposite (each by either of
    its keys), optionally a Shift (full rate) and optionally Space (flick); Space alone
    flicks with the pan held still. `key_code(name)` turns a key name into its code."""
    table: dict[tuple[int, ...], np.ndarray] = {}
    directions = list(LEAN_KEYS)
    leans = (
        [()]
        + [(d,) for d in directions]
        + [(a, b) for a, b in itertools.combinations(directions, 2) if a[0] + b[0] != 0 or a[1] + b[1] != 0]
    )
    for lean in leans:
        for names in itertools.product(*(LEAN_KEYS[d] for d in lean)):
            for full in (None, *FULL_KEYS):
                for flick in (False, True):
                    if not lean and full is not None:
                        continue  # Shift alone does nothing
                    keys = list(names) + ([full] if full else []) + ([FLICK_KEY] if flick else [])
                    if not keys:
                        continue
                    rate = 1.0 if full else PLAY_RATE
                    action = np.zeros(ACTION_SIZE, dtype=np.float32)
                    action[A_TILT] = rate * sum(d[0] for d in lean), rate * sum(d[1] for d in lean)
                    action[A_FLICK] = PLAY_FLICK if flick else 0.0
                    table[tuple(sorted(key_code(name) for name in keys))] = action
    return table
