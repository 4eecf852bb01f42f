"""Domain randomisation: the material of each reset drawn around its preset by seeded factors."""

from __future__ import annotations

import math

import numpy as np

from .materials import Material

# Each factor multiplies the preset value, drawn uniformly (tuned).
RANDOMISATION_RANGES = {
    "angle_of_repose": (0.85, 1.15),
    "static_friction": (0.8, 1.2),  # kinetic friction keeps its ratio to static
    "collapse_speed": (0.7, 1.3),  # then clipped to (0, 1]
}
MAX_REPOSE = math.radians(80.0)  # a drawn angle of repose is clipped here


def randomised_material(base: Material, rng: np.random.Generator) -> Material:
    """`base` with repose, friction and collapse speed scaled by seeded random factors."""
    lo, hi = RANDOMISATION_RANGES["angle_of_repose"]
    repose = min(base.angle_of_repose * rng.uniform(lo, hi), MAX_REPOSE)
    lo, hi = RANDOMISATION_RANGES["static_friction"]
    friction_scale = rng.uniform(lo, hi)
    lo, hi = RANDOMISATION_RANGES["collapse_speed"]
    speed = min(base.collapse_speed * rng.uniform(lo, hi), 1.0)
    return base.replace(
        name=f"{base.name}~",
        angle_of_repose=repose,
        static_friction=base.static_friction * friction_scale,
        kinetic_friction=base.kinetic_friction * friction_scale,
        collapse_speed=speed,
    )
