"""stable-baselines3 glue: a VecEnv adapter over PanVectorEnv, a features extractor for the
height grid plus pan state, `train` and `evaluate`, the policy wrappers they share, and
`pretrain_from_policy` (warm-starting a PPO policy by DAgger from a scripted controller).

SB3 does not take a Gymnasium VectorEnv: its VecEnv resets an ended env inside the same
`step` and expects, per env, `info["terminal_observation"]` (the last observation of the
ended episode, for bootstrapping the value of a truncated episode) and
`info["TimeLimit.truncated"]`. `PanSB3VecEnv` runs PanVectorEnv with
AutoresetMode.SAME_STEP and converts its batched infos to SB3's list of dicts.

torch and stable-baselines3 are optional (the "training" extra) and imported lazily.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.video import record_video
from granular_env import ENV_IDS

ALGOS = ("ppo", "sac")
TASKS = tuple(ENV_IDS)


def _require_sb3():
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "agents.sb3 needs torch and stable-baselines3: pip install 'granular-env[training]'"
        ) from exc


def _check_task(task: str) -> str:
    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    return task


# --- the VecEnv adapter ------------------------------------------------------------------
def _rows(info: dict, n: int) -> list[dict]:
    """Each of the n envs' entries of a Gymnasium batched info dict (masked keys dropped where
    False), built a key at a time: one `tolist()` per flat array instead of n scalar look-ups
    (per env and key, the look-ups cost an adapter step most of its time)."""
    rows: list[dict] = [{} for _ in range(n)]
    for key, value in info.items():
        if key.startswith("_"):
            continue
        mask = info.get(f"_{key}")
        kept = range(n) if mask is None else np.flatnonzero(mask).tolist()
        if isinstance(value, dict):
            items = _rows(value, n)
        elif isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype != object:
            items = value.tolist()
        else:
            items = [_plain(value[i]) for i in range(n)]
        for i in kept:
            rows[i][key] = items[i]
    return rows


def _plain(item: Any) -> Any:
    return item.item() if isinstance(item, np.generic) else item


def make_sb3_vec_env(task: str, num_envs: int = 16, seed: int | None = None, **env_kwargs: Any) -> Any:
    """A PanSB3VecEnv of `num_envs` pans for `task`, seeded `seed + i` at its first reset."""
    _require_sb3()
    return PanSB3VecEnv(task, num_envs=num_envs, seed=seed, **env_kwargs)


_require_sb3()
from stable_baselines3.common.vec_env import VecEnv  # noqa: E402 - after the clear-error check


class PanSB3VecEnv(VecEnv):
    """SB3 VecEnv over one native PanVectorEnv (all pans in one batched simulator).

    reset() -> obs dict of (B, ...) arrays; step -> (obs, rewards (B,), dones (B,), infos),
    ended envs already reset, with infos[i]["terminal_observation"] and
    infos[i]["TimeLimit.truncated"]. Seeds set by `seed(s)` apply at the next reset (env i
    gets s + i), as in SB3's DummyVecEnv. Attributes and methods are those of the one
    batched env: `get_attr(name)` returns that attribute once per requested index, and
    `env_method(name)` calls the batched env's method once and returns its result per index.
    """

    def __init__(self, task: str, num_envs: int = 16, seed: int | None = None, render_mode: str | None = None,
                 **env_kwargs: Any) -> None:
        from gymnasium.vector import AutoresetMode

        from granular_env import PanVectorEnv

        self.task = _check_task(task)
        self.venv = PanVectorEnv(num_envs, task=task, render_mode=render_mode,
                                 autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
        super().__init__(self.venv.num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions: np.ndarray | None = None
        if seed is not None:
            self.seed(seed)

    # --- the VecEnv API ------------------------------------------------------------------
    def reset(self) -> dict[str, np.ndarray]:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options and self._options[0] else None
        obs, info = self.venv.reset(seed=seeds, options=options)
        self.reset_infos = _rows(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self) -> Any:
        if self._actions is None:
            raise RuntimeError("step_async must be called before step_wait")
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        infos = _rows(info, self.num_envs)
        if dones.any():
            final_infos = _rows(info["final_info"], self.num_envs)
            final_obs = info["final_obs"]
            for i in np.nonzero(dones)[0]:
                ended = final_infos[i]
                ended["terminal_observation"] = final_obs[i]
                ended["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i] = ended
                self.reset_infos[i] = {k: v for k, v in infos[i].items() if k not in ("terminal_observation",)}
        for i in np.nonzero(~dones)[0]:
            infos[i]["TimeLimit.truncated"] = False
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]


# --- the features extractor --------------------------------------------------------------
def PanFeaturesExtractor(observation_space: Any, **kwargs: Any) -> Any:  # noqa: N802 - a class factory for lazy torch
    """A small CNN over obs["grid"] (plus fixed coordinate channels and the grid's first
    moments) and an MLP over obs["state"]; see `_features_extractor_class`."""
    return _features_extractor_class()(observation_space, **kwargs)


_EXTRACTOR = None


def _features_extractor_class():
    global _EXTRACTOR
    if _EXTRACTOR is not None:
        return _EXTRACTOR
    _require_sb3()
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn

    class GridStateExtractor(BaseFeaturesExtractor):
        """Features of {"grid": (3, H, W), "state": (S,)} (S = granular_env.env.STATE_SIZE).

        grid: two fixed channels of cell coordinates (CoordConv) are appended so the
        convolutions know where in the pan the rice is; two stride-2 3x3 convolutions and a
        linear layer. Beside them, the grid's per-channel mass and centre (first moments):
        the centre of mass of the rice against the target is what Gather turns on, and a
        CNN learns that slowly. state: one linear layer. All concatenated, then one layer.
        """

        def __init__(self, observation_space, channels: Sequence[int] = (16, 32), grid_features: int = 64,
                     state_features: int = 32, features_dim: int = 128):
            super().__init__(observation_space, features_dim)
            grid_space = observation_space["grid"]
            state_space = observation_space["state"]
            c, h, w = grid_space.shape
            ys = torch.linspace(-1.0, 1.0, h).view(1, 1, h, 1).expand(1, 1, h, w)
            xs = torch.linspace(-1.0, 1.0, w).view(1, 1, 1, w).expand(1, 1, h, w)
            self.register_buffer("coords", torch.cat([ys, xs], dim=1).contiguous())
            layers: list[nn.Module] = []
            prev = c + 2
            for out in channels:
                layers += [nn.Conv2d(prev, out, kernel_size=3, stride=2, padding=1), nn.ReLU()]
                prev = out
            layers.append(nn.Flatten())
            self.cnn = nn.Sequential(*layers)
            with torch.no_grad():
                flat = self.cnn(torch.zeros(1, c + 2, h, w)).shape[1]
            self.grid_head = nn.Sequential(nn.Linear(flat, grid_features), nn.ReLU())
            self.state_net = nn.Sequential(nn.Linear(state_space.shape[0], state_features), nn.ReLU())
            moments = 3 * c
            self.head = nn.Sequential(nn.Linear(grid_features + state_features + moments, features_dim), nn.ReLU())

        def forward(self, observations):
            grid = observations["grid"]
            coords = self.coords.expand(grid.shape[0], -1, -1, -1)
            conv = self.grid_head(self.cnn(torch.cat([grid, coords], dim=1)))
            mass = grid.sum(dim=(2, 3))
            safe = mass.clamp_min(1e-6)
            centre_y = (grid * coords[:, 0:1]).sum(dim=(2, 3)) / safe
            centre_x = (grid * coords[:, 1:2]).sum(dim=(2, 3)) / safe
            moments = torch.cat([mass / grid[0, 0].numel(), centre_y, centre_x], dim=1)
            return self.head(torch.cat([conv, self.state_net(observations["state"]), moments], dim=1))

    _EXTRACTOR = GridStateExtractor
    return _EXTRACTOR


def policy_kwargs(net_arch: Sequence[int] = (64, 64), log_std_init: float | None = -1.0,
                  **extractor_kwargs: Any) -> dict:
    """SB3 policy_kwargs that use the grid+state extractor and a small MLP head.

    log_std_init -1 (action noise std 0.37, PPO only): at SB3's default std 1 the first
    policies are nearly uniform random, which tips the pan to its limits and flicks half the
    time, spilling most of the rice, and the value function never sees a useful state.
    """
    kwargs = {
        "features_extractor_class": _features_extractor_class(),
        "features_extractor_kwargs": extractor_kwargs,
        "net_arch": list(net_arch),
    }
    if log_std_init is not None:
        kwargs["log_std_init"] = log_std_init
    return kwargs


# --- policy wrappers ---------------------------------------------------------------------
class SB3Policy:
    """A trained SB3 model behind the shared Policy interface (deterministic by default)."""

    def __init__(self, model: Any, deterministic: bool = True) -> None:
        self.model = model
        self.deterministic = deterministic

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", deterministic: bool = True) -> SB3Policy:
        return cls(load_model(path, device=device), deterministic=deterministic)

    def act(self, obs: Any) -> np.ndarray:
        size = _model_state_size(self.model)
        if size is not None and isinstance(obs, dict) and np.shape(obs["state"])[-1] > size:
            # a model trained before the state grew (issue 12 appended state[10:]) sees its first entries
            obs = {**obs, "state": np.asarray(obs["state"])[..., :size]}
        actions, _ = self.model.predict(obs, deterministic=self.deterministic)
        return np.asarray(actions, dtype=np.float32)

    def reset(self, env_ids: Any = None) -> None:
        pass


def _model_state_size(model: Any) -> int | None:
    """The length of obs["state"] a model was trained on, or None when it has no such space."""
    space: Any = getattr(model, "observation_space", None)
    try:
        return int(space["state"].shape[0])
    except (TypeError, KeyError, IndexError, AttributeError):
        return None


def load_model(path: str | Path, device: str = "cpu") -> Any:
    """Load a PPO or SAC zip saved by `train` (the algorithm is read from the file name or tried)."""
    _require_sb3()
    from stable_baselines3 import PPO, SAC

    path = Path(path)
    if not path.exists() and not path.with_suffix(".zip").exists():
        raise FileNotFoundError(f"no model at {path}")
    order = (SAC, PPO) if "sac" in path.name.lower() else (PPO, SAC)
    last_error = None
    for cls in order:
        try:
            return cls.load(path, device=device)
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            last_error = exc
    raise ValueError(f"{path} is neither a PPO nor a SAC model: {last_error}")


# --- evaluate ----------------------------------------------------------------------------
def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion (good at 0 and 1, unlike p +- z se)."""
    if n <= 0:
        raise ValueError(f"n must be > 0, got {n}")
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_interval(values: np.ndarray, z: float = 1.96) -> tuple[float, float, float]:
    """(mean, low, high): the normal-approximation 95% interval of the mean."""
    values = np.asarray(values, dtype=float)
    mean = float(values.mean())
    half = z * float(values.std(ddof=1)) / math.sqrt(len(values)) if len(values) > 1 else 0.0
    return mean, mean - half, mean + half


