"""Keyboard and gamepad fallback: the same human-policy interface as the Wii Remote.

Keys (held = the pan leans that way, released = it returns to level; the leaning, Shift and
Space bindings are granular_env/keys.py's, which gymnasium.utils.play uses too):
  Up / W     far rim down (positive pitch: rice slides away, to +y)
  Down / S   near rim down          Left / A, Right / D   left / right side down (roll)
  Shift      lean fully (max tilt) instead of `lean` of it
  Space      flick: hold to charge, release to throw (strength grows with the hold)
  C          re-centre (level target), Escape / Backspace = end episode, +/- = gain
A gamepad (pygame joystick 0), if one is plugged in: left stick leans proportionally,
button 0 flicks on press (strength from how far the right trigger is pulled, else 0.7),
button 7 (Start) ends the episode. The pan follows through `control.tilt_rate_action`.

`controls` is anything with `.read() -> Controls`; `PygameControls` reads the keyboard and
joystick (pygame is imported lazily), tests pass scripted ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from granular_env.actions import A_FLICK, A_TILT, ACTION_SIZE, flick_action
from granular_env.keys import FLICK_KEY, FULL_KEYS, lean_from_keys

from .control import (
    DEFAULT_CTRL_DT,
    DEFAULT_MAX_TILT,
    DEFAULT_MAX_TILT_RATE,
    check_control_params,
    check_gain,
    current_pose,
    step_gain,
    tilt_rate_action,
)

FLICK_CHARGE_S = 0.5  # holding Space this long gives a full-strength flick
FLICK_MIN = 0.3


@dataclass(frozen=True)
class Controls:
    """One control step's input: lean (pitch, roll) in [-1, 1] of max, and button states."""

    lean: tuple[float, float] = (0.0, 0.0)
    flick_held: bool = False
    flick_strength: float | None = None  # an analogue flick (gamepad), thrown at once
    end: bool = False
    recentre: bool = False
    gain_up: bool = False
    gain_down: bool = False


class PygameControls:
    """Keyboard (and joystick 0) state from pygame; needs an initialised pygame display."""

    def __init__(self, lean: float = 0.6, use_joystick: bool = True) -> None:
        try:
            import pygame
        except ImportError as err:
            raise ImportError(
                "the keyboard policy needs pygame: pip install pygame (or pip install 'granular-env[teleop]')"
            ) from err
        if not 0 < lean <= 1:
            raise ValueError(f"lean must be a fraction of the max tilt in (0, 1], got {lean!r}")
        self.pygame = pygame
        self.lean = lean
        self.joystick = None
        if use_joystick:
            pygame.joystick.init()
            if pygame.joystick.get_count() > 0:
                self.joystick = pygame.joystick.Joystick(0)
                self.joystick.init()
        self.connected = True
        self.name = "keyboard" + (f"+{self.joystick.get_name()}" if self.joystick is not None else "")

    def read(self) -> Controls:
        pg = self.pygame
        pg.event.pump()
        keys = pg.key.get_pressed()

        def pressed(name: str) -> bool:
            return bool(keys[pg.key.key_code(name)])

        scale = 1.0 if any(pressed(name) for name in FULL_KEYS) else self.lean
        pitch, roll = lean_from_keys(pressed)
        lean = (scale * pitch, scale * roll)
        flick_strength = None
        end = bool(keys[pg.K_ESCAPE] or keys[pg.K_BACKSPACE])
        if self.joystick is not None:
            stick = (-self.joystick.get_axis(1), self.joystick.get_axis(0))  # stick up = far rim down
            if max(abs(stick[0]), abs(stick[1])) > 0.1:
                lean = stick
            if self.joystick.get_button(0):
                trigger = self.joystick.get_axis(5) if self.joystick.get_numaxes() > 5 else -1.0
                flick_strength = 0.7 if trigger <= -0.99 else (trigger + 1) / 2
            end = end or (self.joystick.get_numbuttons() > 7 and bool(self.joystick.get_button(7)))
        return Controls(
            lean=lean,
            flick_held=pressed(FLICK_KEY),
            flick_strength=flick_strength,
            end=end,
            recentre=bool(keys[pg.K_c]),
            gain_up=bool(keys[pg.K_PLUS] or keys[pg.K_EQUALS] or keys[pg.K_KP_PLUS]),
            gain_down=bool(keys[pg.K_MINUS] or keys[pg.K_KP_MINUS]),
        )


class KeyboardPolicy:
    """Keys held -> target lean -> tilt-rate action; Space charges and throws a flick."""

    def __init__(
        self,
        controls: Any = None,
        *,
        max_tilt: float = DEFAULT_MAX_TILT,
        max_tilt_rate: float = DEFAULT_MAX_TILT_RATE,
        ctrl_dt: float = DEFAULT_CTRL_DT,
        gain: float = 1.0,
    ) -> None:
        check_control_params(max_tilt, max_tilt_rate, ctrl_dt)
        gain = check_gain(gain)
        self.controls = controls if controls is not None else PygameControls()
        if not callable(getattr(self.controls, "read", None)):
            raise TypeError(
                f"controls must have a read() method returning Controls, got {type(self.controls).__name__}"
            )
        self.max_tilt, self.max_tilt_rate, self.ctrl_dt = float(max_tilt), float(max_tilt_rate), float(ctrl_dt)
        self.gain = float(gain)
        self.end_requested = False
        self.flicks = 0
        self._charge_steps = 0
        self._last = Controls()
        self.backend = self.controls  # what the teleop HUD reads (name, connected)

    def reset(self, env_ids: Any = None) -> None:
        self.end_requested = False
        self._charge_steps = 0

    def act(self, obs: Any) -> np.ndarray:
        pose = current_pose(obs, self.max_tilt)
        c = self.controls.read()
        self.gain = step_gain(self.gain, c.gain_up and not self._last.gain_up, c.gain_down and not self._last.gain_down)
        if c.end:
            self.end_requested = True
        lean = np.clip(np.asarray(c.lean, dtype=float), -1.0, 1.0)
        target = np.zeros(2) if c.recentre else np.clip(self.gain * lean, -1, 1) * self.max_tilt
        action = np.zeros(ACTION_SIZE, dtype=np.float32)
        action[A_TILT] = tilt_rate_action(target, pose, self.max_tilt, self.max_tilt_rate, self.ctrl_dt)
        flick = 0.0
        if c.flick_strength is not None and self._last.flick_strength is None:
            flick = float(np.clip(c.flick_strength, 0.0, 1.0))
        if c.flick_held:
            self._charge_steps += 1
        elif self._last.flick_held:
            held = self._charge_steps * self.ctrl_dt
            flick = max(flick, min(1.0, FLICK_MIN + (1 - FLICK_MIN) * held / FLICK_CHARGE_S))
            self._charge_steps = 0
        if flick > 0:
            action[A_FLICK] = flick_action(flick)  # the strength above the env's flick threshold
            self.flicks += 1
        self._last = c
        return action

    def notify_spill(self) -> None:
        pass

    def status(self) -> dict:
        return {
            "device": getattr(self.controls, "name", "keyboard"),
            "connected": True,
            "battery": None,
            "gain": self.gain,
            "clutched": False,
            "flicks": self.flicks,
        }
