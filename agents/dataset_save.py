"""Writing what agents/record.py played into place as a Minari dataset, transactionally.

The dataset is assembled in a hidden staging folder of the datasets root and renamed into
place only when complete; an existing one (with overwrite) is swapped out only then,
atomically where the kernel can exchange two paths. A save that fails keeps the episodes
played and names where: the collector's temporary storage before they were moved into the
staging folder, that folder (a complete Minari dataset, with the command that moves it into
place) after; only a save that succeeds removes it. The recording's journal (agents/journal.py)
names the staging folder from the start of the save, and goes the moment the dataset is in place.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import errno
import json
import os
import shlex
import shutil
import tempfile
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from agents.datasets import (
    CODE_PERMALINK,
    RECORDING_KEY,
    _minari,
    dataset_path,
    datasets_root,
    jsonable,
    replaced_name,
)

if TYPE_CHECKING:
    from agents.record import RecordingSummary

STAGING_PREFIX = ".recording-"  # hidden: minari's listing skips hidden folders


def save(collector, env, dataset_id, summary, *, overwrite, device, player, device_info, description, journal=None):
    """Assemble the dataset in a hidden staging folder of the datasets root, then rename it into
    place (with overwrite, swapping out an existing one only now). Without overwrite a dataset
    saved under `dataset_id` since the recording began (another process) is never replaced: the
    episodes go to the next free version, which summary.dataset_id then names. Returns the
    loaded MinariDataset, or None (and writes nothing) when no episode could be stored.
    journal: the recording's (agents/journal.py): it is told of the staging folder and of the
    dataset in place, and its `kept` set when a failed save kept the episodes."""
    minari = _minari()
    from minari.dataset.minari_storage import MinariStorage

    if not overwrite:
        dataset_id = _free_id(dataset_id)
    metadata = _dataset_metadata(env.spec, dataset_id, device, player, description)
    root = datasets_root()
    os.makedirs(root, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=root)
    staged = os.path.join(staging, "dataset")
    data = os.path.join(staged, "data")
    in_staging = keep = False  # once _save_to_disk moved the episodes here, only this folder holds them
    try:
        os.makedirs(data)
        _drop_a_stored_buffer(collector, summary)
        if journal is not None:  # from now on the episodes may be in either folder
            journal.saving_to(staging)
        collector._reset_storage = lambda: None  # no fresh temporary storage after it: a kill would leave it behind
        collector._save_to_disk(data, metadata)  # flushes the unfinished episode, truncated
        in_staging = True
        storage = MinariStorage.read(data)
        if storage.total_episodes == 0:  # no empty dataset, whatever failed before
            return None
        _match_stored(summary, storage)
        entry = _recording_entry(env_facts(env), summary, device, device_info, player)
        storage.update_metadata({RECORDING_KEY: jsonable(entry)})
        dataset_id = place(staged, dataset_id, overwrite, on_placed=None if journal is None else journal.dataset_placed)
    except BaseException as err:
        keep = os.path.isdir(data) and bool(os.listdir(data))
        if in_staging:
            _keep_staged(staged, dataset_id, err)
        kept_storage = not in_staging and _keep_collected(collector, err, data)
        if journal is not None:
            journal.kept = keep or kept_storage
        raise
    finally:
        if not keep:  # a failed save keeps it while it holds what was played
            shutil.rmtree(staging, ignore_errors=True)
        if in_staging:
            with contextlib.suppress(AttributeError, OSError):
                collector._tmp_dir.cleanup()  # the temporary storage, emptied by _save_to_disk
    summary.dataset_id = dataset_id
    return minari.load_dataset(dataset_id)


def _drop_a_stored_buffer(collector, summary: RecordingSummary) -> None:
    """A late signal stopped collector.step just after Minari stored the summary's last episode:
    its buffer still holds that episode, which flushing would store twice."""
    stored = getattr(getattr(collector, "_storage", None), "total_episodes", 0)
    if len(getattr(collector, "_buffer", None) or ()) and stored >= summary.episodes:
        collector._buffer = None


def place(staged: str, dataset_id: str, overwrite: bool, *, on_placed: Callable[[], None] | None = None) -> str:
    """Move the complete dataset folder `staged` into the place of `dataset_id` (with overwrite,
    swapping out what is there; without, the next free version when it was taken meanwhile) and
    return the id it has. on_placed() runs once it is there, before the dataset it replaced goes
    (the journal is removed: no recovery may take that one for the episodes)."""
    from minari.dataset.minari_dataset import parse_dataset_id

    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is not None:
        _ensure_namespace(namespace)
    if overwrite:
        replaced = _swap_in(staged, dataset_path(dataset_id))
    else:
        dataset_id, replaced = _move_in(staged, dataset_id), None
    if on_placed is not None:
        on_placed()
    if replaced is not None:
        shutil.rmtree(replaced, ignore_errors=True)
    return dataset_id


def _ensure_namespace(namespace: str) -> None:
    """Create a new namespace; one that another saver created meanwhile (after the check, before
    create_namespace, which refuses it with a ValueError) is taken as it is."""
    from minari.namespace import create_namespace, list_local_namespaces

    if namespace in list_local_namespaces():
        return
    try:
        create_namespace(namespace)
    except ValueError:
        if namespace not in list_local_namespaces():
            raise


def _match_stored(summary: RecordingSummary, storage) -> None:
    """Make the summary's per-episode lists those of the stored episodes. Only the last of them can
    differ: a signal that stops collector.step after Minari took the step (buffered or stored it)
    leaves that step out of the summary. That episode and any after it are read back from storage
    (their success, not stored, stays the summary's; False for one the summary lacks)."""
    total = storage.total_episodes
    first = max(0, min(total, summary.episodes) - 1)
    successes = list(summary.successes)
    for values in (summary.seeds, summary.returns, summary.lengths, summary.successes):
        del values[first:]
    indices = range(first, total)
    for index, episode, meta in zip(indices, storage.get_episodes(indices), storage.get_episode_metadata(indices)):
        summary.start_episode(int(meta["seed"]))  # every episode is reset with its seed
        summary.returns[-1] = sum(float(reward) for reward in episode["rewards"])
        summary.lengths[-1] = len(episode["rewards"])
        summary.successes[-1] = successes[index] if index < len(successes) else False


def _dataset_metadata(env_spec, dataset_id: str, device: str, player: str | None, description: str | None) -> dict:
    """Minari's own metadata (env_spec: the env's EnvSpec or None): author = the player, algorithm_name = the device."""
    from minari.utils import _generate_dataset_metadata

    env_id = env_spec.id if env_spec is not None else None
    with warnings.catch_warnings():
        # Minari warns for every optional field left empty (email, permalink, eval env).
        optional = r"`(author|author_email|code_permalink|eval_env|algorithm_name|description)`"
        warnings.filterwarnings("ignore", message=optional, category=UserWarning)
        return _generate_dataset_metadata(
            dataset_id,
            copy.deepcopy(env_spec),
            eval_env=None,
            algorithm_name=device,
            author=player or "unknown",
            author_email=None,
            code_permalink=CODE_PERMALINK,
            ref_min_score=None,
            ref_max_score=None,
            expert_policy=None,
            num_episodes_average_score=100,
            description=description or f"{device} episodes of {env_id}",
            requirements=None,
        )


def env_facts(env) -> dict:
    """What the "recording" entry says of the env (JSON): its id, task and control rate."""
    return jsonable({
        "env_id": env.spec.id if env.spec is not None else None,
        "task": getattr(env.unwrapped, "task_name", None),
        "control_hz": env.metadata.get("render_fps"),
    })


def _recording_entry(facts: dict, summary: RecordingSummary, device: str, device_info: dict | None,
                     player: str | None) -> dict:
    """The dataset's "recording" metadata entry (`recording_metadata` reads it back); facts: env_facts(env)."""
    return {
        "env_id": facts["env_id"],
        "task": facts["task"],
        "device": device,
        "device_info": device_info or {},
        "player": player,
        "seeds": summary.seeds,
        "returns": summary.returns,
        "control_hz": facts["control_hz"],
        "ended_by": summary.ended_by,
        "detail": summary.detail,
    }


def _keep_collected(collector, err: BaseException, data: str) -> bool:
    """After a save that failed before the episodes were all in `data` (the staging folder):
    keep the collector's temporary storage (the episodes finished before the failure) instead
    of letting it be removed, and say where it is (and where the files moved so far are).
    Whether it kept that storage."""
    tmp: Any = getattr(collector, "_tmp_dir", None)
    finalizer: Any = getattr(tmp, "_finalizer", None)
    kept = finalizer is not None and os.path.isdir(tmp.name) and bool(os.listdir(tmp.name))
    if kept:
        finalizer.detach()
        err.add_note(f"the episodes played are kept in {tmp.name} (Minari storage files; granular-recover "
                     "saves them as the dataset)")
    if os.path.isdir(data) and os.listdir(data):
        err.add_note(f"the Minari storage files moved before the failure are in {data}")
    return kept


def _keep_staged(staged: str, dataset_id: str, err: BaseException) -> None:
    """After a save that failed once the episodes were in the staging folder: it is kept (the
    only copy of them), and the note names it with the command that moves it into place."""
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        with open(os.path.join(staged, "data", "metadata.json"), encoding="utf-8") as f:
            dataset_id = json.load(f)["dataset_id"]  # _move_in's later version, where it got that far
    err.add_note(
        f"the episodes played are kept in {staged} (a complete Minari dataset folder, {dataset_id!r}); to recover "
        f"them, run granular-recover (scripts/recover.py), or move it into place under the datasets root: "
        f"{move_command(staged, dataset_id)}"
    )


def move_command(staged: str, dataset_id: str) -> str:
    """The shell line that moves the dataset folder `staged` (in a staging folder of the datasets root)
    into the place of `dataset_id`, and removes the staging folder."""
    target = dataset_path(dataset_id)
    quoted = [shlex.quote(path) for path in (os.path.dirname(target), staged, target, os.path.dirname(staged))]
    taken = " (something is there now: move it away first)" if os.path.lexists(target) else ""
    return f"mkdir -p {quoted[0]} && mv {quoted[1]} {quoted[2]} && rmdir {quoted[3]}{taken}"


def _exchange(a: str, b: str) -> bool:
    """Atomically swap two existing paths (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def _swap_in(staged: str, target: str) -> str | None:
    """Move the complete dataset folder `staged` to `target`; an existing `target` is replaced
    in one atomic exchange, or else moved aside to a hidden name first. Returns where the
    replaced dataset is now, for the caller to remove (None: nothing was there)."""
    os.makedirs(os.path.dirname(target), exist_ok=True)
    if not os.path.lexists(target):
        os.rename(staged, target)
        return None
    if not _exchange(staged, target):
        aside = os.path.join(os.path.dirname(target), replaced_name(os.path.basename(target), os.getpid()))
        os.rename(target, aside)
        os.rename(staged, target)
        return aside
    return staged  # the old dataset, exchanged


def _taken(dataset_id: str) -> bool:
    """Whether anything but an empty folder is at this id's place."""
    path = dataset_path(dataset_id)
    return os.path.lexists(path) and not (os.path.isdir(path) and not os.listdir(path))


def _free_id(dataset_id: str) -> str:
    """`dataset_id`, or its first later version with nothing at its place."""
    from minari.dataset.minari_dataset import gen_dataset_id, parse_dataset_id

    namespace, name, version = parse_dataset_id(dataset_id)
    while _taken(dataset_id):
        version += 1
        dataset_id = gen_dataset_id(namespace, name, version)
    return dataset_id


def rename_noreplace(src: str, dst: str) -> None:
    """os.rename that never replaces `dst`: FileExistsError when it exists (atomically where the
    kernel has renameat2 RENAME_NOREPLACE; else checked just before)."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        renameat2 = None
    if renameat2 is not None:
        at_fdcwd, flag_noreplace = -100, 1
        if renameat2(at_fdcwd, os.fsencode(src), at_fdcwd, os.fsencode(dst), flag_noreplace) == 0:
            return
        code = ctypes.get_errno()
        if code not in (errno.EINVAL, errno.ENOSYS):  # those two: the flag is unsupported here
            raise OSError(code, os.strerror(code), dst)  # EEXIST is a FileExistsError
    if os.path.lexists(dst):
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), dst)
    os.rename(src, dst)


def _move_in(staged: str, dataset_id: str) -> str:
    """Rename the dataset folder `staged` to the place of `dataset_id`, or of the next free version
    when another process saved there since `_free_id` (its metadata then says so); returns the id."""
    while True:
        target = dataset_path(dataset_id)
        os.makedirs(os.path.dirname(target), exist_ok=True)
        with contextlib.suppress(OSError):
            os.rmdir(target)  # an empty folder holds no dataset
        try:
            rename_noreplace(staged, target)
            return dataset_id
        except FileExistsError:
            dataset_id = _free_id(dataset_id)
            meta_file = os.path.join(staged, "data", "metadata.json")
            with open(meta_file, encoding="utf-8") as f:
                meta = json.load(f)
            meta["dataset_id"] = dataset_id
            with open(meta_file, "w", encoding="utf-8") as f:
                json.dump(meta, f)
