"""Local Minari datasets by id: where they live, whether one exists or is half-written, the
check made before anyone plays (`check_dataset_id`), reading back what agents/record.py
stored, and the JSON-safe forms it stores (`plain_spec`, `jsonable`). Minari is imported
lazily, with a clear error when it is missing."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil

import gymnasium as gym
import numpy as np

RECORDING_KEY = "recording"
CODE_PERMALINK = "granular-env: agents/record.py"


def _minari():
    try:
        import minari
    except ImportError as err:
        raise ImportError(
            "recording datasets needs Minari: pip install 'minari>=0.5' h5py (or pip install 'granular-env[datasets]')"
        ) from err
    return minari


def dataset_path(dataset_id: str) -> str:
    """The folder of a local dataset (its files are in <folder>/data)."""
    _minari()  # first: the clear missing-dependency error, not a raw one from the import below
    from minari.storage.datasets_root_dir import get_dataset_path

    return os.fspath(get_dataset_path(dataset_id))


def dataset_exists(dataset_id: str) -> bool:
    """Whether anything, complete or half-written, holds this id's place."""
    return os.path.exists(os.path.join(dataset_path(dataset_id), "data"))


def incomplete_reason(dataset_id: str) -> str | None:
    """Why the dataset at this id is half-written (None: absent or complete). Catches what an
    older recorder's interrupted save left: an empty or partial data folder, metadata without
    the dataset id, or a recording of ours without its "recording" entry."""
    data = os.path.join(dataset_path(dataset_id), "data")
    if not os.path.exists(data):
        return None
    meta_file = os.path.join(data, "metadata.json")
    if not os.path.isfile(meta_file):
        return "its data folder has no metadata.json"
    try:
        with open(meta_file, encoding="utf-8") as f:
            meta = json.load(f)
    except (OSError, ValueError) as err:
        return f"its metadata.json is unreadable ({err})"
    if not isinstance(meta, dict) or "dataset_id" not in meta:
        return "its metadata.json has no dataset_id (the save stopped before its metadata)"
    if meta.get("data_format", "hdf5") == "hdf5" and not os.path.isfile(os.path.join(data, "main_data.hdf5")):
        return "its data folder has no main_data.hdf5"
    if meta.get("code_permalink") == CODE_PERMALINK and RECORDING_KEY not in meta:
        return "it has no 'recording' entry (the save stopped before the end)"
    return None


def incomplete_message(dataset_id: str, reason: str, overwrite_flag: str = "overwrite=True") -> str:
    """One line naming a half-written dataset, why, and the command that removes it."""
    return (
        f"dataset {dataset_id!r} is half-written ({reason}), left by an interrupted save of an older "
        f"version; remove it with: rm -r '{dataset_path(dataset_id)}' (or pass {overwrite_flag})"
    )


def datasets_root() -> str:
    """Where local datasets live: MINARI_DATASETS_PATH, else ~/.minari/datasets (for messages)."""
    root = os.environ.get("MINARI_DATASETS_PATH")  # as minari.storage.datasets_root_dir reads it
    return root if root is not None else os.path.join(os.path.expanduser("~"), ".minari", "datasets")


class DatasetsRootError(ValueError):
    """The datasets folder (MINARI_DATASETS_PATH) cannot hold datasets: it names a file, or is empty."""


# The longest name the save makes beside a dataset's folder: `replaced_name` with the largest pid
# (Linux caps pid_max at 2**22; the BSDs and macOS at 99999). It also leaves room for the few more
# version digits a save under the next free version (agents/dataset_save.py) adds.
LONGEST_PID = 2**22
DATA_FILE = os.path.join("data", "main_data.hdf5")  # the deepest file under a dataset's folder


def replaced_name(name: str, pid: int | str) -> str:
    """The hidden name an overwritten dataset's folder `name` is moved aside to while a save swaps it out."""
    return f".{name}.replaced-{pid}"


