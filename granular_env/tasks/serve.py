"""Serve: the rice out of the pan onto a plate beside the rim: its goal, constants, compiled
score and render overlay (the rice on the plate)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from ..checks import is_real
from ..observation import V_PLATE, V_SPILLED
from ..pan import Pan
from ..sim.layout import Layout
from ..sim.toss import Plate
from .base import (
    T_CELL_AREA,
    T_MAX_SPILL,
    TASK_CONSTS,
    Task,
    mean_distance,
    staged_progress,
    task_layout,
)

CONSTS = task_layout("serve consts", TASK_CONSTS, success_fraction=1)
T_SUCCESS_FRACTION = CONSTS.success_fraction
WEIGHTS = Layout("serve weights", distance=1)  # the distance to the plate-side rim point
W_DISTANCE = WEIGHTS.distance


@njit(cache=True)
def score(b, sums, goal_sum, volumes, inv, consts, state, observed):
    """Serve's (progress, success) of env b (Task.score); spilled rice counts as lost."""
    spilled = volumes[V_SPILLED, b] * inv
    plate = volumes[V_PLATE, b] * inv
    distance = mean_distance(sums[W_DISTANCE], consts[T_CELL_AREA], inv, spilled)
    progress = staged_progress(plate, consts[T_SUCCESS_FRACTION], distance)
    return progress, plate >= consts[T_SUCCESS_FRACTION] and spilled < consts[T_MAX_SPILL]


class Serve(Task):
    """Move the rice out of the pan onto a plate beside the rim.

    Goal: a round plate (`plate_radius` m, default 0.10) `plate_gap` m (0.03) beyond the
    rim in direction `plate_angle` (rad, pan frame; 0 = +x, the way positive roll slides
    rice; default pi/2 = +y, beyond the far rim). The default puts the plate where the
    flick's lip throws from: a cook serves by tilting the far rim down over the plate and
    tossing. (Tilting alone leaves rice below the wall height in the pan, and a heap sliding
    against a side wall spills along the whole arc it meets, not only over the plate.)
    Goal state: the unit vector (sin, cos) of that direction; goal channel: 1 on the
    rim cells that face the plate. Progress p = 0.5 x min(plate / `success_fraction`, 1) +
    0.5 x (1 - distance / 2), staged: distance (pan radii) is the volume-weighted mean
    distance of the rice to the plate-side rim point (plate rice at 0, spilled rice at
    LOST_DISTANCE), so bringing the rice to the rim is half the progress, the plate the rest.
    Success: plate >= `success_fraction` (90%) with less than `max_spill` (5%) spilled.
    """

    name = "serve"
    max_episode_steps = 300
    num_weights = WEIGHTS.size
    config_options = Task.config_options | {"plate_angle", "plate_gap", "plate_radius", "success_fraction", "max_spill"}
    consts_layout = CONSTS
    threshold_columns = {"success_fraction": (T_SUCCESS_FRACTION, False), "max_spill": (T_MAX_SPILL, True)}
    score = staticmethod(score)

    def __init__(
        self,
        pan: Pan,
        num_envs: int,
        plate_angle: float = math.pi / 2,
        plate_gap: float = 0.03,
        plate_radius: float = 0.10,
        success_fraction: float = 0.9,
        max_spill: float = 0.05,
        **reward_options: Any,
    ) -> None:
        super().__init__(pan, num_envs, **reward_options)
        for key, value in (("plate_angle", plate_angle), ("plate_gap", plate_gap), ("plate_radius", plate_radius)):
            if not is_real(value) or not math.isfinite(value):
                raise ValueError(f"{key} must be a finite number, got {value!r}")
        if not (0 <= plate_gap <= 1.0 and 0 < plate_radius <= 1.0):
            raise ValueError(
                f"plate_gap must be in [0, 1] m and plate_radius in (0, 1] m, got {plate_gap!r}, {plate_radius!r}"
            )
        self.set_difficulty(success_fraction=success_fraction, max_spill=max_spill)
        self.plate_angle = float(plate_angle)
        self.plate_gap = float(plate_gap)
        self.plate_radius = float(plate_radius)
        direction = np.array([math.sin(self.plate_angle), math.cos(self.plate_angle)])
        self.goal_state[:] = direction
        # rim cells facing the plate: within the plate's angular half-width seen from the centre
        reach = 1.0 + (self.plate_gap + self.plate_radius) / pan.radius
        half_width = max(math.asin(min(1.0, self.plate_radius / pan.radius / reach)), math.radians(15.0))
        cell_angle = np.arctan2(self.grid_y, self.grid_x)
        facing = np.cos(cell_angle - self.plate_angle) >= math.cos(half_width)
        self.goal_channel[:] = pan.wall & facing
        self.weights[:, W_DISTANCE] = np.hypot(self.grid_y - direction[0], self.grid_x - direction[1]) * self.inside

    def plate(self) -> Any:
        return Plate(angle=self.plate_angle, gap=self.plate_gap, radius=self.plate_radius)

    def draw_overlay(self, renderer: Any, image: np.ndarray, sim: Any, index: int) -> None:
        """The rice on the plate, as a heap of its volume."""
        renderer.draw_plate_heap(image, float(sim.volumes()["plate"][index]))
