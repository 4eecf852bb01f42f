"""Frames are real pictures of the pan (rice, rim, goal, tilt), and the human window opens
headless with SDL's dummy driver."""

from __future__ import annotations

import os
import sys

import gymnasium as gym
import numpy as np
import pytest

from granular_env import PanEnv, PanVectorEnv
from granular_env.render import PAN_RGB, PanRenderer

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


def _frame(env_id="granular_env/Gather-v1", seed=0, actions=(), **reset_options):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=seed, options=reset_options or None)
    for action in actions:
        env.step(np.asarray(action, np.float32))
    return env, env.render()


def test_rgb_array_frame_saved_and_reloaded_is_a_picture(tmp_path):
    imageio = pytest.importorskip("imageio.v3")
    env, frame = _frame()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape == env.unwrapped._renderer.frame_shape
    path = tmp_path / "gather.png"
    imageio.imwrite(path, frame)
    reloaded = imageio.imread(path)
    np.testing.assert_array_equal(reloaded, frame)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 100  # shaded and textured, not flat fills


def test_frame_differs_between_level_and_tilted_pan():
    _, level = _frame(seed=1)
    _, tilted = _frame(seed=1, actions=[(1.0, 0.5, 0.0)] * 3)
    renderer = PanRenderer(gym.make("granular_env/Gather-v1").unwrapped.sim.pan)
    strip = slice(renderer.top_shape[0], None)
    assert not np.array_equal(level[strip], tilted[strip])  # the side view shows the tilt
    assert np.abs(level.astype(int) - tilted.astype(int)).mean() > 1.0


def test_rice_region_colour_differs_from_the_empty_pan():
    env = gym.make("granular_env/Spread-v1", render_mode="rgb_array")
    pan = env.unwrapped.sim.pan
    empty_layer = np.zeros(pan.shape)
    empty_layer[pan.inside.nonzero()[0][0], pan.inside.nonzero()[1][0]] = 1e-3  # a grain, so the volume is > 0
    env.reset(seed=0, options={"heights": empty_layer})
    empty = env.render()
    env.reset(seed=0, options={"heights": np.where(pan.inside, 0.01, 0.0)})
    full = env.render()
    renderer = env.unwrapped._renderer
    centre = renderer._in_pan & (np.hypot(renderer._ux, renderer._uy) < renderer.radius_cells * 0.6)
    empty_rgb = empty[: renderer.top_shape[0]][centre].mean(axis=0)
    full_rgb = full[: renderer.top_shape[0]][centre].mean(axis=0)
    assert np.abs(empty_rgb - PAN_RGB).max() < 20  # the bare steel
    assert full_rgb[0] - empty_rgb[0] > 100 and full_rgb[0] > full_rgb[2]  # warm rice colour


def test_goal_and_airborne_rice_are_drawn():
    env, frame = _frame(target=(0.0, 0.3))
    renderer = env.unwrapped._renderer
    green = (frame[..., 1] > 180) & (frame[..., 0] < 120)
    assert green.sum() > 50  # the target outline
    serve, serve_frame = _frame("granular_env/Serve-v1")
    plate = serve.unwrapped._renderer._plate_mask[::-1]  # the frame shows rows flipped: far rim up
    assert serve_frame[: plate.shape[0]][plate].mean() > 200  # a white plate beyond the rim
    assert plate[: plate.shape[0] // 3].any() and not plate[-plate.shape[0] // 3:].any()  # drawn at the top
    assert serve_frame.shape[0] > frame.shape[0] or serve_frame.shape[1] > frame.shape[1]
    sim = env.unwrapped.sim
    airborne = np.zeros(sim.pan.shape)
    airborne[sim.pan.inside] = 0.01
    with_air = renderer.frame(sim.heights[0], sim.pose[0], airborne=airborne)
    without = renderer.frame(sim.heights[0], sim.pose[0])
    top = slice(0, renderer.top_shape[0])
    assert with_air[top][renderer._in_pan].mean() > without[top][renderer._in_pan].mean() + 20


def test_renderer_rejects_wrong_shapes():
    renderer = PanRenderer(gym.make("granular_env/Gather-v1").unwrapped.sim.pan)
    with pytest.raises(ValueError, match="heights must have shape"):
        renderer.frame(np.zeros((3, 3)))


def test_vector_env_renders_one_frame_per_env():
    venv = PanVectorEnv(2, task="toss", render_mode="rgb_array")
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == 2 and all(f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])


def test_human_mode_opens_a_headless_window_and_closes():
    pytest.importorskip("pygame")
    env = gym.make("granular_env/Gather-v1", render_mode="human")
    env.reset(seed=0)
    assert env.render() is None
    env.step(np.zeros(3, np.float32))
    renderer = env.unwrapped._renderer
    assert renderer._window is not None
    env.close()
    assert env.unwrapped._renderer is None


def test_human_mode_without_pygame_raises_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)
    env = PanEnv(render_mode="human")
    with pytest.raises(ImportError, match=r'needs pygame: pip install "granular-env\[render\]"'):
        env.reset(seed=0)


def test_render_without_mode_warns_and_returns_none():
    env = PanEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