def check_datasets_root() -> str:
    """The datasets folder, or its nearest existing parent (a folder: the limits of its file system
    apply); DatasetsRootError when MINARI_DATASETS_PATH is empty or under a file."""
    root = datasets_root()
    where = "MINARI_DATASETS_PATH" if os.environ.get("MINARI_DATASETS_PATH") is not None else "the datasets folder"
    if not root:
        raise DatasetsRootError("MINARI_DATASETS_PATH is set but empty: set it to a folder, or unset it "
                                "(then ~/.minari/datasets)")  # fmt: skip
    probe = os.path.abspath(root)
    while not os.path.lexists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise DatasetsRootError(f"{where} {root!r} cannot hold datasets: {probe!r} is a file, not a folder; "
                                "set MINARI_DATASETS_PATH to a folder")  # fmt: skip
    return probe


def _limit(probe: str, name: str, default: int) -> int:
    try:
        return int(os.pathconf(probe, name))
    except (AttributeError, OSError, ValueError):  # Windows has no pathconf; some file systems no limit
        return default


def _short(text: str) -> str:
    return repr(text) if len(text) <= 60 else f"'{text[:40]}...' ({len(os.fsencode(text))} bytes)"


def _check_id_fits(dataset_id: str, probe: str) -> None:
    """Every name the save makes for `dataset_id` fits the file system's name and path limits, checked
    now: the save would fail on them only after the session (OSError: File name too long)."""
    name_max, path_max = _limit(probe, "PC_NAME_MAX", 255), _limit(probe, "PC_PATH_MAX", 4096)
    *namespace, name = dataset_id.split("/")
    aside = replaced_name(name, LONGEST_PID)
    margin = len(os.fsencode(aside)) - len(os.fsencode(name))
    aside_note = f"; the save also makes {replaced_name('<name>', '<pid>')!r} beside the dataset"
    checks = [(part, "namespace part", name_max, "") for part in namespace] + [
        (name, "name", name_max - margin, aside_note)
    ]
    for part, what, most, note in checks:
        if len(os.fsencode(part)) > most:
            raise ValueError(
                f"dataset_id {_short(dataset_id)} is too long for the file system: its {what} "
                f"{_short(part)} must be at most {most} bytes (the limit is {name_max} per name{note})"
            )
    target = dataset_path(dataset_id)
    longest = max(len(os.fsencode(os.path.join(target, DATA_FILE))),
                  len(os.fsencode(os.path.join(os.path.dirname(target), aside))))  # fmt: skip
    if longest >= path_max:
        raise ValueError(
            f"dataset_id {_short(dataset_id)} is too long for the file system: the save's paths in "
            f"{datasets_root()!r} would be {longest} bytes, the limit is {path_max - 1}"
        )


def _check_id_place(dataset_id: str, overwrite: bool) -> None:
    """No dataset inside another (Minari does not list it; deleting the outer one deletes it), and
    nothing but a dataset at the id's place: with overwrite the save would delete what is there."""
    parts = dataset_id.split("/")
    for depth in range(1, len(parts)):
        outer = "/".join(parts[:depth])
        if os.path.lexists(os.path.join(dataset_path(outer), "data")):
            raise ValueError(
                f"dataset_id {dataset_id!r} would be stored inside the dataset {outer!r} (its "
                f"namespace {outer!r} is that dataset's folder): Minari would not list it, and "
                "deleting that dataset would delete it; pick a namespace that is no dataset"
            )
    path = dataset_path(dataset_id)
    if os.path.lexists(path) and not os.path.isdir(path):
        raise ValueError(f"dataset_id {dataset_id!r}: {path!r} is a file, not a dataset's folder; pick another id")
    entries = set(os.listdir(path)) if os.path.isdir(path) else set()
    others = sorted(entries - {"data"})
    if others and (overwrite or "data" not in entries):
        what = "the dataset's folder also holds" if "data" in entries else "is no dataset's folder; it holds"
        raise ValueError(
            f"dataset_id {dataset_id!r}: {path!r} {what} {', '.join(others[:5])}"
            f"{' ...' if len(others) > 5 else ''} (a namespace, or other datasets), which "
            "the save would hide or delete; pick another id"
        )


