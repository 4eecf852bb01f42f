"""Behaviour cloning: a small torch policy trained on a Minari dataset of (obs, action) pairs.

Trained from human teleop datasets or, to check the method, from the scripted Gather
controller recorded through the same path (agents/record.py). The network reads the whole
observation: an MLP over obs["grid"] (3, H, W), the grid's moments and the obs["state"]
vector, and regresses the action with a tanh head (MSE). `BCPolicy` implements agents/policy.py's
interface for one env or a batch.

    dataset = minari.load_dataset("granular/gather/heuristic-v0")
    policy = train_bc(dataset, epochs=30, seed=0)
    success = evaluate_success(policy, "gather", seeds=range(1000, 1040))

`evaluate_success` runs seeded episodes in the native vector env, all in one batch, and
reads success at each episode's end; `compare_with_heuristic` evaluates on the dataset's own
task (`dataset_task`). The command line is scripts/bc.py. torch is imported lazily.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from granular_env.checks import check_int


def _torch():
    try:
        import torch
    except ImportError as err:
        raise ImportError(
            "behaviour cloning needs torch: pip install torch (or pip install 'granular-env[training]')"
        ) from err
    return torch


def dataset_arrays(dataset: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grids (N, 3, H, W), states (N, S), actions (N, A)) float32 from every episode."""
    grids, states, actions = [], [], []
    for episode in dataset.iterate_episodes():
        obs = episode.observations
        n = len(episode.actions)
        grids.append(np.asarray(obs["grid"][:n], dtype=np.float32))
        states.append(np.asarray(obs["state"][:n], dtype=np.float32))
        actions.append(np.asarray(episode.actions, dtype=np.float32))
    if not actions:
        raise ValueError("dataset has no episodes to learn from")
    return np.concatenate(grids), np.concatenate(states), np.concatenate(actions)


def build_network(grid_shape: Any, state_size: int, action_size: int, width: int = 256) -> Any:
    """MLP over the flattened grid, the grid channels' moments and the state vector.

    The moments (mass, centre y, x and spread y, x of each channel over the cell
    coordinates, in pan radii) hand the network the quantities a controller steers by (where
    the rice is, where the goal is) instead of making it find them in 1,600 pixels; a CNN
    learnt the same from 9,000 samples but trained far slower on two CPU cores.
    """
    torch = _torch()
    from torch import nn

    from granular_env.pan import grid_coordinates

    channels, h, w = (int(v) for v in grid_shape)
    ys, xs = (torch.as_tensor(c, dtype=torch.float32) for c in grid_coordinates((h, w))[:2])

    class BCNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("ys", ys.view(1, 1, h, 1))
            self.register_buffer("xs", xs.view(1, 1, 1, w))
            self.head = nn.Sequential(
                nn.Linear(channels * h * w + 5 * channels + state_size, width),
                nn.ReLU(),
                nn.Linear(width, width),
                nn.ReLU(),
                nn.Linear(width, action_size),
                nn.Tanh(),
            )

        def moments(self, grid):
            mass = grid.sum(dim=(2, 3))
            safe = mass.clamp_min(1e-6)
            cy = (grid * self.ys).sum(dim=(2, 3)) / safe
            cx = (grid * self.xs).sum(dim=(2, 3)) / safe
            vy = (grid * self.ys**2).sum(dim=(2, 3)) / safe - cy**2
            vx = (grid * self.xs**2).sum(dim=(2, 3)) / safe - cx**2
            return torch.cat([mass / (h * w), cy, cx, vy, vx], dim=1)

        def forward(self, grid, state):
            return self.head(torch.cat([grid.flatten(1), self.moments(grid), state], dim=1))

    return BCNet()


class BCPolicy:
    """A trained network as a Policy: act(obs) -> (3,) or (B, 3) float32 actions."""

    grid_shape: tuple[int, ...]  # set by train_bc and load: what save() writes beside the weights
    state_size: int
    action_size: int

    def __init__(self, network: Any, history: list | None = None) -> None:
        self.network = network.eval()
        self.history = history or []

    def reset(self, env_ids: Any = None) -> None:
        pass

    def act(self, obs: Any) -> np.ndarray:
        torch = _torch()
        if not isinstance(obs, dict) or "grid" not in obs or "state" not in obs:
            raise TypeError("obs must be the env's observation dict with keys 'grid' and 'state'")
        grid = np.asarray(obs["grid"], dtype=np.float32)
        state = np.asarray(obs["state"], dtype=np.float32)
        single = grid.ndim == 3
        if single:
            grid, state = grid[None], state[None]
        with torch.no_grad():
            actions = self.network(torch.from_numpy(grid), torch.from_numpy(state)).numpy()
        return actions[0] if single else actions

    def save(self, path: Any) -> None:
        torch = _torch()
        torch.save(
            {
                "state_dict": self.network.state_dict(),
                "grid_shape": self.grid_shape,
                "state_size": self.state_size,
                "action_size": self.action_size,
                "history": self.history,
            },
            path,
        )

    @classmethod
    def load(cls, path: Any) -> BCPolicy:
        torch = _torch()
        blob = torch.load(path, weights_only=False)
        net = build_network(blob["grid_shape"], blob["state_size"], blob["action_size"])
        net.load_state_dict(blob["state_dict"])
        policy = cls(net, blob.get("history"))
        policy.grid_shape, policy.state_size, policy.action_size = (
            blob["grid_shape"],
            blob["state_size"],
            blob["action_size"],
        )
        return policy


