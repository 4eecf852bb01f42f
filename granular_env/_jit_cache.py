"""Keeps numba's on-disk cache honest. numba checks only each function's own file, so a
kernel compiled against an older version of a callee in another module would be reused (the
env's step kernel, in env.py, compiles the simulator's whole step into itself), and several
processes running different versions of the sources (a developer editing while a training
run goes on) would overwrite each other's entries. So the package's kernels cache in a
folder named by a hash of all its sources: each version has its own, and a stale one is
never read. numba's CACHE_DIR is set only while the kernels are defined, then restored.
`serial_and_parallel` compiles a batch kernel twice under names of their own, for the same reason."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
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


def serial_and_parallel(func):
    """(serial, threaded) njit compilations of `func`, whose loop over pans is a prange.

    numba keys its disk cache by the function's name, so each compilation gets a name of its
    own (`func`'s with "_serial" or "_parallel"), or the one compiled first would be loaded
    for both (a one-pan step then pays for thread launches)."""

    def renamed(suffix: str):
        name = f"{func.__name__}_{suffix}"
        clone = types.FunctionType(func.__code__, func.__globals__, name, func.__defaults__, func.__closure__)
        clone.__qualname__ = name
        return clone

    return njit(cache=True)(renamed("serial")), njit(cache=True, parallel=True)(renamed("parallel"))
