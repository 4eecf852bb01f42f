"""How many threads the threaded kernels use: `ThreadChoice`, chosen per simulator by timing.

The threaded kernels (`_jit_cache.serial_and_parallel`) split the pans into one chunk
per thread and wait for the slowest chunk. On a machine whose cores are shared, a chunk
whose thread waits behind another process holds up the whole step, and numba's OpenMP layer
(the default where TBB is not installed) spins its idle threads, taking the CPU from the
thread that would run (on two cores with a learner busy on one, a threaded step can run many
times slower than a serial one: docs/PERFORMANCE.md). No fixed rule (a batch size, the core count, the
load average) knows what the neighbours do, so the choice is measured where it matters:

- a batch below PARALLEL_MIN_ENVS pans always runs the serial kernel (a thread launch costs
  more than it saves);
- otherwise `ThreadChoice` runs the serial kernel (1 thread) and the threaded one (all of
  numba's threads, NUMBA_NUM_THREADS) in turn for PROBE_CALLS calls each, keeps the one
  with the lower median call time, and uses it for the next `hold` calls, then probes again.
  `hold` doubles (up to MAX_HOLD) each time the same count wins again (4x, and the probe
  stops early, when threads lose by CLEAR_LOSS) and drops back to MIN_HOLD when the other
  wins, so a steady machine pays well under 1% for the probes and a changing one is
  followed within about MIN_HOLD calls. A simulator's first threaded call is not timed: it
  may start numba's pool or load the threaded compilation (in a bench, 89 ms against the
  serial call's 25 ms), which would end the first probe at CLEAR_LOSS and hold a fast batch
  serial for its first 4 x MIN_HOLD calls.

OpenMP's idle threads also spin by default, taking the core from the serial kernel that a
neighbour left it (and biasing a probe's serial calls right after threaded ones), so
this module sets OMP_WAIT_POLICY=PASSIVE unless it is already set (with a neighbour busy on
one of two cores the vector env keeps more of its quiet speed so: docs/PERFORMANCE.md).

Each pan's step is independent of how the pans are chunked, so the thread count never
changes a trajectory (tests/test_threads.py), only its speed. GRANULAR_ENV_THREADS=n fixes
the count (1: always serial), e.g. for a benchmark of one setting.
"""

from __future__ import annotations

import os

from .._jit_cache import pool_threads

# OpenMP's idle threads sleep instead of spinning (module docstring). numba's omp layer reads
# this when it first loads, at the first threaded kernel call, which comes after this import;
# an explicit setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

PROBE_CALLS = 3  # calls timed with each candidate per probe
MIN_HOLD, MAX_HOLD = 64, 4096  # calls between probes
# A threaded probe call slower than this many times the serial ones ends the probe at once
# (a busy machine: each threaded call can cost a scheduler slice), and the hold grows 4x.
CLEAR_LOSS = 3.0
THREADS_ENV = "GRANULAR_ENV_THREADS"


def max_threads() -> int:
    """numba's thread count (NUMBA_NUM_THREADS, by default the CPUs, or numba.set_num_threads),
    or GRANULAR_ENV_THREADS when set (at most numba's)."""
    fixed = os.environ.get(THREADS_ENV)
    if fixed:
        try:
            value = int(fixed)
        except ValueError:
            raise ValueError(f"{THREADS_ENV} must be an int >= 1, got {fixed!r}") from None
        if value < 1:
            raise ValueError(f"{THREADS_ENV} must be an int >= 1, got {fixed!r}")
        return min(value, pool_threads())
    return pool_threads()


class ThreadChoice:
    """The thread count for one simulator's threaded kernel calls (see the module docstring).

    Use: `threads = choice.next()`, run the kernel (serial when threads == 1), then
    `choice.done(seconds)` with the call's wall time. `threads` is the current choice (for
    kernels run without timing, such as the read-out at reset)."""

    def __init__(self, num_envs: int, min_envs: int):
        top = max_threads()
        self.fixed = num_envs < min_envs or top == 1 or bool(os.environ.get(THREADS_ENV))
        self.candidates = (1,) if num_envs < min_envs or top == 1 else (1, top)
        self.threads = self.candidates[-1] if self.fixed else 1
        self.hold = MIN_HOLD
        self._left = 0  # calls before the next probe
        self._probe: list[tuple[int, float]] | None = []  # (threads, seconds) of the probe under way
        self._pending: int | None = None
        self._threads_warm = False  # whether a threaded call has run (the first is not timed)

    def next(self) -> int:
        if self.fixed:
            return self.threads
        if self._probe is not None:
            k = len(self._probe)
            self._pending = self.candidates[k % len(self.candidates)]  # taking turns: a slow spell hits both
            return self._pending
        self._left -= 1
        if self._left <= 0:
            self._probe = []
        self._pending = None
        return self.threads

    def done(self, seconds: float) -> None:
        if self._pending is None:
            return
        threads, self._pending = self._pending, None
        assert self._probe is not None  # a pending call belongs to a probe under way
        if threads > 1 and not self._threads_warm:
            self._threads_warm = True  # the pool's start, not a measure: the probe asks again
            return
        self._probe.append((threads, seconds))
        serial = [t for n, t in self._probe if n == 1]
        if threads > 1 and seconds > CLEAR_LOSS * min(serial):
            self._settle(1, growth=4)
            return
        if len(self._probe) < PROBE_CALLS * len(self.candidates):
            return
        medians = {n: sorted(t for m, t in self._probe if m == n)[PROBE_CALLS // 2] for n in self.candidates}
        self._settle(min(self.candidates, key=lambda n: medians[n]), growth=2)

    def _settle(self, best: int, growth: int) -> None:
        self.hold = min(self.hold * growth, MAX_HOLD) if best == self.threads else MIN_HOLD
        self.threads = best
        self._left = self.hold
        self._probe = None
