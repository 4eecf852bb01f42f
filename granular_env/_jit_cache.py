"""Keeps numba's on-disk cache honest. numba checks only each function's own file, so a
kernel compiled against an older version of a callee in another module would be reused (the
env's step kernel, in env.py, compiles the simulator's whole step into itself), and several
processes running different versions of the sources (a developer editing while a training
run goes on) would overwrite each other's entries. So the package's kernels cache in a
folder named by a hash of all its sources: each version has its own, and a stale one is
never read. numba's CACHE_DIR is set only while the kernels are defined, then restored.
`serial_and_parallel` names its batch kernel's compilations for the same reason."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import threading
import types
from collections.abc import Iterator
from pathlib import Path

import numba
from numba import njit


def sources_digest(package: Path = Path(__file__).parent) -> str:
    """A hash of every module of the package (its subpackages' included)."""
    digest = hashlib.sha256()
    for source in sorted(package.rglob("*.py")):
        digest.update(str(source.relative_to(package)).encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()[:16]


@contextlib.contextmanager
def versioned_cache() -> Iterator[None]:
    """Define numba functions inside this block to cache them per version of the sources."""
    if os.environ.get("NUMBA_CACHE_DIR"):  # the user chose a place: respect it
        yield
        return
    root = Path(__file__).parent / "__pycache__" / "numba"
    folder = root / sources_digest()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for old in root.iterdir():
            if old != folder and old.is_dir():
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # a read-only install: numba falls back to its usual places
        yield
        return
    previous = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = str(folder)
    try:
        yield
    finally:
        numba.config.CACHE_DIR = previous


_POOL = threading.local()  # this thread's numba mask: .one (masked to 1 by us), .top (the mask we found)
_POOL_STARTED = [False]  # whether this process has run a threaded call (started numba's OpenMP pool)
# A forked child has no pool of its own (libgomp's threads are not copied, and it cannot
# start one): it starts as a process that has never run a threaded call.
os.register_at_fork(after_in_child=lambda: _POOL_STARTED.__setitem__(0, False))


def pool_threads() -> int:
    """numba's thread count for this thread as its user set it (NUMBA_NUM_THREADS or
    numba.set_num_threads), not the 1 a one-thread call of `serial_and_parallel` leaves."""
    return _POOL.top if getattr(_POOL, "one", False) else numba.get_num_threads()


def serial_and_parallel(func):
    """(one_thread, threaded): `func` (its loop over pans a prange) on the calling thread alone
    or on numba's pool.

    `threaded` runs its parallel=True compilation. `one_thread` runs the plain njit
    compilation until this process has made a threaded call, and the parallel=True one on one
    thread after: that one is faster (docs/PERFORMANCE.md, "one compilation"), but calling it
    starts numba's OpenMP pool, and a process that has started it cannot fork (libgomp;
    gymnasium's AsyncVectorEnv and SB3's SubprocVecEnv fork), so a process that only steps
    single envs never starts it. On the pool, a one-thread call masks numba's pool to the
    calling thread (numba.set_num_threads(1)), so no worker wakes (a woken worker that waits
    behind another process holds the step up), and a threaded call gives the pool its threads
    back. Each changes the mask only when the other kind ran last, since a change costs about
    a microsecond, a few percent of an env step's overhead: in between, numba's mask stays
    where the last call left it (other numba parallel code run in between on this thread sees
    it). Each compilation gets a name of its own (`func`'s + "_serial" / "_parallel"), since
    numba keys its disk cache by name."""

    def renamed(suffix: str):
        name = f"{func.__name__}_{suffix}"
        clone = types.FunctionType(func.__code__, func.__globals__, name, func.__defaults__, func.__closure__)
        clone.__qualname__ = name
        return clone

    plain = njit(cache=True)(renamed("serial"))
    kernel = njit(cache=True, parallel=True)(renamed("parallel"))

    def one_thread(*args):
        if not _POOL_STARTED[0]:
            return plain(*args)
        if not getattr(_POOL, "one", False):
            _POOL.top = numba.get_num_threads()
            numba.set_num_threads(1)
            _POOL.one = True
        return kernel(*args)

    def threaded(*args):
        _POOL_STARTED[0] = True
        if getattr(_POOL, "one", False):
            numba.set_num_threads(_POOL.top)
            _POOL.one = False
        return kernel(*args)

    for wrapper, kind in ((one_thread, "one_thread"), (threaded, "threaded")):
        wrapper.__name__ = wrapper.__qualname__ = f"{func.__name__}_{kind}"
        wrapper.__doc__ = func.__doc__
    return one_thread, threaded
