"""Regenerate the golden fixtures: tests/data/golden_trajectory.npz, a stored PanSimulator run
that pins the simulator's behaviour, and tests/data/golden_envs.npz, a stored run of each
registered task env (tests/test_golden.py replays both and compares).

    PYTHONPATH=$PWD python scripts/make_golden.py [--only simulator|envs]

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
totals; every 20th step the height field, the tracer field and the flow's rolling layer; the
last step the flow's face velocities.

The envs' scenario: each of granular_env/{Gather,Spread,Toss,Serve}-v1 made by gym.make with
its registered defaults (Serve has its plate), reset with seed ENV_SEED + its index, then
ENV_STEPS control steps of one fixed seeded action sequence (`env_actions`: rates held for
ENV_HOLD steps, some zero; the flick entry below the 0.5 threshold mostly, above it at
ENV_FLICKS, one of them while the rice of the one before is still in the air), reset (without
a seed: the env's own generator goes on) whenever an episode ends. Every step records the
observation's state, the reward, terminated, truncated, is_success, info's reward terms and
volumes; every ENV_EVERY-th step the observation's grid; every reset its observation.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

from granular_env import ENV_IDS, Pan, PanSimulator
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

ENV_SEED = 20251215
ENV_STEPS = 320  # past Gather's and Spread's 300-step limit and Toss's 150 twice: each resets
ENV_EVERY = 20  # steps between stored grids
ENV_HOLD = 10  # steps an action's rates are held
ENV_FLICKS = {30: 0.8, 33: 1.0, 95: 0.6, 170: 1.0, 250: 0.75, 305: 0.9}  # step: a[2]; 33 is mid-flight
ENV_FIXTURE = FIXTURE.with_name("golden_envs.npz")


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
    return PanSimulator(
        Pan.round(RADIUS),
        MATERIAL,
        seed=SEED,
        collapse=RUNS[transport],
        surface="cone",
        params=PARAMS,
        track_tracer=True,
        transport=transport,
    )


def trajectory(transport: str, initial: np.ndarray, rates: np.ndarray, flicks: np.ndarray) -> dict[str, np.ndarray]:
    """Run the scenario from `initial` heights; the recorded arrays, named for the fixture."""
    sim = simulator(transport)
    sim.reset(heights=initial)
    keys = ("volumes", "pose", "velocity", "tracer_totals", "heights", "tracer", "rolling")
    record: dict[str, list] = {k: [] for k in keys}
    for k in range(len(rates)):
        sim.step(rates[k][None], flicks[k : k + 1])
        volumes = sim.volumes()
        record["volumes"].append([volumes[key][0] for key in sorted(VOLUME_KEYS)])
        record["pose"].append(sim.pose[0].copy())
        record["velocity"].append(sim.velocity[0].copy())
        totals = sim.tracer_totals()
        record["tracer_totals"].append([totals[key][0] for key in sorted(TRACER_KEYS)])
        if (k + 1) % EVERY == 0:
            record["heights"].append(sim.heights[0].copy())
            record["tracer"].append(sim.tracer[0].copy())
            record["rolling"].append(sim.flow_rolling[0].copy())
    out = {f"{transport}_{key}": np.array(value) for key, value in record.items()}
    out[f"{transport}_flow_velocity"] = sim.flow_velocity[0].copy()
    return out


def golden() -> dict[str, np.ndarray]:
    """The whole fixture: the scenario's inputs and both runs."""
    rates, flicks = actions()
    initial = simulator("flow").heights[0].copy()  # the seeded pour (the same for either transport)
    data = {
        "rates": rates,
        "flicks": flicks,
        "initial": initial,
        "volume_keys": np.array(sorted(VOLUME_KEYS)),
        "tracer_keys": np.array(sorted(TRACER_KEYS)),
    }
    for transport in RUNS:
        data.update(trajectory(transport, initial, rates, flicks))
    return data


