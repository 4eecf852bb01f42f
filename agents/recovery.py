"""A recording's journal, and the recovery of the episodes a killed recorder left unsaved.

While `record_episodes` (agents/record.py) plays, every finished episode is in the collector's
temporary Minari storage, <datasets root>/tmpXXXXXXXX/main_data.hdf5, flushed to the disk
(fsync) as the episode ends. Beside it, <datasets root>/.unsaved-tmpXXXXXXXX.json is the
recording's journal: the dataset id, what the save would write as metadata (the spaces and the
env spec too), and where the episodes are (the save's staging folder as well, once the save
began). The recording process holds a lock on the journal (flock) for as long as it runs; the
save removes it the moment the dataset is in place, and a failed save that kept the episodes
leaves it, unlocked.

So a recorder that dies without saving (SIGKILL, the OOM killer, a power loss, a crashed
interpreter) leaves a journal nobody holds, and `recover()` (granular-recover, scripts/recover.py)
saves its finished episodes as their dataset: under the id they were recorded for, or its next
free version when that is taken (nothing is ever replaced, --overwrite or not). The journal and
the temporary files go only once that dataset is in place; a journal still locked is a recording
still running, and is left alone. The episode in progress (in memory) is lost. The episodes are
read back one by one up to the first incomplete one, and Minari's own metadata.json, rewritten in
place after every episode (a kill can leave it empty), is not needed.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from typing import Any

from agents import dataset_save
from agents.datasets import RECORDING_KEY, _minari, datasets_root, jsonable

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; there run granular-recover only while nothing records
    fcntl = None  # type: ignore[assignment]

JOURNAL_PREFIX = ".unsaved-"
JOURNAL_SUFFIX = ".json"
FORMAT = "granular-env unsaved recording 1"
DATA_FILE = "main_data.hdf5"
KILLED = "killed"  # summary.ended_by of a recovered recording
RECOVER_COMMAND = "granular-recover (python scripts/recover.py)"


def journal_path(storage: str) -> str:
    """The journal of the recording whose temporary storage folder is `storage`."""
    root, name = os.path.split(os.path.abspath(storage))
    return os.path.join(root, f"{JOURNAL_PREFIX}{name}{JOURNAL_SUFFIX}")


def _fsync(path: str, *, folder: bool = False) -> None:
    """Flush a file (or a folder's entries) to the disk. A folder that cannot be (Windows, some
    file systems) is skipped; a file that cannot is an error (the disk fails)."""
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        if not folder:
            raise


def _write_locked(path: str, content: dict) -> int:
    """Write `content` as JSON to `path` through a new file, locked before it takes the name (the
    name never shows a half-written or unlocked journal); returns its fd, which holds the lock."""
    partial = f"{path}.{os.getpid()}-{threading.get_ident()}.partial"
    fd = os.open(partial, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        if fcntl is not None:
            fcntl.flock(fd, fcntl.LOCK_EX)
        data = json.dumps(content, indent=1).encode()
        while data:
            data = data[os.write(fd, data):]
        os.fsync(fd)
        os.replace(partial, path)
    except BaseException:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.remove(partial)
        raise
    _fsync(os.path.dirname(path), folder=True)
    return fd


class Journal:
    """The journal of one recording in progress (see the module doc)."""

    def __init__(self, path: str, content: dict, fd: int, about: dict | None = None):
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
        fd = _write_locked(self.path, self.content)
        os.close(self._fd)
        self._fd = fd

    def dataset_placed(self) -> None:
        """The dataset is in place: the journal goes (never raises: the dataset is saved)."""
        self.placed = True
        _remove(self.path)

    def close(self) -> None:
        """The recording is over: the journal goes unless a failed save kept the episodes; the
        lock is released."""
        if not (self.placed or self.kept):
            _remove(self.path)
        os.close(self._fd)


@dataclass
class Recovery:
    """What `recover` found at one journal, and did."""

    journal: str
    status: str  # "recovered", "unsaved" (found, with dry_run), "recording" (left alone), "empty", "failed"
    dataset_id: str | None = None  # the dataset it was recorded for
    saved_as: str | None = None  # where the episodes are now (a later version when that id was taken)
    episodes: int = 0
    detail: str = ""

    def line(self) -> str:
        what = f"{self.dataset_id!r}" if self.dataset_id else os.path.basename(self.journal)
        if self.status == "recovered":
            taken = "" if self.saved_as == self.dataset_id else f" (that id was taken: saved as {self.saved_as!r})"
            return f"recovered {what}: {self.episodes} episode(s){taken}"
        if self.status == "unsaved":
            return f"unsaved {what}: {self.episodes} finished episode(s), {self.detail}"
        return f"{self.status} {what}: {self.detail}"


def journals(root: str | None = None) -> list[str]:
    """The journals in the datasets folder (`root`, default datasets_root()), oldest name first."""
    root = datasets_root() if root is None else root
    try:
        names = os.listdir(root)
    except (FileNotFoundError, NotADirectoryError):
        return []
    return sorted(os.path.join(root, n) for n in names if n.startswith(JOURNAL_PREFIX) and n.endswith(JOURNAL_SUFFIX))


def recover_all(*, dry_run: bool = False) -> list[Recovery]:
    """`recover` every journal in the datasets folder."""
    _minari()  # the clear error when Minari is missing
    return [recover(path, dry_run=dry_run) for path in journals()]


def unsaved_note(prog: str) -> str | None:
    """One line for a recorder's start: the recordings a killed recorder left here, and the command
    that saves them; None when there are none."""
    left = [r for r in recover_all(dry_run=True) if r.status in ("unsaved", "failed")]
    if not left:
        return None
    names = ", ".join(repr(r.dataset_id) for r in left[:3]) + (" ..." if len(left) > 3 else "")
    return (f"{prog}: note: {len(left)} recording(s) stopped without saving (a killed process) are in "
            f"{datasets_root()}: {names}; save them with {RECOVER_COMMAND}")


def recover(path: str, *, dry_run: bool = False) -> Recovery:
    """Save the finished episodes the journal at `path` names as their dataset, then remove the
    journal and the temporary files (see the module doc); dry_run: only say what is there."""
    try:
        f = open(path, "r+b")
    except FileNotFoundError:
        return Recovery(path, "empty", detail="its recording was saved meanwhile")
    with f:
        if fcntl is not None:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                content = _read(f, path, quiet=True)
                return Recovery(path, "recording", content.get("dataset_id"),
                                detail=f"still recording (process {content.get('pid', '?')}): left alone")
        if not _same_file(f.fileno(), path):  # saved or rewritten between the open and the lock
            return recover(path, dry_run=dry_run)
        try:
            content = _read(f, path)
        except ValueError as err:
            return Recovery(path, "failed", detail=f"{err}; left as it is")
        return _recover_locked(path, content, dry_run)


def _same_file(fd: int, path: str) -> bool:
    try:
        return os.path.samestat(os.fstat(fd), os.stat(path))
    except FileNotFoundError:
        return False


def _read(f, path: str, quiet: bool = False) -> dict[str, Any]:
    """The journal's content; ValueError when it is none (quiet: {} instead)."""
    try:
        f.seek(0)
        content = json.loads(f.read())
        if not (isinstance(content, dict) and content.get("format") == FORMAT):
            raise ValueError(f"not a journal of this version ({FORMAT!r})")
        for key in ("dataset_id", "storage", "storage_metadata", "about", "env"):
            content[key]  # noqa: B018 - KeyError below
    except (OSError, ValueError, KeyError) as err:
        if quiet:
            return {}
        raise ValueError(f"the journal {path} is unreadable ({type(err).__name__}: {err})") from err
    return content


