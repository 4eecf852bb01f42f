"""Ray RLlib (new API stack) on the native vector env: env creators, the network, PPO, a policy wrapper.

RLlib's SingleAgentEnvRunner builds its envs with `gym.make_vec(..., vectorization_mode=
"vector_entry_point")` through a registered creator called with `env_config | {"num_envs":
n}`. `register_envs()` registers one creator per task (`RLLIB_ENV_IDS`) that returns one
PanVectorEnv of n pans: one batched simulator is an EnvRunner's whole batch, and more
EnvRunners (on more nodes) each hold their own. `env_config` carries the PanEnv keyword
arguments (material, randomize_material, task_options, ...).

`GridStateModule` is the SB3 policy's network as an RLModule: the same features extractor
(agents/sb3.py's grid CNN + moments + state MLP) shared by a policy MLP (64, 64, tanh) with a
state-independent log-std (initially -1, as in SB3's PPO here) and a value MLP (64, 64, tanh).

Only this module and the scripts that run it (train_rllib.py, bench_rllib.py, ray_loopback.py) import
ray (the "rllib" extra).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from granular_env import ENV_IDS

RLLIB_ENV_IDS = {task: f"granular_env_rllib/{task}" for task in ENV_IDS}
MODULE_PATH = Path("learner_group") / "learner" / "rl_module" / "default_policy"
PANVECTORENV_KEYS = frozenset({"material", "radius_cells", "collapse", "surface", "params", "pour_volume",
                               "randomize_material", "task_options", "max_episode_steps"})


def _require_ray():
    try:
        import ray  # noqa: F401
        from ray.rllib.algorithms.ppo import PPOConfig  # noqa: F401
    except ImportError as err:  # pragma: no cover - exercised only without the extra
        raise ImportError("agents.rllib needs ray[rllib]: pip install 'granular-env[rllib]'") from err


# --- env creators ------------------------------------------------------------------------
def _runner_env(env: Any) -> Any:
    """`env` (a PanVectorEnv) as an EnvRunner's env: reset(seed=s) with an int seeds pan i
    with s * num_envs + i, and `batched_steps` counts its step() calls.

    RLlib resets each EnvRunner's env with seed = config seed + runner index, and a vector
    env seeds pan i with seed + i, so two runners' pans would share seeds; this keeps every
    pan of every runner distinct. The count shows what each runner sampled (RLlib's own
    lifetime counter is the whole algorithm's)."""
    import gymnasium as gym

    class RunnerEnv(gym.vector.VectorWrapper):
        batched_steps = 0

        def reset(self, *, seed: Any = None, options: dict | None = None) -> Any:
            if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
                seed = [int(seed) * self.num_envs + i for i in range(self.num_envs)]
            return self.env.reset(seed=seed, options=options)

        def step(self, actions: Any) -> Any:
            self.batched_steps += 1
            return self.env.step(actions)

    return RunnerEnv(env)


def make_env_creator(task: str) -> Callable[[dict], Any]:
    """RLlib's env creator for `task`: env_config -> a PanVectorEnv of env_config["num_envs"]
    pans (1 when RLlib asks for a single env), with the other keys passed to PanEnv's options."""
    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")

    def create(env_config: dict) -> Any:
        from granular_env import PanVectorEnv

        config = dict(env_config or {})
        num_envs = config.pop("num_envs", 1)
        unknown = sorted(set(config) - PANVECTORENV_KEYS)
        if unknown:
            raise ValueError(f"env_config: unknown key(s) {unknown}; allowed: num_envs, {sorted(PANVECTORENV_KEYS)}")
        return _runner_env(PanVectorEnv(num_envs, task=task, **config))

    return create


def register_envs() -> dict[str, str]:
    """Register the creators with ray.tune (every Ray worker that builds an env needs them:
    RLlib ships the registry to its actors); returns RLLIB_ENV_IDS."""
    _require_ray()
    from ray.tune.registry import register_env

    for task, name in RLLIB_ENV_IDS.items():
        register_env(name, make_env_creator(task))
    return dict(RLLIB_ENV_IDS)


# --- the network -------------------------------------------------------------------------
_MODULE_CLASS = None


def grid_state_module_class() -> type:
    """The GridStateModule class (built on first use: torch and ray load lazily)."""
    global _MODULE_CLASS
    if _MODULE_CLASS is not None:
        return _MODULE_CLASS
    _require_ray()
    import torch
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.rl_module.apis import ValueFunctionAPI
    from ray.rllib.core.rl_module.torch import TorchRLModule
    from torch import nn

    from agents.sb3 import _features_extractor_class

    def mlp(sizes: list[int]) -> nn.Sequential:
        layers: list[nn.Module] = []
        for k in range(len(sizes) - 1):
            layers.append(nn.Linear(sizes[k], sizes[k + 1]))
            if k < len(sizes) - 2:
                layers.append(nn.Tanh())
        return nn.Sequential(*layers)

    class GridStateModule(TorchRLModule, ValueFunctionAPI):
        """Features (SB3's GridStateExtractor) -> policy mean (+ free log-std) and value.

        model_config: net_arch (64, 64), log_std_init -1.0, extractor (GridStateExtractor's
        keyword arguments)."""

        def setup(self) -> None:
            config = self.model_config or {}
            arch = list(config.get("net_arch", (64, 64)))
            self.encoder = _features_extractor_class()(self.observation_space, **config.get("extractor", {}))
            features = self.encoder.features_dim
            actions = int(np.prod(self.action_space.shape))
            self.pi = mlp([features, *arch, actions])
            self.vf = mlp([features, *arch, 1])
            self.log_std = nn.Parameter(torch.full((actions,), float(config.get("log_std_init", -1.0))))

        def _dist_inputs(self, features: Any) -> Any:
            mean = self.pi(features)
            return torch.cat([mean, self.log_std.expand_as(mean)], dim=-1)

        def _forward(self, batch: dict, **kwargs: Any) -> dict:
            return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(self.encoder(batch[Columns.OBS]))}

        def _forward_train(self, batch: dict, **kwargs: Any) -> dict:
            features = self.encoder(batch[Columns.OBS])
            return {Columns.ACTION_DIST_INPUTS: self._dist_inputs(features), Columns.EMBEDDINGS: features}

        def compute_values(self, batch: dict, embeddings: Any = None) -> Any:
            if embeddings is None:
                embeddings = self.encoder(batch[Columns.OBS])
            return self.vf(embeddings).squeeze(-1)

    _MODULE_CLASS = GridStateModule
    return _MODULE_CLASS


