"""Episodes -> Minari datasets, transactionally: one recording path for people (teleop) and scripted policies.

`record_episodes(env, policy, dataset_id, episodes=N, seed=S)` plays `policy` in `env`
through `minari.DataCollector` and writes a local dataset (under MINARI_DATASETS_PATH when
set, else ~/.minari/datasets). Episode i is reset with seed S + i, so replaying its actions
from that seed (scripts/replay_dataset.py) gives the same rewards.

- A policy that sets `end_requested` (Home on the remote, Escape on the keyboard) ends the
  current episode as truncated at that step; the next one starts.
- Nothing finished is lost. Finished episodes go to the collector's temporary storage as
  they end; the dataset is assembled in a hidden staging folder of the datasets root and
  renamed into place only when complete (an existing one, with overwrite, is swapped out
  only then, atomically where the kernel can exchange two paths; without overwrite, one that
  another process saved under the same id meanwhile is kept, and these episodes are saved as
  the next free version: summary.dataset_id names it). So:
  - Ctrl-C (SIGINT), SIGTERM or SIGHUP (a closed terminal) stops the recording at the end of
    the current step (a third signal before that step ends gives up on it); signals during
    the save are held until the dataset is in place (with StopSignals(hold_after_save=True),
    until the caller has said where it is); summary.detail says which ("Ctrl-C",
    "SIGTERM" or "SIGHUP", for the caller to exit as a terminated process should);
  - a disconnect (DeviceDisconnected, which a replayed session raises when it runs out)
    stops it the same way;
  - any other exception stops it too: what was played is saved, then `RecordingFailed`
    (with .dataset, .summary, chained to the cause) is raised.
  The unfinished episode is kept, truncated at its last step.
- Nothing finished is lost to a kill either (SIGKILL, the OOM killer, a power loss): each episode
  is flushed to the disk as it ends, and a journal beside it names its dataset, so
  `granular-recover` (agents/recovery.py) saves them; only the episode in progress is lost.
- A half-written dataset (an older version's interrupted save) is reported by
  `check_dataset_id` (agents/datasets.py, with the dataset paths; re-exported here) with the
  one-line fix.
- Metadata: Minari's own (author = the player's name, algorithm_name = the device) plus a
  "recording" entry: task, env id, device description and calibration, player, seeds,
  control rate, and how the recording ended.
Minari is imported lazily, with a clear error when it is missing.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from agents import dataset_save
from agents.datasets import (
    CODE_PERMALINK,
    RECORDING_KEY,
    _minari,
    check_dataset_id,
    dataset_exists,
    dataset_path,
    datasets_root,
    episode_seeds,
    incomplete_message,
    incomplete_reason,
    plain_spec,
    recording_metadata,
)
from agents.journal import Journal
from agents.stop_signals import (
    GIVE_UP_SIGNALS,
    SIGNAL_NAMES,
    StopRequested,
    StopSignals,
    leave_the_terminal,
    stop_detail,
)
from agents.teleop.control import DeviceDisconnected
from granular_env.checks import check_int, is_int

__all__ = [
    "CODE_PERMALINK",
    "GIVE_UP_SIGNALS",
    "RECORDING_KEY",
    "SIGNAL_NAMES",
    "EndEpisodeOnRequest",
    "NothingRecorded",
    "RecordingFailed",
    "RecordingSummary",
    "StopRequested",
    "StopSignals",
    "check_seed",
    "check_dataset_id",
    "dataset_exists",
    "dataset_path",
    "datasets_root",
    "episode_seeds",
    "incomplete_message",
    "incomplete_reason",
    "leave_the_terminal",
    "max_first_seed",
    "record_episodes",
    "recording_metadata",
    "stop_detail",
]

MAX_SEED = 2**64 - 1  # Minari stores each episode's seed as a uint64


class NothingRecorded(RuntimeError):
    """The recording stopped (Ctrl-C, a disconnect, an error) before the first step: no dataset was written."""


class RecordingFailed(RuntimeError):
    """An exception stopped the recording; what was played before it is saved in `.dataset`."""

    def __init__(self, message: str, dataset, summary: RecordingSummary):
        super().__init__(message)
        self.dataset = dataset
        self.summary = summary


class EndEpisodeOnRequest(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Truncates the episode at the next step once `request_end()` was called. It records its
    (no) arguments, and its spec holds numpy scalars as Python numbers (`plain_spec`), so the
    env spec a dataset keeps is JSON and can be rebuilt (`recover_environment`)."""

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self._end = False

    @property
    def spec(self):
        spec = super().spec
        return None if spec is None else plain_spec(spec)

    def request_end(self) -> None:
        self._end = True

    def reset(self, **kwargs):
        self._end = False
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._end:
            truncated = True
            self._end = False
        return obs, reward, terminated, truncated, info