def _recover_locked(path: str, content: dict, dry_run: bool) -> Recovery:
    dataset_id = content["dataset_id"]
    source = _source(path, content)
    if source is None:
        if not dry_run:
            _discard(path, content)
        return Recovery(path, "empty", dataset_id, detail="no episode left to save (saved, or none had finished)")
    try:
        storage = _open_storage(source, content["storage_metadata"])
        count = complete_episodes(storage)
    except (OSError, ValueError, KeyError, TypeError) as err:
        return Recovery(path, "failed", dataset_id, detail=f"{os.path.join(source, DATA_FILE)} is unreadable "
                                                           f"({type(err).__name__}: {err}); left as it is")
    if count == 0:
        if not dry_run:
            _discard(path, content)
        return Recovery(path, "empty", dataset_id, detail="the first episode had not finished")
    if dry_run:
        return Recovery(path, "unsaved", dataset_id, episodes=count, detail=f"in {source}, left by process "
                                                                           f"{content.get('pid', '?')}")
    try:
        saved_as = _save(storage, count, content, path)
    except Exception as err:  # noqa: BLE001 - named, and nothing is removed
        return Recovery(path, "failed", dataset_id, episodes=count,
                        detail=f"{type(err).__name__}: {err}; left as it is")
    _discard(path, content)
    return Recovery(path, "recovered", dataset_id, saved_as, count)


def _ours(path: str, journal: str) -> bool:
    """Whether `path` is a folder the recorder made beside its journal (a journal names no other)."""
    if not path:
        return False
    name = os.path.basename(path)
    return (os.path.dirname(os.path.abspath(path)) == os.path.dirname(os.path.abspath(journal))
            and (name.startswith("tmp") or name.startswith(dataset_save.STAGING_PREFIX)))


def _source(path: str, content: dict) -> str | None:
    """The folder holding the episodes' storage file: the staging folder's once the save moved it
    there, else the temporary storage; None when neither has it."""
    staging, storage = content.get("staging") or "", content["storage"]
    folders = [os.path.join(staging, "dataset", "data")] if _ours(staging, path) else []
    folders += [storage] if _ours(storage, path) else []
    return next((folder for folder in folders if os.path.isfile(os.path.join(folder, DATA_FILE))), None)