def env_actions(seed: int = ENV_SEED) -> np.ndarray:
    """(ENV_STEPS, 3) float32 actions: pitch and roll rates in [-1, 1] held for ENV_HOLD steps
    (a quarter of the spells still), and a flick entry in [0, 0.45] (below the threshold: no
    flick) except at ENV_FLICKS."""
    rng = np.random.default_rng(seed)
    n = math.ceil(ENV_STEPS / ENV_HOLD)
    held = rng.uniform(-1.0, 1.0, (n, 2))
    held[rng.random(n) < 0.25] = 0.0
    actions = np.zeros((ENV_STEPS, 3), dtype=np.float32)
    actions[:, :2] = np.repeat(held, ENV_HOLD, axis=0)[:ENV_STEPS]
    actions[:, 2] = rng.uniform(0.0, 0.45, ENV_STEPS) * (rng.random(ENV_STEPS) < 0.3)
    for step, value in ENV_FLICKS.items():
        actions[step, 2] = value
    return actions


def task_name(env_id: str) -> str:
    """The fixture's key prefix for an env id: "granular_env/Gather-v1" -> "gather"."""
    return env_id.split("/")[1].split("-")[0].lower()


def env_trajectory(env_id: str, seed: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    """Run one env through `actions` from a reset with `seed`; the recorded arrays, named by
    the task (the env id's name, lower case) for the fixture."""
    env = gym.make(env_id)
    try:
        obs, info = env.reset(seed=seed)
        term_keys = list(info["reward_terms"])
        volume_keys = sorted(info["volumes"])
        record: dict[str, list] = {
            k: []
            for k in (
                "state",
                "grid",
                "reward",
                "terminated",
                "truncated",
                "success",
                "terms",
                "volumes",
                "reset_state",
                "reset_grid",
                "reset_steps",
            )
        }

        def on_reset(obs: dict, step: int) -> None:
            record["reset_state"].append(obs["state"].copy())
            record["reset_grid"].append(obs["grid"].copy())
            record["reset_steps"].append(step)

        on_reset(obs, 0)
        for k, action in enumerate(actions):
            obs, reward, terminated, truncated, info = env.step(action)
            record["state"].append(obs["state"].copy())
            if (k + 1) % ENV_EVERY == 0:
                record["grid"].append(obs["grid"].copy())
            record["reward"].append(reward)
            record["terminated"].append(terminated)
            record["truncated"].append(truncated)
            record["success"].append(info["is_success"])
            record["terms"].append([info["reward_terms"][key] for key in term_keys])
            record["volumes"].append([info["volumes"][key] for key in volume_keys])
            if terminated or truncated:
                obs, info = env.reset()
                on_reset(obs, k + 1)
    finally:
        env.close()
    name = task_name(env_id)
    out = {f"{name}_{key}": np.array(value) for key, value in record.items()}
    out[f"{name}_term_keys"] = np.array(term_keys)
    out[f"{name}_volume_keys"] = np.array(volume_keys)
    return out


def golden_envs() -> dict[str, np.ndarray]:
    """The envs' fixture: the action sequence, the seeds and one run per registered task."""
    actions = env_actions()
    env_ids = sorted(ENV_IDS.values())
    data: dict[str, np.ndarray] = {
        "actions": actions,
        "env_ids": np.array(env_ids),
        "seeds": ENV_SEED + np.arange(len(env_ids)),
    }
    for i, env_id in enumerate(env_ids):
        data.update(env_trajectory(env_id, ENV_SEED + i, actions))
    return data


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only", choices=("simulator", "envs"), default=None, help="regenerate one fixture only (default: both)"
    )
    parser.add_argument("--out-dir", type=Path, default=FIXTURE.parent)
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    if args.only in (None, "simulator"):
        data = golden()
        spilled = data["volume_keys"].tolist().index("spilled")
        write(
            args.out_dir / FIXTURE.name,
            data,
            "spilled " + ", ".join(f"{t} {data[f'{t}_volumes'][-1][spilled]:.3g} m^3" for t in RUNS),
        )
    if args.only in (None, "envs"):
        data = golden_envs()
        write(
            args.out_dir / ENV_FIXTURE.name,
            data,
            "resets at "
            + ", ".join(
                f"{env_id} {data[task_name(env_id) + '_reset_steps'][1:].tolist()}"
                for env_id in data["env_ids"].tolist()
            ),
        )


def write(path: Path, data: dict[str, np.ndarray], summary: str) -> None:
    np.savez_compressed(path, **data)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB); {summary}")


if __name__ == "__main__":
    main()
