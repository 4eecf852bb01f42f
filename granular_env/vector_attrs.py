"""PanVectorEnv's per-env attributes: `call`, `get_attr` and `set_attr` answered as
SyncVectorEnv over PanEnv answers them, though the pans here are rows of one simulator, not
env objects (PanVectorEnv's docstring lists what each name gives).

Every name is looked up in fixed tables, never on the vector env at large: `call("step")` or
`get_attr("observation_space")` on the batch would answer for all envs at once, not for each.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from gymnasium import spaces

from .env import PanEnv

# Env i's value of a name, read off the batch: what its PanEnv (under gym.make's wrappers, as
# SyncVectorEnv holds it) gives. _max_episode_steps is the batch's own time limit, under the name
# of sync's envs' TimeLimit; set_attr sets np_random and the _WRAPPER_OWN names.
_VALUES: dict[str, Callable[[Any, int], Any]] = {
    "render_mode": lambda venv, i: venv.render_mode,
    "task_name": lambda venv, i: venv.task_name,
    "metadata": lambda venv, i: venv._env_metadata[i],
    "_max_episode_steps": lambda venv, i: venv.max_episode_steps,
    "spec": lambda venv, i: single_env_spec(venv.spec),
    "observation_space": lambda venv, i: venv.single_observation_space,
    "action_space": lambda venv, i: venv.single_action_space,
    "np_random": lambda venv, i: venv._rngs[i],
    "np_random_seed": lambda venv, i: venv._seeds[i],
}


# The names of _VALUES that SyncVectorEnv's set_attr sets on each env's outer wrapper (gym.make's
# TimeLimit), which keeps a value of its own (gymnasium.Wrapper's setters): get_attr then reads it,
# while the env under it (its observations, actions, frames) and the vector env's own spaces and
# metadata stay as they were; None gives the env's own again. The same here: kept per env in
# _env_attrs and read back, the batch unchanged. Each value is checked (Sync takes anything).
_WRAPPER_OWN: dict[str, tuple[type, str]] = {
    "metadata": (dict, "a dict"),
    "observation_space": (spaces.Space, "a gymnasium Space"),
    "action_space": (spaces.Space, "a gymnasium Space"),
}


def _render(venv: Any, ids: list[int]) -> list:
    return venv._frames(ids)


def _close(venv: Any, ids: list[int]) -> list:
    venv.close_extras()  # PanEnv.close: the frames' renderer goes (it is made again on demand)
    return [None] * len(ids)


# PanEnv's methods, for the envs `ids` at once: their results, one per env. Neither takes arguments.
_METHODS: dict[str, Callable[[Any, list[int]], list]] = {"render": _render, "close": _close}
_SHARED = {"core": "PanCore", "sim": "PanSimulator", "task": "Task"}
_WHOLE_BATCH = ("reset", "step", "unwrapped")
_VECTOR_KEYWORDS = ("num_envs", "vectorization_mode", "autoreset_mode")
# Names sync's envs lack, which a port might look for: get_attr raises as sync's (SB3's has_attr reads
# the AttributeError), saying where the value is; set_attr refuses them (sync's would keep them on the
# outer wrapper, doing nothing)
_ABSENT = {
    "max_episode_steps": "sync's envs have none either: their TimeLimit holds the limit as _max_episode_steps "
    "(get_attr('_max_episode_steps'), also get_attr('spec')[i].max_episode_steps); make the env with "
    "max_episode_steps=N to change it",
}


def single_env_metadata(render_fps: int) -> dict:
    """The metadata of each PanEnv that SyncVectorEnv holds: PanEnv's render modes ("human" too,
    the window, which the batch has not: its own metadata lists rgb_array alone) at `render_fps`."""
    return {**PanEnv.metadata, "render_fps": render_fps}


def single_env_spec(spec: Any) -> Any:
    """The EnvSpec each env of gym.make_vec(id, n, vectorization_mode="sync") has, from this
    vector env's: less make_vec's keys and the vector env's own (autoreset_mode: sync's takes it
    in vector_kwargs), its max_episode_steps (which make_vec passes the vector entry point as a
    keyword) the spec's; a max_episode_steps=None keyword, which the envs and gym.make both read
    as the registered limit, gives the registered one. None for a PanVectorEnv made directly."""
    if spec is None:
        return None
    kwargs = {k: v for k, v in spec.kwargs.items() if k not in _VECTOR_KEYWORDS}
    steps = kwargs.pop("max_episode_steps", None)
    steps = spec.max_episode_steps if steps is None else steps
    return dataclasses.replace(spec, kwargs=kwargs, max_episode_steps=steps)


def _refusal(name: str, num_envs: int) -> str | None:
    """Why `name` has no per-env answer here, or None."""
    if name in _SHARED:
        return (f"{name!r}: the num_envs={num_envs} envs share one {_SHARED[name]} (env.unwrapped.{name}, its "
                f"per-env arrays indexed by env on the first axis), not one each as in SyncVectorEnv")  # fmt: skip
    if name in _ABSENT:
        return f"{name!r} of PanVectorEnv's num_envs={num_envs} envs: {_ABSENT[name]}"
    if name in _WHOLE_BATCH:
        return (f"{name!r}: the num_envs={num_envs} envs are rows of one PanVectorEnv, not env objects; step them "
                "with its step(), reset some with its reset(options={'reset_mask': mask})")  # fmt: skip
    return None


class PerEnvAttributes:
    """The mixin of PanVectorEnv's `call`, `get_attr` and `set_attr` (module docstring)."""

    num_envs: int
    _env_attrs: dict[str, dict[int, Any]]  # the names set_attr stored: env id -> value (SB3's indices set some)
    _rngs: list
    _seeds: list

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Each env's `name` as SyncVectorEnv's call gives it: a method's result (render: each env's
        frame; close: None), else the value; a tuple of num_envs."""
        return tuple(self._env_call(name, list(range(self.num_envs)), args, kwargs))

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """`call(name)`, as SyncVectorEnv's get_attr."""
        return self.call(name)

    def set_attr(self, name: str, values: Any) -> None:
        """Each env's `name` (a list or tuple: one value per env; anything else: that value for
        every env), as SyncVectorEnv's set_attr; checked before anything changes."""
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(
                f"set_attr({name!r}): got {len(values)} values for num_envs={self.num_envs} envs "
                "(one value for all, or a list or tuple of one per env)"
            )
        self._set_env_attr(name, list(values), list(range(self.num_envs)))

    def _env_call(self, name: str, ids: list[int], args: tuple, kwargs: dict) -> list:
        """`call(name, *args, **kwargs)` for the envs `ids` (ints in range), one result each."""
        if name in _METHODS:
            if args or kwargs:
                raise TypeError(f"{name}() takes no arguments (as PanEnv's), got {len(args) + len(kwargs)}")
            return _METHODS[name](self, ids)
        return [value(*args, **kwargs) if callable(value) else value for value in self._env_values(name, ids)]

    def _env_values(self, name: str, ids: list[int]) -> list:
        """Each of the envs `ids`'s attribute `name`, uncalled (a method's: a callable for that env)."""
        refusal = _refusal(name, self.num_envs)
        if refusal is not None:
            raise AttributeError(refusal)
        if name in _VALUES:
            own = self._env_attrs.get(name, {})  # a _WRAPPER_OWN name set_attr gave these envs
            return [own[i] if i in own else _VALUES[name](self, i) for i in ids]
        if name in _METHODS:
            return [functools.partial(self._call_one, name, i) for i in ids]
        stored = self._env_attrs.get(name)
        if stored is None:
            raise AttributeError(
                f"{name!r}: not an attribute of PanVectorEnv's num_envs={self.num_envs} envs (theirs: "
                f"{sorted({*_VALUES, *_METHODS, *self._env_attrs})}; set_attr adds others)"
            )
        unset = [i for i in ids if i not in stored]
        if unset:
            raise AttributeError(f"{name!r} was not set on envs {unset} of num_envs={self.num_envs}")
        return [stored[i] for i in ids]

    def _call_one(self, name: str, i: int, *args: Any, **kwargs: Any) -> Any:
        return self._env_call(name, [i], args, kwargs)[0]

    def _set_env_attr(self, name: str, values: list, ids: Iterable[int]) -> None:
        """Set `name` to values[k] on env ids[k], every value checked first."""
        refusal = _refusal(name, self.num_envs)
        if refusal is not None:
            raise AttributeError(refusal)
        ids = list(ids)
        if name == "np_random":
            for i, value in zip(ids, values):
                if not isinstance(value, np.random.Generator):
                    raise TypeError(f"set_attr: np_random[{i}] must be a numpy Generator, got {type(value).__name__}")
            for i, value in zip(ids, values):  # as gym.Env's np_random setter: the seed is then -1
                self._rngs[i], self._seeds[i] = value, -1
            return
        if name in _WRAPPER_OWN:
            self._set_wrapper_own(name, values, ids)
            return
        if name in _VALUES or name in _METHODS:
            raise AttributeError(
                f"set_attr: {name!r} of PanVectorEnv's num_envs={self.num_envs} envs is read-only (it is read "
                f"off the batch; of its names only np_random, {', '.join(_WRAPPER_OWN)} can be set, and names "
                "of your own)"
            )
        self._env_attrs.setdefault(name, {}).update(zip(ids, values))

    def _set_wrapper_own(self, name: str, values: list, ids: list[int]) -> None:
        """A _WRAPPER_OWN name: values[k] is what env ids[k] reads for it from now on (None: its own
        again), as the outer wrapper of SyncVectorEnv's env keeps it."""
        kind, described = _WRAPPER_OWN[name]
        for i, value in zip(ids, values):
            if value is not None and not isinstance(value, kind):
                raise TypeError(f"set_attr: {name}[{i}] must be {described} or None, got {type(value).__name__}")
        own = self._env_attrs.setdefault(name, {})
        for i, value in zip(ids, values):
            if value is None:
                own.pop(i, None)
            else:
                own[i] = value
