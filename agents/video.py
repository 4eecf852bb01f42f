"""Every video the project writes (demo, train, RLlib, dataset replays): MP4 by default, GIF on request.

MP4 is H.264 (yuv420p, the format every player opens) through imageio-ffmpeg, whose wheel
ships its own ffmpeg binary, so nothing outside pip is needed. `write_video` streams the
frames to the file; `record_video` renders one seeded episode of a policy and writes it.
imageio is imported lazily (the "video" extra, part of "training").
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from granular_env import ENV_IDS
from granular_env.checks import check_int, is_real

VIDEO_FORMATS = ("mp4", "gif")
DEFAULT_FORMAT = "mp4"


def video_path(path: str | Path, format: str | None = None) -> Path:
    """The file a video goes to: `path` if it ends in .mp4 or .gif, else `path` + ".mp4" (or
    + "." + `format`). ValueError for another format, another suffix, or a suffix that
    contradicts `format`."""
    path = Path(path)
    if format is not None and format not in VIDEO_FORMATS:
        raise ValueError(f"format must be one of {VIDEO_FORMATS} or None, got {format!r}")
    suffix = path.suffix.lower().lstrip(".")
    if not suffix:
        return path.with_name(f"{path.name}.{format or DEFAULT_FORMAT}")
    if suffix not in VIDEO_FORMATS:
        raise ValueError(f"video path {str(path)!r} must end in .mp4 or .gif (or have no suffix: .mp4 is added)")
    if format is not None and suffix != format:
        raise ValueError(f"video path {str(path)!r} ends in .{suffix} but format is {format!r}")
    return path


def _imageio():
    try:
        import imageio.v2 as imageio
    except ImportError as err:
        raise ImportError("writing videos needs imageio: pip install 'granular-env[video]'") from err
    return imageio


def _check_frame(frame: Any, index: int, shape: tuple[int, ...] | None) -> np.ndarray:
    array = np.asarray(frame)
    if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(f"frames[{index}] must be an (H, W, 3) uint8 RGB image, got "
                         f"{array.dtype} of shape {array.shape}")
    if shape is not None and array.shape != shape:
        raise ValueError(f"frames[{index}] has shape {array.shape}, the first frame {shape}: all frames must match")
    return array


def write_video(path: str | Path, frames: Iterable[np.ndarray], fps: float = 30, format: str | None = None) -> Path:
    """Write (H, W, 3) uint8 frames as a video at `fps`; returns the path written (see `video_path`).

    MP4 is H.264 in yuv420p, which needs an even width and height: frames of odd size get
    their last row or column repeated (the pan's frames are 269 x 341 pixels, so its MP4s
    are 270 x 342). GIF frame delays are whole hundredths of a second (30 fps plays as 33.3)."""
    if not is_real(fps) or not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
    target = video_path(path, format)
    imageio = _imageio()
    iterator = iter(frames)
    try:
        first = _check_frame(next(iterator), 0, None)
    except StopIteration:
        raise ValueError("frames is empty: a video needs at least one frame") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.suffix == ".gif":
        writer = imageio.get_writer(target, format="GIF", mode="I", duration=1000.0 / float(fps), loop=0)
    else:
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as err:
            raise ImportError("MP4 videos need imageio-ffmpeg: pip install 'granular-env[video]' "
                              "(or ask for format='gif')") from err
        writer = imageio.get_writer(target, format="FFMPEG", mode="I", fps=float(fps), codec="libx264",
                                    pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error")
    odd = (first.shape[0] % 2, first.shape[1] % 2) if target.suffix == ".mp4" else (0, 0)
    pad = ((0, odd[0]), (0, odd[1]), (0, 0))
    with writer:
        for index, frame in enumerate(itertools.chain([first], iterator)):
            frame = _check_frame(frame, index, first.shape)
            writer.append_data(np.pad(frame, pad, mode="edge") if any(odd) else frame)
    return target


def record_video(policy: Any, task: str, path: str | Path, seed: int = 0, max_frames: int | None = None,
                 format: str | None = None, **env_kwargs: Any) -> Path:
    """One seeded episode of `policy` (anything with act(obs)) on `task`, rendered and written
    by `write_video` (MP4 unless `format="gif"` or a .gif path); returns the path written."""
    import gymnasium as gym

    if task not in ENV_IDS:
        raise ValueError(f"task must be one of {sorted(ENV_IDS)}, got {task!r}")
    if max_frames is not None:
        check_int("max_frames", max_frames, 1, note=" or None")
    target = video_path(path, format)  # a bad path fails before the episode is run
    env = gym.make(ENV_IDS[task], render_mode="rgb_array", **env_kwargs)
    frames = []
    try:
        obs, _ = env.reset(seed=seed)
        if hasattr(policy, "reset"):
            policy.reset()
        frames.append(env.render())
        done = False
        while not done and (max_frames is None or len(frames) < max_frames):
            obs, _, terminated, truncated, _ = env.step(policy.act(obs))
            frames.append(env.render())
            done = terminated or truncated
        fps = env.metadata.get("render_fps", 30)
    finally:
        env.close()
    return write_video(target, frames, fps=fps)
