"""Helpers for the simulator tests: settling a pan and measuring its surface."""

import math

import numpy as np


def settle(sim, change_fraction, reference_height, limit=5000):
    """Step a level, still pan until no cell changes by more than change_fraction *
    reference_height in a step; return the number of steps (None if it never settles)."""
    rates = np.zeros((sim.num_envs, 2))
    previous = sim.heights.copy()
    for n in range(1, limit + 1):
        sim.step(rates)
        change = np.abs(sim.heights - previous).max()
        if change <= change_fraction * reference_height:
            return n
        previous[...] = sim.heights
    return None


def world_elevation(sim, env=0):
    """World elevation of the rice surface (m) and the cell centres' pan coordinates (m)."""
    pitch, roll = sim.pose[env]
    pan = sim.pan
    ys, xs = np.indices(pan.shape)
    cx, cy = pan.centre
    x = (xs - cx) * pan.cell
    y = (ys - cy) * pan.cell
    e = math.cos(pitch) * math.cos(roll) * sim.heights[env] - math.sin(roll) * math.cos(pitch) * x - math.sin(pitch) * y
    return e, x, y


def liquid_bound_volume(pan, pitch, roll):
    """m^3 a liquid keeps in the pan tilted to (pitch, roll): the volume under the horizontal
    plane through the lowest wall top. The pan is a flat-bottomed prism of wall height
    pan.wall_height over its inside cells (area pan.cell**2 each), the wall standing at its
    wall cells, as the simulator spills (rice above the wall height at a wall cell leaves)."""
    ys, xs = np.indices(pan.shape)
    cx, cy = pan.centre
    x = (xs - cx) * pan.cell
    y = (ys - cy) * pan.cell
    cn = math.cos(pitch) * math.cos(roll)
    bottom = -math.sin(roll) * math.cos(pitch) * x - math.sin(pitch) * y
    level = (bottom + cn * pan.wall_height)[pan.wall].min()
    depth = np.clip((level - bottom[pan.inside]) / cn, 0.0, pan.wall_height)
    return float(depth.sum() * pan.cell**2)
