"""A recording's journal: what granular-recover (agents/recovery.py) needs to save the episodes of a
recorder that was killed.

While `record_episodes` (agents/record.py) plays, every finished episode is in the collector's
temporary Minari storage, <datasets root>/tmpXXXXXXXX/main_data.hdf5, flushed to the disk
(fsync) as the episode ends. Beside it, <datasets root>/.unsaved-tmpXXXXXXXX.json is the
recording's journal: the dataset id, what the save would write as metadata (the spaces and the
env spec too), and where the episodes are (the save's staging folder as well, once the save
began). The recording process holds a lock on the journal (flock) for as long as it runs; the
save removes it the moment the dataset is in place, and a failed save that kept the episodes
leaves it, unlocked. Without locks (no fcntl: Windows) the journal is open only while it is
written, and closed before it takes its name: Windows renames no file that is open, nor onto
one, and removes none.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time

from agents.datasets import jsonable

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; there run granular-recover only while nothing records
    fcntl = None  # type: ignore[assignment]

JOURNAL_PREFIX = ".unsaved-"
JOURNAL_SUFFIX = ".json"
FORMAT = "granular-env unsaved recording 1"
DATA_FILE = "main_data.hdf5"
PARTIAL_SUFFIX = ".partial"  # a journal's copy being written, before it takes the journal's name


def journal_path(storage: str) -> str:
    """The journal of the recording whose temporary storage folder is `storage`."""
    root, name = os.path.split(os.path.abspath(storage))
    return os.path.join(root, f"{JOURNAL_PREFIX}{name}{JOURNAL_SUFFIX}")


def partials(path: str) -> list[str]:
    """The unfinished copies of the journal at `path` beside it: what a kill inside `_write_locked` leaves."""
    folder, name = os.path.split(os.path.abspath(path))
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    return sorted(os.path.join(folder, n) for n in names if n.startswith(f"{name}.") and n.endswith(PARTIAL_SUFFIX))


def _fsync(path: str, *, folder: bool = False) -> None:
    """Flush a file (or a folder's entries) to the disk. A folder that cannot be (Windows, some
    file systems) is skipped; a file that cannot is an error (the disk fails). A file is opened
    for writing: Windows flushes none through a read-only handle (FlushFileBuffers, EBADF)."""
    try:
        fd = os.open(path, os.O_RDONLY if folder else os.O_RDWR | getattr(os, "O_BINARY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        if not folder:
            raise


def _write_locked(path: str, content: dict) -> int | None:
    """Write `content` as JSON to `path` through a new file, locked before it takes the name (the
    name never shows a half-written or unlocked journal); returns its fd, which holds the lock.
    Without locks (no fcntl: Windows) no fd is held (None): the file is closed, once flushed to the
    disk, before it takes the name, for Windows renames no open file, nor onto one (a journal is
    never open on our side there when it is replaced or removed)."""
    partial = f"{path}.{os.getpid()}-{threading.get_ident()}{PARTIAL_SUFFIX}"
    fd = os.open(partial, os.O_RDWR | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o644)
    held: int | None = fd
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        data = json.dumps(content, indent=1).encode()
        while data:
            data = data[os.write(fd, data) :]
        os.fsync(fd)  # on the disk before it takes the name
        if fcntl is None:
            held = None
            os.close(fd)
        os.replace(partial, path)
    except BaseException:
        _close(held)
        with contextlib.suppress(OSError):
            os.remove(partial)
        raise
    _fsync(os.path.dirname(path), folder=True)
    return held


def _close(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)


class Journal:
    """The journal of one recording in progress (see the module doc)."""

    def __init__(self, path: str, content: dict, fd: int | None, about: dict | None = None):
        self.path, self.content, self._fd = path, content, fd
        self._about = about  # record_episodes' own: a phone's calibration changes as it plays
        self.placed = False  # the dataset is in place: the journal is gone
        self.kept = False  # a failed save kept the episodes: the journal stays, for recover()

    @classmethod
    def start(cls, collector, facts: dict, dataset_id: str, about: dict) -> Journal:
        """The journal of a recording into `collector` (a minari.DataCollector) for `dataset_id`;
        facts: dataset_save.env_facts(env); about: record_episodes' device, player, device_info,
        description and overwrite."""
        from minari.dataset.minari_storage import MinariStorage

        storage = os.path.abspath(collector._tmp_dir.name)
        content = {
            "format": FORMAT, "dataset_id": dataset_id, "pid": os.getpid(), "started": time.time(),
            "storage": storage, "staging": None, "storage_metadata": MinariStorage.read_raw_metadata(storage),
            "about": jsonable(about), "env": facts,
        }  # fmt: skip
        _fsync(storage, folder=True)  # its files' names, as the journal's
        path = journal_path(storage)
        return cls(path, content, _write_locked(path, content), about)

    def episode_stored(self) -> None:
        """An episode ended and Minari stored it: flush the storage file to the disk, and the
        journal's metadata when it changed (a phone's Centre sets its calibration)."""
        _fsync(os.path.join(self.content["storage"], DATA_FILE))
        about = jsonable(self._about) if self._about is not None else self.content["about"]
        if about != self.content["about"]:
            self.content["about"] = about
            self._rewrite()

    def saving_to(self, staging: str) -> None:
        """The save begins: the episodes move to the staging folder `staging`."""
        self.content["staging"] = os.path.abspath(staging)
        self._rewrite()

    def _rewrite(self) -> None:
        fd = _write_locked(self.path, self.content)  # the old one's lock holds until the new one has the name
        _close(self._fd)
        self._fd = fd

    def dataset_placed(self) -> None:
        """The dataset is in place: the journal goes (never raises: the dataset is saved)."""
        self.placed = True
        _remove(self.path)

    def close(self) -> None:
        """The recording is over: the journal goes unless a failed save kept the episodes; the
        lock is released."""
        if not (self.placed or self.kept):
            _remove(self.path)  # still locked: no recovery takes it between the unlock and the removal
        _close(self._fd)
        self._fd = None


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        os.remove(path)
        _fsync(os.path.dirname(path), folder=True)