def check_dataset_id(dataset_id: str, overwrite: bool = False, *, delete: bool = True) -> None:
    """Fail before anyone plays: a bad id, an existing dataset (without overwrite) or a
    half-written one (named, with the command that removes it) would lose the session.
    With overwrite and delete=True an existing dataset is deleted now; record_episodes
    passes delete=False and swaps it out only when the new one is saved."""
    minari = _minari()
    probe = check_datasets_root()
    if not isinstance(dataset_id, str) or not dataset_id:
        raise ValueError(f"dataset_id must be a non-empty string like 'granular/gather/teleop-v0', got {dataset_id!r}")
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, AssertionError, TypeError) as err:  # minari 0.5 raises TypeError for a missing -v<N>
        raise ValueError(
            f"dataset_id {dataset_id!r} is not a Minari id '(namespace/)(env_name/)name-v<version>': {err}"
        ) from err
    _check_id_fits(dataset_id, probe)
    _check_id_place(dataset_id, overwrite)
    if not dataset_exists(dataset_id):
        return
    reason = incomplete_reason(dataset_id)
    if reason is not None and not overwrite:
        raise ValueError(incomplete_message(dataset_id, reason))
    if not overwrite:
        raise ValueError(f"dataset {dataset_id!r} already exists; pick a new version or pass overwrite=True")
    if delete:
        shutil.rmtree(dataset_path(dataset_id)) if reason is not None else minari.delete_dataset(dataset_id)


def recording_metadata(dataset) -> dict:
    """The "recording" entry written by `record_episodes` (empty dict when absent)."""
    return dict(dataset.storage.metadata.get(RECORDING_KEY, {}))


def episode_seeds(dataset) -> list:
    """The reset seed of each episode, from Minari's episode metadata."""
    metas = dataset.storage.get_episode_metadata(dataset.episode_indices)
    return [int(m["seed"]) if m.get("seed") is not None else None for m in metas]


def recorded_env(dataset, **options):
    """The env a dataset was recorded in, made again from its EnvSpec: its entry point, keyword
    arguments (their JSON form: PanEnv reads params and material back from dicts), time limit
    and wrappers, less the recorder's own (EndEpisodeOnRequest); `options` (e.g. render_mode)
    go to gym.make over them. A `params` dict goes over the recorded params' fields, one by one
    (e.g. {"flow_roll_speed": 0.14} replays a stew recording made before stew rolled at its own
    speed); a SimParams replaces them. ValueError where the dataset keeps no env spec."""
    from agents.record import EndEpisodeOnRequest  # here: agents.record imports this module

    spec = dataset.spec.env_spec
    if spec is None:
        raise ValueError(f"dataset {dataset.spec.dataset_id!r} keeps no env spec: its env cannot be made again")
    wrappers = tuple(w for w in spec.additional_wrappers if w.name != EndEpisodeOnRequest.__name__)
    recorded = spec.kwargs.get("params")
    if isinstance(options.get("params"), dict) and isinstance(recorded, dict):
        options = {**options, "params": {**recorded, **options["params"]}}
    return gym.make(dataclasses.replace(spec, additional_wrappers=wrappers), **options)


def _plain(value):
    """`value` with numpy scalars as the Python numbers they hold, in dicts, lists and tuples too."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        items = [_plain(item) for item in value]
        return type(value)(*items) if hasattr(value, "_fields") else type(value)(items)  # a namedtuple's fields
    return value


def plain_spec(spec: gym.envs.registration.EnvSpec) -> gym.envs.registration.EnvSpec:
    """A copy of `spec` whose kwargs and wrappers' kwargs hold numpy scalars as Python numbers
    (EnvSpec.to_json refuses numpy scalars, and Minari then keeps no spec; the wrappers take
    either). Arrays stay arrays: a wrapper given a list in their place may refuse it."""
    wrappers = tuple(
        dataclasses.replace(wrapper, kwargs=_plain(wrapper.kwargs)) for wrapper in spec.additional_wrappers
    )
    return dataclasses.replace(spec, kwargs=_plain(spec.kwargs), additional_wrappers=wrappers)


def jsonable(value):
    """`value` as JSON would give it back: numpy scalars as numbers, arrays as lists, anything else
    JSON lacks as its str."""
    return json.loads(json.dumps(_plain(value), default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o)))
