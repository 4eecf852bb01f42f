"""The one place the browser path records: a player's dataset id, and their episodes through agents/record.py.

Each page session gets its own Minari dataset `<prefix>-<player>-v<n>` (n: the first version
neither on disk nor taken by a session still playing), so several players at once never
share or overwrite one. A second server with the same prefix knows nothing of this one's
sessions: when both played the same id, the one that saves second saves as the next free
version (record_episodes never replaces a dataset without overwrite), so neither is lost.
The episodes go through `record_episodes`, the recorder
scripts/teleop.py uses: the same metadata (device, its calibration, player, seeds) and the
same guarantees (a closed page is a disconnect, a stopped server a Ctrl-C, named for its signal: every finished
episode is kept, the current one truncated at its last step).
"""

from __future__ import annotations

import re
import threading

from agents.datasets import DatasetsRootError
from agents.record import (
    NothingRecorded,
    RecordingFailed,
    StopRequested,
    check_dataset_id,
    dataset_exists,
    record_episodes,
)

__all__ = ["DatasetNames", "NothingRecorded", "RecordingFailed", "StopRequested", "player_slug", "record_player"]

MAX_PLAYER_NAME = 40


def player_slug(player: str) -> str:
    """The player's name as it appears in a dataset id: letters, digits and '_' only."""
    slug = re.sub(r"[^0-9A-Za-z]+", "_", player).strip("_").lower()
    return slug or "player"


class DatasetNames:
    """Hands out one fresh dataset id per session under `prefix` (thread-safe)."""

    def __init__(self, prefix: str):
        if not isinstance(prefix, str) or not prefix or prefix.endswith("/"):
            raise ValueError(f"prefix must be a dataset id without its version, like 'granular/gather/web', "
                             f"got {prefix!r}")
        if re.search(r"-v\d+$", prefix):
            raise ValueError(f"prefix {prefix!r} must not end in a version (-vN): each player gets "
                             f"'{re.sub(r'-v[0-9]+$', '', prefix)}-<player>-v<n>'")
        try:  # with the longest player name the server accepts: its id must fit the file system too
            check_dataset_id(f"{prefix}-{'x' * MAX_PLAYER_NAME}-v0", delete=False, overwrite=True)
        except DatasetsRootError:
            raise
        except ValueError as err:
            raise ValueError(f"prefix {prefix!r} does not make Minari ids '<prefix>-<player>-v<n>' (checked with "
                             f"the longest player name, {MAX_PLAYER_NAME} characters): {err}") from err
        self.prefix = prefix
        self._taken: set[str] = set()
        self._lock = threading.Lock()

    def allocate(self, player: str) -> str:
        with self._lock:
            version = 0
            while True:
                dataset_id = f"{self.prefix}-{player_slug(player)}-v{version}"
                if dataset_id not in self._taken and not dataset_exists(dataset_id):
                    self._taken.add(dataset_id)
                    return dataset_id
                version += 1


def record_player(env, policy, dataset_id, *, episodes, seed, device, player, device_info, on_step,
                  before_episode):
    """(MinariDataset or None, RecordingSummary) of one page session; NothingRecorded before a step."""
    env_id = env.spec.id if env.spec is not None else "the pan"
    return record_episodes(
        env, policy, dataset_id, episodes=episodes, seed=seed, device=device, player=player,
        device_info=device_info, description=f"human teleoperation of {env_id} from a web page ({device})",
        on_step=on_step, before_episode=before_episode)
