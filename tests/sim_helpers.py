"""Helpers for the simulator tests: tilting and settling a pan and measuring its surface."""

import math

import numpy as np


def ramp_rates(sim, target, axis, max_rate, rates):
    """rates[:, axis] = the tilt rates that bring each pan's pose on `axis` to `target` (rad,
    scalar or per pan) at no more than `max_rate` rad/s, reaching it exactly in the last step;
    returns `rates` ((num_envs, 2), the other axis untouched)."""
    rates[:, axis] = np.clip((target - sim.pose[:, axis]) / sim.dt, -max_rate, max_rate)
    return rates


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


def pour_onto(sim, cell, volume, env=0):
    """Add `volume` m^3 of rice onto `cell` (y, x) of pan `env` between steps, as a pour
    does: its height rises, the volume it started with rises with it (so the conservation
    read-outs still balance), and a pan at rest is woken to move it."""
    sim.heights[env][cell] += volume / sim.pan.cell**2
    sim.initial_volume[env] += volume
    sim._settled[env] = 0.0


def cone(pan, centre, radius, slope):
    """A cone of `slope` and base `radius` (m) at cell `centre` (y, x), zero outside the pan."""
    yy, xx = np.indices(pan.shape)
    r = np.hypot(yy - centre[0], xx - centre[1]) * pan.cell
    return np.where(pan.inside, np.maximum(slope * (radius - r), 0.0), 0.0)
