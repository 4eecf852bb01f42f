"""Scripted controllers for the pan tasks (one PanController subclass each, agents/controller.py
says what they share and read), and the random and zero baselines.

Physics they rely on (MODEL.md s.2 and s.6), under either transport: rice at rest stays at
rest below the friction angle atan(mu_s) (positive pitch lowers the +y rim, positive roll the
+x rim); above it the rice slides downhill and comes to rest against the low wall (the flow
holds it there by the passive earth pressure, cell by cell; the rigid body jams into a
heap); on a level pan kinetic friction mu_k g stops it. The rigid body translates a heap
unchanged. The flow does not: friction brakes each face along its own velocity, so while
rice slides the pressure gradient across the motion spreads it almost unopposed, and a heap
slid across the pan arrives much wider than it left (see GatherHeuristic). A flick launches
the band of rice at the far rim (+y) along the bottom's normal: from a level pan it lands
back in the pan, from a pan tilted about 30 deg towards +y on the plate beyond that rim.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.controller import PanController, as_batch
from granular_env.actions import ACTION_SIZE
from granular_env.observation import G_GOAL, G_HEIGHTS, OBS_AIRBORNE, OBS_GOAL, OBS_POSE, OBS_RATE
from granular_env.tasks import MAX_CV

__all__ = [
    "HEURISTICS",
    "TASKS",
    "GatherHeuristic",
    "PanController",
    "RandomPolicy",
    "ServeHeuristic",
    "SpreadHeuristic",
    "TossHeuristic",
    "ZeroPolicy",
    "make_heuristic",
]

POSE_TOLERANCE = math.radians(0.5)  # a pose within this of a target tilt has reached it (tuned)


class ZeroPolicy:
    """Holds the pan level and still: the 'do nothing' baseline."""

    def act(self, obs: Any) -> np.ndarray:
        grid, _, batched = as_batch(obs)
        actions = np.zeros((grid.shape[0], ACTION_SIZE), dtype=np.float32)
        return actions if batched else actions[0]

    def reset(self, env_ids: Any = None) -> None:
        pass


class RandomPolicy:
    """Uniform actions in Box(-1, 1)^3 from its own seeded generator."""

    def __init__(self, seed: int | None = None) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Any) -> np.ndarray:
        grid, _, batched = as_batch(obs)
        actions = self.rng.uniform(-1.0, 1.0, size=(grid.shape[0], ACTION_SIZE)).astype(np.float32)
        return actions if batched else actions[0]

    def reset(self, env_ids: Any = None) -> None:
        pass


class GatherHeuristic(PanController):
    """Gather: the rice against the rim on the target's side (v1's segment), or onto a target
    disk (v0's `region="disk"`).

    Segment: tilt the pan `gather_angle` (36 deg) down towards the goal's bearing (the
    state's OBS_GOAL, the rim point) until at least `done_fraction` (0.95) of the rice lies in the
    goal region (channel 2), then level. Past the friction angle the rice slides to the low
    rim and rests there as a wedge held by the wall's passive pressure (docs/MODEL.md s.2.1);
    the steeper the pan, the shorter the wedge (its surface rises towards the wall at
    (tan(tilt) - mu_s) / k_pass), and a level pan keeps it (that slope is far below what
    static friction holds). On validation seeds 20000-20099 the success was 0.84 / 0.90 /
    0.97 / 1.00 at 30 / 32 / 34 / 36 deg, none spilled.

    Disk (written for the rigid body, 95% success on 100 seeds; 0 under the flow, which
    spreads any slid heap: tasks.Gather says why): slide the rice's centre of mass onto the
    target centre and level, 1 degree above the friction angle under `slide_to`'s stopping
    profile. While the rice within the target's radius of its own centre of mass is below
    `compact_fraction` the body is first slid to the rim on the target's side (off by
    default: jamming the rigid body spills a quarter of the rice or more).
    """

    def __init__(
        self,
        *,
        region: str = "segment",
        gather_angle: float = math.radians(36.0),
        done_fraction: float = 0.95,
        max_speed: float = 1.5,
        tolerance: float = 0.04,
        margin: float = math.radians(1.0),
        compact_fraction: float = 0.0,
        jam_reach: float = 0.9,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if region not in ("segment", "disk"):
            raise ValueError(f"region must be 'segment' or 'disk', got {region!r}")
        self.region = region
        self.gather_angle = float(gather_angle)
        self.done_fraction = float(done_fraction)
        self.max_speed = float(max_speed)
        self.tolerance = float(tolerance)
        self.margin = float(margin)
        self.compact_fraction = float(compact_fraction)
        self.jam_reach = float(jam_reach)

    @classmethod
    def task_settings(cls, task: Any) -> dict:
        return {"region": task.region} if hasattr(task, "region") else {}

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        if self.region == "segment":
            return self._plan_segment(grid, state)
        return self._plan_disk(grid, state)

    def _plan_segment(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        heights, goal_mask = grid[:, G_HEIGHTS], grid[:, G_GOAL]
        mass = np.maximum(heights.sum(axis=(1, 2)), 1e-12)
        inside = (heights * goal_mask).sum(axis=(1, 2)) / mass
        bearing = state[:, OBS_GOAL].astype(float)
        angle = np.where(inside < self.done_fraction, self.gather_angle, 0.0)
        return self.tilt_towards(bearing, angle), np.zeros(len(state))

    def _plan_disk(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        heights, goal_mask = grid[:, G_HEIGHTS], grid[:, G_GOAL]
        ys, xs, radius_cells = self.cell_coordinates(heights.shape[-2:])
        com = self.centre_of_mass(heights)
        target = state[:, OBS_GOAL].astype(float)
        target_radius = np.sqrt(np.maximum(goal_mask.sum(axis=(1, 2)), 1.0) / np.pi) / radius_cells
        near_com = np.hypot(ys[None, :, None] - com[:, 0, None, None], xs[None, None, :] - com[:, 1, None, None])
        mass = np.maximum(heights.sum(axis=(1, 2)), 1e-12)
        compact = (heights * (near_com <= target_radius[:, None, None])).sum(axis=(1, 2)) / mass
        # the wall point on the target's side (or the rice's, for a central target)
        side = np.where(np.linalg.norm(target, axis=1, keepdims=True) > 0.1, target, com)
        side_norm = np.linalg.norm(side, axis=1, keepdims=True)
        side = np.where(side_norm > 1e-6, side / np.maximum(side_norm, 1e-6), np.array([[1.0, 0.0]]))
        goal = np.where((compact < self.compact_fraction)[:, None], self.jam_reach * side, target)
        tilt = self.slide_to(
            goal, com, self.velocity(state), max_speed=self.max_speed, tolerance=self.tolerance, margin=self.margin
        )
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
    task judges success relative to the pour (`cv_ratio` set: CV below ratio x the CV at
    reset), the controller reads each episode's threshold from the observation (the
    first OBS_GOAL entry x MAX_CV, the Spread task's goal state) and holds below 0.85 of it (resumes
    above 0.97 of it), so it stays a stateless function of the observation.
    """

    def __init__(
        self,
        *,
        max_angle: float = 0.6,
        gain: float = 20.0,
        hold_cv: float = 0.6,
        resume_cv: float | None = None,
        cv_ratio: float | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.max_angle = float(max_angle)
        self.gain = float(gain)
        self.hold_cv = float(hold_cv)
        self.resume_cv = float(resume_cv) if resume_cv is not None else 1.15 * self.hold_cv
        self.cv_ratio = None if cv_ratio is None else float(cv_ratio)

    @classmethod
    def task_settings(cls, task: Any) -> dict:
        threshold = getattr(task, "cv_threshold", None)
        if threshold is not None:
            return {"hold_cv": 0.8 * threshold, "resume_cv": 0.95 * threshold}
        ratio = getattr(task, "cv_ratio", None)
        return {} if ratio is None else {"cv_ratio": ratio}

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        heights, goal = grid[:, G_HEIGHTS], grid[:, G_GOAL]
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
        level = np.abs(state[:, OBS_POSE]).max(axis=1) * self.max_tilt < 0.02
        hold_cv: float | np.ndarray  # fixed thresholds, or shares of each episode's threshold
        resume_cv: float | np.ndarray
        if self.cv_ratio is None:
            hold_cv, resume_cv = self.hold_cv, self.resume_cv
        else:
            threshold = state[:, OBS_GOAL.start] * MAX_CV  # this episode's: cv_ratio x the CV at reset
            hold_cv, resume_cv = 0.85 * threshold, 0.97 * threshold
        hold = (cv < hold_cv) | ((cv < resume_cv) & level)
        angle = np.where(hold, 0.0, angle)
        return self.tilt_towards(direction, angle), np.zeros(len(state))


class TossHeuristic(PanController):
    """Toss: gather the rice at the far rim (+y), level the pan, flick, catch it level; repeat.

    The flick launches only the band of rice near the far rim's lip, so the rice is first
    slid there: the pan is tilted `margin` above the friction angle towards +y, where the
    rice comes to rest against the wall (under the flow, passive pressure holds it there; the
    rigid body jams). Then the pan is levelled before the flick: a flick from a tilted pan
    throws along the tilted normal, over the far rim. A level flick throws the band back
    towards the handle, into the pan, and it is caught on the level pan. Every landing adds
    to the landed volume, so the cycle repeats until the episode ends.

    Phases from the observation alone (stateless): rice airborne (OBS_AIRBORNE > 0) or the
    pan pitching down (OBS_RATE's pitch < 0): level; level, the rice still and its centre of mass at
    least `launch_reach` pan radii towards the far rim: flick at `strength`; tilted to the
    collecting angle with the rice still (it rests at the wall): level; otherwise: tilt to
    the collecting angle. "Still" is a bulk speed under `still_speed` pan radii/s.
    """

    def __init__(
        self,
        *,
        strength: float = 1.0,
        margin: float = math.radians(2.0),
        launch_reach: float = 0.2,
        still_speed: float = 0.02,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.strength = float(strength)
        self.margin = float(margin)
        self.launch_reach = float(launch_reach)
        self.still_speed = float(still_speed)

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        com = self.centre_of_mass(grid[:, G_HEIGHTS])
        still = np.linalg.norm(self.velocity(state), axis=1) < self.still_speed
        airborne = state[:, OBS_AIRBORNE] > 1e-3
        pitch = state[:, OBS_POSE.start] * self.max_tilt
        collect = self.friction_angle + self.margin
        level = np.abs(pitch) < POSE_TOLERANCE
        levelling = state[:, OBS_RATE.start] < -1e-3
        flick = ~airborne & level & still & (com[:, 0] >= self.launch_reach)
        at_wall = (pitch >= collect - POSE_TOLERANCE) & still
        angle = np.where(airborne | levelling | at_wall | flick, 0.0, collect)
        tilt = np.stack([angle, np.zeros_like(angle)], axis=1)
        return tilt, np.where(flick, self.strength, 0.0)


class ServeHeuristic(PanController):
    """Serve: gather the rice at the rim facing the plate, then flick it onto the plate.

    Tilting alone pours little onto the plate: the rice resting against the low wall spreads
    along the whole arc it meets, and spills over the arc beside the plate. The flick throws
    the band at the far rim (+y) along the bottom's normal; from a pan tilted `launch_angle`
    towards the plate, and held at `flight_angle` while the rice flies, it lands on the
    default plate (3 cm beyond the far rim, 10 cm radius). Both angles are tuned (measured
    under the flow: 31-33 deg and 29-31 deg land all but about 3% of each flick on the plate).

    Phases from the observation alone (stateless): rice airborne: hold `flight_angle`; the
    rice still with the pan at least at the collecting angle (`margin` above the friction
    angle, where the rice rests at the wall): tilt to `launch_angle` and flick once there;
    otherwise: tilt to the collecting angle. The tilt points at the plate (OBS_GOAL);
    the flick only throws off the far rim, so for a plate elsewhere (`flicks` False, as
    `from_env` sets it) the controller only tilts towards it and holds `launch_angle`.
    """

    def __init__(
        self,
        *,
        margin: float = math.radians(2.0),
        launch_angle: float = math.radians(32.0),
        flight_angle: float = math.radians(30.0),
        strength: float = 1.0,
        still_speed: float = 0.02,
        flicks: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.margin = float(margin)
        self.launch_angle = float(launch_angle)
        self.flight_angle = float(flight_angle)
        self.strength = float(strength)
        self.still_speed = float(still_speed)
        self.flicks = bool(flicks)

    @classmethod
    def task_settings(cls, task: Any) -> dict:
        angle = getattr(task, "plate_angle", None)
        # the flick throws off the far rim (+y): it serves a plate beyond that rim only
        return {} if angle is None else {"flicks": math.sin(angle) > math.cos(math.radians(15.0))}

    def plan(self, grid: Any, state: Any) -> tuple[np.ndarray, np.ndarray]:
        direction = state[:, OBS_GOAL].copy()
        direction[np.linalg.norm(direction, axis=1) == 0] = (1.0, 0.0)
        unit = direction / np.linalg.norm(direction, axis=1, keepdims=True)
        tilt_now = (state[:, OBS_POSE] * self.max_tilt * unit).sum(axis=1)  # the pose's tilt towards the plate
        still = np.linalg.norm(self.velocity(state), axis=1) < self.still_speed
        airborne = state[:, OBS_AIRBORNE] > 1e-3
        collect = self.friction_angle + self.margin
        at_wall = (tilt_now >= collect - POSE_TOLERANCE) & still
        angle = np.where(airborne, self.flight_angle, np.where(at_wall, self.launch_angle, collect))
        if not self.flicks:
            return self.tilt_towards(unit, np.where(at_wall, self.launch_angle, collect)), np.zeros(len(state))
        flick = at_wall & ~airborne & (np.abs(tilt_now - self.launch_angle) < POSE_TOLERANCE)
        return self.tilt_towards(unit, angle), np.where(flick, self.strength, 0.0)


HEURISTICS: dict[str, type[PanController]] = {
    "gather": GatherHeuristic,
    "spread": SpreadHeuristic,
    "toss": TossHeuristic,
    "serve": ServeHeuristic,
}
TASKS = tuple(HEURISTICS)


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
