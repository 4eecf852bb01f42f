"""Frames of the pan (numpy only) and the "human" window (pygame, imported lazily).

The top view texture-maps the height field the way the paper does: a rice colour with a
fixed grain texture, hill-shaded from the heights' gradient (one light from the upper
left), drawn over the steel pan bottom inside the rim (and the plate beside it, when the
simulator has one). It is seen from the handle: the far rim (+y, increasing row index, where
positive pitch slides the rice) is at the top, +x on the right. On top: the task's overlay
(Task.draw_overlay, drawn with the primitives here: Gather's goal outline, the rice on
Serve's plate), and airborne rice as a lighter, translucent layer. A strip below shows the
pan from the side along each tilt axis (pitch on the left, roll on the right) with the rice
profile through the pan centre.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .pan import Pan

PIXELS_PER_CELL = 12
SIDE_STRIP_PX = 72
RICE_RGB = np.array([236.0, 196.0, 112.0])  # fried rice, golden (egg and soy)
AIRBORNE_RGB = np.array([255.0, 232.0, 170.0])
PAN_RGB = np.array([62.0, 64.0, 70.0])  # carbon steel
RIM_RGB = np.array([150.0, 152.0, 158.0])
BACKGROUND_RGB = np.array([28.0, 30.0, 34.0])
TARGET_RGB = np.array([90.0, 210.0, 120.0])
PLATE_RGB = np.array([238.0, 238.0, 232.0])
PLATE_RIM_RGB = np.array([196.0, 196.0, 190.0])
COVER_HEIGHT = 1.5e-3  # m: rice thinner than this is drawn partly transparent
OUTLINE_HALF_WIDTH = 2.4  # px: a goal outline's half-width
PLATE_HEAP_DEPTH = 0.02  # m: the rice on the plate is drawn as a disk of its volume at this depth
# from the upper left of the shown frame (rows are flipped for display, so +y is "up")
LIGHT = np.array([-1.0, 1.0, 1.2]) / np.linalg.norm([-1.0, 1.0, 1.2])


class PanRenderer:
    """Draws frames of one Pan (and optional plate); `show` puts them in a pygame window."""

    def __init__(self, pan: Pan, plate: Any = None, fps: int = 30, pixels_per_cell: int = PIXELS_PER_CELL) -> None:
        self.pan = pan
        self.plate = plate
        self.fps = fps
        self.ppc = int(pixels_per_cell)
        cx, cy = pan.centre
        self.radius_cells = pan.radius / pan.cell
        r_px = (self.radius_cells + 1.2) * self.ppc
        # world box (in cells from the pan centre) covering the pan and the plate
        lo = np.array([-r_px, -r_px]) / self.ppc
        hi = -lo
        if plate is not None:
            reach = (pan.radius + plate.gap + plate.radius) / pan.cell
            pc = np.array([math.cos(plate.angle), math.sin(plate.angle)]) * reach  # (x, y)
            pr = plate.radius / pan.cell + 0.5
            lo = np.minimum(lo, pc - pr)
            hi = np.maximum(hi, pc + pr)
            self._plate_centre = pc
            self._plate_radius = plate.radius / pan.cell
        width = int(math.ceil((hi[0] - lo[0]) * self.ppc))
        height = int(math.ceil((hi[1] - lo[1]) * self.ppc))
        self.top_shape = (height, width)
        py, px = np.indices(self.top_shape, dtype=float)
        # pixel centre -> cell coordinates relative to the pan centre
        self._ux = lo[0] + (px + 0.5) / self.ppc
        self._uy = lo[1] + (py + 0.5) / self.ppc
        rr = np.hypot(self._ux, self._uy)
        self._in_pan = rr <= self.radius_cells + 0.5
        self._rim = (rr > self.radius_cells + 0.5) & (rr <= self.radius_cells + 1.1)
        # bilinear sampling of a (H, W) field at every pixel
        gx = np.clip(self._ux + cx, 0, pan.shape[1] - 1.0001)
        gy = np.clip(self._uy + cy, 0, pan.shape[0] - 1.0001)
        self._x0 = np.floor(gx).astype(int)
        self._y0 = np.floor(gy).astype(int)
        self._wx = gx - self._x0
        self._wy = gy - self._y0
        # fixed grain texture: smoothed noise in [0.85, 1.15] (seeded, so frames are reproducible)
        noise = np.random.default_rng(12345).uniform(-1.0, 1.0, self.top_shape)
        noise = 0.5 * noise + 0.125 * (
            np.roll(noise, 1, 0) + np.roll(noise, -1, 0) + np.roll(noise, 1, 1) + np.roll(noise, -1, 1)
        )
        self._texture = 1.0 + 0.15 * noise / np.abs(noise).max()
        self._base = np.empty((*self.top_shape, 3))
        self._base[:] = BACKGROUND_RGB
        shade = 1.0 - 0.15 * (rr / (self.radius_cells + 1)) ** 2
        self._base[self._in_pan] = PAN_RGB * shade[self._in_pan, None]
        self._base[self._rim] = RIM_RGB
        if plate is not None:
            dp = np.hypot(self._ux - self._plate_centre[0], self._uy - self._plate_centre[1])
            self._plate_mask = dp <= self._plate_radius
            self._plate_dist = dp
            self._base[self._plate_mask] = PLATE_RGB
            self._base[self._plate_mask & (dp > 0.85 * self._plate_radius)] = PLATE_RIM_RGB
        self._window: Any = None  # pygame's window and clock, made on the first show()
        self._clock: Any = None

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        return (self.top_shape[0] + SIDE_STRIP_PX, self.top_shape[1], 3)

    def _sample(self, field: np.ndarray) -> np.ndarray:
        y0, x0, wy, wx = self._y0, self._x0, self._wy, self._wx
        top = field[y0, x0] * (1 - wx) + field[y0, x0 + 1] * wx
        bottom = field[y0 + 1, x0] * (1 - wx) + field[y0 + 1, x0 + 1] * wx
        return top * (1 - wy) + bottom * wy

    def frame(
        self,
        heights: Any,
        pose: Any = (0.0, 0.0),
        airborne: Any = None,
        overlay: Callable[[np.ndarray], None] | None = None,
    ) -> np.ndarray:
        """A uint8 (H, W, 3) frame: `heights` (H, W) m, `pose` (pitch, roll) rad, `airborne`
        (H, W) m or None; `overlay(image)` draws on the top view (as the task's draw_overlay
        does) after the rice, before the airborne rice."""
        heights = np.asarray(heights, dtype=float)
        if heights.shape != self.pan.shape:
            raise ValueError(f"heights must have shape {self.pan.shape}, got {heights.shape}")
        img = self._base.copy()
        h = self._sample(heights) * self._in_pan
        cell_px = self.pan.cell / self.ppc
        dhy, dhx = np.gradient(h, cell_px)
        normal = np.stack([-dhx, -dhy, np.ones_like(h)], axis=-1)
        normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
        light = np.clip(normal @ LIGHT, 0.0, 1.0)
        shade = 0.45 + 0.75 * light  # ambient + diffuse (flat rice: about 0.95)
        depth = 0.85 + 0.15 * np.clip(h / self.pan.wall_height, 0.0, 1.0)  # higher rice slightly brighter
        rice = RICE_RGB * (shade * depth * self._texture)[..., None]
        cover = np.clip(h / COVER_HEIGHT, 0.0, 1.0)[..., None]
        img = img * (1 - cover) + rice * cover
        if overlay is not None:
            overlay(img)
        if airborne is not None:
            a = self._sample(np.asarray(airborne, dtype=float))
            alpha = 0.8 * np.clip(a / COVER_HEIGHT, 0.0, 1.0)[..., None]
            img = img * (1 - alpha) + AIRBORNE_RGB * self._texture[..., None] * alpha
        # Seen from the handle: the far rim (+y, where positive pitch slides the rice) at the top.
        img = img[::-1]
        strip = self._side_view(heights, pose, img.shape[1])
        return np.clip(np.concatenate([img, strip], axis=0), 0, 255).astype(np.uint8)

    def _side_view(self, heights, pose, width) -> np.ndarray:
        """Two small profiles: along y (tilted by pitch) and along x (tilted by roll)."""
        strip = np.empty((SIDE_STRIP_PX, width, 3))
        strip[:] = BACKGROUND_RGB * 0.8
        cx, cy = self.pan.centre
        profiles = (heights[:, int(round(cx))], heights[int(round(cy)), :])
        half = width // 2
        for k, (profile, angle) in enumerate(zip(profiles, pose)):
            self._draw_profile(strip[:, k * half : (k + 1) * half], profile, float(angle))
        return strip

    def _draw_profile(self, panel, profile, angle):
        ph, pw = panel.shape[:2]
        n = len(profile)
        scale = 0.8 * pw / n  # px per cell along the bottom
        ys, xs = np.indices((ph, pw), dtype=float)
        # rotate pixel offsets from the panel centre into the pan frame (u along the bottom,
        # v up from it); positive tilt lowers the far (+u) end, drawn on the right
        ox, oy = xs - pw / 2, (ph * 0.62) - ys
        c, s = math.cos(angle), math.sin(angle)
        u = (ox * c - oy * s) / scale
        v = (ox * s + oy * c) / scale
        idx = np.clip(np.round(u + (n - 1) / 2).astype(int), 0, n - 1)
        height_cells = profile[idx] / self.pan.cell
        span = self.radius_cells + 0.5
        within = np.abs(u) <= span
        rice = within & (v >= 0) & (v <= height_cells)
        bottom = within & (v < 0) & (v > -0.5)
        wall_cells = self.pan.wall_height / self.pan.cell
        wall = (np.abs(np.abs(u) - span - 0.25) <= 0.25) & (v > -0.5) & (v <= wall_cells)
        panel[rice] = RICE_RGB
        panel[bottom | wall] = RIM_RGB

    def frame_from_sim(self, sim: Any, index: int, task: Any = None) -> np.ndarray:
        """The frame of pan `index` of a PanSimulator, with the overlay of `task` (a Task) if given."""
        airborne = getattr(sim, "airborne_heights", None)
        overlay = None if task is None else functools.partial(task.draw_overlay, self, sim=sim, index=index)
        return self.frame(
            sim.heights[index], sim.pose[index], None if airborne is None else airborne[index], overlay=overlay
        )

    # --- overlay primitives (the tasks' draw_overlay), on the top view before its flip -------
    def draw_ring(self, image: np.ndarray, centre: Any, radius: float) -> None:
        """The outline of the disk of `radius` pan radii around `centre` (y, x) pan radii."""
        ty, tx = centre[0] * self.radius_cells, centre[1] * self.radius_cells
        dist = np.hypot(self._ux - tx, self._uy - ty)
        ring = np.abs(dist - radius * self.radius_cells) <= OUTLINE_HALF_WIDTH / self.ppc
        image[ring & self._in_pan] = TARGET_RGB

    def draw_chord(self, image: np.ndarray, bearing: Any, distance: float) -> None:
        """The chord `distance` pan radii from the centre across the unit `bearing` (y, x)."""
        along = self._ux * bearing[1] + self._uy * bearing[0]
        line = np.abs(along - distance * self.radius_cells) <= OUTLINE_HALF_WIDTH / self.ppc
        image[line & self._in_pan] = TARGET_RGB

    def draw_plate_heap(self, image: np.ndarray, volume: float) -> None:
        """`volume` m^3 of rice as a heap on the plate (none without a plate or rice)."""
        if self.plate is None or volume <= 0:
            return
        heap_r = min(self._plate_radius * 0.8, math.sqrt(volume / (math.pi * PLATE_HEAP_DEPTH)) / self.pan.cell)
        heap = self._plate_dist <= heap_r
        image[heap] = RICE_RGB * self._texture[heap, None] * 0.95

    # --- human window --------------------------------------------------------------------
    def show(self, frame: np.ndarray) -> None:
        """Blit `frame` to a pygame window (opened on first call) and keep `fps`."""
        try:
            import pygame
        except ImportError as err:  # pragma: no cover - depends on the environment
            raise ImportError(
                'render_mode="human" needs pygame: pip install "granular-env[render]" (or pygame>=2.5)'
            ) from err
        if self._window is None:
            pygame.init()
            pygame.display.init()
            pygame.display.set_caption("granular-env")
            self._window = pygame.display.set_mode((frame.shape[1], frame.shape[0]))
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._window.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self.fps)

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
            pygame.quit()
            self._window = None
