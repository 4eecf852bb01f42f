"""The threaded kernels' thread count (granular_env/sim/threads.py): chosen by timing, never
changing a trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from granular_env import PanVectorEnv
from granular_env.sim import threads as T
from granular_env.sim.simulator import PARALLEL_MIN_ENVS


def make_choice(monkeypatch, top=2, num_envs=16):
    monkeypatch.delenv(T.THREADS_ENV, raising=False)
    monkeypatch.setattr(T, "pool_threads", lambda: top)
    return T.ThreadChoice(num_envs, PARALLEL_MIN_ENVS)


def run(choice, cost, calls):
    """`calls` kernel calls whose time is cost(threads); returns the thread counts used."""
    used = []
    for _ in range(calls):
        n = choice.next()
        used.append(n)
        choice.done(cost(n))
    return used


def test_a_clearly_slower_threaded_kernel_is_dropped_after_one_timed_probe_call(monkeypatch):
    choice = make_choice(monkeypatch)
    # busy machine: threads 10x slower (the first threaded call is the pool's start, not timed)
    used = run(choice, lambda n: 1e-3 if n == 1 else 10e-3, 3)
    assert used == [1, 2, 2] and choice.threads == 1 and choice.hold == 4 * T.MIN_HOLD  # the same winner: 4x
    used = run(choice, lambda n: 1e-3 if n == 1 else 10e-3, 5000)
    assert used.count(2) == 2  # one threaded call per probe, probes ever rarer: after 256, then 1024 calls
    assert choice.hold == T.MAX_HOLD


def test_a_faster_threaded_kernel_is_kept_and_a_change_is_followed(monkeypatch):
    choice = make_choice(monkeypatch)
    used = run(choice, lambda n: 2e-3 if n == 1 else 1e-3, 7)
    assert used == [1, 2, 2, 1, 2, 1, 2] and choice.threads == 2 and choice.hold == T.MIN_HOLD
    used = run(choice, lambda n: 2e-3 if n == 1 else 1e-3, 64 + 6)
    assert choice.threads == 2 and choice.hold == 2 * T.MIN_HOLD
    # a neighbour arrives: within the hold and one probe, the serial kernel takes over
    used = run(choice, lambda n: 1e-3 if n == 1 else 10e-3, 2 * T.MIN_HOLD + 2)
    assert used[-2:] == [1, 2] and choice.threads == 1 and choice.hold == T.MIN_HOLD
    assert run(choice, lambda n: 1e-3 if n == 1 else 10e-3, 5) == [1] * 5


def test_the_first_threaded_call_starts_the_pool_and_is_not_timed(monkeypatch):
    choice = make_choice(monkeypatch)
    calls = []

    def cost(n):  # the pool's start makes the first threaded call 100x the serial one
        calls.append(n)
        return 100e-3 if calls.count(2) == 1 and n == 2 else (2e-3 if n == 1 else 1e-3)

    used = run(choice, cost, 7)
    assert used == [1, 2, 2, 1, 2, 1, 2] and choice.threads == 2  # kept: the slow start did not count
    assert run(choice, cost, T.MIN_HOLD) == [2] * T.MIN_HOLD


def test_small_batches_one_thread_and_the_environment_variable_fix_the_count(monkeypatch):
    assert make_choice(monkeypatch, num_envs=PARALLEL_MIN_ENVS - 1).candidates == (1,)
    assert make_choice(monkeypatch, top=1).candidates == (1,)
    monkeypatch.setenv(T.THREADS_ENV, "1")
    choice = T.ThreadChoice(64, PARALLEL_MIN_ENVS)
    assert choice.fixed and run(choice, lambda n: 1e-3, 10) == [1] * 10
    monkeypatch.setenv(T.THREADS_ENV, "two")
    with pytest.raises(ValueError, match="GRANULAR_ENV_THREADS must be an int >= 1, got 'two'"):
        T.ThreadChoice(64, PARALLEL_MIN_ENVS)


def test_the_thread_count_never_changes_a_trajectory():
    runs = []
    for threads in (1, 2):
        venv = PanVectorEnv(16, task="toss")
        venv.sim.thread_choice.fixed, venv.sim.thread_choice.threads = True, threads
        venv.reset(seed=3)
        rng = np.random.default_rng(0)
        steps = [venv.step(rng.uniform(-1, 1, (16, 3))) for _ in range(60)]  # flicks, flights, landings
        runs.append([(obs["grid"].copy(), obs["state"].copy(), reward.copy()) for obs, reward, *_ in steps])
    for a, b in zip(*runs):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_a_one_thread_call_leaves_later_choices_their_threads(monkeypatch):
    """Once the pool has started, a one-thread kernel call masks it to 1 and leaves it so (a mask change costs a
    microsecond, a settled env step about 15); a simulator made afterwards must still choose
    among all of numba's threads, or a one-env step early in a process (a DummyVecEnv, a
    heuristic's check) would pin every later batch to one thread."""
    import numba

    from granular_env import MATERIALS, Pan, PanSimulator
    from granular_env._jit_cache import pool_threads

    top = numba.config.NUMBA_NUM_THREADS
    if top < 2:
        pytest.skip("numba has one thread here")
    monkeypatch.setenv("GRANULAR_ENV_THREADS", str(top))  # a threaded call starts the pool
    warm = PanSimulator(Pan.round(10), MATERIALS["fried_rice"], num_envs=16, seed=0)
    warm.step(np.zeros((16, 2)), np.zeros(16))
    monkeypatch.delenv("GRANULAR_ENV_THREADS")
    one = PanSimulator(Pan.round(10), MATERIALS["fried_rice"], num_envs=1, seed=0)
    one.step(np.zeros((1, 2)), np.zeros(1))
    assert numba.get_num_threads() == 1
    assert pool_threads() == top
    batch = PanSimulator(Pan.round(10), MATERIALS["fried_rice"], num_envs=16, seed=0)
    assert batch.thread_choice.candidates == (1, top)


def test_single_envs_leave_the_process_free_to_fork():
    """A process that has only stepped single envs has not started numba's OpenMP pool, so
    gymnasium's AsyncVectorEnv (fork) still works after it (libgomp cannot fork once used)."""
    import subprocess
    import sys

    code = (
        "import numpy as np, gymnasium as gym, granular_env\n"
        "env = gym.make('granular_env/Gather-v1'); env.reset(seed=0); env.step(np.zeros(3, np.float32))\n"
        "venv = gym.make_vec('granular_env/Gather-v1', num_envs=2, vectorization_mode='async',\n"
        "                    vector_kwargs={'context': 'fork'})\n"
        "venv.reset(seed=1); venv.step(np.zeros((2, 3), np.float32)); venv.close(); print('forked fine')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "forked fine" in done.stdout, done.stderr[-2000:]
