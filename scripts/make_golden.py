"""Regenerate tests/data/golden_trajectory.npz: a stored PanSimulator run that pins the
simulator's behaviour (tests/test_golden.py replays it and compares).

    PYTHONPATH=$PWD python scripts/make_golden.py

Run it ONLY when a change of behaviour is intended (a new scheme, a retuned parameter, a fixed
bug), and say so in the commit that carries the new fixture: a refactor or a speed-up that
claims to keep the behaviour must pass tests/test_golden.py against the old fixture instead.

The scenario: one round pan of fried rice, a seeded pour, 240 steps of 1/120 s (2 s) of random
tilt rates (held for 12 steps each, some zero, up to the max rate, so the pan reaches the max
tilt and spills) and three flicks, run once with transport="flow" and once with
transport="rigid". Everything that selects the behaviour is named here (transport, collapse,
surface, sim_dt, the tracer), so a change of the simulator's or the envs' defaults does not
change the scenario. Every step records the volumes (pan, airborne, spilled, ...), the pose,
the velocity row (the rigid body's bulk velocity; the flow's mean velocity) and the tracer's
totals; every 20th step the height field and the tracer field; the last step the flow's face
velocities.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from granular_env import Pan, PanSimulator
from granular_env.sim.params import SimParams

SEED = 20240611
RADIUS = 10  # Pan.round(10): 23 x 23 cells, 317 of them in the pan
MATERIAL = "fried_rice"
STEPS = 240
EVERY = 20  # steps between stored height fields
HOLD = 12  # steps a tilt rate is held
FLICKS = {40: 0.6, 110: 1.0, 190: 0.35}  # step: strength
# transport -> the collapse it runs with (named, not left to the simulator's default)
RUNS = {"flow": "none", "rigid": "proposed"}
PARAMS = SimParams(sim_dt=1.0 / 120.0)
# the per-step read-outs, in this (sorted) order in the fixture's rows
VOLUME_KEYS = ("pan", "airborne", "spilled", "plate", "total", "initial", "launched", "landed")
TRACER_KEYS = ("pan", "airborne", "spilled", "plate", "total", "initial", "added")
FIXTURE = Path(__file__).resolve().parent.parent / "tests" / "data" / "golden_trajectory.npz"


def actions(seed: int = SEED) -> tuple[np.ndarray, np.ndarray]:
    """(rates (STEPS, 2) rad/s, flicks (STEPS,)): the scenario's fixed commands."""
    rng = np.random.default_rng(seed)
    n = math.ceil(STEPS / HOLD)
    held = rng.uniform(-1.0, 1.0, (n, 2)) * PARAMS.max_tilt_rate
    held[rng.random(n) < 0.25] = 0.0  # some still spells: the rice settles, the flow stops
    rates = np.repeat(held, HOLD, axis=0)[:STEPS]
    flicks = np.zeros(STEPS)
    for step, strength in FLICKS.items():
        flicks[step] = strength
    return rates, flicks


def simulator(transport: str) -> PanSimulator:
    return PanSimulator(Pan.round(RADIUS), MATERIAL, seed=SEED, collapse=RUNS[transport], surface="cone",
                        params=PARAMS, track_tracer=True, transport=transport)


def trajectory(transport: str, initial: np.ndarray, rates: np.ndarray, flicks: np.ndarray) -> dict[str, np.ndarray]:
    """Run the scenario from `initial` heights; the recorded arrays, named for the fixture."""
    sim = simulator(transport)
    sim.reset(heights=initial)
    record: dict[str, list] = {k: [] for k in ("volumes", "pose", "velocity", "tracer_totals", "heights", "tracer")}
    for k in range(len(rates)):
        sim.step(rates[k][None], flicks[k:k + 1])
        volumes = sim.volumes()
        record["volumes"].append([volumes[key][0] for key in sorted(VOLUME_KEYS)])
        record["pose"].append(sim.pose[0].copy())
        record["velocity"].append(sim.velocity[0].copy())
        totals = sim.tracer_totals()
        record["tracer_totals"].append([totals[key][0] for key in sorted(TRACER_KEYS)])
        if (k + 1) % EVERY == 0:
            record["heights"].append(sim.heights[0].copy())
            record["tracer"].append(sim.tracer[0].copy())
    out = {f"{transport}_{key}": np.array(value) for key, value in record.items()}
    out[f"{transport}_flow_velocity"] = sim.flow_velocity[0].copy()
    return out


def golden() -> dict[str, np.ndarray]:
    """The whole fixture: the scenario's inputs and both runs."""
    rates, flicks = actions()
    initial = simulator("flow").heights[0].copy()  # the seeded pour (the same for either transport)
    data = {"rates": rates, "flicks": flicks, "initial": initial,
            "volume_keys": np.array(sorted(VOLUME_KEYS)), "tracer_keys": np.array(sorted(TRACER_KEYS))}
    for transport in RUNS:
        data.update(trajectory(transport, initial, rates, flicks))
    return data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=FIXTURE)
    args = parser.parse_args()
    data = golden()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **data)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KiB); spilled "
          + ", ".join(f"{t} {data[f'{t}_volumes'][-1][data['volume_keys'].tolist().index('spilled')]:.3g} m^3"
                      for t in RUNS))


if __name__ == "__main__":
    main()
