"""Compiles the kernels that most tests share into numba's disk cache: `python tests/warm_kernels.py`.

The simulator's step (with and without the tracer, one-thread and threaded) and every task's
read-out, each from one short run. conftest.py runs it once per test session, in a process
of its own, so the test process never starts numba's thread pool (a process that has started
OpenMP cannot fork) and no test's timeout (a teleop server's start, a browser's wait) holds a
cold compilation, which takes minutes on a fresh clone.
"""

import numpy as np

from granular_env.env import PanEnv
from granular_env.pan import Pan
from granular_env.sim.simulator import PanSimulator
from granular_env.sim.step import PARALLEL_MIN_ENVS
from granular_env.tasks.registry import TASKS
from granular_env.vector import PanVectorEnv

BATCH = PARALLEL_MIN_ENVS  # the smallest batch that runs the threaded kernels
STEPS = 4  # the thread choice probes one thread and the pool in turn: a few steps run both


def warm() -> None:
    # one-thread calls first: they run the plain compilation until a threaded call starts the pool
    for task in TASKS:
        env = PanEnv(task=task)
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, np.float32))
    sim = PanSimulator(Pan.round(13))
    sim.step(np.zeros((1, 2)))
    batch = PanSimulator(Pan.round(13), num_envs=BATCH)
    for _ in range(STEPS):
        batch.step(np.zeros((BATCH, 2)))
    for task in TASKS:
        venv = PanVectorEnv(BATCH, task=task)
        venv.reset(seed=0)
        for _ in range(STEPS):
            venv.step(np.zeros(venv.action_space.shape, np.float32))


if __name__ == "__main__":
    warm()