@dataclass
class RecordingSummary:
    dataset_id: str | None  # where it was saved: a later version when another process took the id
    returns: list = field(default_factory=list)  # every kept episode, the interrupted one last
    lengths: list = field(default_factory=list)
    successes: list = field(default_factory=list)
    seeds: list = field(default_factory=list)
    ended_by: str = "done"  # "done", "interrupted" (a signal), "disconnected", "error" or "killed" (recovered)
    detail: str = ""
    signals: int = 0  # stop signals received while recording and saving
    signals_during_save: int = 0  # of which held until the dataset was in place

    @property
    def episodes(self) -> int:
        return len(self.lengths)

    def start_episode(self, seed: int) -> None:
        self.seeds.append(seed)
        self.returns.append(0.0)
        self.lengths.append(0)
        self.successes.append(False)

    def drop_last(self) -> None:
        """Forget the last episode (one that never stepped, or whose steps were not kept)."""
        for values in (self.seeds, self.returns, self.lengths, self.successes):
            values.pop()


def max_first_seed(episodes: int) -> int:
    """The largest seed a recording of `episodes` episodes can start from: episode i is reset with
    seed + i, and Minari stores each seed as a uint64."""
    return MAX_SEED - (episodes - 1)


def _progress(total: int, enabled: bool):
    if not enabled:
        return contextlib.nullcontext(None)
    from tqdm import tqdm

    return tqdm(total=total, desc="recording", unit="episode", dynamic_ncols=True)


def record_episodes(
    env: gym.Env,
    policy,
    dataset_id: str | None,
    *,
    episodes: int,
    seed: int = 0,
    device: str = "policy",
    player: str | None = None,
    device_info: dict | None = None,
    description: str | None = None,
    overwrite: bool = False,
    on_step: Callable | None = None,
    before_episode: Callable | None = None,
    progress: bool = False,
    signals: StopSignals | None = None,
):
    """Play `episodes` episodes of `policy` in `env` and save them as `dataset_id` (None: play only).

    on_step(obs, reward, info, step, episode) runs after every env step (rendering, HUD,
    rumble on spill); before_episode(episode) before every reset (a countdown). Either may
    raise KeyboardInterrupt to stop. progress: a tqdm bar of episodes on stderr. signals: a
    fresh StopSignals(hold_after_save=True) keeps them held once the dataset is saved, until
    the caller's release() (default: a StopSignals of its own, released as it returns). Returns
    (MinariDataset or None, RecordingSummary); raises NothingRecorded when no step was
    played, RecordingFailed (after saving) when an exception stopped it.
    """
    check_int("episodes", episodes, 1)  # every argument is checked before the collector creates any folder
    seed = check_seed(seed, episodes)
    _check_about(device, player, device_info, description)
    collector, ender = _collector(env, policy, dataset_id, episodes, overwrite)
    summary = RecordingSummary(dataset_id)
    about = {
        "device": device,
        "player": player,
        "device_info": device_info,
        "description": description,
        "overwrite": overwrite,
    }
    journal = None if dataset_id is None else Journal.start(collector, dataset_save.env_facts(env), dataset_id, about)
    signals = StopSignals() if signals is None else signals
    with signals:
        try:
            play = (collector, ender, policy, summary, signals, int(episodes), int(seed), on_step, before_episode,
                    progress, journal)
            failure = _stopped_by(summary, signals, lambda: _play(*play))
            dataset = _keep(collector, env, summary, signals, failure, about, journal)
        finally:  # still under the signals' handlers: a signal here would cut the end of a saved recording
            if journal is not None:
                journal.close()
    if failure is not None:
        raise RecordingFailed(
            f"the recording stopped at episode {summary.episodes} by {summary.detail}; the {summary.episodes} "
            f"episode(s) played were saved as {summary.dataset_id!r} (the last one truncated)",
            dataset,
            summary,
        ) from failure
    return dataset, summary


def _keep(collector, env, summary: RecordingSummary, signals: StopSignals, failure: Exception | None, about: dict,
          journal: Journal | None):
    """After playing: save what was played (None when only playing; a failure is raised there
    as it is), holding the signals that arrive meanwhile."""
    signals.saving = True
    held_before_save = len(signals.received)
    buffered = len(getattr(collector, "_buffer", None) or ())  # steps Minari took that the summary may lack
    if summary.lengths and summary.lengths[-1] == 0 and not buffered:  # stopped before its first step
        summary.drop_last()
    # The collector is dropped, not closed: close() would close the caller's env too.
    if summary.dataset_id is None:
        if failure is not None:
            raise failure
        return None
    if not summary.lengths:
        raise NothingRecorded(
            f"nothing recorded for {summary.dataset_id!r}: stopped ({summary.ended_by}"
            f"{': ' + summary.detail if failure else ''}) before the first step"
        ) from failure
    dataset = dataset_save.save(collector, env, summary.dataset_id, summary, journal=journal, **about)
    if dataset is None:
        raise NothingRecorded(
            f"nothing recorded for {summary.dataset_id!r}: no episode could be stored ({summary.ended_by}"
            f"{': ' + summary.detail if summary.detail else ''}); no dataset was written"
        ) from failure
    signals.saved = True  # from now on, signals only count against the hold (hold_after_save)
    summary.signals = len(signals.received)
    summary.signals_during_save = summary.signals - held_before_save
    return dataset


