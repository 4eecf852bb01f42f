"""Scripted controllers for the pan tasks, and the random and zero baselines.

Every controller implements agents/policy.py's interface: `act(obs)` takes one env's
observation dict or a vector env's dict of batched arrays and returns (3,) or (B, 3)
actions in Box(-1, 1): [pitch rate, roll rate] / max_tilt_rate and the flick strength.
The controllers are stateless functions of the observation (its "state" vector holds the pan
pose, rates and bulk velocity), so `reset()` has nothing to clear and one instance serves
any number of envs.

They read only the observation, as a learned policy does:
  grid[0]  rice height in the pan / wall height, grid[1] airborne rice, grid[2] goal mask;
  state    [pitch, roll] / max_tilt, [pitch, roll rate] / max_tilt_rate, [v_y, v_x] /
           speed_scale, goal (y, x) in pan radii, airborne fraction, episode time in [-1, 1].

Physics they rely on (MODEL.md s.2): above the friction angle atan(mu_s) the whole body
slides downhill (positive pitch towards +y rows, positive roll towards +x columns); on a
level pan kinetic friction mu_k * g stops it. Below the friction angle only the world-frame
collapse moves rice: a tilt then lets the downhill flank of a heap run out.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from granular_env import MATERIALS, SimParams

TASKS = ("gather", "spread", "toss", "serve")
_DEFAULTS = SimParams()
GRAVITY = 9.81  # m/s^2, standard gravity


def _as_batch(obs) -> tuple[np.ndarray, np.ndarray, bool]:
    """(grid (B, 3, H, W), state (B, 10), was_batched) from one obs or a batched obs."""
    if not isinstance(obs, dict) or "grid" not in obs or "state" not in obs:
        raise TypeError("obs must be the env's observation dict with keys 'grid' and 'state'")
    grid = np.asarray(obs["grid"], dtype=float)
    state = np.asarray(obs["state"], dtype=float)
    if grid.ndim == 3 and state.ndim == 1:
        return grid[None], state[None], False
    if grid.ndim == 4 and state.ndim == 2 and grid.shape[0] == state.shape[0]:
        return grid, state, True
    raise ValueError(
        f"obs['grid'] must be (3, H, W) or (B, 3, H, W) and obs['state'] (10,) or (B, 10); "
        f"got {grid.shape} and {state.shape}"
    )


class ZeroPolicy:
    """Holds the pan level and still: the 'do nothing' baseline."""

    def act(self, obs: Any) -> np.ndarray:
        grid, _, batched = _as_batch(obs)
        actions = np.zeros((grid.shape[0], 3), dtype=np.float32)
        return actions if batched else actions[0]

    def reset(self, env_ids: Any = None) -> None:
        pass


class RandomPolicy:
    """Uniform actions in Box(-1, 1)^3 from its own seeded generator."""

    def __init__(self, seed: int | None = None) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any) -> np.ndarray:
        grid, _, batched = _as_batch(obs)
        actions = self.rng.uniform(-1.0, 1.0, size=(grid.shape[0], 3)).astype(np.float32)
        return actions if batched else actions[0]

    def reset(self, env_ids: Any = None) -> None:
        pass


class PanController:
    """Shared machinery: read the pose, steer it to a target tilt, and locate the rice.

    max_tilt, max_tilt_rate: the simulator's limits (rad, rad/s); ctrl_dt: seconds per
    action; friction_angle: atan(mu_s) of the material (rad); kinetic_friction: mu_k;
    pan_radius: metres; speed_scale: m/s per unit of the observed bulk velocity.
    `from_env(env)` reads all of them from an env's simulator.
    """

    def __init__(
        self,
        *,
        max_tilt: float = _DEFAULTS.max_tilt,
        max_tilt_rate: float = _DEFAULTS.max_tilt_rate,
        ctrl_dt: float = 1.0 / 30.0,
        friction_angle: float = MATERIALS["fried_rice"].friction_angle,
        kinetic_friction: float = MATERIALS["fried_rice"].kinetic_friction,
        pan_radius: float = 0.1238,
        speed_scale: float = 1.4,
    ) -> None:
        for name, value in (
            ("max_tilt", max_tilt),
            ("max_tilt_rate", max_tilt_rate),
            ("ctrl_dt", ctrl_dt),
            ("friction_angle", friction_angle),
            ("pan_radius", pan_radius),
            ("speed_scale", speed_scale),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.max_tilt = float(max_tilt)
        self.max_tilt_rate = float(max_tilt_rate)
        self.ctrl_dt = float(ctrl_dt)
        self.friction_angle = float(friction_angle)
        self.kinetic_friction = float(kinetic_friction)
        self.pan_radius = float(pan_radius)
        self.speed_scale = float(speed_scale)

    @classmethod
    def from_env(cls, env: Any, **overrides: Any) -> PanController:
        """A controller tuned to `env`'s simulator (a PanEnv, PanVectorEnv or a wrapper)."""
        base = getattr(env, "unwrapped", env)
        sim = base.sim
        settings = {
            "max_tilt": sim.sim_params.max_tilt,
            "max_tilt_rate": sim.sim_params.max_tilt_rate,
            "friction_angle": sim.material.friction_angle,
            "kinetic_friction": sim.material.kinetic_friction,
            "pan_radius": sim.pan.radius,
        }
        core = getattr(base, "core", base)  # PanEnv keeps its batched shell in .core
        if hasattr(core, "ctrl_dt"):
            settings["ctrl_dt"] = float(core.ctrl_dt)
        if hasattr(core, "velocity_scale"):
            settings["speed_scale"] = float(core.velocity_scale)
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
        grid, state, batched = _as_batch(obs)
        tilt, flick = self.plan(grid, state)
        pose = state[:, 0:2] * self.max_tilt
        rates = (np.clip(tilt, -self.max_tilt, self.max_tilt) - pose) / (self.ctrl_dt * self.max_tilt_rate)
        actions = np.concatenate([np.clip(rates, -1.0, 1.0), np.clip(flick, 0.0, 1.0)[:, None]], axis=1)
        actions = actions.astype(np.float32)
        return actions if batched else actions[0]

    def plan(self, grid: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(target tilt (B, 2) rad as pitch, roll; flick (B,) in [0, 1])."""
        raise NotImplementedError

    # --- helpers -------------------------------------------------------------------------
    @staticmethod
    def cell_coordinates(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, float]:
        """(ys, xs) of every cell in pan radii from the grid centre, and the radius in cells.

        The pan's grid keeps one ring of outside cells, so a round pan of radius r cells
        spans 2 r + 3 cells.
        """
        H, W = shape
        radius_cells = (min(H, W) - 3) / 2
        ys = (np.arange(H) - (H - 1) / 2) / radius_cells
        xs = (np.arange(W) - (W - 1) / 2) / radius_cells
        return ys, xs, radius_cells

    @classmethod
    def centre_of_mass(cls, heights: np.ndarray) -> np.ndarray:
        """(B, 2) centre of the rice, (y, x) in pan radii; 0 for an empty pan."""
        ys, xs, _ = cls.cell_coordinates(heights.shape[-2:])
        mass = heights.sum(axis=(1, 2))
        safe = np.where(mass > 0, mass, 1.0)
        return np.stack([heights.sum(axis=2) @ ys / safe, heights.sum(axis=1) @ xs / safe], axis=1)

    def velocity(self, state: np.ndarray) -> np.ndarray:
        """(B, 2) bulk velocity (v_y, v_x) in pan radii per second."""
        return state[:, 4:6] * self.speed_scale / self.pan_radius

    def tilt_towards(self, direction: np.ndarray, angle: Any) -> np.ndarray:
        """Pitch, roll that point the pan's downhill direction along (y, x) `direction`."""
        norm = np.linalg.norm(direction, axis=1, keepdims=True)
        unit = direction / np.where(norm > 0, norm, 1.0)
        return unit * np.reshape(angle, (-1, 1))

    def slide_to(self, target: np.ndarray, position: np.ndarray, velocity: np.ndarray, *,
                 max_speed: float, tolerance: float, margin: float) -> np.ndarray:
        """Target tilt that slides the body from `position` to `target` (pan radii) and stops.

        A speed profile: the body may move towards the target no faster than it can be
        stopped by levelling the pan (kinetic friction decelerates it at mu_k g), and no
        faster than `max_speed` radii/s, so it neither overshoots nor slams into the wall.
        """
        error = target - position
        distance = np.linalg.norm(error, axis=1)
        unit = error / np.where(distance > 0, distance, 1.0)[:, None]
        brake = self.kinetic_friction * GRAVITY / self.pan_radius  # radii/s^2
        lead = self.friction_angle / self.max_tilt_rate  # s to level the pan from a slide
        closing = (velocity * unit).sum(axis=1)
        stopping = np.maximum(distance - tolerance - closing * lead, 0.0)
        allowed = np.minimum(max_speed, np.sqrt(2 * brake * stopping))
        push = (distance > tolerance) & (closing < allowed)
        angle = np.where(push, self.friction_angle + margin, 0.0)
        return self.tilt_towards(unit, angle)


class GatherHeuristic(PanController):
    """Gather: heap the rice up against the wall nearest the target, then slide the heap's
    centre of mass onto the target centre and level the pan.

    A loose pour is wider than a heap at the angle of repose; in this model only a wall
    compacts the body (rice that slides into it jams into a repose-angle heap), so while the
    rice within the target's radius of its own centre of mass is below `compact_fraction`
    the body is first slid to the rim on the target's side. Off by default (0): on the
    default pan and pour, jamming spills a quarter of the rice or more. The slide runs only
    1 degree above the friction angle: a steeper pan runs the heap's front flank out flat
    (the world-frame collapse), widening it. The target is read from the
    observation: centre obs["state"][6:8], radius from the area of the goal mask (channel 2).
    Slides run at `margin` above the friction angle under `slide_to`'s stopping profile.
    """

    def __init__(self, *, max_speed: float = 1.5, tolerance: float = 0.04, margin: float = math.radians(1.0),
                 compact_fraction: float = 0.0, jam_reach: float = 0.9, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.max_speed = float(max_speed)
        self.tolerance = float(tolerance)
        self.margin = float(margin)
        self.compact_fraction = float(compact_fraction)
        self.jam_reach = float(jam_reach)

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        heights, goal_mask = grid[:, 0], grid[:, 2]
        ys, xs, radius_cells = self.cell_coordinates(heights.shape[-2:])
        com = self.centre_of_mass(heights)
        target = state[:, 6:8].astype(float)
        target_radius = np.sqrt(np.maximum(goal_mask.sum(axis=(1, 2)), 1.0) / np.pi) / radius_cells
        near_com = np.hypot(ys[None, :, None] - com[:, 0, None, None], xs[None, None, :] - com[:, 1, None, None])
        mass = np.maximum(heights.sum(axis=(1, 2)), 1e-12)
        compact = (heights * (near_com <= target_radius[:, None, None])).sum(axis=(1, 2)) / mass
        # the wall point on the target's side (or the rice's, for a central target)
        side = np.where(np.linalg.norm(target, axis=1, keepdims=True) > 0.1, target, com)
        side_norm = np.linalg.norm(side, axis=1, keepdims=True)
        side = np.where(side_norm > 1e-6, side / np.maximum(side_norm, 1e-6), np.array([[1.0, 0.0]]))
        goal = np.where((compact < self.compact_fraction)[:, None], self.jam_reach * side, target)
        tilt = self.slide_to(goal, com, self.velocity(state), max_speed=self.max_speed,
                             tolerance=self.tolerance, margin=self.margin)
        return tilt, np.zeros(len(state))


class SpreadHeuristic(PanController):
    """Spread: slide the rice towards where the layer is thinnest, and stop once it is even.

    The goal channel holds the target even-layer height on the pan cells; the
    deficit-weighted direction sum((goal - h) * r) points to the thin side. Tilting that way
    at up to `max_angle` (above the friction angle) slides the body, and the world-frame
    collapse runs its downhill flank out flat; switching direction as the deficit moves
    flattens every side in turn. Once the coefficient of variation (CV) of the heights over
    the pan is below `hold_cv` the pan is levelled, and it stays level while the CV is below
    `resume_cv` (hysteresis: the body coasts a little after levelling).
    `from_env` sets both from the task's success threshold (0.8 and 0.95 of it). When the
    task judges success relative to the pour (`cv_ratio`: CV below ratio x the CV at
    reset), the controller remembers each env's CV at the first step of its episode
    (obs state[9] == -1) and holds below 0.85 x ratio of it (resumes above 0.97 x ratio).
    """

    def __init__(self, *, max_angle: float = 0.6, gain: float = 20.0, hold_cv: float = 0.6,
                 resume_cv: float | None = None, cv_ratio: float | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.max_angle = float(max_angle)
        self.gain = float(gain)
        self.hold_cv = float(hold_cv)
        self.resume_cv = float(resume_cv) if resume_cv is not None else 1.15 * self.hold_cv
        self.cv_ratio = None if cv_ratio is None else float(cv_ratio)
        self._initial_cv = np.zeros(0)

    @classmethod
    def task_settings(cls, task: Any) -> dict:
        threshold = getattr(task, "cv_threshold", None)
        if threshold is not None:
            return {"hold_cv": 0.8 * threshold, "resume_cv": 0.95 * threshold}
        ratio = getattr(task, "cv_ratio", None)
        return {} if ratio is None else {"cv_ratio": ratio}

    def reset(self, env_ids: Any = None) -> None:
        self._initial_cv = np.zeros(0)

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        heights, goal = grid[:, 0], grid[:, 2]
        ys, xs, _ = self.cell_coordinates(heights.shape[-2:])
        pan = goal > 0
        cells = np.maximum(pan.sum(axis=(1, 2)), 1)
        mean = (heights * pan).sum(axis=(1, 2)) / cells
        var = (((heights - mean[:, None, None]) * pan) ** 2).sum(axis=(1, 2)) / cells
        cv = np.sqrt(var) / np.maximum(mean, 1e-9)
        deficit = goal - heights
        scale = np.maximum(goal.sum(axis=(1, 2)), 1e-9)
        direction = np.stack([deficit.sum(axis=2) @ ys, deficit.sum(axis=1) @ xs], axis=1) / scale[:, None]
        strength = np.linalg.norm(direction, axis=1)
        angle = np.minimum(self.max_angle, self.gain * strength * self.max_angle)
        level = np.abs(state[:, 0:2]).max(axis=1) * self.max_tilt < 0.02
        hold_cv: float | np.ndarray  # fixed thresholds, or each env's share of its initial CV
        resume_cv: float | np.ndarray
        if self.cv_ratio is None:
            hold_cv, resume_cv = self.hold_cv, self.resume_cv
        else:
            if self._initial_cv.shape != cv.shape:
                self._initial_cv = cv.copy()
            first = state[:, 9] <= -1.0 + 1e-6
            self._initial_cv[first] = cv[first]
            hold_cv = 0.85 * self.cv_ratio * self._initial_cv
            resume_cv = 0.97 * self.cv_ratio * self._initial_cv
        hold = (cv < hold_cv) | ((cv < resume_cv) & level)
        angle = np.where(hold, 0.0, angle)
        return self.tilt_towards(direction, angle), np.zeros(len(state))


class TossHeuristic(PanController):
    """Toss: slide the rice to the far rim (+y), flick, level again and wait for it to land.

    Phases from the observation alone: rice airborne (state[8] > 0): keep level; rice not
    yet at the far rim: slide it there; rice at the rim and settled: flick once at `strength`.
    """

    def __init__(self, *, strength: float = 1.0, rim: float = 0.45, margin: float = math.radians(4.0),
                 **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.strength = float(strength)
        self.rim = float(rim)
        self.margin = float(margin)

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        com = self.centre_of_mass(grid[:, 0])
        velocity = self.velocity(state)
        airborne = state[:, 8] > 1e-3
        target = np.zeros_like(com)
        target[:, 0] = 0.9
        tilt = self.slide_to(target, com, velocity, max_speed=2.0, tolerance=0.05, margin=self.margin)
        at_rim = (com[:, 0] >= self.rim) & (np.linalg.norm(velocity, axis=1) < 0.05)
        flick = np.where(at_rim & ~airborne, self.strength, 0.0)
        tilt[airborne | at_rim] = 0.0
        return tilt, flick


class ServeHeuristic(PanController):
    """Serve: tilt towards the plate (direction obs["state"][6:8]) and hold the tilt.

    Sliding the body against the rim facing the plate pours it over onto the plate; the
    tilt is held `margin` above the friction angle, steepening to `pour_angle` once the
    rice has reached the rim.
    """

    def __init__(self, *, margin: float = math.radians(6.0), pour_angle: float | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.margin = float(margin)
        self.pour_angle = float(pour_angle) if pour_angle is not None else self.max_tilt

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        direction = state[:, 6:8].copy()
        direction[np.linalg.norm(direction, axis=1) == 0] = (0.0, 1.0)
        com = self.centre_of_mass(grid[:, 0])
        unit = direction / np.linalg.norm(direction, axis=1, keepdims=True)
        reach = (com * unit).sum(axis=1)
        angle = np.where(reach > 0.5, self.pour_angle, self.friction_angle + self.margin)
        return self.tilt_towards(direction, angle), np.zeros(len(state))


HEURISTICS = {"gather": GatherHeuristic, "spread": SpreadHeuristic, "toss": TossHeuristic, "serve": ServeHeuristic}


def make_heuristic(task: str, env: Any = None, **kwargs: Any) -> PanController:
    """The scripted controller for `task`, tuned to `env`'s simulator and task (the registered
    defaults when no env is given); `kwargs` override the controller's settings."""
    if task not in HEURISTICS:
        raise ValueError(f"task must be one of {sorted(HEURISTICS)}, got {task!r}")
    cls = HEURISTICS[task]
    if env is None:
        from granular_env.env import PanCore

        env = PanCore(1, task=task)  # the registered defaults: limits, material, task thresholds
    return cls.from_env(env, **kwargs)
