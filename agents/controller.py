"""What every scripted controller shares (`PanController`): read the pose from the observation,
steer it to a target tilt, and locate the rice.

Every controller implements agents/policy.py's interface: `act(obs)` takes one env's
observation dict or a vector env's dict of batched arrays and returns (3,) or (B, 3)
actions in Box(-1, 1): [pitch rate, roll rate] / max_tilt_rate and the flick strength.
The controllers are stateless functions of the observation, so `reset()` has nothing to
clear and one instance serves any number of envs. They read only the observation, as a
learned policy does:
  grid[0]  rice height in the pan / wall height, grid[1] airborne rice, grid[2] goal mask;
  state    named by granular_env.observation: OBS_POSE [pitch, roll] / max_tilt, OBS_RATE
           their rates / max_tilt_rate, OBS_VEL the bulk velocity [v_y, v_x] / speed_scale,
           OBS_GOAL the goal (y, x) in pan radii, OBS_AIRBORNE the airborne fraction, ...
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granular_env import MATERIALS, Pan, SimParams
from granular_env.actions import (
    A_FLICK,
    A_TILT,
    ACTION_SIZE,
    FLICK_THRESHOLD,
    check_action_mode,
    check_flick_threshold,
    flick_actions,
)
from granular_env.env import CTRL_DT, VELOCITY_SCALE
from granular_env.observation import OBS_POSE, OBS_VEL
from granular_env.pan import grid_coordinates

_DEFAULTS = SimParams()
_DEFAULT_PAN = Pan.round()  # the envs' default pan (PanCore's radius_cells)


def as_batch(obs: Any) -> tuple[np.ndarray, np.ndarray, bool]:
    """(grid (B, 3, H, W), state (B, S), was_batched) from one obs or a batched obs."""
    if not isinstance(obs, dict) or "grid" not in obs or "state" not in obs:
        raise TypeError("obs must be the env's observation dict with keys 'grid' and 'state'")
    grid = np.asarray(obs["grid"], dtype=float)
    state = np.asarray(obs["state"], dtype=float)
    if grid.ndim == 3 and state.ndim == 1:
        return grid[None], state[None], False
    if grid.ndim == 4 and state.ndim == 2 and grid.shape[0] == state.shape[0]:
        return grid, state, True
    raise ValueError(
        f"obs['grid'] must be (3, H, W) or (B, 3, H, W) and obs['state'] (S,) or (B, S); "
        f"got {grid.shape} and {state.shape}"
    )


class PanController:
    """Shared machinery: read the pose, steer it to a target tilt, and locate the rice.

    max_tilt, max_tilt_rate: the simulator's limits (rad, rad/s); ctrl_dt: seconds per
    action; gravity: m/s^2; friction_angle: atan(mu_s) of the material (rad); kinetic_friction: mu_k;
    pan_radius: metres; speed_scale: m/s per unit of the observed bulk velocity;
    flick_threshold: the env's (granular_env/actions.py); action_mode: the env's, "rates" or
    "pose" (the controllers plan a target tilt, sent as a rate or as the pose itself).
    `from_env(env)` reads all of them from an env's simulator.
    """

    def __init__(
        self,
        *,
        max_tilt: float = _DEFAULTS.max_tilt,
        max_tilt_rate: float = _DEFAULTS.max_tilt_rate,
        ctrl_dt: float = CTRL_DT,
        gravity: float = _DEFAULTS.gravity,
        friction_angle: float = MATERIALS["fried_rice"].friction_angle,
        kinetic_friction: float = MATERIALS["fried_rice"].kinetic_friction,
        pan_radius: float = _DEFAULT_PAN.radius,
        speed_scale: float = VELOCITY_SCALE,
        flick_threshold: float = FLICK_THRESHOLD,
        action_mode: str = "rates",
    ) -> None:
        for name, value in (
            ("max_tilt", max_tilt),
            ("max_tilt_rate", max_tilt_rate),
            ("ctrl_dt", ctrl_dt),
            ("gravity", gravity),
            ("friction_angle", friction_angle),
            ("pan_radius", pan_radius),
            ("speed_scale", speed_scale),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.max_tilt = float(max_tilt)
        self.max_tilt_rate = float(max_tilt_rate)
        self.ctrl_dt = float(ctrl_dt)
        self.gravity = float(gravity)
        self.friction_angle = float(friction_angle)
        self.kinetic_friction = float(kinetic_friction)
        self.pan_radius = float(pan_radius)
        self.speed_scale = float(speed_scale)
        self.flick_threshold = check_flick_threshold(flick_threshold)
        self.action_mode = check_action_mode(action_mode)

    @classmethod
    def from_env(cls, env: Any, **overrides: Any) -> PanController:
        """A controller tuned to `env`'s simulator (a PanEnv, PanVectorEnv or a wrapper)."""
        base = getattr(env, "unwrapped", env)
        sim = base.sim
        settings = {
            "max_tilt": sim.sim_params.max_tilt,
            "max_tilt_rate": sim.sim_params.max_tilt_rate,
            "gravity": sim.sim_params.gravity,
            "friction_angle": sim.material.friction_angle,
            "kinetic_friction": sim.material.kinetic_friction,
            "pan_radius": sim.pan.radius,
        }
        core = getattr(base, "core", base)  # PanEnv keeps its batched shell in .core
        if hasattr(core, "ctrl_dt"):
            settings["ctrl_dt"] = float(core.ctrl_dt)
        if hasattr(core, "velocity_scale"):
            settings["speed_scale"] = float(core.velocity_scale)
        if hasattr(core, "flick_threshold"):
            settings["flick_threshold"] = float(core.flick_threshold)
        if hasattr(core, "action_mode"):
            settings["action_mode"] = core.action_mode
        settings.update(cls.task_settings(getattr(core, "task", None)))
        settings.update(overrides)
        return cls(**settings)

    @classmethod
    def task_settings(cls, task: Any) -> dict:
        """Constructor settings read from the env's task object (none by default)."""
        return {}

    def reset(self, env_ids: Any = None) -> None:
        pass

    def act(self, obs: Any) -> np.ndarray:
        grid, state, batched = as_batch(obs)
        tilt, flick = self.plan(grid, state)
        target = np.clip(tilt, -self.max_tilt, self.max_tilt)
        if self.action_mode == "pose":
            rates = target / self.max_tilt
        else:
            rates = (target - state[:, OBS_POSE] * self.max_tilt) / (self.ctrl_dt * self.max_tilt_rate)
        actions = np.empty((len(rates), ACTION_SIZE), dtype=np.float32)
        actions[:, A_TILT] = np.clip(rates, -1.0, 1.0)
        actions[:, A_FLICK] = flick_actions(np.clip(flick, 0.0, 1.0), self.flick_threshold)
        return actions if batched else actions[0]

    def plan(self, grid: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(target tilt (B, 2) rad as pitch, roll; flick (B,) in [0, 1])."""
        raise NotImplementedError

    # --- helpers -------------------------------------------------------------------------
    @staticmethod
    def cell_coordinates(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, float]:
        """(ys, xs) of every cell in pan radii from the grid centre, and the radius in cells
        (granular_env.pan.grid_coordinates)."""
        return grid_coordinates(shape)

    @classmethod
    def centre_of_mass(cls, heights: np.ndarray) -> np.ndarray:
        """(B, 2) centre of the rice, (y, x) in pan radii; 0 for an empty pan."""
        ys, xs, _ = cls.cell_coordinates(heights.shape[-2:])
        mass = heights.sum(axis=(1, 2))
        safe = np.where(mass > 0, mass, 1.0)
        return np.stack([heights.sum(axis=2) @ ys / safe, heights.sum(axis=1) @ xs / safe], axis=1)

    def velocity(self, state: np.ndarray) -> np.ndarray:
        """(B, 2) bulk velocity (v_y, v_x) in pan radii per second."""
        return state[:, OBS_VEL] * self.speed_scale / self.pan_radius

    def tilt_towards(self, direction: np.ndarray, angle: Any) -> np.ndarray:
        """Pitch, roll that point the pan's downhill direction along (y, x) `direction`."""
        norm = np.linalg.norm(direction, axis=1, keepdims=True)
        unit = direction / np.where(norm > 0, norm, 1.0)
        return unit * np.reshape(angle, (-1, 1))

    def slide_to(
        self,
        target: np.ndarray,
        position: np.ndarray,
        velocity: np.ndarray,
        *,
        max_speed: float,
        tolerance: float,
        margin: float,
    ) -> np.ndarray:
        """Target tilt that slides the body from `position` to `target` (pan radii) and stops.

        A speed profile: the body may move towards the target no faster than it can be
        stopped by levelling the pan (kinetic friction decelerates it at mu_k g), and no
        faster than `max_speed` radii/s, so it neither overshoots nor slams into the wall.
        """
        error = target - position
        distance = np.linalg.norm(error, axis=1)
        unit = error / np.where(distance > 0, distance, 1.0)[:, None]
        brake = self.kinetic_friction * self.gravity / self.pan_radius  # radii/s^2
        lead = self.friction_angle / self.max_tilt_rate  # s to level the pan from a slide
        closing = (velocity * unit).sum(axis=1)
        stopping = np.maximum(distance - tolerance - closing * lead, 0.0)
        allowed = np.minimum(max_speed, np.sqrt(2 * brake * stopping))
        push = (distance > tolerance) & (closing < allowed)
        angle = np.where(push, self.friction_angle + margin, 0.0)
        return self.tilt_towards(unit, angle)
