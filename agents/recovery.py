"""The recovery of the episodes a killed recorder left unsaved, from its journal (agents/journal.py:
beside the temporary storage of the episodes, it names their dataset; the recorder holds a lock
on it while it runs, and removes it once the dataset is in place).

A recorder that dies without saving (SIGKILL, the OOM killer, a power loss, a crashed
interpreter) leaves a journal nobody holds, and `recover()` (granular-recover, scripts/recover.py)
saves its finished episodes as their dataset: under the id they were recorded for, or its next
free version when that is taken (nothing is ever replaced, --overwrite or not). The temporary
files go only once that dataset is in place, and the journal after them: the dataset's "recording"
entry names the journal (recovered_from), so a recovery killed before it removed them is finished by
the next, which saves nothing twice. A journal still locked is a recording still running, and is
left alone; without file locks (no fcntl: Windows) none can be told from a killed recording's, so
nothing is saved without the caller's word that nothing records (NoFileLocks). The episode in
progress (in memory) is lost. The episodes are read back one by one up to the first incomplete
one, and Minari's own metadata.json, rewritten in place after every episode (a kill can leave it
empty), is not needed.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import re
import shutil
from typing import Any

from agents import dataset_save
from agents.datasets import RECORDING_KEY, _minari, dataset_path, datasets_root, jsonable
from agents.journal import DATA_FILE, FORMAT, _remove, partials
from agents.recovery_folders import (
    Recovery,
    _beside,
    _metadata,
    _recovery_staging,
    journals,
    remove_if_empty,
    unjournaled,
)

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; there granular-recover saves only when told nothing records
    fcntl = None  # type: ignore[assignment]

KILLED = "killed"  # summary.ended_by of a recovered recording
RECOVERED_FROM = "recovered_from"  # a recovered dataset's "recording" entry: the journal it was saved from
KILLED_RECOVERY = "by a granular-recover killed before it removed the journal"
NO_LOCKS = "no file locks here (no fcntl, as on Windows)"
NOTHING_RECORDS = "--nothing-records"  # granular-recover's word, where there are no locks, that no recorder runs
RECOVER_COMMAND = "granular-recover (python scripts/recover.py)"
LIST_COMMAND = "granular-recover --list (python scripts/recover.py --list)"


class NoFileLocks(RuntimeError):
    """Without file locks a recording still running looks like a killed one: granular-recover would take its
    episodes (and remove its files) while it plays. It saves only when told that nothing records."""


def recover_all(*, dry_run: bool = False, nothing_records: bool = False) -> list[Recovery]:
    """`recover` every journal in the datasets folder, then list the folders no journal names (`unjournaled`).
    nothing_records: where there are no file locks, the caller's word that no recorder runs (NoFileLocks)."""
    _minari()  # the clear error when Minari is missing
    _check_locks(dry_run, nothing_records)
    return [recover(path, dry_run=dry_run, nothing_records=nothing_records) for path in journals()] + unjournaled()


def _check_locks(dry_run: bool, nothing_records: bool) -> None:
    if fcntl is None and not (dry_run or nothing_records):
        raise NoFileLocks(f"{NO_LOCKS}: a recording still running cannot be told from a killed one, and saving it "
                          f"would take its episodes while it plays; stop every teleop.py and granular-serve-teleop, "
                          f"then run granular-recover {NOTHING_RECORDS} (--list changes nothing)")


def unsaved_note(prog: str) -> str | None:
    """One line for a recorder's start: the recordings a killed recorder left here, and the command
    that saves them, and the folders with episodes that no journal names (`unjournaled`: granular-recover
    --list says what they hold); None when there are neither."""
    found = recover_all(dry_run=True)
    left = [r for r in found if r.status in ("unsaved", "failed")]
    loose = [r for r in found if r.status == "unjournaled"]
    parts = []
    if left:
        names = ", ".join(repr(r.dataset_id) for r in left[:3]) + (" ..." if len(left) > 3 else "")
        unsure = "" if fcntl is not None else f" ({NO_LOCKS}: some may be recordings still running)"
        parts.append(f"{len(left)} recording(s) stopped without saving (a killed process) are in {datasets_root()}: "
                     f"{names}{unsure}; save them with {RECOVER_COMMAND}")
    if loose:
        parts.append(f"{len(loose)} folder(s){'' if left else f' in {datasets_root()}'} hold episodes that no journal "
                     f"names (a tmpXXXXXXXX/ of an older recorder, a .recording-*/ a failed save kept), which granular-"
                     f"recover lists but does not save: see them with {LIST_COMMAND}")
    return f"{prog}: note: " + "; and ".join(parts) if parts else None


def recover(path: str, *, dry_run: bool = False, nothing_records: bool = False) -> Recovery:
    """Save the finished episodes the journal at `path` names as their dataset, then remove the
    journal and the temporary files (see the module doc); dry_run: only say what is there.
    nothing_records: see recover_all (NoFileLocks without it, where there are no file locks)."""
    _check_locks(dry_run, nothing_records)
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
            return recover(path, dry_run=dry_run, nothing_records=nothing_records)
        try:
            content = _read(f, path)
        except ValueError as err:
            return Recovery(path, "failed", detail=f"{err}; left as it is")
        if fcntl is not None:  # under the lock
            found = _recover_locked(path, content, dry_run)
    if fcntl is None:  # no lock to hold, and Windows removes no file that is open here (the journal, at the end)
        found = _recover_locked(path, content, dry_run)
    if fcntl is None and found.status == "unsaved":
        found.detail += f" ({NO_LOCKS}: it may be a recording still running)"
    return found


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
    placed = _placed_before(path, content)
    if placed is not None:
        return _finish_placed(path, content, *placed, dry_run)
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


