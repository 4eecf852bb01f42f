"""The task registry: which Task class a name makes, and the Gymnasium id it is registered as."""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from ..pan import Pan
from .base import Task

TASKS: dict[str, type[Task]] = {}  # name -> Task class, in registration order
ENV_IDS: dict[str, str] = {}  # name -> Gymnasium id


def register_task(cls: type[Task], env_id: str) -> type[Task]:
    """Make the Task subclass `cls` a task of the envs, under its `name`, and register the
    Gymnasium id `env_id` for it (PanEnv, PanVectorEnv, its max_episode_steps): after this,
    `gym.make(env_id)`, `PanEnv(task=cls.name)` and `PanVectorEnv(n, task=cls.name)` run it.
    Returns `cls`. ValueError for a name taken by another class or a class without a
    compiled score."""
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise TypeError(f"register_task takes a Task subclass, got {cls!r}")
    if not isinstance(cls.name, str) or not cls.name or cls.name == Task.name:
        raise ValueError(f"{cls.__name__} needs a `name` of its own, got {cls.name!r}")
    if not hasattr(cls.score, "py_func"):
        raise ValueError(f"{cls.__name__}.score must be a numba-compiled function (Task.score), got {cls.score!r}")
    if TASKS.get(cls.name, cls) is not cls:
        raise ValueError(f"task name {cls.name!r} is taken by {TASKS[cls.name].__qualname__}")
    TASKS[cls.name] = cls
    ENV_IDS[cls.name] = env_id
    if env_id not in registry:
        register(
            id=env_id,
            entry_point="granular_env.env:PanEnv",
            vector_entry_point="granular_env.vector:PanVectorEnv",
            max_episode_steps=cls.max_episode_steps,
            kwargs={"task": cls.name},
        )
    return cls


def unregister_task(name: str) -> None:
    """Undo `register_task` for the task `name` (its Gymnasium id too): for tests and notebooks."""
    check_task_name(name)
    del TASKS[name]
    registry.pop(ENV_IDS.pop(name), None)


def check_task_name(name: object) -> type[Task]:
    """The Task class registered as `name`; ValueError listing the names otherwise."""
    if not isinstance(name, str) or name not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got {name!r}")
    return TASKS[name]


def make_task(name: str, pan: Pan, num_envs: int, options: dict | None = None, reward_mode: str = "dense") -> Task:
    """The task called `name` with constructor `options` (validated against its allowed names)
    and `reward_mode` (REWARD_MODES)."""
    cls = check_task_name(name)
    options = dict(options or {})
    cls.check_config(options)
    return cls(pan, num_envs, reward_mode=reward_mode, **options)
