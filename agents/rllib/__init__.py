"""Ray RLlib (new API stack) on the native vector env, one concern per module:

  checks.py    the clear error without the "rllib" extra
  envs.py      the env creators: one PanVectorEnv of n pans per EnvRunner (RLLIB_ENV_IDS)
  rewards.py   the rewards scaled as agents.sb3's VecNormalize scales them, kept over a resume
  module.py    the network as an RLModule, and RLlibPolicy (a trained one as a Policy)
  ppo.py       ppo_config (the hyperparameter file's PPO settings) and the success-logging callback
  curriculum.py  Toss's and Serve's curriculum: the driver's StageSchedule over every EnvRunner's task
  cluster.py   Ray on the loopback address, the workers' runtime_env, env_runner_report
  checkpoints.py  a run's checkpoints with the task and env steps they were saved at (resume)
  training.py  train and result_row

RLlib's SingleAgentEnvRunner builds its envs with `gym.make_vec(..., vectorization_mode=
"vector_entry_point")` through a registered creator called with `env_config | {"num_envs":
n}`. `register_envs()` registers one creator per task that returns one PanVectorEnv of n
pans: one batched simulator is an EnvRunner's whole batch, and more EnvRunners (on more
nodes) each hold their own. `env_config` carries the PanEnv keyword arguments (material,
randomize_material, task_options, ...) and `normalize_reward`: the discount of the return
whose running std divides the rewards as agents.sb3's VecNormalize does (ppo_config reads True
as the agent's; None, the default: the raw rewards).

`GridStateModule` is the SB3 policy's network as an RLModule: the same features extractor
(agents.sb3's averaged grid + moments + state layers) shared by a policy MLP (64, 64, tanh) with a
state-independent log-std (initially -1, as in SB3's PPO here) and a value MLP (64, 64, tanh).

Only this package and the scripts that run it (train_rllib.py, bench_rllib.py, ray_loopback.py)
import ray (the "rllib" extra), and only when they use it.
"""

from __future__ import annotations

from .checks import require_ray
from .cluster import LOOPBACK_HOSTS, env_runner_report, use_loopback_only, worker_runtime_env
from .envs import PANVECTORENV_KEYS, RLLIB_ENV_IDS, make_env_creator, register_envs
from .module import MODULE_PATH, RLlibPolicy, grid_state_module_class
from .ppo import ppo_config, success_callbacks_class
from .training import result_row, train

__all__ = [
    "LOOPBACK_HOSTS",
    "MODULE_PATH",
    "PANVECTORENV_KEYS",
    "RLLIB_ENV_IDS",
    "RLlibPolicy",
    "env_runner_report",
    "grid_state_module_class",
    "make_env_creator",
    "ppo_config",
    "register_envs",
    "require_ray",
    "result_row",
    "success_callbacks_class",
    "train",
    "use_loopback_only",
    "worker_runtime_env",
]
