"""Every video the project writes is an MP4 by default (agents/video.py), and gymnasium's RecordVideo works."""

from __future__ import annotations

import os
import sys

import gymnasium as gym
import numpy as np
import pytest

imageio = pytest.importorskip("imageio.v2")
pytest.importorskip("imageio_ffmpeg")

import granular_env  # noqa: E402, F401
from agents.heuristic import make_heuristic  # noqa: E402
from agents.video import record_video, video_path, write_video  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))


def read_mp4(path):
    """(frame count, (width, height), fps, first frame) of an MP4, read back with imageio."""
    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        meta = reader.get_meta_data()
        return reader.count_frames(), tuple(meta["size"]), meta["fps"], reader.get_data(0)
    finally:
        reader.close()


def gradient_frames(n, height=341, width=269):
    """Smooth frames (H.264 keeps them within a few levels) that differ from frame to frame."""
    ys, xs = np.mgrid[0:height, 0:width]
    return [np.stack([(ys + 7 * k) % 256, (xs * 255 // width), np.full_like(ys, 40 * k % 256)],
                     axis=-1).astype(np.uint8) for k in range(n)]


def test_write_video_is_an_mp4_by_default_with_every_frame_and_even_size(tmp_path):
    frames = gradient_frames(7)
    path = write_video(tmp_path / "clip", frames, fps=30)
    assert path == tmp_path / "clip.mp4"
    count, size, fps, first = read_mp4(path)
    # H.264 in yuv420p needs even sizes: the odd 269 x 341 frame gets its last row and column repeated
    assert count == 7 and size == (270, 342) and fps == pytest.approx(30)
    assert np.abs(first[:341, :269].astype(int) - frames[0]).mean() < 3.0
    np.testing.assert_allclose(first[341, :269].astype(int), first[340, :269].astype(int), atol=8)


def test_write_video_writes_a_gif_when_asked(tmp_path):
    frames = gradient_frames(4, height=20, width=30)
    path = write_video(tmp_path / "clip.gif", frames, fps=25)
    read = imageio.mimread(path)
    assert path.suffix == ".gif" and len(read) == 4 and read[0].shape[:2] == (20, 30)
    assert imageio.get_reader(path).get_meta_data()["duration"] == pytest.approx(40)  # ms per frame
    assert write_video(tmp_path / "other", frames, format="gif") == tmp_path / "other.gif"


@pytest.mark.parametrize("path, format, message", [
    ("a.avi", None, r"video path 'a.avi' must end in .mp4 or .gif"),
    ("a.gif", "mp4", r"video path 'a.gif' ends in .gif but format is 'mp4'"),
    ("a", "webm", r"format must be one of \('mp4', 'gif'\) or None, got 'webm'"),
])
def test_video_path_rejects_other_formats(path, format, message):
    with pytest.raises(ValueError, match=message):
        video_path(path, format)


def test_write_video_rejects_bad_frames_and_fps(tmp_path):
    good = gradient_frames(2, height=8, width=8)
    with pytest.raises(ValueError, match="frames is empty"):
        write_video(tmp_path / "a", [])
    with pytest.raises(ValueError, match=r"frames\[1\] must be an \(H, W, 3\) uint8 RGB image, got float64"):
        write_video(tmp_path / "b", [good[0], good[1].astype(float)])
    with pytest.raises(ValueError, match=r"frames\[1\] has shape \(4, 8, 3\), the first frame \(8, 8, 3\)"):
        write_video(tmp_path / "c", [good[0], good[1][:4]])
    with pytest.raises(ValueError, match="fps must be a finite number > 0, got 0"):
        write_video(tmp_path / "d", good, fps=0)


def test_record_video_writes_one_rendered_episode(tmp_path):
    path = record_video(make_heuristic("gather"), "gather", tmp_path / "eval", seed=3, max_frames=6)
    count, size, fps, _ = read_mp4(path)
    assert path == tmp_path / "eval.mp4" and count == 6 and size == (270, 342) and fps == pytest.approx(30)
    with pytest.raises(ValueError, match="task must be one of"):
        record_video(make_heuristic("gather"), "stir", tmp_path / "x")


def test_gymnasium_record_video_writes_an_mp4(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    folder = tmp_path / "videos"
    env = RecordVideo(gym.make("granular_env/Gather-v1", render_mode="rgb_array"), str(folder),
                      episode_trigger=lambda episode: True, disable_logger=True)
    env.reset(seed=0)
    for _ in range(9):
        env.step(np.array([0.5, 0.0, 0.0], dtype=np.float32))
    env.close()
    (name,) = os.listdir(folder)
    count, size, fps, _ = read_mp4(folder / name)
    assert name.endswith(".mp4") and count == 10 and size == (269, 341) and fps == pytest.approx(30)


def test_replay_dataset_writes_an_mp4(datasets, tmp_path):
    pytest.importorskip("minari")
    from replay_dataset import main

    from agents.record import record_episodes

    env = gym.make("granular_env/Gather-v1", max_episode_steps=5)
    record_episodes(env, make_heuristic("gather"), "test/gather/video-v0", episodes=1, seed=1)
    env.close()
    assert main(["test/gather/video-v0", "--video", str(tmp_path / "replay.mp4")]) == 0
    count, size, _, _ = read_mp4(tmp_path / "replay.mp4")
    assert count == 6 and size == (270, 342)  # the reset frame and one per recorded step
