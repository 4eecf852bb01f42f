"""granular_env.checks: one rule for what an integer and a real number are, at every argument that
takes one (a bool is neither; numpy's scalars are both), and one message for an int out of range."""

import fractions
import math

import numpy as np
import pytest

from granular_env.checks import check_int, is_int, is_real


@pytest.mark.parametrize("value", [0, -3, 7, np.int64(5), np.uint8(2), np.int32(-1)])
def test_integers_are_ints(value):
    assert is_int(value) and is_real(value)


@pytest.mark.parametrize("value", [True, False, np.bool_(True), 1.0, np.float64(2.0), "3", None, [1], 1 + 0j])
def test_bools_floats_text_and_containers_are_not_ints(value):
    assert not is_int(value)


@pytest.mark.parametrize("value", [0.5, -2, np.float32(0.25), np.float64(math.nan), math.inf, fractions.Fraction(1, 3)])
def test_real_numbers(value):
    assert is_real(value)


@pytest.mark.parametrize("value", [True, np.bool_(False), "0.5", None, 1j, np.array([0.5])])
def test_bools_text_complex_and_arrays_are_not_real_numbers(value):
    assert not is_real(value)


def test_check_int_returns_a_python_int_within_its_range():
    value = check_int("episodes", np.int64(4), 1)
    assert value == 4 and type(value) is int
    assert check_int("mask", 0, 0, 15) == 0 and check_int("mask", 15, 0, 15) == 15


@pytest.mark.parametrize(
    ("value", "low", "high", "note", "message"),
    [
        (0, 1, None, "", "num_envs must be an int >= 1, got 0"),
        (True, 1, None, "", "num_envs must be an int >= 1, got True"),
        (2.0, 1, None, "", "num_envs must be an int >= 1, got 2.0"),
        (16, 0, 15, " (bit i = LED i+1)", r"num_envs must be an int in 0..15 \(bit i = LED i\+1\), got 16"),
        (-1, 0, 15, "", "num_envs must be an int in 0..15, got -1"),
    ],
)
def test_check_int_names_the_argument_and_what_it_allows(value, low, high, note, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        check_int("num_envs", value, low, high, note)


def test_the_arguments_follow_the_one_rule():
    """Arguments that took only Python's int or float, or let a bool through as an int, before
    they shared the rule: a bool is refused and numpy's scalars are taken everywhere."""
    from agents.sb3.curriculum import check_curriculum
    from agents.teleop.protocol import leds_report
    from agents.teleop.web.server import TeleopServer
    from granular_env.pan import Pan
    from granular_env.sim import PanSimulator
    from granular_env.sim.params import SimParams

    with pytest.raises(ValueError, match="mask must be an int in 0..15"):
        leds_report(True)  # was LED 1: bool is an int to Python
    assert leds_report(np.int64(1)) == leds_report(1)
    check_curriculum([{"spill_penalty": np.float32(2.0)}], np.float64(0.8), np.int64(20), None)
    counts = {"episodes": np.int64(2), "max_players": np.int32(3), "jpeg_quality": np.int64(70)}
    server = TeleopServer(task_id="granular_env/Gather-v1", record_prefix=None, countdown=np.float64(1.5), **counts)
    assert (server.episodes, server.max_players, server.jpeg_quality) == (2, 3, 70)
    assert all(type(v) is int for v in (server.episodes, server.max_players, server.jpeg_quality))
    assert SimParams(bisection_steps=np.int16(8)).bisection_steps == 8
    assert Pan.round(fractions.Fraction(21, 2)).name == "round10.5"  # a Fraction is a real number, read as a float
    with pytest.raises(ValueError, match=r"pour_volume must be a volume in \(0, "):
        PanSimulator(Pan.round(10), pour_volume=fractions.Fraction(-1, 2))
    with pytest.raises(ValueError, match=r"SimParams.bisection_steps must be an int in 1..64, got True"):
        SimParams(bisection_steps=True)
