"""Gather: the rice against the rim on a seeded side of the pan (or into a disk): its goal
drawing, constants, compiled score and render overlay."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from ..checks import is_real
from ..observation import V_AIRBORNE, V_PAN
from ..pan import Pan
from ..sim.layout import Layout
from .base import (
    T_CELL_AREA,
    T_SPILL_LIMIT,
    TASK_CONSTS,
    Task,
    check_fraction,
    mean_distance,
    staged_progress,
    task_layout,
)

MAX_TARGET_DRAWS = 32  # redraws of a target that the pour already fills
# The draws: a compiled inside fraction differs from numpy's (another summation order) by
# under 1e-13; within this of a compared value, numpy's is computed instead
FRACTION_TOLERANCE = 1e-9
CONSTS = task_layout("gather consts", TASK_CONSTS, success_fraction=1)
T_SUCCESS_FRACTION = CONSTS.success_fraction
WEIGHTS = Layout("gather weights", distance=1)  # the distance to the goal region
W_DISTANCE = WEIGHTS.distance


@njit(cache=True)
def score(b, sums, goal_sum, volumes, inv, consts, state, observed):
    """Gather's (progress, success) of env b (Task.score): the progress measure and the
    success test of the class docstring. The goal channel is the region, so goal_sum is the
    rice in it."""
    lost = 1.0 - (volumes[V_PAN, b] + volumes[V_AIRBORNE, b]) * inv
    distance = mean_distance(sums[W_DISTANCE], consts[T_CELL_AREA], inv, lost)
    inside = goal_sum * (consts[T_CELL_AREA] * inv)
    progress = staged_progress(inside, consts[T_SUCCESS_FRACTION], distance)
    return progress, inside >= consts[T_SUCCESS_FRACTION]


@njit(cache=True)
def _disk_volume(heights, grid_y, grid_x, inside, centre_y, centre_x, radius):
    """(sum of heights over the pan cells within `radius` of the centre, whether a cell with
    rice lies so near the disk's rim that only hypot, as Gather._disks computes it, can say
    which side it is on). Grid coordinates as Task.grid_y, grid_x."""
    low = radius * radius * (1.0 - 1e-9)
    high = radius * radius * (1.0 + 1e-9)
    total = 0.0
    for y in range(heights.shape[0]):
        for x in range(heights.shape[1]):
            v = heights[y, x]
            if v == 0.0 or not inside[y, x]:
                continue
            dy = grid_y[y, x] - centre_y
            dx = grid_x[y, x] - centre_x
            d2 = dy * dy + dx * dx
            if d2 <= low:
                total += v
            elif d2 < high:
                return total, True
    return total, False


class Gather(Task):
    """Gather the rice against the rim on a seeded side of the pan (v1), or into a target disk (v0).

    `region="segment"` (the default, v1): the goal is the circular segment of the pan beyond
    a chord `chord` (0.3) pan radii from the centre, across a bearing drawn uniformly and
    redrawn (up to MAX_TARGET_DRAWS times) while the segment already holds more than
    `max_initial_inside` (50%) of the poured rice; or set by reset option `target=(y, x)`,
    any non-zero vector along the bearing. Goal state: the bearing's rim point (y, x) in pan
    radii. Channel 2: 1 on the segment's pan cells. A cook gathers the rice at the front of
    the pan before a toss or before serving it, or pushes it to one side to free the other.

    Why not a disk in the middle of the pan (v0's goal, `region="disk"`): a disk of
    `target_radius` (0.6) pan radii whose centre is drawn over the centres that keep it in
    the pan. Under the flow (docs/MODEL.md s.2.1) sliding rice spreads sideways (Coulomb
    friction brakes it along its own velocity, so the earth pressure spreads a moving heap
    almost unopposed), and only a wall compacts it: measured on the 317-cell pan, the best
    scripted strategies left 0.70-0.78 of the rice inside any 0.6-radius disk the task draws,
    against the 0.9 success asks for; gathered at the rim at 30-40 deg, 0.91-0.96 lies beyond
    the 0.3 chord. v0's disk was reachable only by the one-object body (`transport="rigid"`),
    which translates the pour without deforming it.

    Progress p = 0.5 x min(inside / `success_fraction`, 1) + 0.5 x (1 - distance / 2), where
    inside is the fraction of the initial volume in the goal region and distance the
    volume-weighted mean distance of the rice to it in pan radii (to the segment, 0 inside
    it; to the disk's centre), spilled rice counted at LOST_DISTANCE (2, so spilling lowers
    both halves). Success: inside >= `success_fraction` (0.9); spilling more than
    1 - success_fraction makes it unreachable (the observed spill budget).
    """

    name = "gather"
    max_episode_steps = 300
    pour_volume = 2.5e-4
    num_weights = WEIGHTS.size  # the region is the goal channel: the score's goal sum
    reset_options = frozenset({"target"})
    regions = ("segment", "disk")
    config_options = Task.config_options | {
        "region",
        "chord",
        "target_radius",
        "success_fraction",
        "max_initial_inside",
    }
    consts_layout = CONSTS
    score = staticmethod(score)

    def __init__(
        self,
        pan: Pan,
        num_envs: int,
        region: str = "segment",
        chord: float = 0.3,
        target_radius: float = 0.6,
        success_fraction: float = 0.9,
        max_initial_inside: float = 0.5,
        **reward_options: Any,
    ) -> None:
        super().__init__(pan, num_envs, **reward_options)
        if region not in self.regions:
            raise ValueError(f"region must be one of {self.regions}, got {region!r}")
        if not (is_real(chord) and 0.0 <= chord <= 0.8):
            raise ValueError(f"chord must be a number in [0, 0.8] pan radii, got {chord!r}")
        if not (is_real(target_radius) and 0.1 <= target_radius <= 1.0):
            raise ValueError(f"target_radius must be a number in [0.1, 1] pan radii, got {target_radius!r}")
        check_fraction("success_fraction", success_fraction, zero_allowed=False)
        if not (is_real(max_initial_inside) and 0 < max_initial_inside < success_fraction):
            raise ValueError(f"max_initial_inside must be in (0, success_fraction), got {max_initial_inside!r}")
        self.region = region
        self.chord = float(chord)
        self.target_radius = float(target_radius)
        self.success_fraction = float(success_fraction)
        self.max_initial_inside = float(max_initial_inside)
        self.consts[T_SUCCESS_FRACTION] = self.success_fraction
        self.consts[T_SPILL_LIMIT] = 1.0 - self.success_fraction  # beyond, the disk cannot hold enough
        self.target = np.zeros((self.num_envs, 2))

    def _regions(self, target: np.ndarray):
        """(n, H, W) distances to the goals of `target` (n, 2) and the goal regions' pan cells:
        the segments beyond the chord across each bearing, or the disks around each centre."""
        if self.region == "segment":
            along = self.grid_y[None] * target[:, 0, None, None] + self.grid_x[None] * target[:, 1, None, None]
            return np.maximum(self.chord - along, 0.0), (along >= self.chord) & self.inside
        dist = np.hypot(self.grid_y[None] - target[:, 0, None, None], self.grid_x[None] - target[:, 1, None, None])
        return dist, (dist <= self.target_radius) & self.inside

    def _inside_fraction(self, heights: np.ndarray, centre: tuple[float, float], total: float) -> float:
        """The fraction of `heights` (H, W) in the goal region of `centre` (y, x), by numpy (the reference)."""
        return float((heights * self._regions(np.array([centre]))[1][0]).sum() / total)

    def _draw_target(self, heights: np.ndarray, total: float, rng: np.random.Generator, reach: float):
        """One pour's target: drawn until its region holds at most `max_initial_inside` of the
        rice, else the emptiest of MAX_TARGET_DRAWS draws. A segment's is a bearing's rim point.

        A disk's fractions come from a compiled pass (`_disk_volume`); numpy's (`_inside_fraction`)
        replaces one only where rounding could matter: a cell on the disk's rim, or a fraction
        within FRACTION_TOLERANCE of a value it is compared with. So the draws, and the target,
        are those of the numpy pipeline, without its cost on every draw."""
        best, best_inside, best_exact = None, math.inf, False
        for _ in range(MAX_TARGET_DRAWS):
            # rng.uniform(0, 2 pi) and rng.uniform() as numpy computes them (low + (high - low)
            # x random()), a quarter of the cost: the same draws
            angle = 2 * np.pi * rng.random()
            if self.region == "segment":
                y, x = math.sin(angle), math.cos(angle)
                inside, exact = self._inside_fraction(heights, (y, x), total), True
            else:
                r = reach * math.sqrt(rng.random())
                y, x = r * math.sin(angle), r * math.cos(angle)
                volume, on_rim = _disk_volume(heights, self.grid_y, self.grid_x, self.inside, y, x, self.target_radius)
                inside = float(volume / total)
                exact = (
                    on_rim
                    or abs(inside - self.max_initial_inside) <= FRACTION_TOLERANCE
                    or abs(inside - best_inside) <= FRACTION_TOLERANCE
                )
                if exact:
                    inside = self._inside_fraction(heights, (y, x), total)
                    if best is not None and not best_exact:
                        best_inside, best_exact = self._inside_fraction(heights, best, total), True
            if inside < best_inside:
                best, best_inside, best_exact = (y, x), inside, exact
            if inside <= self.max_initial_inside:
                break
        return best

    def check_reset_options(self, options: dict, n: int) -> None:
        self._target_option(options, n)

    def _target_option(self, options: dict, n: int) -> np.ndarray | None:
        """options["target"] as (n, 2) pan radii (a segment's: scaled to its rim point), or
        None; ValueError when it is not a finite (y, x) whose region fits in the pan."""
        if options.get("target") is None:
            return None
        raw = np.asarray(options["target"])
        if raw.dtype.kind not in "iuf":
            raise ValueError(f"options['target'] must be real (y, x) pan radii, got dtype {raw.dtype}")
        target = raw.astype(float)
        if target.shape == (2,):
            target = np.broadcast_to(target, (n, 2))
        if target.shape != (n, 2) or not np.all(np.isfinite(target)):
            raise ValueError(f"options['target'] must be finite (y, x) of shape (2,) or ({n}, 2), got {target!r}")
        norm = np.hypot(target[:, 0], target[:, 1])
        if self.region == "segment":
            if np.any(norm < 1e-6):
                raise ValueError(
                    f"options['target'] must be a non-zero (y, x) bearing for region='segment', got {target.tolist()}"
                )
            return target / norm[:, None]
        reach = 1.0 - self.target_radius
        if np.any(norm > reach + 1e-9):
            raise ValueError(
                f"options['target'] must lie within {reach:.3f} pan radii of the centre "
                f"(1 - target_radius) so the disk fits in the pan, got {target.tolist()}"
            )
        return target

    def _draw_goals(self, sim, env_ids, rngs, options):
        reach = 1.0 - self.target_radius
        n = len(env_ids)
        target = self._target_option(options, n)
        if target is None:
            heights = sim.heights[env_ids]
            total = np.maximum(heights.sum(axis=(1, 2)), 1e-300)
            target = np.empty((n, 2))
            for k, rng in enumerate(rngs):
                target[k] = self._draw_target(heights[k], total[k], rng, reach)
        self.target[env_ids] = target
        dist, region = self._regions(target)
        self.weights[env_ids, W_DISTANCE] = dist * self.inside
        self.goal_channel[env_ids] = region
        self.goal_state[env_ids] = target

    def draw_overlay(self, renderer: Any, image: np.ndarray, sim: Any, index: int) -> None:
        """The goal's outline: the segment's chord, or the disk's rim."""
        if self.region == "disk":
            renderer.draw_ring(image, self.target[index], self.target_radius)
        else:
            renderer.draw_chord(image, self.target[index], self.chord)
