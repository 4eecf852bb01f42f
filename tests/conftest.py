"""Test-wide settings (pygame renders headless), the kernels' warm-up, and shared fixtures."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; each worker warms up on its own
    fcntl = None

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

ROOT = Path(__file__).resolve().parent.parent
WARM_UP_TIMEOUT_S = 1800


@pytest.fixture(scope="session", autouse=True)
def warm_kernels(tmp_path_factory):
    """Compiles the kernels most tests share before the first test (tests/warm_kernels.py, in
    a process of its own), one pytest-xdist worker at a time: the first compiles them into
    numba's disk cache, the others wait on the lock and then load them from it."""
    lock = tmp_path_factory.getbasetemp().parent / "warm_kernels.lock"
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    with open(lock, "w") as held:
        if fcntl is not None:
            fcntl.flock(held, fcntl.LOCK_EX)
        subprocess.run([sys.executable, str(ROOT / "tests" / "warm_kernels.py")], cwd=ROOT, check=True,
                       env=dict(os.environ, PYTHONPATH=path), timeout=WARM_UP_TIMEOUT_S)  # fmt: skip


@pytest.fixture(scope="session", autouse=True)
def sb3_log_folder(tmp_path_factory):
    """SB3's folder for a logger given none (SB3_LOGDIR; else it makes tempdir/SB3-<date> at every
    learn()) in the session's temporary folder, for SB3 models a test trains without train()."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))
        yield


@pytest.fixture
def datasets(tmp_path, monkeypatch):
    """A private Minari datasets folder (MINARI_DATASETS_PATH) for the test; returns its path."""
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path