class RLlibPolicy:
    """An RLModule behind the shared Policy interface: act(obs) -> (3,) or (B, 3) actions,
    the distribution's mean (deterministic) clipped to the action space."""

    def __init__(self, module: Any):
        self.module = module

    @classmethod
    def load(cls, checkpoint: str | Path) -> RLlibPolicy:
        """From an Algorithm checkpoint directory (or its RLModule's own directory)."""
        _require_ray()
        from ray.rllib.core.rl_module.rl_module import RLModule

        path = Path(checkpoint).resolve()
        if (path / MODULE_PATH).exists():
            path = path / MODULE_PATH
        if not path.exists():
            raise FileNotFoundError(f"no RLlib checkpoint at {checkpoint}")
        return cls(RLModule.from_checkpoint(path))

    def reset(self, env_ids: Any = None) -> None:
        pass

    def act(self, obs: Any) -> np.ndarray:
        import torch
        from ray.rllib.core.columns import Columns

        if not isinstance(obs, dict) or "grid" not in obs or "state" not in obs:
            raise TypeError("obs must be the env's observation dict with keys 'grid' and 'state'")
        single = np.ndim(obs["state"]) == 1
        batch = {k: torch.as_tensor(np.asarray(v, dtype=np.float32)[None] if single else
                                    np.asarray(v, dtype=np.float32)) for k, v in obs.items()}
        with torch.no_grad():
            inputs = self.module.forward_inference({Columns.OBS: batch})[Columns.ACTION_DIST_INPUTS]
        actions = np.clip(inputs[..., : inputs.shape[-1] // 2].numpy(), -1.0, 1.0).astype(np.float32)
        return actions[0] if single else actions


# --- PPO -----------------------------------------------------------------------------------
def success_callbacks_class() -> type:
    """An RLlibCallback that logs each ended episode's info["is_success"] as "is_success"."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class EpisodeSuccess(RLlibCallback):
        def on_episode_end(self, *, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
            if metrics_logger is not None:
                info = episode.get_infos(-1)
                metrics_logger.log_value("is_success", float(bool(info.get("is_success", False))), reduce="mean",
                                         window=100)

    return EpisodeSuccess


def ppo_config(task: str, *, num_env_runners: int = 1, num_envs_per_env_runner: int = 16, seed: int = 0,
               train_batch_size: int = 1024, minibatch_size: int = 256, num_epochs: int = 5, lr: float = 3e-4,
               gamma: float = 0.98, lambda_: float = 0.95, env_config: dict | None = None,
               model_config: dict | None = None) -> Any:
    """A PPOConfig (new API stack) over the native vector env of `task`.

    Each of `num_env_runners` EnvRunners (0: sample in the driver) holds one PanVectorEnv of
    `num_envs_per_env_runner` pans; the defaults follow agents/sb3.py's PPO (1,024 samples per
    update, minibatches of 256, 5 epochs, lr 3e-4, gamma 0.98, GAE 0.95)."""
    _require_ray()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    for name, value, low in (("num_env_runners", num_env_runners, 0),
                             ("num_envs_per_env_runner", num_envs_per_env_runner, 1),
                             ("train_batch_size", train_batch_size, 1), ("minibatch_size", minibatch_size, 1),
                             ("num_epochs", num_epochs, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    register_envs()
    return (
        PPOConfig()
        .environment(RLLIB_ENV_IDS[task], env_config=dict(env_config or {}))
        .env_runners(num_env_runners=int(num_env_runners), num_envs_per_env_runner=int(num_envs_per_env_runner),
                     gym_env_vectorize_mode="vector_entry_point", num_cpus_per_env_runner=1,
                     rollout_fragment_length="auto")
        .training(train_batch_size_per_learner=int(train_batch_size), minibatch_size=int(minibatch_size),
                  num_epochs=int(num_epochs), lr=lr, gamma=gamma, lambda_=lambda_, clip_param=0.2,
                  entropy_coeff=0.0, vf_loss_coeff=0.5, vf_clip_param=float("inf"))
        .rl_module(rl_module_spec=RLModuleSpec(module_class=grid_state_module_class(),
                                               model_config=dict(model_config or {})))
        .callbacks(success_callbacks_class())
        .debugging(seed=int(seed), log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=100)
    )


def env_runner_report(algo: Any) -> list[dict]:
    """Per remote EnvRunner (or the local one when there are none): the node it runs on, its
    env's class, pans per env and per simulator, each pan's steps since its reset, the
    batched step() calls its env took (each advances every pan in one compiled call) and
    the env steps they made (batched steps x pans)."""

    def probe(runner: Any) -> dict:
        import ray

        env = runner.env.unwrapped
        batched = _find_batched_steps(runner.env)
        return {"node_id": ray.get_runtime_context().get_node_id(), "env_class": type(env).__name__,
                "num_envs": int(env.num_envs), "simulator_pans": int(env.sim.num_envs),
                "simulators": 1 if hasattr(env, "sim") and not hasattr(env, "envs") else 0,
                "steps_since_reset": env.core.elapsed.tolist(),
                "batched_steps": batched, "env_steps_sampled": batched * int(env.num_envs)}

    group = algo.env_runner_group
    remote = group.num_remote_env_runners() > 0
    return list(group.foreach_env_runner(probe, local_env_runner=not remote))


def _find_batched_steps(env: Any) -> int:
    """The `batched_steps` of the RunnerEnv inside RLlib's wrappers around it."""
    while env is not None:
        if hasattr(env, "batched_steps"):
            return int(env.batched_steps)
        env = getattr(env, "env", None)
    raise ValueError("this env was not made by agents.rllib's creator (no RunnerEnv inside)")


def result_row(result: dict) -> tuple[int, float, float, int]:
    """(env steps sampled so far, mean return, success rate, episodes) of one train() result;
    NaN while no episode has ended."""
    runners = result.get("env_runners", {})
    steps = int(result.get("num_env_steps_sampled_lifetime", runners.get("num_env_steps_sampled_lifetime", 0)))
    return (steps, float(runners.get("episode_return_mean", float("nan"))),
            float(runners.get("is_success", float("nan"))), int(runners.get("num_episodes_lifetime", 0)))


LOOPBACK_HOSTS = ("127.0.0.1", "localhost")


def use_loopback_only() -> None:
    """Keep this process's Ray, and every process it starts, on 127.0.0.1.

    Ray replaces 127.0.0.1 with the machine's routable address (its "node IP") unless it
    runs as on a laptop, without clusters (RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0); a local Ray,
    or a stand-in cluster of several nodes on one machine, needs no other address. Call it
    before ray.init (the variable reaches the workers through the environment; the constant
    is read when Ray looks up its node IP)."""
    _require_ray()
    from ray._private import ray_constants

    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False


def worker_runtime_env(ship_code: bool = False) -> dict:
    """Ray's runtime_env that lets its workers import this checkout: its root on PYTHONPATH,
    or (`ship_code`) granular_env/ and agents/ uploaded to the cluster."""
    root = Path(__file__).resolve().parents[1]
    if ship_code:
        return {"py_modules": [str(root / "granular_env"), str(root / "agents")]}
    path = os.pathsep.join(p for p in (str(root), os.environ.get("PYTHONPATH")) if p)
    return {"env_vars": {"PYTHONPATH": path}}


def train(task: str, timesteps: int, seed: int = 0, *, num_env_runners: int = 1, num_envs_per_env_runner: int = 16,
          run_dir: str | Path | None = None, address: str | None = None, num_cpus: int | None = None,
          ship_code: bool = False,
          evaluation_episodes: int = 100, video: bool = True, video_format: str | None = None, verbose: bool = False,
          **ppo_kwargs: Any) -> Path:
    """Train PPO on `task` for at least `timesteps` env steps; returns the run directory.

    Connects to the Ray cluster at `address` (None: starts a local one with `num_cpus`).
    Ray's workers import this checkout (PYTHONPATH), or, with `ship_code`, get granular_env/
    and agents/ uploaded (a cluster whose nodes do not have the package installed).
    Writes into run_dir (default runs/<task>-rllib-ppo-<seed>/) what agents/sb3.py's train
    does: checkpoint/ (the Algorithm; `RLlibPolicy.load` reads its RLModule), curve.csv and
    learning_curve.png (mean return and success rate of the last 100 ended episodes after
    each iteration), eval.md (agents/sb3.py's evaluate on `evaluation_episodes` seeded
    episodes, seeds 10,000 + k), eval.mp4 and train.txt (steps, seconds, env steps/s, which
    nodes sampled)."""
    _require_ray()
    import ray

    from agents.sb3 import curve_notes, evaluate, markdown_table, plot_learning_curve, write_curve_csv
    from agents.video import record_video

    if isinstance(timesteps, bool) or not isinstance(timesteps, (int, np.integer)) or timesteps < 1:
        raise ValueError(f"timesteps must be an int >= 1, got {timesteps!r}")
    config = ppo_config(task, num_env_runners=num_env_runners, num_envs_per_env_runner=num_envs_per_env_runner,
                        seed=seed, **ppo_kwargs)
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / f"{task}-rllib-ppo-{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    import torch

    # The learner runs in this process: one torch thread, as agents/sb3.py's train (a second
    # contends with the simulator's numba threads on a small machine); Ray gives each
    # EnvRunner one thread per CPU it reserves.
    torch.set_num_threads(1)
    started_ray = not ray.is_initialized()
    if started_ray:
        if address is None or address.rsplit(":", 1)[0] in LOOPBACK_HOSTS:
            use_loopback_only()
        # "local": a new Ray of its own even where a `ray start` cluster was started before
        ray.init(address=address or "local", num_cpus=num_cpus if address is None else None, include_dashboard=False,
                 log_to_driver=verbose, configure_logging=False, runtime_env=worker_runtime_env(ship_code))
    try:
        algo = config.build_algo()
        rows: list[tuple[int, float, float, int]] = []
        start = time.perf_counter()
        steps = 0
        while steps < timesteps:
            row = result_row(algo.train())
            steps = row[0]
            rows.append(row)
            if verbose:
                print(f"{steps} env steps: mean return {row[1]:.1f}, success {row[2]:.2f} ({row[3]} episodes)",
                      flush=True)
        elapsed = time.perf_counter() - start
        runners = env_runner_report(algo)
        checkpoint = Path(algo.save_to_path((run_dir / "checkpoint").resolve()))
        algo.stop()
    finally:
        if started_ray:
            ray.shutdown()
    ended = [r for r in rows if np.isfinite(r[1])]
    write_curve_csv(ended, run_dir / "curve.csv")
    policy = RLlibPolicy.load(checkpoint)
    eval_rows = []
    if evaluation_episodes:
        result = evaluate(policy, task, episodes=evaluation_episodes, seed=10_000)
        (run_dir / "eval.md").write_text(markdown_table({"rllib ppo": result}, task) + "\n")
        eval_rows.append((steps, result["mean_return"], result["success_rate"], result["episodes"]))
    plotted = plot_learning_curve(ended, run_dir / "learning_curve.png", f"RLlib PPO on {ENV_IDS[task]}", eval_rows)
    if video:
        record_video(policy, task, run_dir / "eval", seed=seed, format=video_format)
    nodes = sorted({r["node_id"] for r in runners})
    with open(run_dir / "train.txt", "w") as f:
        f.write(f"task={task} algo=rllib-ppo seed={seed} timesteps={steps} num_env_runners={num_env_runners} "
                f"num_envs_per_env_runner={num_envs_per_env_runner} seconds={elapsed:.1f} "
                f"steps_per_s={steps / max(elapsed, 1e-9):.0f} nodes={len(nodes)}\n")
        f.write(curve_notes(eval_rows, plotted, steps))
        for r in runners:
            f.write(f"env_runner node={r['node_id'][:12]} env={r['env_class']} pans={r['num_envs']} "
                    f"batched_steps={r['batched_steps']} env_steps_sampled={r['env_steps_sampled']}\n")
    return run_dir
