"""A scripted simulator demo: pour, tilt until the rice slides and piles, level, spill.

Prints the volumes once per simulated second and saves the height field before and after
as a picture (runs/sim_demo.png). No learning involved: this shows the physics alone.

    python scripts/sim_demo.py [--out runs/sim_demo.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from granular_env import MATERIALS, Pan, PanSimulator


def schedule(t: float, max_rate: float) -> np.ndarray:
    """Pitch towards +y for 1 s, hold, level; then roll hard towards +x until it spills."""
    if t < 0.5:
        return np.array([0.8, 0.0])  # tilt past the friction angle
    if t < 2.0:
        return np.zeros(2)  # slide and pile against the far wall
    if t < 2.5:
        return np.array([-0.8, 0.0])  # level: friction stops the body
    if t < 4.0:
        return np.zeros(2)  # the heap collapses to its angle of repose
    if t < 4.5:
        return np.array([0.0, max_rate])  # roll to the max tilt: rice pours over the +x rim
    return np.zeros(2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/sim_demo.png"))
    parser.add_argument("--seconds", type=float, default=6.0)
    args = parser.parse_args()
    if not 0 <= args.seconds < float("inf"):
        parser.error(f"--seconds must be a finite number of seconds >= 0, got {args.seconds}")

    pan = Pan.round(10)
    sim = PanSimulator(pan, MATERIALS["fried_rice"], seed=0)
    sim.reset(volume=6e-4)
    before = sim.heights[0].copy()
    steps_per_second = round(1 / sim.dt)
    print(f"{pan}, {sim.material.name}, dt = {sim.dt:.5f} s")
    print(" t (s) | pitch, roll (deg) | pan (mL) | spilled (mL) | total (mL)")
    for step in range(int(args.seconds * steps_per_second) + 1):
        if step % steps_per_second == 0:
            v = sim.volumes()
            pitch, roll = np.degrees(sim.pose[0])
            print(f" {step * sim.dt:5.1f} | {pitch:6.1f}, {roll:6.1f}    | {v['pan'][0] * 1e6:8.1f} | "
                  f"{v['spilled'][0] * 1e6:12.1f} | {v['total'][0] * 1e6:10.4f}")
        sim.step(schedule(step * sim.dt, sim.sim_params.max_tilt_rate)[None])
    save_picture(pan, before, sim.heights[0], args.out)
    print(f"saved {args.out}")


def save_picture(pan: Pan, before: np.ndarray, after: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    top = max(before.max(), after.max()) * 100
    fig, axes = plt.subplots(1, 2, figsize=(8, 4), constrained_layout=True)
    for ax, field, title in zip(axes, (before, after), ("poured", "after tilting and spilling")):
        shown = np.where(pan.inside, field * 100, np.nan)
        image = ax.imshow(shown, origin="lower", cmap="YlOrBr", vmin=0, vmax=top)
        ax.set_title(title)
        ax.set_xlabel("x (cells)  roll +")
        ax.set_ylabel("y (cells)  pitch +")
    fig.colorbar(image, ax=axes, label="rice height (cm)", shrink=0.8)
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