def _discard(path: str, content: dict) -> None:
    """Remove the journal, then the temporary storage and staging folders it names."""
    with contextlib.suppress(FileNotFoundError):
        os.remove(path)
    for folder in (content.get("staging") or "", content["storage"]):
        if _ours(folder, path):
            shutil.rmtree(folder, ignore_errors=True)


def _open_storage(folder: str, metadata: dict):
    """The Minari storage in `folder`, read with the spaces the journal holds (not its metadata.json)."""
    import h5py
    from minari.dataset._storages import get_minari_storage
    from minari.serialization import deserialize_space

    if metadata.get("data_format", "hdf5") != "hdf5":
        raise ValueError(f"only HDF5 storage is recovered, this is {metadata.get('data_format')!r}")
    with h5py.File(os.path.join(folder, DATA_FILE), "r"):
        pass  # unreadable: OSError
    return get_minari_storage("hdf5")(pathlib.Path(folder), deserialize_space(metadata["observation_space"]),
                                      deserialize_space(metadata["action_space"]),
                                      jpeg_encoding=bool(metadata.get("jpeg_encoding", True)))


def _lengths(value) -> list[int]:
    """The length of each array of a decoded episode's field (nested dicts and tuples of arrays)."""
    if isinstance(value, dict):
        value = tuple(value.values())
    if isinstance(value, tuple):
        return [n for item in value for n in _lengths(item)]
    return [len(value)]


def complete_episodes(storage) -> int:
    """How many of the storage's episodes, from the first, are complete: each stored whole (all its
    arrays, of one length), and ended (terminated or truncated). A kill while Minari stored an
    episode leaves that one incomplete (or missing), and metadata.json maybe empty or behind."""
    count = 0
    while True:
        try:
            (episode,) = storage.get_episodes([count])
            (meta,) = storage.get_episode_metadata([count])
        except (KeyError, OSError, ValueError, IndexError):
            return count
        steps = len(episode["rewards"])
        ends = episode["terminations"], episode["truncations"]
        if not (steps and steps == int(meta.get("total_steps", -1)) and all(len(e) == steps for e in ends)
                and bool(ends[0][-1] or ends[1][-1]) and set(_lengths(episode["actions"])) == {steps}
                and set(_lengths(episode["observations"])) == {steps + 1}):
            return count
        count += 1


def _save(storage, count: int, content: dict, journal: str) -> str:
    """Write the first `count` episodes of `storage` as a new dataset in a staging folder, and move
    it into the place of the journal's dataset id (its next free version when that is taken);
    returns the id it has. The journal goes the moment the dataset is in place."""
    from gymnasium.envs.registration import EnvSpec
    from minari.data_collector.callbacks import EpisodeMetadataCallback
    from minari.dataset.minari_storage import MinariStorage

    from agents.record import RecordingSummary  # here: agents.record imports this module

    meta, about = content["storage_metadata"], content["about"]
    dataset_id = dataset_save._free_id(content["dataset_id"])
    staging = tempfile.mkdtemp(prefix=dataset_save.STAGING_PREFIX, dir=os.path.dirname(journal))
    staged = os.path.join(staging, "dataset")
    try:
        os.makedirs(os.path.join(staged, "data"))
        target = MinariStorage.new(os.path.join(staged, "data"), observation_space=storage.observation_space,
                                   action_space=storage.action_space, jpeg_encoding=storage.jpeg_encoding)
        if meta.get("env_spec") is not None:
            target.update_metadata({"env_spec": meta["env_spec"]})
        for index in range(count):
            _copy_episode(storage, target, index)
        target.update_episode_metadata(target.apply(EpisodeMetadataCallback()))
        summary = RecordingSummary(dataset_id, ended_by=KILLED, detail=(
            f"the recording process ({content.get('pid', '?')}) stopped without saving (SIGKILL, an OOM kill, a "
            f"power loss); granular-recover saved its finished episodes"))
        dataset_save._match_stored(summary, target)
        env_spec = EnvSpec.from_json(meta["env_spec"]) if meta.get("env_spec") is not None else None
        target.update_metadata(dataset_save._dataset_metadata(env_spec, dataset_id, about["device"], about["player"],
                                                              about["description"]))
        entry = dataset_save._recording_entry(content["env"], summary, about["device"], about["device_info"],
                                              about["player"])
        target.update_metadata({RECORDING_KEY: jsonable(entry)})
        return dataset_save.place(staged, dataset_id, False, on_placed=lambda: _remove(journal))
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _copy_episode(source, target, index: int) -> None:
    from minari.data_collector.episode_buffer import EpisodeBuffer

    (episode,), (meta,) = source.get_episodes([index]), source.get_episode_metadata([index])
    target.update_episodes([EpisodeBuffer(
        id=index, seed=meta.get("seed"), observations=episode["observations"], actions=episode["actions"],
        rewards=episode["rewards"], terminations=episode["terminations"], truncations=episode["truncations"],
        infos=episode.get("infos"))])


def _remove(path: str) -> None:
    with contextlib.suppress(OSError):
        os.remove(path)
        _fsync(os.path.dirname(path), folder=True)
