"""Plot the transports against physics: kept volume against tilt (flow, rigid, the liquid
bound) and column-collapse runout against Lube et al.'s law; writes PNGs to docs/.

    .venv/bin/python scripts/plot_physics.py [--out docs]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from granular_env import Pan, PanSimulator, SimParams  # noqa: E402

TILTS_DEG = np.arange(10, 41, 2.5)


POUR = 6e-4  # m^3, a generous two servings: more than a liquid keeps past 20 deg


def kept_after_hold(transport: str, pan: Pan, material: str, seconds: float = 10.0) -> np.ndarray:
    """m^3 kept by each tilt of TILTS_DEG: a pour of POUR, pitched at 0.5 rad/s, held."""
    tilts = np.radians(TILTS_DEG)
    dt = 1 / 30
    sim = PanSimulator(pan, material, num_envs=len(tilts), seed=0, transport=transport,
                       params=SimParams(sim_dt=dt))
    sim.reset(volume=POUR)
    for _ in range(int(round((tilts.max() / 0.5 + seconds) / dt))):
        rates = np.zeros((len(tilts), 2))
        rates[:, 0] = np.clip((tilts - sim.pose[:, 0]) / dt, 0.0, 0.5)
        sim.step(rates)
    return sim.volumes()["pan"]


def runout(material: str, aspect: float, radius_cells: int = 8, cell: float = 0.01) -> float:
    """(R_inf - R0) / R0 of a column of aspect ratio `aspect` on a level pan (flow)."""
    r = int(math.ceil(radius_cells * (2.0 + 1.6 * math.sqrt(aspect))))
    pan = Pan.round(r, diameter=(2 * r + 1) * cell)
    sim = PanSimulator(pan, material, transport="flow")
    yy, xx = np.indices(pan.shape)
    cx, cy = pan.centre
    dist = np.hypot(yy - cy, xx - cx)
    column = np.where(pan.inside & (dist <= radius_cells), aspect * radius_cells * cell, 0.0)
    sim.reset(heights=column)
    for _ in range(600):
        sim.step(np.zeros((1, 2)))
    r0 = math.sqrt(np.count_nonzero(column) / math.pi) * cell
    h = sim.heights[0].ravel()
    order = np.argsort(dist.ravel(), kind="stable")
    held = np.cumsum(h[order])
    r_inf = dist.ravel()[order][np.searchsorted(held, 0.99 * held[-1])] * cell
    return (r_inf - r0) / r0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs"))
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args.out.mkdir(parents=True, exist_ok=True)
    pan = Pan.round(13)
    fig, ax = plt.subplots(figsize=(6, 4))
    bound = [pan.liquid_bound(math.radians(t), 0.0) * 1e6 for t in TILTS_DEG]
    ax.plot(TILTS_DEG, bound, "k--", label="liquid bound")
    ax.axhline(POUR * 1e6, color="grey", lw=0.8, label="poured")
    for transport, style in (("flow", "o-"), ("rigid", "s-")):
        kept = kept_after_hold(transport, pan, "fried_rice") * 1e6
        ax.plot(TILTS_DEG, kept, style, label=f'transport="{transport}"')
    ax.set_xlabel("tilt (deg), held 10 s")
    ax.set_ylabel("fried rice kept (mL)")
    ax.set_title(f"26 cm pan (r=13), {POUR * 1e6:.0f} mL of fried rice")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "hold_vs_tilt.png", dpi=100)

    fig, ax = plt.subplots(figsize=(6, 4))
    aspects = np.array([0.5, 1.0, 1.5, 2.0, 3.0, 4.0])
    law = np.where(aspects < 1.7, 1.24 * aspects, 1.6 * np.sqrt(aspects))
    ax.plot(aspects, law, "k--", label="Lube et al. 2004")
    for material, style in (("fried_rice", "o-"), ("dry_sand", "s-"), ("stew", "^-")):
        ax.plot(aspects, [runout(material, a) for a in aspects], style, label=material)
    ax.set_xlabel("aspect ratio a = H0 / R0")
    ax.set_ylabel("runout (R_inf - R0) / R0")
    ax.set_title('column collapse on a level pan, transport="flow"')
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "runout.png", dpi=100)
    for name in ("hold_vs_tilt.png", "runout.png"):
        print(args.out / name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