def run_episodes(policy: Any, task: str, episodes: int = 100, seed: int = 0, num_envs: int = 50,
                 **env_kwargs: Any) -> dict[str, np.ndarray]:
    """Roll out `episodes` seeded episodes (episode k uses seed + k) of `policy` on `task`.

    Episodes run in batches of up to `num_envs` pans in one PanVectorEnv; success and the
    spilled fraction are read at each episode's last step. Returns arrays of length
    `episodes`: "success" (bool), "return", "spilled", "length".
    """
    from gymnasium.vector import AutoresetMode

    from granular_env import PanVectorEnv

    _check_task(task)
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if not hasattr(policy, "act"):
        raise TypeError(f"policy must have an act(obs) method, got {type(policy).__name__}")
    batch = int(min(num_envs, episodes))
    venv = PanVectorEnv(batch, task=task, autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
    results: dict[str, list] = {k: [] for k in ("success", "return", "spilled", "length")}
    try:
        for start in range(0, episodes, batch):
            n = min(batch, episodes - start)
            seeds = [seed + start + i for i in range(batch)]
            obs, _ = venv.reset(seed=seeds)
            if hasattr(policy, "reset"):
                policy.reset()
            returns = np.zeros(batch)
            lengths = np.zeros(batch, dtype=int)
            done = np.zeros(batch, dtype=bool)
            success = np.zeros(batch, dtype=bool)
            spilled = np.zeros(batch)
            while not done[:n].all():
                actions = np.asarray(policy.act(obs), dtype=np.float32).reshape(batch, 3)
                obs, reward, terminated, truncated, info = venv.step(actions)
                live = ~done
                returns[live] += reward[live]
                lengths[live] += 1
                ended = live & (terminated | truncated)
                success[ended] = info["is_success"][ended]
                spilled[ended] = info["spilled_fraction"][ended]
                done |= ended
                if done.all():
                    break
                finished = terminated | truncated  # newly ended, and parked pans that ended again
                if finished.any():
                    # park the ended pans (their later steps are ignored) so stepping may go on
                    obs, _ = venv.reset(options={"reset_mask": finished})
            results["success"].append(success[:n])
            results["return"].append(returns[:n])
            results["spilled"].append(spilled[:n])
            results["length"].append(lengths[:n])
    finally:
        venv.close()
    return {k: np.concatenate(v) for k, v in results.items()}


def evaluate(policy: Any, task: str, episodes: int = 100, seed: int = 0, **kwargs: Any) -> dict[str, Any]:
    """Success rate, mean return and spilled fraction of `policy` over seeded episodes, with
    95% confidence intervals (Wilson for the rate, normal approximation for the means)."""
    runs = run_episodes(policy, task, episodes=episodes, seed=seed, **kwargs)
    n = len(runs["success"])
    successes = int(runs["success"].sum())
    return {
        "episodes": n,
        "success_rate": successes / n,
        "success_ci": wilson_interval(successes, n),
        "mean_return": mean_interval(runs["return"])[0],
        "return_ci": mean_interval(runs["return"])[1:],
        "spilled_fraction": mean_interval(runs["spilled"])[0],
        "spilled_ci": mean_interval(runs["spilled"])[1:],
    }


def markdown_table(rows: dict[str, dict], task: str | None = None) -> str:
    """A markdown table of `evaluate` results keyed by policy name."""
    head = "| task | policy | success rate (95% CI) | mean return (95% CI) | spilled fraction (95% CI) | episodes |"
    lines = [head, "|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(
            f"| {r.get('task', task or '')} | {name} | {r['success_rate']:.2f} "
            f"[{r['success_ci'][0]:.2f}, {r['success_ci'][1]:.2f}] | {r['mean_return']:.1f} "
            f"[{r['return_ci'][0]:.1f}, {r['return_ci'][1]:.1f}] | {r['spilled_fraction']:.3f} "
            f"[{r['spilled_ci'][0]:.3f}, {r['spilled_ci'][1]:.3f}] | {r['episodes']} |"
        )
    return "\n".join(lines)


# --- train -------------------------------------------------------------------------------
def make_callbacks(run_dir: Path, checkpoint_freq: int, num_envs: int, task: str | None = None,
                   eval_freq: int = 25_000, eval_episodes: int = 10, eval_seed: int = 20_000,
                   env_kwargs: dict | None = None) -> tuple:
    """(curve, checkpoint, evaluation) callbacks; evaluation is None without a task or with
    eval_episodes 0. curve.rows: (timesteps, mean return, success rate, episodes) of the
    training episodes ended in each rollout; evaluation.rows: the same for `eval_episodes`
    deterministic episodes (seeds eval_seed + k, `run_episodes`) every `eval_freq` env steps
    and once at the end of training, so even a run in which no training episode ended has a
    curve."""
    _require_sb3()
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class CurveRecorder(BaseCallback):
        """Records (timesteps, mean return, success rate) over the episodes ended in each rollout."""

        def __init__(self):
            super().__init__()
            self.rows: list[tuple[int, float, float, int]] = []
            self._returns: list[float] = []
            self._success: list[bool] = []

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done and "episode" in info:
                    self._returns.append(float(info["episode"]["r"]))
                    self._success.append(bool(info.get("is_success", False)))
            return True

        def _on_rollout_end(self) -> None:
            if self._returns:
                self.rows.append((self.num_timesteps, float(np.mean(self._returns)),
                                  float(np.mean(self._success)), len(self._returns)))
                self._returns, self._success = [], []

    class EvaluationRecorder(BaseCallback):
        """Evaluates the deterministic policy every `eval_freq` env steps and at the end."""

        def __init__(self):
            super().__init__()
            self.rows: list[tuple[int, float, float, int]] = []
            self.seconds = 0.0  # spent evaluating (train() leaves it out of the training throughput)
            self._next = eval_freq

        def _evaluate(self) -> None:
            assert task is not None  # made only with a task
            start = time.perf_counter()
            runs = run_episodes(SB3Policy(self.model), task, episodes=eval_episodes, seed=eval_seed,
                                **(env_kwargs or {}))
            self.rows.append((self.num_timesteps, float(runs["return"].mean()), float(runs["success"].mean()),
                              eval_episodes))
            self.seconds += time.perf_counter() - start

        def _on_step(self) -> bool:
            if self.num_timesteps >= self._next:
                self._evaluate()
                self._next += eval_freq * max(1, (self.num_timesteps - self._next) // eval_freq + 1)
            return True

        def _on_training_end(self) -> None:
            if not self.rows or self.rows[-1][0] < self.num_timesteps:
                self._evaluate()

    checkpoint = CheckpointCallback(save_freq=max(1, checkpoint_freq // num_envs),
                                    save_path=str(run_dir / "checkpoints"),
                                    name_prefix="model")
    if isinstance(eval_episodes, bool) or not isinstance(eval_episodes, int) or eval_episodes < 0:
        raise ValueError(f"eval_episodes must be an int >= 0, got {eval_episodes!r}")
    if isinstance(eval_freq, bool) or not isinstance(eval_freq, int) or eval_freq < 1:
        raise ValueError(f"eval_freq must be an int >= 1 (env steps), got {eval_freq!r}")
    evaluation = EvaluationRecorder() if task is not None and eval_episodes > 0 else None
    return CurveRecorder(), checkpoint, evaluation


def write_curve_csv(rows: Any, path: Path) -> None:
    """rows of (timesteps, mean return, success rate, episodes) as a CSV with a header."""
    with open(path, "w") as f:
        f.write("timesteps,mean_return,success_rate,episodes\n")
        for row in rows:
            f.write(",".join(str(v) for v in row) + "\n")


def curve_notes(eval_rows: Any, plotted: bool, timesteps: int) -> str:
    """train.txt's lines on the curve: the last evaluation, and why there is no plot if none."""
    notes = ""
    if eval_rows:
        steps, mean_return, success, episodes = eval_rows[-1]
        notes += (f"evaluation at {steps} env steps: success {success:.2f}, mean return {mean_return:.1f} "
                  f"({episodes} episodes)\n")
    if not plotted:
        notes += f"no learning_curve.png: no training episode ended in {timesteps} env steps and evaluation is off\n"
    return notes


def plot_learning_curve(rows: Any, path: Path, title: str, eval_rows: Any = ()) -> bool:
    """Mean return and success rate against env steps: `rows` from the training episodes
    (solid lines), `eval_rows` from evaluations (dashed, with markers). Writes nothing and
    returns False when both are empty."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows and not eval_rows:
        return False
    fig, left = plt.subplots(figsize=(6, 3.5), dpi=100)
    right = left.twinx()
    for series, style, label in ((rows, "-", "training episodes"), (eval_rows, "--o", "evaluation")):
        if not series:
            continue
        steps, returns, success = (np.array([r[i] for r in series]) for i in range(3))
        left.plot(steps, returns, style, color="tab:blue", markersize=3, label=f"return, {label}")
        right.plot(steps, success, style, color="tab:orange", markersize=3, label=f"success, {label}")
    left.set_xlabel("environment steps")
    left.set_ylabel("mean episode return", color="tab:blue")
    right.set_ylim(-0.02, 1.02)
    right.set_ylabel("success rate", color="tab:orange")
    handles = left.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    left.legend(handles, [h.get_label() for h in handles], fontsize="x-small", loc="lower right")
    left.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def default_hyperparameters(algo: str, num_envs: int) -> dict:
    if algo == "ppo":
        # n_steps x num_envs ~ 1k samples per update keeps updates frequent on 2 CPU cores
        return {"n_steps": max(16, 1024 // num_envs), "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4,
                "gamma": 0.98, "gae_lambda": 0.95, "ent_coef": 0.0, "clip_range": 0.2}
    return {"learning_rate": 3e-4, "buffer_size": 100_000, "batch_size": 256, "gamma": 0.98, "train_freq": 1,
            "gradient_steps": 1, "learning_starts": 1000}


def params_gamma(algo: str, num_envs: int, hyperparameters: dict | None) -> float:
    return float((hyperparameters or {}).get("gamma", default_hyperparameters(algo, num_envs)["gamma"]))


def train(task: str, algo: str = "ppo", timesteps: int = 200_000, seed: int = 0, *, num_envs: int = 32,
          device: str = "cpu", run_dir: str | Path | None = None, resume: str | Path | None = None,
          checkpoint_freq: int = 50_000, progress_bar: bool = False, tensorboard: bool = True,
          hyperparameters: dict | None = None, env_kwargs: dict | None = None, video: bool = True,
          warm_start: str | None = None, warm_start_kwargs: dict | None = None, verbose: int = 0,
          eval_freq: int = 25_000, eval_episodes: int = 10, video_format: str | None = None) -> tuple[Any, Path]:
    """Train `algo` on `task` with the native vectorised env; returns (model, run_dir).

    Writes into run_dir (default runs/<task>-<algo>-<seed>/): model.zip, checkpoints/,
    tb/ (TensorBoard), curve.csv (mean return and success rate of the training episodes
    ended in each rollout), eval_curve.csv (`eval_episodes` deterministic episodes every
    `eval_freq` env steps and at the end; 0 episodes: none), learning_curve.png (both against
    env steps; train.txt says why when there is nothing to plot), eval.mp4 (or eval.gif with
    video_format="gif": one seeded episode).
    `resume` continues from a saved model zip (its step counter carries on).
    `warm_start="heuristic"` (PPO, new models only) first clones the task's scripted
    controller into the policy (`pretrain_from_policy`, options in `warm_start_kwargs`) and
    saves that model as checkpoints/model_0_steps.zip before PPO fine-tunes it.
    """
    _require_sb3()
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    _check_task(task)
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if isinstance(timesteps, bool) or not isinstance(timesteps, (int, np.integer)) or timesteps < 1:
        raise ValueError(f"timesteps must be an int >= 1, got {timesteps!r}")
    if warm_start is not None:
        if warm_start != "heuristic":
            raise ValueError(f"warm_start must be None or 'heuristic', got {warm_start!r}")
        if algo != "ppo" or resume is not None:
            raise ValueError("warm_start needs algo='ppo' and no resume")
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / f"{task}-{algo}-{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    # One torch thread: on a shared 2-core machine a second one made a CNN update ~17x slower
    # (measured: threads contend with the simulator's numba threads and other processes).
    torch.set_num_threads(1)
    # Rewards are scaled by a running estimate of the return's std (observations are already
    # normalised by the env); the scaling does not change the policy, so models load alone.
    venv = VecNormalize(VecMonitor(PanSB3VecEnv(task, num_envs=num_envs, seed=seed, **(env_kwargs or {}))),
                        norm_obs=False, norm_reward=True, gamma=params_gamma(algo, num_envs, hyperparameters))
    cls = PPO if algo == "ppo" else SAC
    params = default_hyperparameters(algo, num_envs)
    params.update(hyperparameters or {})
    tb = str(run_dir / "tb") if tensorboard else None
    if resume is not None:
        model = cls.load(resume, env=venv, device=device, tensorboard_log=tb)
    else:
        model = cls("MultiInputPolicy", venv, seed=seed, device=device, tensorboard_log=tb, verbose=verbose,
                    policy_kwargs=policy_kwargs(log_std_init=-1.0 if algo == "ppo" else None), **params)
    if warm_start is not None:
        from agents.heuristic import make_heuristic

        start = time.perf_counter()
        stats = pretrain_from_policy(model, make_heuristic(task), task, seed=seed + 1_000_000,
                                     env_kwargs=env_kwargs, verbose=verbose, **(warm_start_kwargs or {}))
        (run_dir / "checkpoints").mkdir(exist_ok=True)
        model.save(run_dir / "checkpoints" / "model_0_steps.zip")
        with open(run_dir / "warm_start.txt", "w") as f:
            f.write(f"teacher=heuristic samples={stats['samples']} mse={[round(m, 5) for m in stats['mse']]} "
                    f"seconds={time.perf_counter() - start:.1f} kwargs={warm_start_kwargs or {}}\n")
    curve, checkpoint, evaluation = make_callbacks(run_dir, checkpoint_freq, num_envs, task, eval_freq=eval_freq,
                                                   eval_episodes=eval_episodes, env_kwargs=env_kwargs)
    callbacks = [curve, checkpoint] + ([evaluation] if evaluation is not None else [])
    start = time.perf_counter()
    model.learn(total_timesteps=int(timesteps), callback=CallbackList(callbacks),
                progress_bar=progress_bar, reset_num_timesteps=resume is None, tb_log_name=f"{task}-{algo}")
    elapsed = time.perf_counter() - start - (evaluation.seconds if evaluation is not None else 0.0)
    model.save(run_dir / "model.zip")
    write_curve_csv(curve.rows, run_dir / "curve.csv")
    eval_rows = evaluation.rows if evaluation is not None else []
    if evaluation is not None:
        write_curve_csv(eval_rows, run_dir / "eval_curve.csv")
    plotted = plot_learning_curve(curve.rows, run_dir / "learning_curve.png", f"{algo.upper()} on {ENV_IDS[task]}",
                                  eval_rows)
    with open(run_dir / "train.txt", "w") as f:
        f.write(f"task={task} algo={algo} seed={seed} timesteps={timesteps} num_envs={num_envs} "
                f"seconds={elapsed:.1f} steps_per_s={timesteps / max(elapsed, 1e-9):.0f}"
                f"{f' (evaluation {evaluation.seconds:.1f} s more)' if evaluation is not None else ''}\n")
        f.write(curve_notes(eval_rows, plotted, timesteps))
    if video:
        record_video(SB3Policy(model), task, run_dir / "eval", seed=seed, format=video_format, **(env_kwargs or {}))
    venv.close()
    return model, run_dir


# --- warm start: behaviour cloning of a scripted teacher (DAgger) -------------------------
def pretrain_from_policy(model: Any, teacher: Any, task: str, *, samples: int = 40_000, iterations: int = 4,
                         num_envs: int = 32, epochs: int = 4, batch_size: int = 256, learning_rate: float = 1e-3,
                         seed: int = 0, log_std: float | None = None, env_kwargs: dict | None = None,
                         verbose: int = 0) -> dict:
    """Regress `model`'s (SB3 PPO) action mean onto `teacher`'s actions, DAgger-style.

    `iterations` rounds each collect `samples / iterations` observations from a PanSB3VecEnv
    (seeded `seed`, its own seeds, not the evaluation ones) where each env's action is the
    teacher's with probability beta = 0.5**round (round 0: all teacher) and the student's
    deterministic action otherwise; every observation is labelled with the teacher's action,
    the data are aggregated and the policy trained `epochs` passes of MSE on the mean after
    each round. A teacher flick of 0 is taught as -1 (the env applies max(a[2], 0)), so the
    policy's exploration noise does not flick. The teacher sees every observation, so a
    stateful teacher (Spread's, which reads the CV at each reset) keeps its state. With
    `log_std`, the policy's action log-std is then set to it (the exploration noise of the
    PPO fine-tuning that follows). The value head is not trained. Returns a dict of the
    per-round mean squared error and the number of samples.
    """
    _require_sb3()
    import torch

    if samples < iterations or iterations < 1:
        raise ValueError(f"need samples >= iterations >= 1, got {samples}, {iterations}")
    policy = model.policy
    venv = PanSB3VecEnv(task, num_envs=num_envs, seed=seed, **(env_kwargs or {}))
    rng = np.random.default_rng(seed)
    grids, states, labels, losses = [], [], [], []
    per_round = max(1, samples // iterations // num_envs)
    optimiser = torch.optim.Adam(policy.parameters(), lr=learning_rate)
    try:
        obs = venv.reset()
        if hasattr(teacher, "reset"):
            teacher.reset()
        for rnd in range(iterations):
            beta = 0.5**rnd
            for _ in range(per_round):
                target = np.asarray(teacher.act(obs), dtype=np.float32).reshape(num_envs, 3)
                grids.append(obs["grid"].astype(np.float16))
                states.append(obs["state"].copy())
                label = target.copy()
                label[:, 2] = np.where(label[:, 2] <= 0.0, -1.0, label[:, 2])
                labels.append(label)
                if beta < 1.0:
                    student, _ = model.predict(obs, deterministic=True)
                    use_teacher = rng.random(num_envs) < beta
                    action = np.where(use_teacher[:, None], target, np.asarray(student, dtype=np.float32))
                else:
                    action = target
                obs, _, _, _ = venv.step(action)
            g = np.concatenate(grids)
            s = np.concatenate(states)
            y = torch.as_tensor(np.concatenate(labels))
            n = len(y)
            policy.set_training_mode(True)
            total, count = 0.0, 0
            for _ in range(epochs):
                for idx in np.array_split(rng.permutation(n), max(1, n // batch_size)):
                    batch = {"grid": torch.as_tensor(g[idx].astype(np.float32)), "state": torch.as_tensor(s[idx])}
                    mean = policy.get_distribution(batch).distribution.mean
                    loss = torch.nn.functional.mse_loss(mean, y[idx])
                    optimiser.zero_grad()
                    loss.backward()
                    optimiser.step()
                    total += loss.item() * len(idx)
                    count += len(idx)
            policy.set_training_mode(False)
            losses.append(total / max(count, 1))
            if verbose:
                print(f"warm start round {rnd}: beta {beta:.2f}, {n} samples, mse {losses[-1]:.4f}")
    finally:
        venv.close()
    if log_std is not None and hasattr(policy, "log_std"):
        with torch.no_grad():
            policy.log_std.fill_(float(log_std))
    return {"mse": losses, "samples": len(labels) * num_envs}