def _origin(path: str, content: dict) -> dict:
    """What names this journal in the dataset recovered from it (its RECOVERED_FROM)."""
    return {"journal": os.path.basename(path), "pid": content.get("pid"), "started": content.get("started")}


def _placed_before(path: str, content: dict) -> tuple[str, int] | None:
    """(id, episodes) of the dataset an earlier recovery of this journal placed (at the journal's id or a later
    version: its "recording" entry names the journal), or None: a kill between placing it and removing the
    journal left the journal."""
    from minari.dataset.minari_dataset import gen_dataset_id, parse_dataset_id

    try:
        namespace, name, version = parse_dataset_id(content["dataset_id"])
        names = os.listdir(os.path.dirname(dataset_path(content["dataset_id"])))
    except (OSError, ValueError):
        return None
    later = sorted(int(n[len(name) + 2:]) for n in names if re.fullmatch(rf"{re.escape(name)}-v\d+", n))
    for dataset_id in (gen_dataset_id(namespace, name, v) for v in later if v >= version):
        meta = _metadata(os.path.join(dataset_path(dataset_id), "data"))
        if meta is None:
            continue
        entry = meta.get(RECORDING_KEY)
        if isinstance(entry, dict) and entry.get(RECOVERED_FROM) == _origin(path, content):
            episodes = meta.get("total_episodes")
            return dataset_id, episodes if isinstance(episodes, int) else -1  # -1: _finish_placed keeps all
    return None


def _finish_placed(path: str, content: dict, saved_as: str, episodes: int, dry_run: bool) -> Recovery:
    """The journal's episodes are saved already (`_placed_before`): remove what is left, once it is sure the
    dataset holds every one of them."""
    dataset_id, source = content["dataset_id"], _source(path, content)
    try:
        left = 0 if source is None else complete_episodes(_open_storage(source, content["storage_metadata"]))
    except (OSError, ValueError, KeyError, TypeError):
        left = -1
    if source is not None and (left < 0 or left != episodes):
        holds = f"holds {episodes} episode(s)" if episodes >= 0 else "has an unreadable metadata.json"
        return Recovery(path, "failed", dataset_id, saved_as, max(episodes, 0), detail=(
            f"{saved_as!r} names this journal but {holds}, and {source} "
            f"{'is unreadable' if left < 0 else f'holds {left}'}; left as it is"))
    if dry_run:
        return Recovery(path, "saved", dataset_id, saved_as, episodes,
                        detail=f"{KILLED_RECOVERY}; granular-recover removes that journal and its files")
    _discard(path, content)
    also = "" if saved_as == dataset_id else f" as {saved_as!r}"
    return Recovery(path, "recovered", dataset_id, saved_as, episodes,
                    detail=f"saved already{also}, {KILLED_RECOVERY}: only that journal and its files were left")


def _source(path: str, content: dict) -> str | None:
    """The folder holding the episodes' storage file: the staging folder's once the save moved it
    there, else the temporary storage; None when neither has it."""
    staging, storage = _beside(path, content.get("staging")), _beside(path, content["storage"])
    folders = [os.path.join(staging, "dataset", "data")] if staging else []
    folders += [storage] if storage else []
    return next((folder for folder in folders if os.path.isfile(os.path.join(folder, DATA_FILE))), None)


def _discard(path: str, content: dict) -> None:
    """Remove the temporary storage and staging folders the journal names (and its recovery's), its unfinished
    copies, then the journal: a kill in between leaves the journal, and the next recovery finishes the job."""
    for folder in (_beside(path, content.get("staging")), _beside(path, content["storage"]), _recovery_staging(path)):
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
    for copy in partials(path):  # what a kill while the journal was rewritten left: the journal's copies,
        with contextlib.suppress(OSError, ValueError, AttributeError, TypeError):  # and the staging one names,
            with open(copy, "rb") as f:  # made by then but not yet named by the journal: empty, or it stays
                staging = _beside(path, json.loads(f.read()).get("staging"))
            if staging is not None:
                remove_if_empty(staging)
        _remove(copy)
    _remove(path)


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
    returns the id it has. Its "recording" entry names the journal (RECOVERED_FROM), which stays
    until the caller has removed the temporary files (`_discard`)."""
    from gymnasium.envs.registration import EnvSpec
    from minari.data_collector.callbacks import EpisodeMetadataCallback
    from minari.dataset.minari_storage import MinariStorage

    from agents.record import RecordingSummary  # here: agents.record imports this module

    meta, about = content["storage_metadata"], content["about"]
    dataset_id = dataset_save._free_id(content["dataset_id"])
    staging = _recovery_staging(journal)
    shutil.rmtree(staging, ignore_errors=True)  # what a recovery killed before it placed the dataset left: a copy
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
        target.update_metadata({RECORDING_KEY: jsonable({**entry, RECOVERED_FROM: _origin(journal, content)})})
        return dataset_save.place(staged, dataset_id, False)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _copy_episode(source, target, index: int) -> None:
    from minari.data_collector.episode_buffer import EpisodeBuffer

    (episode,), (meta,) = source.get_episodes([index]), source.get_episode_metadata([index])
    target.update_episodes([EpisodeBuffer(
        id=index, seed=meta.get("seed"), observations=episode["observations"], actions=episode["actions"],
        rewards=episode["rewards"], terminations=episode["terminations"], truncations=episode["truncations"],
        infos=episode.get("infos"))])
