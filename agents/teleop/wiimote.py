"""A Wii Remote held like a frying-pan handle, as a policy: `WiimotePolicy(backend).act(obs)`.

Orientation. The remote's axes (WiiBrew "Wiimote", Accelerometer): +x to its left, +y
towards its tip (the IR window), +z out of its button face; at rest it reads the reaction
to gravity, +1 g on z when lying face up. Held face up with the tip pointing across the pan
(the far rim, +y of the pan), the remote's tip is the pan's +y, its right side the pan's +x
and its face the pan's normal. Gravity in the remote's frame is -a, so, with the sim's
convention (granular_env/sim/transport.py: gravity along the bottom is
g (sin roll cos pitch, sin pitch), into it g cos pitch cos roll):

    pitch = atan2(-a_y, hypot(a_x, a_z))     tip down         -> pitch > 0 -> rice to the far rim (+y)
    roll  = atan2( a_x, a_z)                 right side down  -> roll > 0  -> rice to +x

These are exact for a still remote: holding it as the pan gives the pan that pose. If your
remote's axes turn out mirrored, `invert_pitch` / `invert_roll` flip them.

Control. Remote (pitch, roll), low-pass filtered (time constant `smoothing` s, from the
samples' own timestamps, so a replay is bit for bit), minus the zero pose, through a dead
zone and times `gain`, is the target pan pose; `control.tilt_rate_action` turns the gap to
the pan's current pose (the state's OBS_POSE) into the tilt-rate action. Readings whose
magnitude is far from 1 g (the hand is accelerating, not tilting) do not move the target.

Flick. A jerk whose acceleration magnitude passes `flick_threshold` (1.8 g, well above the
1 g of a still hand) starts a burst; when it falls back below (or after 0.12 s) the burst
becomes one flick action, strength (peak - 1 g) / (flick_full - 1 g) clipped to [0, 1], so a
harder jerk throws harder. A 0.3 s refractory period stops the swing back from counting.

Buttons: A = zero pose := the remote's current orientation (re-centre). B held = clutch:
the pan holds still while you re-grip or re-position the remote; on release the zero pose
is shifted so the pan continues from where it is (no jump); flicks are ignored while
clutched. Home = end the episode (`end_requested`, read by the teleop loop). Plus / Minus =
gain times / divided by control.GAIN_STEP within control.GAIN_RANGE. The LEDs show the player
slot; the remote rumbles briefly on a flick and, when the teleop loop calls `notify_spill`,
on a spill.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granular_env.actions import A_FLICK, A_TILT, ACTION_SIZE, flick_action

from .control import (
    DEFAULT_CTRL_DT,
    DEFAULT_MAX_TILT,
    DEFAULT_MAX_TILT_RATE,
    apply_dead_zone,
    check_control_params,
    check_gain,
    current_pose,
    step_gain,
    tilt_rate_action,
)
from .protocol import player_leds

# The ADXL330 in the remote is rated to at least +-3 g (WiiBrew, Accelerometer); a full-
# strength flick is a jerk near that limit.
FLICK_FULL_G = 3.5
FLICK_THRESHOLD_G = 1.8
FLICK_MAX_BURST_S = 0.12
FLICK_REFRACTORY_S = 0.3
STILL_TOLERANCE_G = 0.25  # |a| within 1 g +- this: the reading is gravity, usable for tilt
FLICK_RUMBLE_S = 0.12
SPILL_RUMBLE_S = 0.3


def remote_orientation(accel_g: Any) -> tuple[float, float]:
    """(pitch, roll) in rad of a still remote from its acceleration in g (x, y, z)."""
    ax, ay, az = (float(v) for v in np.asarray(accel_g, dtype=float).reshape(3))
    return math.atan2(-ay, math.hypot(ax, az)), math.atan2(ax, az)


def accel_for_orientation(pitch: float, roll: float) -> np.ndarray:
    """The reading (g) of a still remote at (pitch, roll): the inverse of `remote_orientation`."""
    return np.array([math.sin(roll) * math.cos(pitch), -math.sin(pitch), math.cos(pitch) * math.cos(roll)])


def flick_strength(peak_g: float, flick_full: float = FLICK_FULL_G) -> float:
    return float(np.clip((peak_g - 1.0) / (flick_full - 1.0), 0.0, 1.0))


class WiimotePolicy:
    """Human policy over a Wii Remote backend (evdev, hidraw or replay); see the module doc."""

    def __init__(
        self,
        backend: Any,
        *,
        max_tilt: float = DEFAULT_MAX_TILT,
        max_tilt_rate: float = DEFAULT_MAX_TILT_RATE,
        ctrl_dt: float = DEFAULT_CTRL_DT,
        gain: float = 1.0,
        dead_zone: float = math.radians(2.0),
        smoothing: float = 0.08,
        flick_threshold: float = FLICK_THRESHOLD_G,
        flick_full: float = FLICK_FULL_G,
        invert_pitch: bool = False,
        invert_roll: bool = False,
        player: int = 1,
    ) -> None:
        for method in ("poll", "set_leds", "pulse_rumble"):
            if not callable(getattr(backend, method, None)):
                raise TypeError(
                    f"backend must have a {method}() method (a WiimoteBackend), got {type(backend).__name__}"
                )
        check_control_params(max_tilt, max_tilt_rate, ctrl_dt)
        gain = check_gain(gain)
        if not (0 <= dead_zone < max_tilt):
            raise ValueError(f"dead_zone must be in [0, max_tilt) rad, got {dead_zone!r}")
        if not (smoothing >= 0 and math.isfinite(smoothing)):
            raise ValueError(f"smoothing must be a time constant >= 0 s, got {smoothing!r}")
        if not (1.0 < flick_threshold < flick_full):
            raise ValueError(f"need 1 g < flick_threshold < flick_full, got {flick_threshold!r}, {flick_full!r}")
        self.backend = backend
        self.max_tilt, self.max_tilt_rate, self.ctrl_dt = float(max_tilt), float(max_tilt_rate), float(ctrl_dt)
        self.gain = float(gain)
        self.dead_zone = float(dead_zone)
        self.smoothing = float(smoothing)
        self.flick_threshold, self.flick_full = float(flick_threshold), float(flick_full)
        self.signs = np.array([-1.0 if invert_pitch else 1.0, -1.0 if invert_roll else 1.0])
        self.player = player
        backend.set_leds(player_leds(player))
        self.zero = np.zeros(2)
        self.remote_pose: np.ndarray | None = None  # filtered (pitch, roll), rad
        self.buttons: frozenset = frozenset()
        self.clutched = False
        self.end_requested = False
        self.flicks = 0
        self._last_t: float | None = None
        self._burst_peak: float | None = None
        self._burst_start = 0.0
        self._refractory_until = -math.inf
        self._pending_flick = 0.0
        self._pan_pose = np.zeros(2)

    # --- the Policy interface ------------------------------------------------------------
    def reset(self, env_ids: Any = None) -> None:
        """A new episode: forget requests and flicks in flight; keep zero pose and gain."""
        self.end_requested = False
        self.clutched = "B" in self.buttons
        self._burst_peak = None
        self._pending_flick = 0.0

    def act(self, obs: Any) -> np.ndarray:
        self._pan_pose = current_pose(obs, self.max_tilt)
        for sample in self.backend.poll():
            self._handle(sample)
        action = np.zeros(ACTION_SIZE, dtype=np.float32)
        if not self.clutched:
            action[A_TILT] = tilt_rate_action(
                self.target_pose(), self._pan_pose, self.max_tilt, self.max_tilt_rate, self.ctrl_dt
            )
        if self._pending_flick > 0:
            action[A_FLICK] = flick_action(self._pending_flick)  # the strength above the flick threshold
            self._pending_flick = 0.0
            self.flicks += 1
            self.backend.pulse_rumble(FLICK_RUMBLE_S)
        return action

    # --- what the HUD and the teleop loop read ----------------------------------------------
    def target_pose(self) -> np.ndarray:
        if self.remote_pose is None:
            return self._pan_pose.copy()  # no reading yet: hold still
        delta = apply_dead_zone(self.signs * (self.remote_pose - self.zero), self.dead_zone)
        return np.clip(self.gain * delta, -self.max_tilt, self.max_tilt)

    def notify_spill(self) -> None:
        self.backend.pulse_rumble(SPILL_RUMBLE_S)

    def status(self) -> dict:
        info = {
            "device": getattr(self.backend, "name", type(self.backend).__name__),
            "connected": bool(getattr(self.backend, "connected", True)),
            "battery": getattr(self.backend, "battery", None),
            "gain": self.gain,
            "clutched": self.clutched,
            "flicks": self.flicks,
            "skipped_reports": int(getattr(self.backend, "skipped", 0)),
        }
        if self.remote_pose is not None:
            info["remote_pitch_deg"], info["remote_roll_deg"] = np.degrees(self.remote_pose).tolist()
        return info

    # --- internals -------------------------------------------------------------------------
    def _handle(self, sample) -> None:
        pressed = sample.buttons - self.buttons
        released = self.buttons - sample.buttons
        self.buttons = sample.buttons
        if "A" in pressed and self.remote_pose is not None:
            self.zero = self.remote_pose.copy()
        self.gain = step_gain(self.gain, "PLUS" in pressed, "MINUS" in pressed)
        if "HOME" in pressed:
            self.end_requested = True
        if "B" in pressed:
            self.clutched = True
        if "B" in released:
            self.clutched = False
            self._reanchor()
        if sample.accel is not None:
            self._accel(sample.t, np.asarray(sample.accel, dtype=float))

    def _reanchor(self) -> None:
        """Shift the zero pose so the target equals the pan's pose now (no jump on release)."""
        if self.remote_pose is None:
            return
        wanted = self._pan_pose / self.gain
        # Invert the dead zone: a wanted offset d needs a raw offset d + sign(d) * dead_zone.
        raw = wanted + np.sign(wanted) * self.dead_zone * (wanted != 0)
        self.zero = self.remote_pose - self.signs * raw

    def _accel(self, t: float, accel: np.ndarray) -> None:
        dt = 0.0 if self._last_t is None else min(max(t - self._last_t, 0.0), 0.1)
        self._last_t = t
        magnitude = float(np.linalg.norm(accel))
        self._flick_detector(t, magnitude)
        if abs(magnitude - 1.0) > STILL_TOLERANCE_G or self._burst_peak is not None:
            return
        pose = np.array(remote_orientation(accel))
        if self.remote_pose is None or self.smoothing == 0:
            self.remote_pose = pose
        else:
            alpha = 1.0 - math.exp(-dt / self.smoothing)
            self.remote_pose = self.remote_pose + alpha * (pose - self.remote_pose)

    def _flick_detector(self, t: float, magnitude: float) -> None:
        if self._burst_peak is None:
            if magnitude > self.flick_threshold and t >= self._refractory_until:
                self._burst_peak, self._burst_start = magnitude, t
            return
        self._burst_peak = max(self._burst_peak, magnitude)
        if magnitude < self.flick_threshold or t - self._burst_start >= FLICK_MAX_BURST_S:
            if not self.clutched:
                self._pending_flick = max(self._pending_flick, flick_strength(self._burst_peak, self.flick_full))
            self._burst_peak = None
            self._refractory_until = t + FLICK_REFRACTORY_S
