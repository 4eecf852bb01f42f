"""gymnasium.utils.play drives a pan with the keyboard policy's keys (granular_env/keys.py), headless."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pygame = pytest.importorskip("pygame")

import granular_env  # noqa: E402, F401
from granular_env.keys import NOOP, PLAY_FLICK, PLAY_RATE, lean_from_keys  # noqa: E402


def combo(*names):
    return tuple(sorted(pygame.key.key_code(name) for name in names))


@pytest.fixture
def env():
    env = gym.make("granular_env/Gather-v1", render_mode="rgb_array")
    yield env
    env.close()


@pytest.mark.filterwarnings("ignore:pygame.init")  # key names are SDL's own, known before init
def test_keys_map_to_the_documented_actions(env):
    table = env.unwrapped.get_keys_to_action()
    expected = {
        ("w",): [PLAY_RATE, 0, 0], ("up",): [PLAY_RATE, 0, 0], ("s",): [-PLAY_RATE, 0, 0],
        ("down",): [-PLAY_RATE, 0, 0], ("d",): [0, PLAY_RATE, 0], ("left",): [0, -PLAY_RATE, 0],
        ("w", "d"): [PLAY_RATE, PLAY_RATE, 0], ("up", "a"): [PLAY_RATE, -PLAY_RATE, 0],
        ("w", "left shift"): [1, 0, 0], ("s", "right", "right shift"): [-1, 1, 0],
        ("space",): [0, 0, PLAY_FLICK], ("w", "space"): [PLAY_RATE, 0, PLAY_FLICK],
    }
    for names, action in expected.items():
        np.testing.assert_array_equal(table[combo(*names)], np.array(action, dtype=np.float32), err_msg=str(names))
    assert combo("w", "s") not in table and combo("left shift") not in table  # opposite keys; Shift alone
    assert all(action in env.action_space for action in table.values())
    # 8 leaning combinations (by either key: 24), each plain or with one of 2 Shifts, each with
    # or without Space; and Space alone
    assert len(table) == (4 * 2 + 4 * 4) * 3 * 2 + 1
    # the keyboard policy reads the same table
    assert lean_from_keys(lambda name: name in {"w", "d"}) == (1, 1)
    assert lean_from_keys(lambda name: name in {"up", "s"}) == (0, 0)
    assert lean_from_keys(lambda name: name == "left") == (0, -1)


def test_play_runs_headless_and_the_held_key_tilts_the_pan(env):
    from gymnasium.utils.play import play

    actions, pitches = [], []

    def callback(obs_t, obs_tp1, action, reward, terminated, truncated, info):
        actions.append(np.array(action))
        pitches.append(float(obs_tp1["state"][0]))
        step = len(actions)  # events posted now are read at the end of this frame: they act from the next
        if step == 2:
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_w))
        elif step == 5:
            pygame.event.post(pygame.event.Event(pygame.KEYUP, key=pygame.K_w))
        elif step == 8:
            pygame.event.post(pygame.event.Event(pygame.QUIT))

    play(env, fps=1000, callback=callback, seed=0, noop=NOOP)
    assert len(actions) == 8
    tilt = np.array([PLAY_RATE, 0, 0], dtype=np.float32)
    for k, action in enumerate(actions):
        np.testing.assert_array_equal(action, tilt if 2 <= k <= 4 else NOOP, err_msg=f"frame {k}")
    # held W raises the pitch (far rim down); released, the zero action holds the pan still
    assert pitches[0] == pitches[1] == 0.0
    assert pitches[2] < pitches[3] < pitches[4]
    assert pitches[4] == pitches[5] == pitches[7] > 0
