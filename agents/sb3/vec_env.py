"""The SB3 VecEnv adapter over PanVectorEnv (`PanSB3VecEnv`, `make_sb3_vec_env`).

SB3 does not take a Gymnasium VectorEnv: its VecEnv resets an ended env inside the same
`step` and expects, per env, `info["terminal_observation"]` (the last observation of the
ended episode, for bootstrapping the value of a truncated episode) and
`info["TimeLimit.truncated"]`. `PanSB3VecEnv` runs PanVectorEnv with
AutoresetMode.SAME_STEP and converts its batched infos to SB3's list of dicts.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.wrappers import OrderEnforcing, TimeLimit
from stable_baselines3.common.vec_env import VecEnv

from granular_env.checks import check_int, is_int

from .checks import check_task, require_sb3


def _rows(info: dict, n: int) -> list[dict]:
    """Each of the n envs' entries of a Gymnasium batched info dict (masked keys dropped where
    False), built a key at a time: one `tolist()` per flat array instead of n scalar look-ups
    (docs/PERFORMANCE.md has what that saves)."""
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


def _option_groups(options: list, n: int) -> list[tuple[dict, list[int]]]:
    """SB3's per-env reset options (`set_options`: one dict object for all, or one per env) as
    (options, env ids) groups, one per distinct dict object (every empty one in one group), in
    the order of their first env."""
    if len(options) < n:  # DummyVecEnv's reset fails on the first env without options
        raise ValueError(
            f"set_options: got {len(options)} option dicts for {n} envs (one dict for all, or one per env)"
        )
    groups: dict[int | None, tuple[dict, list[int]]] = {}
    for i in range(n):
        given = options[i]
        if given is not None and not isinstance(given, dict):
            raise TypeError(f"set_options: env {i}'s reset options must be a dict or None, got {type(given).__name__}")
        groups.setdefault(id(given) if given else None, (dict(given or {}), []))[1].append(i)
    return list(groups.values())


# gym.make's wrappers whose work the batch does itself, so that env_is_wrapped says True for them
# as DummyVecEnv's over gym.make(id) does: each env is truncated at max_episode_steps with
# info["TimeLimit.truncated"] (TimeLimit), and step and render before reset raise ResetNeeded
# (OrderEnforcing). Not PassiveEnvChecker: nothing checks the env's outputs as it runs (the tests
# run Gymnasium's and SB3's checkers on PanEnv). Not SB3's Monitor: no info["episode"] here
# (evaluate_policy then counts the episodes itself, and VecMonitor adds the statistics).
_BUILT_IN_WRAPPERS: tuple[type, ...] = (TimeLimit, OrderEnforcing)


def _plain(item: Any) -> Any:
    return item.item() if isinstance(item, np.generic) else item


def make_sb3_vec_env(task: str, num_envs: int = 16, seed: int | None = None, **env_kwargs: Any) -> Any:
    """A PanSB3VecEnv of `num_envs` pans for `task`, seeded `seed + i` at its first reset."""
    require_sb3()
    return PanSB3VecEnv(task, num_envs=num_envs, seed=seed, **env_kwargs)


class PanSB3VecEnv(VecEnv):
    """SB3 VecEnv over one native PanVectorEnv (all pans in one batched simulator).

    reset() -> obs dict of (B, ...) arrays; step -> (obs, rewards (B,), dones (B,), infos),
    ended envs already reset, with infos[i]["terminal_observation"] and
    infos[i]["TimeLimit.truncated"]. Seeds set by `seed(s)` apply at the next reset (env i
    gets s + i), as in SB3's DummyVecEnv. `get_attr`, `set_attr` and `env_method` are
    PanVectorEnv's per-env attributes (its call, get_attr and set_attr) for the envs `indices`
    picks, as DummyVecEnv's over PanEnv: a list, one entry per index; set_attr sets its one
    value on the indexed envs alone (metadata and the spaces are then what get_attr reads, as on
    DummyVecEnv's wrappers; the VecEnv's own spaces and the observations stay); the indices are
    checked before anything happens.
    get_attr("spec") is each env's EnvSpec as DummyVecEnv's over gym.make(id, **env_kwargs) gives
    it (id, kwargs, max_episode_steps): the batch is built by gym.make_vec, which records its spec.
    `env_is_wrapped` is True for TimeLimit and OrderEnforcing (and their base classes), whose work
    the batch does itself, as DummyVecEnv's over gym.make(id); False for Monitor and the others.
    Actions are (num_envs, 3) arrays, taken as they come (no cast: float64 steps as
    DummyVecEnv's do); per-env `set_options` dicts each reach their own env. `metadata` is the
    first env's (PanEnv's, with its render_fps, which SB3's VecVideoRecorder reads) and
    `get_images` without render_mode="rgb_array" one None per env, before a reset too, as DummyVecEnv's.
    """

    def __init__(
        self, task: str, num_envs: int = 16, seed: int | None = None, render_mode: str | None = None, **env_kwargs: Any
    ) -> None:
        import gymnasium as gym
        from gymnasium.vector import AutoresetMode

        from granular_env import ENV_IDS
        from granular_env.core import check_env_keywords

        self.task = check_task(task)
        # make_vec's own keywords (vectorization_mode, wrappers, ...) would not reach PanVectorEnv
        check_env_keywords("PanSB3VecEnv", env_kwargs, ("task", "num_envs", "seed", "render_mode"))
        # gym.make_vec, not PanVectorEnv(...): the batch then has the spec gym.make_vec gives it,
        # from which get_attr("spec") answers each env's as gym.make(id, **env_kwargs) does
        rendering = {} if render_mode is None else {"render_mode": render_mode}
        self.venv = gym.make_vec(
            ENV_IDS[task], num_envs, vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP, **rendering, **env_kwargs,
        )  # fmt: skip
        super().__init__(self.venv.num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self.metadata = self.venv._env_values("metadata", [0])[0]  # as DummyVecEnv's: its first env's (render_fps)
        self._actions: np.ndarray | None = None
        if seed is not None:
            self.seed(seed)

    # --- the VecEnv API ------------------------------------------------------------------
    def reset(self) -> dict[str, np.ndarray]:
        """Every env, seeded and with its options as `seed` and `set_options` left them (then
        cleared, as DummyVecEnv does). Envs given different option dicts are reset a group at a
        time, each once (its seed, if any, with it), so an env's episode is the one its seed,
        options and generator give, as DummyVecEnv's. Only the batch's first reset, which must
        reset every env, resets all with the first group's options before the other groups."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        groups = _option_groups(self._options, self.num_envs)
        masks = [np.isin(np.arange(self.num_envs), ids) for _, ids in groups]
        if len(groups) == 1 or not self.venv._reset_done:
            masks[0][:] = True  # the first reset of all: the others are reset again below
        for (options, _), mask in zip(groups, masks):  # all checked before the first reset changes anything
            self.venv.core.check_options(options, extra=frozenset({"reset_mask"}), num_reset=int(mask.sum()))
        obs: Any = None
        for (options, _), mask in zip(groups, masks):
            group_seeds = None if seeds is None else [s if m else None for s, m in zip(seeds, mask)]
            masked = {"reset_mask": mask} if not mask.all() else {}
            obs, info = self.venv.reset(seed=group_seeds, options={**options, **masked})
            rows = _rows(info, self.num_envs)
            for i in np.flatnonzero(mask):
                self.reset_infos[i] = rows[i]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.shape != self.venv.action_space.shape:
            raise ValueError(f"actions must have shape {self.venv.action_space.shape} (one row per env), "
                             f"got {actions.shape}")  # fmt: skip
        self._actions = actions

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
                # SAME_STEP: an ended env's row is its new episode's reset info, beside the ended one's
                self.reset_infos[i] = {k: v for k, v in infos[i].items() if k not in ("final_obs", "final_info")}
                infos[i] = ended
        for i in np.nonzero(~dones)[0]:
            infos[i]["TimeLimit.truncated"] = False
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each env's frame; without render_mode="rgb_array", one None per env (even before the
        first reset) with DummyVecEnv's warning."""
        if self.render_mode != "rgb_array":
            warnings.warn(
                f"The render mode is {self.render_mode}, but this method assumes it is `rgb_array` to obtain images.",
                stacklevel=2,
            )
            return [None] * self.num_envs
        return list(self.venv.render())

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """As VecEnv.seed (env i gets seed + i at its next reset), with the seed checked by name."""
        return super().seed(None if seed is None else check_int("seed", seed, 0, note=" or None"))

    def _indices(self, indices) -> list[int]:
        """The env ids that DummyVecEnv's list indexing gives (an int or ints in -N..N-1)."""
        n = self.num_envs
        if indices is None:
            return list(range(n))
        listed = [indices] if is_int(indices) else indices
        sequence = isinstance(listed, (list, tuple, range, np.ndarray))
        if not (sequence and all(is_int(i) and -n <= i < n for i in listed)):
            raise ValueError(f"indices must be None, an int or a sequence of ints in {-n}..{n - 1}, got {indices!r}")
        return [int(i) % n for i in listed]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """Each indexed env's attribute (PanVectorEnv's per-env attributes), as DummyVecEnv's: a
        method uncalled, as a callable of that env."""
        ids = self._indices(indices)
        return self.venv._env_values(attr_name, ids)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """`value` on each indexed env, as DummyVecEnv's (PanVectorEnv.set_attr says which names)."""
        ids = self._indices(indices)
        self.venv._set_env_attr(attr_name, [value] * len(ids), ids)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        """Each indexed env's method called (PanVectorEnv.call: render, close), as DummyVecEnv's."""
        ids = self._indices(indices)
        return self.venv._env_call(method_name, ids, method_args, method_kwargs)

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        """Whether each indexed env is wrapped in `wrapper_class`, as DummyVecEnv's over gym.make(id)
        answers for the wrappers whose work the batch does itself (`_BUILT_IN_WRAPPERS`) and the
        classes they derive from (gymnasium.Wrapper, object); False for any other (SB3's Monitor,
        gym.make's PassiveEnvChecker)."""
        ids = self._indices(indices)
        try:
            wrapped = any(issubclass(built_in, wrapper_class) for built_in in _BUILT_IN_WRAPPERS)
        except TypeError:
            raise TypeError(
                f"env_is_wrapped: wrapper_class must be a class or a tuple of classes, got {wrapper_class!r}"
            ) from None
        return [wrapped] * len(ids)
