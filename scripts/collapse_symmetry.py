"""Figures for the collapse's symmetry (issue 11, item 3): a symmetric column on a level pan,
its centre-of-mass shift and its deposit against its quarter turns and mirror images, and the
largest one-step jump of the centre of mass of stew on a tilted pan.

    PYTHONPATH=$PWD python scripts/collapse_symmetry.py
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from granular_env import MATERIALS, Pan, PanSimulator
from granular_env.sim.params import SimParams


def column(pan: Pan, radius_cells: float, height: float) -> np.ndarray:
    """A disc of `radius_cells` around the pan's centre cell, `height` m tall."""
    ys, xs = np.indices(pan.shape)
    cx, cy = pan.centre
    return np.where((np.hypot(xs - cx, ys - cy) <= radius_cells) & pan.inside, height, 0.0)


def asymmetry(h: np.ndarray) -> float:
    """The largest relative L1 between h and its 3 quarter turns and 4 mirror images."""
    images = [np.rot90(h, k) for k in (1, 2, 3)] + [h[::-1], h[:, ::-1], h.T, np.rot90(h, 2).T]
    return max(np.abs(h - g).sum() / h.sum() for g in images)


def collapse_column(material: str, aspect: float, collapse="proposed", surface="cone", radius=21,
                    r0=4.0, dt=1 / 120, seconds=3.0):
    pan = Pan.round(radius)
    sim = PanSimulator(pan, material, collapse=collapse, surface=surface, params=SimParams(sim_dt=dt))
    sim.reset(heights=column(pan, r0, aspect * r0 * pan.cell))
    start = sim.centre_of_mass()[0].copy()
    for _ in range(int(round(seconds / dt))):
        sim.step(np.zeros((1, 2)))
    shift = np.hypot(*(sim.centre_of_mass()[0] - start)) / pan.cell
    return shift, asymmetry(sim.heights[0])


def gravity_bound(dt: float, height: float, g: float = 9.81) -> float:
    """The farthest gravity moves rice in dt from a fall of `height`: 1/2 g dt^2 + sqrt(2 g H) dt."""
    return 0.5 * g * dt * dt + math.sqrt(2 * g * height) * dt


def largest_jump(material: str, pitch_deg: float, dt=1 / 120, seconds=2.0, radius=13, seed=0, heights=None):
    """The largest one-step move of the centre of mass (m) of a default pour (or `heights`)
    held at a tilt, and the bound for its tallest column. The body's friction is raised so
    that it cannot slide: only the collapse moves rice."""
    pan = Pan.round(radius)
    held = MATERIALS[material].replace(static_friction=10.0, kinetic_friction=10.0)
    sim = PanSimulator(pan, held, seed=seed, params=SimParams(sim_dt=dt))
    sim.reset(heights=heights, pose=(math.radians(pitch_deg), 0.0))
    previous = sim.centre_of_mass()[0].copy()
    bound = gravity_bound(dt, sim.heights[0].max())
    worst = 0.0
    for _ in range(int(round(seconds / dt))):
        sim.step(np.zeros((1, 2)))
        com = sim.centre_of_mass()[0]
        worst = max(worst, float(np.hypot(*(com - previous))))
        previous = com.copy()
    return worst, bound


def main(argv: list[str] | None = None) -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    print("symmetric column on a level round(21) pan, R0 = 4 cells, 3 s at 1/120 s")
    print(f"{'material':<11} {'collapse':<9} {'surface':<9} {'a':>3} {'COM shift (cells)':>18} {'asymmetry':>10}")
    for material in MATERIALS:
        for collapse, surface in (("proposed", "cone"), ("proposed", "gaussian"), ("legacy", "cone")):
            for aspect in (1, 2, 4):
                shift, asym = collapse_column(material, aspect, collapse, surface)
                print(f"{material:<11} {collapse:<9} {surface:<9} {aspect:>3} {shift:>18.3f} {asym:>10.3f}")
    print("\nlargest one-step COM move by the collapse alone (no sliding) on a tilted round(13) pan:")
    print("default pours (seeds 0-3) and a column (R0 = 3 cells, a = 2)")
    pan = Pan.round(13)
    tower = column(pan, 3.0, 6 * pan.cell)
    for material in MATERIALS:
        for pitch in (8.0, 15.0, 25.0):
            for dt in (1 / 120, 1 / 30):
                jumps = [largest_jump(material, pitch, dt, seed=s) for s in range(4)]
                jumps.append(largest_jump(material, pitch, dt, heights=tower))
                worst = max(j for j, _ in jumps)
                ratio = max(j / b for j, b in jumps)
                print(f"{material:<11} pitch {pitch:4.0f} deg dt 1/{round(1 / dt):<4d} jump {100 * worst:6.2f} cm"
                      f"  jump / gravity bound {ratio:5.2f}")


if __name__ == "__main__":
    main()
