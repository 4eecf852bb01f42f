"""granular-env: a pan of fried rice as a height field moved by deformation surfaces.

Importing the package registers the Gymnasium ids granular_env/Gather-v1, Spread-v1,
Toss-v1 and Serve-v1 (each with entry_point, vector_entry_point and max_episode_steps;
granular_env/tasks/__init__.py, where `register_task` adds a task: docs/TASKS.md).
"""

from ._jit_cache import versioned_cache

with versioned_cache():  # every compiled function is defined here, so all cache per version
    from .env import PanEnv
    from .materials import MATERIALS, Material
    from .pan import Pan
    from .sim import PanSimulator, SimParams
    from .tasks import ENV_IDS, TASKS, register_task
    from .vector import PanVectorEnv

__all__ = [
    "ENV_IDS",
    "MATERIALS",
    "TASKS",
    "Material",
    "Pan",
    "PanEnv",
    "PanSimulator",
    "PanVectorEnv",
    "SimParams",
    "register_task",
]
__version__ = "0.1.0"
