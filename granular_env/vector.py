"""PanVectorEnv: B pans in one batched PanSimulator as a Gymnasium VectorEnv.

No Python loop over envs in `step`: actions, physics, task evaluation, observations and
infos are all (B, ...) arrays. Seeding and autoreset follow SyncVectorEnv exactly, so
`gym.make_vec(id, n, vectorization_mode="vector_entry_point")` and `"sync"` agree step
for step on the same seed: the same observations, flags and heights, and the same rewards
but for Spread's, which can differ by about 1e-16 (its reset CV is a NumPy mean and std over
the batch, whose rounding depends on the array's layout).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from .checks import check_int, is_int
from .core import PanCore, check_env_keywords, check_reset_done
from .vector_attrs import PerEnvAttributes, single_env_metadata


def _with_masks(info: dict, mask: np.ndarray) -> dict:
    """Add Gymnasium's `_key` masks to a batched info dict (recursively), as VectorEnv does."""
    out = {}
    for key, value in info.items():
        out[key] = _with_masks(value, mask) if isinstance(value, dict) else value
        out[f"_{key}"] = mask.copy()
    return out


def _select(info: dict, mask: np.ndarray) -> dict:
    """The entries of a batched info dict for the envs in `mask`, zeros/False elsewhere, with
    masks: what SyncVectorEnv builds for final_info from the ended envs' infos."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _select(value, mask)
        else:
            arr = np.zeros_like(value)
            arr[mask] = value[mask]
            out[key] = arr
        out[f"_{key}"] = mask.copy()
    return out


class PanVectorEnv(PerEnvAttributes, gym.vector.VectorEnv):
    """`num_envs` pans of one task, stepped together in one simulator.

    Spaces, rewards, success and the per-pan info are those of PanEnv (see its docstring and
    granular_env/tasks/), batched: observations {"grid": (B, 3, H, W), "state": (B, 16)},
    info {"is_success": (B,), "reward_terms": {name: (B,)}, "spilled_fraction": (B,),
    "volumes": {name: (B,)}} with Gymnasium's "_key" masks (all True; after a reset with a
    reset_mask, True for the envs reset, whose entries alone the info holds, as SyncVectorEnv).

    Episodes are truncated after `max_episode_steps` (the registered value: Gather, Spread,
    Serve 300, Toss 150) and terminate on success with no rice in the air (unless the task
    option terminate_on_success is False).

    Autoreset (`metadata["autoreset_mode"]`, set per instance from `autoreset_mode`):
    - `AutoresetMode.NEXT_STEP` (default, Gymnasium 1.x): an env that ended at step t is
      reset at step t + 1, which returns its first observation with reward 0 and
      terminated = truncated = False; the action given for it at that step is ignored.
    - `AutoresetMode.SAME_STEP`: an env that ends is reset in the same step; the returned
      observation is the new episode's first, and the last one is in
      `info["final_obs"]` (object array, None for envs that did not end) with its info in
      `info["final_info"]` (batched, masked by "_final_info"), as SyncVectorEnv does.
    - `AutoresetMode.DISABLED`: the caller resets ended envs with
      `reset(options={"reset_mask": mask})`.

    `reset(seed=s)` seeds sub-env i with s + i (one numpy Generator per pan, the same as
    SyncVectorEnv over PanEnv); `reset(options={"reset_mask": mask})` resets only the envs
    in the bool mask (B,) and returns the full batch with the others unchanged. Other
    options are those of PanEnv.reset, applied to every env being reset.

    Per-env attributes (vector_attrs.py) are those SyncVectorEnv over PanEnv gives, a tuple of
    num_envs: `get_attr(name)` (which is `call(name)`, as Sync's) of render_mode, task_name,
    metadata (PanEnv's: its render modes list "human", which this batch's own metadata does not),
    spec (each env's EnvSpec, as gym.make(id) gives it), observation_space and action_space (the
    single env's), np_random and np_random_seed (each env's own) and _max_episode_steps (the
    batch's limit, under the name Sync's TimeLimits hold it by); `call("render")` is each env's
    frame, `call("close")` drops the renderer. sim, task and core are one object for all envs
    here (env.unwrapped.sim, ...), not one each, so they are refused (AttributeError naming the
    name and num_envs), as are step, reset, unwrapped, max_episode_steps (Sync's envs have none)
    and names no env has. `set_attr(name,
    values)` takes one value for all or a list/tuple of num_envs (else ValueError); of the names
    above np_random is set (a numpy Generator per env; its seed reads -1, as gym.Env's), and
    metadata, observation_space and action_space (a dict, a Space; None: the env's own again) are
    read back as Sync's outer wrappers keep them, changing nothing the batch does (its observations,
    its own spaces and metadata) as in Sync; the others are read-only (AttributeError); other names
    are kept per env, as Sync keeps them on each env's outer wrapper. Every check is made before
    anything changes.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        task: str = "gather",
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ) -> None:
        check_int("num_envs", num_envs, 1)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            allowed = [m.value for m in AutoresetMode]
            raise ValueError(f"autoreset_mode must be one of {allowed}, got {autoreset_mode!r}") from None
        check_env_keywords("PanVectorEnv", kwargs, ("num_envs", "task", "render_mode", "autoreset_mode"))
        self.core = PanCore(int(num_envs), task=task, **kwargs)
        self.num_envs = self.core.num_envs
        self.task_name = task
        self.render_mode = render_mode
        self.autoreset_mode = autoreset_mode
        self.metadata = {
            **self.metadata,
            "autoreset_mode": autoreset_mode,
            "render_fps": int(round(1.0 / self.core.ctrl_dt)),
        }
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.max_episode_steps = self.core.max_episode_steps
        # one dict per env, PanEnv's (Sync's env 0 shares its own with the vector env, which adds autoreset_mode)
        self._env_metadata = [single_env_metadata(self.metadata["render_fps"]) for _ in range(self.num_envs)]
        self._rngs, self._seeds = map(list, zip(*(seeding.np_random(None) for _ in range(self.num_envs))))
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._all = np.ones(self.num_envs, dtype=bool)
        self._reset_done = False
        self._renderer: Any = None  # a PanRenderer, made on the first render()
        self._env_attrs: dict[str, dict[int, Any]] = {}  # set_attr's names of the user's own (vector_attrs.py)

    @property
    def sim(self) -> Any:
        return self.core.sim

    @property
    def task(self) -> Any:
        return self.core.task

    # --- reset ---------------------------------------------------------------------------
    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None
    ) -> tuple[dict, dict]:
        options = dict(options) if isinstance(options, dict) else options
        mask = options.pop("reset_mask", None) if isinstance(options, dict) else None
        if mask is None:
            mask = self._all
        else:
            mask = np.asarray(mask)
            if mask.dtype != bool or mask.shape != (self.num_envs,):
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {mask!r}"
                )
            if not mask.any():  # as SyncVectorEnv, which asserts it
                raise ValueError("options['reset_mask'] must reset at least one env (all False resets none)")
            if not self._reset_done and not mask.all():
                raise ValueError("the first reset must reset every env (reset_mask all True or absent)")
        # every option checked before any state changes (the target for the envs being reset)
        options = self.core.check_options(
            options, extra=frozenset({"reset_mask"}), num_reset=int(np.count_nonzero(mask))
        )
        seeds = self._check_seeds(seed)
        saved_rngs, saved_seeds = list(self._rngs), list(self._seeds)
        ids = np.nonzero(mask)[0]
        try:
            for i in ids:
                if seeds[i] is not None:
                    self._rngs[i], self._seeds[i] = seeding.np_random(seeds[i])
            self._reset_envs(ids, options)
        except Exception:
            self._rngs, self._seeds = saved_rngs, saved_seeds
            self.core.sim.rngs = list(saved_rngs)
            raise
        self._autoreset[ids] = False
        self._reset_done = True
        _, terms, success, _, volumes = self.core.evaluate_at_reset()
        # as SyncVectorEnv: the envs not reset are left out of the info (masks False, zeros)
        info = _select(self.core.batched_info(success, terms, volumes), mask)
        return self.core.observe(), info

    def _check_seeds(self, seed: Any) -> list:
        """Each env's seed (None: its generator goes on) from reset's `seed`: an int s (env i
        gets s + i, as SyncVectorEnv), a sequence of num_envs ints >= 0 or Nones, or None."""
        if seed is None:
            return [None] * self.num_envs
        if is_int(seed):
            seed = [int(seed) + i for i in range(self.num_envs)]
        elif not isinstance(seed, (list, tuple, np.ndarray)) or getattr(seed, "ndim", 1) != 1:
            got = f"an array of shape {seed.shape}" if isinstance(seed, np.ndarray) else type(seed).__name__
            raise TypeError(f"seed must be an int, a list of ints or None, got {got}")
        if len(seed) != self.num_envs:
            raise ValueError(f"seed: got {len(seed)} seeds for {self.num_envs} envs")
        for i, s in enumerate(seed):
            if s is not None:
                check_int(f"seed[{i}]", s, 0)
        return [None if s is None else int(s) for s in seed]

    @property
    def np_random_seed(self) -> tuple:
        """Each env's seed, as SyncVectorEnv's: the one its last seeded reset gave, else the
        entropy numpy drew for its generator."""
        return tuple(self._seeds)

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """Each env's generator (the ones its resets draw from), as SyncVectorEnv's."""
        return tuple(self._rngs)

    def _reset_envs(self, ids: np.ndarray, options: dict) -> None:
        rngs = [self._rngs[i] for i in ids]
        self.core.sim.rngs = list(self._rngs)
        self.core.reset(ids, rngs, options)

    # --- step ----------------------------------------------------------------------------
    def step(self, actions: Any) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        check_reset_done(self._reset_done, "step")
        actions = self.core.check_actions(actions)  # ValueError before any state changes
        core = self.core
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise RuntimeError(
                f"envs {np.nonzero(self._autoreset)[0].tolist()} ended; with AutoresetMode.DISABLED reset them "
                "with reset(options={'reset_mask': mask}) before stepping"
            )
        restarting = self._autoreset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else None
        if restarting is not None and restarting.any():
            actions = actions.copy()
            actions[restarting] = 0.0  # ignored (they are reset below); no flick, so no random draws
        reward, terms, success, terminated, volumes = core.step(actions)
        truncated = core.elapsed >= self.max_episode_steps
        if restarting is not None and restarting.any():
            # NEXT_STEP: the envs that ended last step start anew instead of stepping
            ids = np.nonzero(restarting)[0]
            self._reset_envs(ids, {})
            _, terms0, success0, _, volumes = core.evaluate_at_reset()
            # the fresh envs report their reset info; the others keep this step's values
            for name in terms:
                terms[name][ids] = terms0[name][ids]
            success[ids] = success0[ids]
            reward[ids] = 0.0
            terminated[ids] = False
            truncated[ids] = False
        raw_info = core.batched_info(success, terms, volumes)
        info = _with_masks(raw_info, self._all)
        obs = core.observe()
        ended = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            ids = np.nonzero(ended)[0]
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in ids:  # per ended env only: Gymnasium's final_obs is an object array of single obs
                final_obs[i] = {"grid": obs["grid"][i], "state": obs["state"][i]}
            final_info = _select(raw_info, ended)
            self._reset_envs(ids, {})
            _, terms0, success0, _, volumes0 = core.evaluate_at_reset()
            fresh = _with_masks(core.batched_info(success0, terms0, volumes0), self._all)
            info = _merge_rows(info, fresh, ended)
            obs = core.observe()
            info["final_obs"], info["_final_obs"] = final_obs, ended.copy()
            info["final_info"], info["_final_info"] = final_info, ended.copy()
        self._autoreset = ended
        return obs, reward.astype(np.float64), terminated, truncated, info

    # --- render, close -------------------------------------------------------------------
    def render(self) -> tuple[np.ndarray | None, ...]:
        """rgb_array: a tuple of one frame per env (as SyncVectorEnv returns); without a
        render_mode, one None per env (SyncVectorEnv's envs each return None), with a warning.
        Before the first reset, ResetNeeded, as SyncVectorEnv's envs raise it."""
        return tuple(self._frames(range(self.num_envs)))

    def _frames(self, ids: Iterable[int]) -> list[np.ndarray | None]:
        """The frames of the envs `ids` (render; call("render") and SB3's env_method pick some)."""
        check_reset_done(self._reset_done, "render")
        ids = list(ids)
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return [None] * len(ids)
        if self._renderer is None:
            self._renderer = self.core.make_renderer(self.metadata["render_fps"])
        return [self._renderer.frame_from_sim(self.core.sim, i, self.core.task) for i in ids]

    def close_extras(self, **kwargs: Any) -> None:
        self._renderer = None


def _merge_rows(base: dict, fresh: dict, rows: np.ndarray) -> dict:
    """`base` with the rows `rows` of every array replaced by those of `fresh` (recursively)."""
    out = {}
    for key, value in base.items():
        if key.startswith("_"):
            out[key] = value
        elif isinstance(value, dict):
            out[key] = _merge_rows(value, fresh[key], rows)
        else:
            arr = value.copy()
            arr[rows] = fresh[key][rows]
            out[key] = arr
    return out
