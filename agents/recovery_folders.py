"""What granular-recover (agents/recovery.py) finds in the datasets folder: the journals, the `Recovery`
that names what it found at each, and the folders that no journal names (a recorder's temporary storage
tmpXXXXXXXX/, a save's staging folder .recording-*/), which are only listed, never touched."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
from collections.abc import Collection
from dataclasses import dataclass

from agents import dataset_save
from agents.datasets import RECORDING_KEY, datasets_root
from agents.journal import DATA_FILE, JOURNAL_PREFIX, JOURNAL_SUFFIX, PARTIAL_SUFFIX, partials

TMP_NAME = re.compile(r"tmp[a-z0-9_]{8}")  # tempfile's names: a Minari DataCollector's temporary storage
RECOVERY_STAGING = dataset_save.STAGING_PREFIX + "recovery-"  # + the storage's name: a recovery's staging folder


@dataclass
class Recovery:
    """What `recover` found at one journal, and did."""

    journal: str
    status: str  # "recovered", "unsaved" (found, with dry_run), "saved" (found placed, with dry_run), "recording"
    # (left alone), "empty", "failed", "unjournaled" (a folder with episodes that no journal names: only listed),
    # "leftover" (what a kill inside a save left that holds nothing: only listed, with its removal command)
    dataset_id: str | None = None  # the dataset it was recorded for
    saved_as: str | None = None  # where the episodes are now (a later version when that id was taken)
    episodes: int = 0
    detail: str = ""

    def line(self) -> str:
        what = f"{self.dataset_id!r}" if self.dataset_id else os.path.basename(self.journal)
        if self.status == "recovered":
            taken = "" if self.saved_as == self.dataset_id else f" (that id was taken: saved as {self.saved_as!r})"
            return f"recovered {what}: {self.episodes} episode(s){f' ({self.detail})' if self.detail else taken}"
        if self.status == "unjournaled":
            return f"no journal for {self.journal}: {self.detail}"
        if self.status == "leftover":
            return f"left over {self.journal}: {self.detail}"
        if self.status == "saved":
            return f"saved {what} as {self.saved_as!r}: {self.episodes} episode(s), {self.detail}"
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


def unjournaled(root: str | None = None) -> list[Recovery]:
    """The temporary storage (tmpXXXXXXXX/) and staging (.recording-*/) folders in the datasets folder that
    hold episodes but that no journal names: left by a recorder from before journals (or by a save of one that
    failed), or by another program's Minari DataCollector, running or killed. Only listed, never touched: nothing
    says which dataset the episodes were for, nor whether their writer is gone (the storage file is not even
    opened: a reader's lock would fail a live writer). The counts are their metadata.json's. Then what a kill
    inside a save left that holds nothing (`leftovers`), "leftover"."""
    root = os.path.abspath(datasets_root() if root is None else root)
    named = _named(root)
    found = []
    for name in sorted(os.listdir(root)) if os.path.isdir(root) else []:
        folder = os.path.join(root, name)
        if folder in named or not os.path.isdir(folder):
            continue
        if TMP_NAME.fullmatch(name) and os.path.isfile(os.path.join(folder, DATA_FILE)):
            found += _unjournaled_storage(folder)
        elif name.startswith(dataset_save.STAGING_PREFIX) and os.path.isfile(os.path.join(folder, "dataset", "data",
                                                                                          DATA_FILE)):
            found.append(_unjournaled_staging(folder))
    return found + leftovers(root, named)


def _named(root: str) -> set[str]:
    """The folders the journals in `root` name (and those their unfinished copies name: a recorder writes one
    before it takes the journal's name), with the journals themselves."""
    named = set()
    for path in journals(root):
        named |= {path, os.path.join(root, _storage_name(path)), _recovery_staging(path)}
        for copy in [path, *partials(path)]:
            with contextlib.suppress(OSError, ValueError, AttributeError, TypeError):
                with open(copy, "rb") as f:
                    named.add(_beside(path, json.loads(f.read()).get("staging")) or path)
    return named


def leftovers(root: str, named: Collection[str] = ()) -> list[Recovery]:
    """What a kill inside a save (or a recovery) leaves in `root` that holds no episode, and no journal names
    (`named`): a temporary storage or staging folder with nothing but empty folders in it (a kill between the
    save's making it and its moving the episodes in, or after the dataset was in place, before the folders
    went), and a journal's unfinished copy whose journal is gone. Only listed, with the command that removes
    it: rmdir, which removes nothing but empty folders; the copy holds no episode."""
    found = []
    for name in sorted(os.listdir(root)) if os.path.isdir(root) else []:
        path = os.path.join(root, name)
        if path in named:
            continue
        if (TMP_NAME.fullmatch(name) or name.startswith(dataset_save.STAGING_PREFIX)) and os.path.isdir(path):
            empty = _empty_folders(path)
            if empty is not None:
                found.append(Recovery(path, "leftover", detail=(
                    f"empty (no file in it), left by a save or a recovery killed before it removed it; remove it "
                    f"with: rmdir {' '.join(shlex.quote(folder) for folder in empty)}")))
        elif name.startswith(JOURNAL_PREFIX) and name.endswith(PARTIAL_SUFFIX) and os.path.isfile(path):
            journal = name[: name.find(JOURNAL_SUFFIX + ".") + len(JOURNAL_SUFFIX)]
            if not os.path.lexists(os.path.join(root, journal)):
                found.append(Recovery(path, "leftover", detail=(
                    f"an unfinished copy of the journal {journal}, left by a kill while it was written; that journal "
                    f"is gone and no episode is in the copy; remove it with: rm {shlex.quote(path)}")))
    return found


def remove_if_empty(folder: str) -> None:
    """Remove `folder` when nothing but empty folders is in it (rmdir: nothing else can go)."""
    for empty in _empty_folders(folder) or ():
        with contextlib.suppress(OSError):
            os.rmdir(empty)


def _empty_folders(folder: str) -> list[str] | None:
    """`folder` and the folders in it, deepest first (rmdir's order), when nothing else is in it; else None."""
    found: list[str] = []
    failed: list[OSError] = []
    for where, folders, files in os.walk(folder, topdown=False, onerror=failed.append):
        if files or any(os.path.islink(os.path.join(where, f)) for f in folders):
            return None
        found.append(where)
    return None if failed else found


def _metadata(folder: str) -> dict | None:
    """A Minari storage folder's metadata.json, or None when it is unreadable."""
    try:
        with open(os.path.join(folder, "metadata.json"), encoding="utf-8") as f:
            meta = json.load(f)
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) else None


def _unjournaled_storage(folder: str) -> list[Recovery]:
    meta = _metadata(folder)
    count = meta.get("total_episodes") if meta is not None else None
    if count == 0:
        return []  # a collector's fresh storage: no episode to lose
    episodes = f"{count} episode(s) by its metadata.json" if isinstance(count, int) else (
        "episodes (its metadata.json is unreadable: how many, unknown)")
    return [Recovery(folder, "unjournaled", episodes=count if isinstance(count, int) else 0, detail=(
        f"{episodes}, in Minari's temporary storage of a recording from before journals, or of another program's "
        f"Minari DataCollector, running or killed; granular-recover cannot tell their dataset and leaves them as "
        f"they are (read them with minari's MinariStorage.read; remove the folder once nothing records, if they "
        f"are not wanted)"))]


def _unjournaled_staging(folder: str) -> Recovery:
    staged = os.path.join(folder, "dataset")
    meta = _metadata(os.path.join(staged, "data")) or {}
    dataset_id, count = meta.get("dataset_id"), meta.get("total_episodes", "?")
    if isinstance(dataset_id, str) and isinstance(meta.get(RECORDING_KEY), dict):
        return Recovery(folder, "unjournaled", dataset_id, episodes=count if isinstance(count, int) else 0, detail=(
            f"a complete dataset {dataset_id!r} of {count} episode(s), kept by a save that failed; granular-recover "
            f"leaves it as it is: move it into place with: {dataset_save.move_command(staged, dataset_id)}"))
    return Recovery(folder, "unjournaled", dataset_id if isinstance(dataset_id, str) else None, detail=(
        f"the dataset files of a save that stopped before it was complete ({count} episode(s) by its "
        f"metadata.json), in {staged}; granular-recover leaves them as they are"))


def _beside(path: str, folder: str | None) -> str | None:
    """The folder the journal at `path` names (by its absolute path then), beside the journal now, where the
    recorder made it (a moved datasets folder, or one reached by another path, has both); None when it names
    none, or not one the recorder makes (tmp*, .recording-*)."""
    name = os.path.basename(folder or "")
    if not (name.startswith("tmp") or name.startswith(dataset_save.STAGING_PREFIX)):
        return None
    return os.path.join(os.path.dirname(os.path.abspath(path)), name)


def _storage_name(path: str) -> str:
    """The name of the temporary storage folder of the journal at `path` (journal_path's inverse)."""
    return os.path.basename(path)[len(JOURNAL_PREFIX) : -len(JOURNAL_SUFFIX)]


def _recovery_staging(path: str) -> str:
    """Where a recovery of the journal at `path` assembles its dataset: one name, for a later one to remove."""
    return os.path.join(os.path.dirname(os.path.abspath(path)), RECOVERY_STAGING + _storage_name(path))