def check_seed(seed: Any, episodes: int) -> int:
    """`seed` as an int when the seeds of all `episodes` episodes (seed + i) fit the uint64 Minari
    stores them as; TypeError for a non-int (a float was truncated), ValueError out of range."""
    if not is_int(seed):
        raise TypeError(f"seed must be an int (episode i is reset with seed + i), got {type(seed).__name__} {seed!r}")
    note = f" (episode i of {episodes} is reset with seed + i, stored as a uint64)"
    return check_int("seed", seed, 0, max_first_seed(episodes), note=note)


def _check_about(device: Any, player: Any, device_info: Any, description: Any) -> None:
    """The metadata Minari stores, before anyone plays: it asserts on a non-str only at the save."""
    for name, value, optional in (("device", device, False), ("player", player, True),
                                  ("description", description, True)):  # fmt: skip
        if not (isinstance(value, str) or (optional and value is None)):
            allowed = "a str or None" if optional else "a str"
            raise TypeError(f"{name} must be {allowed}, got {type(value).__name__} {value!r}")
    if device_info is not None and not isinstance(device_info, dict):
        raise TypeError(f"device_info must be a dict or None, got {type(device_info).__name__} {device_info!r}")


def _collector(env: gym.Env, policy: Any, dataset_id: str | None, episodes: Any, overwrite: bool) -> tuple:
    """(collector, ender): the env that records (a minari.DataCollector; the bare wrapper when
    only playing) and the wrapper under it that ends an episode on request; checks the inputs."""
    minari = _minari()
    check_int("episodes", episodes, 1)
    if not callable(getattr(policy, "act", None)):
        raise TypeError(f"policy must have act(obs) (agents.policy.Policy), got {type(policy).__name__}")
    ender = EndEpisodeOnRequest(env)
    if dataset_id is None:  # play only
        return ender, ender
    check_dataset_id(dataset_id, overwrite, delete=False)
    return minari.DataCollector(ender, record_infos=False, jpeg_encoding=False), ender


def _stopped_by(summary: RecordingSummary, signals: StopSignals, play: Callable[[], None]) -> Exception | None:
    """Run `play()`; a stop signal (named as received: GIVE_UP_SIGNALS SIGTERMs are "SIGTERM", for
    the caller to exit 143), a Ctrl-C or a disconnect ends it, as does any other exception, which
    is returned (to be raised once what was played is saved). summary.ended_by says which."""
    try:
        play()
    except KeyboardInterrupt as err:  # the signals' give-up, Python's own, or a callback's StopRequested
        # off the main thread, or a callback's stop, no signal was received: StopRequested names its cause
        default = err.detail if isinstance(err, StopRequested) else "Ctrl-C"
        summary.ended_by, summary.detail = "interrupted", stop_detail(signals.received, default)
    except DeviceDisconnected as err:
        summary.ended_by, summary.detail = "disconnected", str(err)
    except Exception as err:  # noqa: BLE001 - saved first, then raised as RecordingFailed
        summary.ended_by, summary.detail = "error", f"{type(err).__name__}: {err}"
        return err
    return None


def _play(collector, ender, policy, summary, signals, episodes, seed, on_step, before_episode, progress,
          journal) -> None:
    """The recording loop; returns early when a stop signal arrived (summary.ended_by says so)."""
    with _progress(episodes, progress) as bar:
        for episode in range(episodes):
            if before_episode is not None:
                before_episode(episode)
            if signals.stop_requested:
                break
            episode_seed = seed + episode
            obs, _ = collector.reset(seed=episode_seed)
            if hasattr(policy, "reset"):
                policy.reset()
            summary.start_episode(episode_seed)
            step = 0
            while True:
                action = policy.act(obs)
                if getattr(policy, "end_requested", False):
                    ender.request_end()
                obs, reward, terminated, truncated, info = collector.step(action)
                step += 1
                summary.returns[-1] += float(reward)
                summary.lengths[-1] = step
                summary.successes[-1] = bool(info.get("is_success", False))
                if (terminated or truncated) and journal is not None:
                    journal.episode_stored()  # Minari stored it: on the disk before the next one starts
                if on_step is not None:
                    on_step(obs, reward, info, step, episode)
                if terminated or truncated or signals.stop_requested:
                    break
            if bar is not None:
                bar.update(1)
                bar.set_postfix(steps=step, ret=f"{summary.returns[-1]:+.2f}")
            if signals.stop_requested:
                break
    if signals.stop_requested:
        summary.ended_by, summary.detail = "interrupted", stop_detail(signals.received)