def train_bc(
    dataset: Any,
    *,
    epochs: int = 20,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    validation_fraction: float = 0.1,
    threads: int | None = None,
    progress: bool = False,
) -> BCPolicy:
    """Fit a BCPolicy to the dataset's actions (MSE); `history` holds (train, validation) loss per epoch.
    progress: a tqdm bar of epochs on stderr."""
    torch = _torch()
    check_int("epochs", epochs, 1)
    if not 0 <= validation_fraction < 1:
        raise ValueError(f"validation_fraction must be in [0, 1), got {validation_fraction!r}")
    if threads is not None:
        torch.set_num_threads(threads)
    grids, states, actions = dataset_arrays(dataset) if not isinstance(dataset, tuple) else dataset
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    order = rng.permutation(len(actions))
    n_val = int(len(order) * validation_fraction)
    val, train = order[:n_val], order[n_val:]
    net = build_network(grids.shape[1:], states.shape[1], actions.shape[1])
    optimiser = torch.optim.Adam(net.parameters(), lr=lr)
    g, s, a = (torch.from_numpy(x) for x in (grids, states, actions))
    history = []
    from tqdm import tqdm

    bar = tqdm(total=epochs, desc="behaviour cloning", unit="epoch", disable=not progress)
    for _ in range(epochs):
        net.train()
        total = 0.0
        for start in range(0, len(train), batch_size):
            idx = torch.from_numpy(train[start : start + batch_size])
            loss = torch.nn.functional.mse_loss(net(g[idx], s[idx]), a[idx])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(idx)
        train = rng.permutation(train)
        net.eval()
        with torch.no_grad():
            val_loss = float(torch.nn.functional.mse_loss(net(g[val], s[val]), a[val])) if n_val else float("nan")
        history.append((total / len(train), val_loss))
        bar.update(1)
        bar.set_postfix(train=f"{history[-1][0]:.4f}", validation=f"{val_loss:.4f}")
    bar.close()
    policy = BCPolicy(net, history)
    policy.grid_shape = tuple(int(v) for v in grids.shape[1:])
    policy.state_size, policy.action_size = int(states.shape[1]), int(actions.shape[1])
    return policy


def evaluate_success(policy: Any, task: str = "gather", seeds: Any = range(1000, 1020), **env_kwargs: Any) -> dict:
    """Seeded episodes of `policy` in the native vector env: success rate, mean return.

    Success is info["is_success"] at each episode's last step (the envs run to their
    time limit or termination); episode i uses seed seeds[i].
    """
    from granular_env import PanVectorEnv

    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds must name at least one episode")
    env = PanVectorEnv(len(seeds), task=task, autoreset_mode="Disabled", **env_kwargs)
    obs, _ = env.reset(seed=seeds)
    if hasattr(policy, "reset"):
        policy.reset()
    done = np.zeros(len(seeds), dtype=bool)
    success = np.zeros(len(seeds), dtype=bool)
    returns = np.zeros(len(seeds))
    while not done.all():
        actions = np.asarray(policy.act(obs), dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(actions)
        live = ~done
        returns[live] += reward[live]
        ended = (terminated | truncated) & live
        success[ended] = np.asarray(info["is_success"])[ended]
        done |= ended
        finished = terminated | truncated  # episodes end early on success: park those pans
        if finished.any() and not done.all():
            obs, _ = env.reset(options={"reset_mask": finished})
    env.close()
    return {
        "success_rate": float(success.mean()),
        "mean_return": float(returns.mean()),
        "successes": success.tolist(),
        "seeds": seeds,
    }


def dataset_task(dataset: Any) -> str:
    """The task ("gather", ...) a Minari dataset was recorded on, from its env id."""
    from agents.record import recording_metadata
    from granular_env import ENV_IDS

    env_spec = getattr(dataset.spec, "env_spec", None)
    env_id = recording_metadata(dataset).get("env_id") or getattr(env_spec, "id", None)
    tasks = {v: k for k, v in ENV_IDS.items()}
    if env_id not in tasks:
        raise ValueError(f"dataset {dataset.spec.dataset_id!r} was recorded on {env_id!r}, not one of {sorted(tasks)}")
    return tasks[env_id]


def heuristic_dataset(
    dataset_id: str, episodes: int, seed: int = 0, overwrite: bool = True, task: str = "gather", progress: bool = False
) -> Any:
    """Record the task's scripted controller through agents/record.py (the teleop path)."""
    import gymnasium as gym

    from agents.heuristic import make_heuristic
    from agents.record import record_episodes
    from granular_env import ENV_IDS

    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    env = gym.make(ENV_IDS[task])
    dataset, _ = record_episodes(
        env,
        make_heuristic(task, env),
        dataset_id,
        episodes=episodes,
        seed=seed,
        device=f"heuristic:{task}",
        overwrite=overwrite,
        description=f"agents.heuristic ({task}), for behaviour cloning",
        progress=progress,
    )
    env.close()
    return dataset


def compare_with_heuristic(
    dataset: Any,
    *,
    epochs: int,
    seeds: Any,
    seed: int = 0,
    threads: int | None = None,
    task: str | None = None,
    progress: bool = False,
) -> dict:
    """Train BC on `dataset`, evaluate BC and the heuristic on the same seeds of `task`
    (default: the dataset's own, `dataset_task`)."""
    import gymnasium as gym

    from agents.heuristic import make_heuristic
    from granular_env import ENV_IDS

    task = dataset_task(dataset) if task is None else task
    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    policy = train_bc(dataset, epochs=epochs, seed=seed, threads=threads, progress=progress)
    env = gym.make(ENV_IDS[task])
    heuristic = evaluate_success(make_heuristic(task, env), task, seeds)
    env.close()
    bc = evaluate_success(policy, task, seeds)
    ratio = bc["success_rate"] / heuristic["success_rate"] if heuristic["success_rate"] > 0 else float("nan")
    return {"policy": policy, "bc": bc, "heuristic": heuristic, "ratio": ratio, "task": task}
