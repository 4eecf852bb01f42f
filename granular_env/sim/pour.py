"""The default pour: a seeded mound of rice that rests as poured (PanSimulator.reset)."""

from __future__ import annotations

import numpy as np
from numba import njit

from ..pan import Pan

# Default pour: about two servings of fried rice (a serving is about 1 US cup, 240 mL).
DEFAULT_POUR_VOLUME = 5e-4  # m^3
POUR_AMOUNT_RANGE = (0.8, 1.2)  # x DEFAULT_POUR_VOLUME when no volume is given


@njit(cache=True)
def cone_holding(r, target, slope):
    """Heights max(apex - slope r, 0) over the cells at distances r, with the apex found by
    60 bisection steps so that they sum to `target`; then scaled to hold it exactly."""
    lo, hi = 0.0, slope * r.max() + target / r.size
    for _ in range(60):
        apex = 0.5 * (lo + hi)
        total = 0.0
        for i in range(r.size):
            total += max(apex - slope * r[i], 0.0)
        if total < target:
            lo = apex
        else:
            hi = apex
    cone = np.maximum(hi - slope * r, 0.0)
    return cone * (target / cone.sum())


def pour_mound(pan: Pan, rng: np.random.Generator, volume: float, repose_slope: float, cells=None) -> np.ndarray:
    """A poured mound of exactly `volume` m^3: a cone at a random spot whose flank slope, drawn
    between 0.4 and 0.9 of the repose slope, sets its spread; it rests as poured. `cells`:
    `pour_cells(pan)`, when the caller keeps it."""
    ins_y, ins_x, reach = pour_cells(pan) if cells is None else cells
    cx, cy = pan.centre
    angle = rng.uniform(0.0, 2 * np.pi)
    radius = 0.4 * reach * np.sqrt(rng.uniform())
    mx, my = cx + radius * np.cos(angle), cy + radius * np.sin(angle)
    slope = rng.uniform(0.4, 0.9) * repose_slope
    r = np.hypot(ins_x - mx, ins_y - my) * pan.cell
    field = np.zeros(pan.shape)
    field[ins_y, ins_x] = cone_holding(r, volume / pan.cell**2, slope)
    return field


def pour_cells(pan: Pan):
    """The pan's inside cells (row-major) and the farthest one's distance from the centre."""
    ins_y, ins_x = np.nonzero(pan.inside)
    cx, cy = pan.centre
    return ins_y, ins_x, float(np.sqrt((ins_x - cx) ** 2 + (ins_y - cy) ** 2).max())
