"""Play a recorded Minari dataset back through its env: same seeds and actions, same rewards.

    python scripts/replay_dataset.py granular/gather/alice-v0 [--video out.mp4] [--episodes 0 2]
        [--params '{"flow_roll_speed": 0.14}']

Each episode is reset with its recorded seed and stepped with its recorded actions; the
rewards are compared with the stored ones (exactly, unless --atol is given) and the script
exits with status 1 on any mismatch. --video renders the replay with the env's rgb_array
frames to an MP4 (agents/video.py; a .gif path writes a GIF). --params sets SimParams fields
over the recorded ones, e.g. to replay a recording made before a physics change that left its
old setting as an option (granular_env/env.py's version history says which).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from granular_env.checks import is_int


def replay_episode(env, episode, seed, frames=None):
    """Rewards from replaying one EpisodeData's actions after reset(seed=seed)."""
    env.reset(seed=seed)
    if frames is not None:
        frames.append(env.render())
    rewards = np.empty(len(episode.actions))
    for k, action in enumerate(episode.actions):
        _, reward, terminated, truncated, _ = env.step(action)
        rewards[k] = reward
        if frames is not None:
            frames.append(env.render())
        if terminated and k != len(episode.actions) - 1:
            raise RuntimeError(f"episode {episode.id}: the env terminated at step {k}, the recording went on")
    return rewards


class DatasetError(ValueError):
    """A dataset that is not there, or episodes it does not have (the CLI prints it, exit status 2)."""


def replay_dataset(dataset_id: str, episodes=None, video=None, atol: float = 0.0, fps: int | None = None,
                   progress: bool = False, params: dict | None = None):
    """[(episode id, stored rewards, replayed rewards, match)] for the chosen episodes (progress: a
    tqdm bar on stderr; params: SimParams fields over the recorded ones, `recorded_env`)."""
    import gymnasium as gym
    from tqdm import tqdm

    import granular_env  # noqa: F401  (registers the ids)
    from agents.datasets import recorded_env
    from agents.record import (
        _minari,
        dataset_exists,
        datasets_root,
        episode_seeds,
        incomplete_message,
        incomplete_reason,
    )

    minari = _minari()
    episodes = None if episodes is None else list(episodes)
    if episodes == []:
        raise ValueError("episodes must name at least one episode index (None: every episode)")
    if not dataset_exists(dataset_id):
        where = ("MINARI_DATASETS_PATH" if os.environ.get("MINARI_DATASETS_PATH") is not None
                 else "the default; MINARI_DATASETS_PATH is not set")
        raise DatasetError(f"no dataset {dataset_id!r} in {datasets_root()} ({where})")
    reason = incomplete_reason(dataset_id)
    if reason is not None:
        raise DatasetError(incomplete_message(dataset_id, reason, "--overwrite when recording it again"))
    dataset = minari.load_dataset(dataset_id)
    total = dataset.total_episodes
    ids = list(range(total)) if episodes is None else list(episodes)
    bad = [i for i in ids if not is_int(i) or not 0 <= i < total]
    if bad:
        raise DatasetError(f"episodes {bad} out of range: {dataset_id!r} has {total} episode(s), "
                           f"indices 0..{total - 1}")
    try:
        options = {} if params is None else {"params": params}
        env = recorded_env(dataset, render_mode="rgb_array" if video else None, **options)
    except (ValueError, TypeError, gym.error.Error) as err:  # no spec, or one this install cannot make
        raise DatasetError(f"{dataset_id!r}: the env it was recorded in cannot be made again: {err}") from err
    seeds = episode_seeds(dataset)
    frames = [] if video else None
    results = []
    for episode in tqdm(dataset.iterate_episodes(ids), total=len(ids), desc="replaying", unit="episode",
                        disable=not progress):
        seed = seeds[episode.id]
        if seed is None:
            raise DatasetError(f"episode {episode.id} of {dataset_id!r} has no recorded seed: it cannot be replayed")
        replayed = replay_episode(env, episode, seed, frames)
        stored = np.asarray(episode.rewards, dtype=float)
        match = bool(np.array_equal(stored, replayed) if atol == 0 else np.allclose(stored, replayed, atol=atol))
        results.append((episode.id, stored, replayed, match))
    env.close()
    if video:
        from agents.video import write_video

        write_video(video, frames, fps=fps or env.metadata.get("render_fps", 30))
    return results


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="replay_dataset.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset_id")
    p.add_argument("--episodes", type=int, nargs="*", help="episode indices (default: all)")
    p.add_argument("--video", help="write the replay to this .mp4 (or .gif)")
    p.add_argument("--fps", type=int, default=None)
    p.add_argument("--atol", type=float, default=0.0, help="reward tolerance (default: exact)")
    p.add_argument("--params", metavar="JSON",
                   help="""SimParams fields over the recorded ones, a JSON object: '{"flow_roll_speed": 0.14}'""")
    args = p.parse_args(argv)
    params = None
    if args.params is not None:
        try:
            params = json.loads(args.params)
        except json.JSONDecodeError as err:
            p.error(f"--params must be a JSON object of SimParams fields, got {args.params!r}: {err}")
        if not isinstance(params, dict):
            p.error(f"--params must be a JSON object of SimParams fields, got {args.params!r}")
    if not args.atol >= 0:
        p.error(f"--atol must be >= 0, got {args.atol}")
    if args.fps is not None and args.fps < 1:
        p.error(f"--fps must be >= 1, got {args.fps}")
    if args.episodes == []:  # nothing replayed would have been a pass (exit status 0)
        p.error("--episodes needs at least one episode index, like --episodes 0 2 (leave it out to replay all)")
    if args.video and os.path.splitext(args.video)[1].lower() not in (".mp4", ".gif"):
        p.error(f"--video must end in .mp4 or .gif, got {args.video!r}")
    try:
        results = replay_dataset(args.dataset_id, args.episodes, args.video, args.atol, args.fps, progress=True,
                                 params=params)
    except (DatasetError, ImportError) as err:
        p.exit(2, f"{p.prog}: error: {err}\n")
    bad = 0
    for episode_id, stored, replayed, match in results:
        print(f"episode {episode_id}: {len(stored)} steps, return stored {stored.sum():+.6f} "
              f"replayed {replayed.sum():+.6f} {'same' if match else 'DIFFERENT'}")
        bad += not match
    if args.video:
        print(f"video: {args.video}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
