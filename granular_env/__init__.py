"""granular-env: a pan of fried rice as a height field moved by deformation surfaces.

Importing the package registers the Gymnasium ids granular_env/Gather-v1, Spread-v1,
Toss-v1 and Serve-v1 (each with entry_point, vector_entry_point and max_episode_steps).
"""

from gymnasium.envs.registration import register, registry

from ._jit_cache import versioned_cache

with versioned_cache():  # every compiled function is defined here, so all cache per version
    from .env import PanEnv
    from .materials import MATERIALS, Material
    from .pan import Pan
    from .sim import PanSimulator, SimParams
    from .tasks import TASKS
    from .vector import PanVectorEnv

ENV_IDS = {
    "gather": "granular_env/Gather-v1",
    "spread": "granular_env/Spread-v1",
    "toss": "granular_env/Toss-v1",
    "serve": "granular_env/Serve-v1",
}

for _task, _env_id in ENV_IDS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="granular_env.env:PanEnv",
            vector_entry_point="granular_env.vector:PanVectorEnv",
            max_episode_steps=TASKS[_task].max_episode_steps,
            kwargs={"task": _task},
        )

__all__ = ["ENV_IDS", "MATERIALS", "Material", "Pan", "PanEnv", "PanSimulator", "PanVectorEnv", "SimParams"]
__version__ = "0.1.0"
