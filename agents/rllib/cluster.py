"""Where RLlib runs: Ray kept on the loopback address, the runtime_env that lets its workers
import this checkout, and what each EnvRunner sampled (`env_runner_report`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from .checks import require_ray
from .envs import runner_env_of

LOOPBACK_HOSTS = ("127.0.0.1", "localhost")


def use_loopback_only() -> None:
    """Keep this process's Ray, and every process it starts, on 127.0.0.1.

    Ray replaces 127.0.0.1 with the machine's routable address (its "node IP") unless it
    runs as on a laptop, without clusters (RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0); a local Ray,
    or a stand-in cluster of several nodes on one machine, needs no other address. Call it
    before ray.init (the variable reaches the workers through the environment; the constant
    is read when Ray looks up its node IP)."""
    require_ray()
    from ray._private import ray_constants

    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False


def worker_runtime_env(ship_code: bool = False) -> dict:
    """Ray's runtime_env that lets its workers import this checkout: its root on PYTHONPATH,
    or (`ship_code`) granular_env/ and agents/ uploaded to the cluster."""
    root = Path(__file__).resolve().parents[2]
    if ship_code:
        return {"py_modules": [str(root / "granular_env"), str(root / "agents")]}
    path = os.pathsep.join(p for p in (str(root), os.environ.get("PYTHONPATH")) if p)
    return {"env_vars": {"PYTHONPATH": path}}


def env_runner_report(algo: Any) -> list[dict]:
    """Per remote EnvRunner (or the local one when there are none): the node it runs on, its
    env's class, pans per env and per simulator, each pan's steps since its reset, the
    batched step() calls its env took (each advances every pan in one compiled step) and
    the env steps they made (batched steps x pans)."""

    def probe(runner: Any) -> dict:
        import ray

        env = runner.env.unwrapped
        batched = int(runner_env_of(runner.env).batched_steps)
        return {
            "node_id": ray.get_runtime_context().get_node_id(),
            "env_class": type(env).__name__,
            "num_envs": int(env.num_envs),
            "simulator_pans": int(env.sim.num_envs),
            "simulators": 1 if hasattr(env, "sim") and not hasattr(env, "envs") else 0,
            "steps_since_reset": env.core.elapsed.tolist(),
            "batched_steps": batched,
            "env_steps_sampled": batched * int(env.num_envs),
        }

    return foreach_sampling_runner(algo, probe)


def foreach_sampling_runner(algo: Any, fn: Any) -> list:
    """fn(runner) on each remote EnvRunner of `algo`, or on the local one when there are none
    (it samples then): one result per runner."""
    group = algo.env_runner_group
    return list(group.foreach_env_runner(fn, local_env_runner=group.num_remote_env_runners() == 0))


def sampling_runner_count(algo: Any) -> int:
    """How many EnvRunners of `algo` sample: its remote ones, or the local one when there are none."""
    return algo.env_runner_group.num_remote_env_runners() or 1
