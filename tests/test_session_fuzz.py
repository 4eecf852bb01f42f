"""The session-file reader: every rule it states is enforced with the line number, memory and
time stay bounded, and a hypothesis fuzz finds no exception other than the documented ValueError."""

from __future__ import annotations

import json
import math
import os
import time
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.teleop import protocol as P
from agents.teleop.control import DeviceDisconnected
from agents.teleop.session import FORMAT_LINE, MAX_SESSION_SECONDS, ReplayBackend
from agents.teleop.wiimote import WiimotePolicy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LEVEL = "31 40 60 7f 7e 9a"
OBS = {"grid": np.zeros((3, 5, 5), dtype=np.float32), "state": np.zeros(10, dtype=np.float32)}


def session(tmp_path, *lines, source="hidraw"):
    path = tmp_path / "s.txt"
    path.write_text("\n".join([FORMAT_LINE, f"# source: {source}", *lines]) + "\n")
    return path


def test_a_huge_time_gap_is_rejected_at_once_with_little_memory(tmp_path):
    path = session(tmp_path, f"0.0 in {LEVEL}", f"1e9 in {LEVEL}")  # the 4-line file
    tracemalloc.start()
    start = time.perf_counter()
    with pytest.raises(ValueError, match=r"s\.txt:4: bad record '1e9 in 31 40 60 7f 7e 9a': time must be in "
                                         r"\[0, 21600\] s \(the longest session\), got 1e\+09"):
        ReplayBackend(path)
    elapsed = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 1.0 and peak < 100e6


def test_the_longest_allowed_gap_is_polled_lazily(tmp_path):
    path = session(tmp_path, f"0.0 in {LEVEL}", f"{MAX_SESSION_SECONDS:.1f} in {LEVEL}")
    tracemalloc.start()
    replay = ReplayBackend(path, poll_interval=1 / 30)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10e6  # no list of 648,000 empty polls
    assert replay.remaining_polls == math.floor(MAX_SESSION_SECONDS * 30) + 1
    assert len(replay.poll()) == 1 and replay.poll() == []


@pytest.mark.parametrize("lines, message", [
    (["-0.5 poll"], r":3: .*time must be in \[0, 21600\] s"),
    (["inf poll"], r":3: .*time must be a finite number"),
    (["abc poll"], r":3: .*time must be a number of seconds, got 'abc'"),
    (["0.2 poll", "0.1 poll"], r":4: .*times must not go back: 0.1 s after a poll record at 0.2 s"),
    (["0.0 in"], r":3: .*an in record holds 1..22 bytes in hex"),
    (["0.0 in " + " ".join(["00"] * 23)], r":3: .*an in record holds 1..22 bytes"),
    (["0.0 in zz"], r":3: .*bytes must be hex pairs 00..ff, got 'zz'"),
    (["0.0 ev 3 3 99999999999999999999"], r":3: .*ev value must be in -512..511"),
    (["0.0 ev 1 304 99999999999999999999"], r":3: .*ev value must be in -2147483648..2147483647"),
    (["0.0 ev 32 0 0"], r":3: .*ev type must be in 0..31, got 32"),
    (["0.0 ev 1 1000 1"], r":3: .*ev code must be in 0..767, got 1000"),
    (["0.0 ev 1 x 1"], r":3: .*ev code must be an integer, got 'x'"),
    (["0.0 poll extra"], r":3: .*a poll record is: time poll"),
    (["0.0"], r":3: .*a record is: time kind"),
])
def test_each_rule_broken_names_its_line(tmp_path, lines, message):
    with pytest.raises(ValueError, match=message):
        ReplayBackend(session(tmp_path, *lines))


CALIBRATIONS = [
    ('{"zero": [NaN, 0, 0], "one_g": [NaN, 1, 1]}', r"calibration\.zero must be 3 integer 10-bit counts in 0..1023"),
    ('{"zero": "abc", "one_g": [616, 616, 616]}', r"calibration\.zero must be 3 integer.*got 'abc'"),
    ('{"zero": [512, 512, 512], "one_g": [Infinity, 616, 616]}', r"calibration\.one_g must be 3 integer"),
    ('{"zero": [512, 512, 512], "one_g": [616, 500, 616]}', r"calibration: zero < one_g on every axis, got y"),
    ('{"zero": [512, 512, 512], "one_g": [616, 616, 1024]}', r"calibration\.one_g must be 3 integer"),
    ('[1, 2]', r"must be JSON like"),
]


@pytest.mark.parametrize("header, message", CALIBRATIONS)
def test_a_bad_calibration_header_names_the_field(tmp_path, header, message):
    with pytest.raises(ValueError, match=r"s\.txt:3: header '# calibration:' " + message):
        ReplayBackend(session(tmp_path, f"# calibration: {header}", "0.0 poll"))


@pytest.mark.parametrize("header, message", CALIBRATIONS[:3])
def test_teleop_exits_2_with_one_line_for_a_bad_calibration(tmp_path, capsys, header, message):
    import sys

    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    import teleop

    path = session(tmp_path, f"# calibration: {header}", "0.0 poll")
    assert teleop.main(["--headless", "--device", f"replay:{path}", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith(f"teleop.py: error: --device replay:{path}: {path}:3: header '# calibration:'")
    assert any(field in err for field in ("calibration.zero", "calibration.one_g"))


# --- the fuzz ----------------------------------------------------------------------------------
# The decoder skips and counts malformed reports with a warning: expected for fuzzed bytes.
pytestmark = pytest.mark.filterwarnings("ignore::agents.teleop.protocol.MalformedReportWarning")
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(0, 100).map(lambda t: f"{t:.6f}"),
    st.integers(-(2 ** 70), 2 ** 70).map(str),
    st.text("0123456789.e-+naifINF", max_size=8),
)
ints = (st.one_of(st.integers(-(2 ** 40), 2 ** 40), st.integers(-600, 1100)).map(str)
        | st.text("0123456789x-", max_size=4))
hex_bytes = st.lists(st.integers(0, 255), max_size=25).map(lambda bs: " ".join(f"{b:02x}" for b in bs))
reports = st.one_of(
    st.sampled_from(["31 40 60 7f 7e 9a", "20 00 00 10 00 00 c8", "21 00 00 90 00 16 82 82 82 15 9c 9c 9e 38 40 3e",
                     "22 00 00 12 00", "30 00 08"]),
    hex_bytes,
    st.text("0123456789abcdefg ", max_size=20),
)
records = st.one_of(
    st.tuples(numbers, st.just("in"), reports).map(" ".join),
    st.tuples(numbers, st.just("out"), reports).map(" ".join),
    st.tuples(numbers, st.just("ev"), ints, ints, ints).map(" ".join),
    st.tuples(numbers, st.just("ev"), st.sampled_from(["0", "1", "3"]), st.sampled_from(["0", "3", "4", "5", "304"]),
              ints).map(" ".join),
    st.tuples(numbers, st.sampled_from(["poll", "jump", ""])).map(" ".join),
    st.text(max_size=20),
)
counts = st.one_of(st.integers(-5, 1030), st.floats(allow_nan=True), st.text(max_size=3), st.none(), st.booleans())
calibration = st.one_of(
    st.fixed_dictionaries({"zero": st.lists(counts, min_size=2, max_size=4),
                           "one_g": st.lists(counts, min_size=2, max_size=4)}).map(json.dumps),
    st.fixed_dictionaries({"zero": st.lists(st.integers(0, 1023), min_size=3, max_size=3),
                           "one_g": st.lists(st.integers(0, 1023), min_size=3, max_size=3),
                           "source": st.one_of(st.text(max_size=5), st.integers())}).map(json.dumps),
    st.text(max_size=20),
)
headers = st.lists(st.one_of(
    st.sampled_from(["hidraw", "evdev", "keyboard", ""]).map(lambda s: f"# source: {s}"),
    calibration.map(lambda c: f"# calibration: {c}"),
    st.text(max_size=10).map(lambda s: "#" + s),
), max_size=3)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(head=headers, body=st.lists(records, max_size=12), poll_interval=st.sampled_from([1 / 30, 0.05]))
def test_fuzzed_session_files_are_read_or_rejected_with_a_value_error(tmp_path, head, body, poll_interval):
    path = tmp_path / "fuzz.txt"
    path.write_text("\n".join([FORMAT_LINE, *head, *body]) + "\n", encoding="utf-8")
    drain(path, poll_interval)


def drain(path, poll_interval) -> bool:
    """Read `path`; if accepted, poll it to its end through a WiimotePolicy. False when rejected."""
    try:
        replay = ReplayBackend(path, poll_interval=poll_interval)
    except ValueError as err:
        assert str(err).startswith(str(path))  # the documented rejection names the file (and the line)
        return False
    policy = WiimotePolicy(replay)
    polls = replay.remaining_polls
    for _ in range(polls):
        action = policy.act(OBS)
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0)
    with pytest.raises(DeviceDisconnected):
        policy.act(OBS)
    return True


valid_records = st.one_of(
    st.tuples(st.just("in"), reports.filter(lambda r: r.strip() != "")),
    st.tuples(st.just("ev"), st.tuples(st.sampled_from([0, 1, 3]), st.sampled_from([0, 3, 4, 5, 304, 316]),
                                       st.integers(-512, 511)).map(lambda e: " ".join(map(str, e)))),
    st.tuples(st.just("poll"), st.just("")),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(source=st.sampled_from(["hidraw", "evdev"]), steps=st.lists(st.floats(0, 0.2), min_size=1, max_size=30),
       body=st.lists(valid_records, min_size=30, max_size=30))
def test_fuzzed_well_formed_sessions_replay_to_their_end(tmp_path, source, steps, body):
    t, lines = 0.0, []
    for dt, (kind, rest) in zip(steps, body):
        t += dt
        lines.append(f"{t:.6f} {kind} {rest}".strip())
    path = tmp_path / "ok.txt"
    path.write_text("\n".join([FORMAT_LINE, f"# source: {source}", *lines]) + "\n", encoding="utf-8")
    bad_hex = any(kind == "in" and not _hex_ok(rest) for kind, rest in body[:len(steps)])
    assert drain(path, 1 / 30) or bad_hex


def _hex_ok(text: str) -> bool:
    compact = "".join(text.split())
    try:
        return 1 <= len(bytes.fromhex(compact)) <= 22
    except ValueError:
        return False


def test_a_mixed_session_is_accepted(tmp_path):
    level = P.encode_accel_report((512, 512, 616)).hex(" ")
    path = session(tmp_path, '# calibration: {"zero": [500, 500, 500], "one_g": [600, 600, 600]}',
                   f"0.0 in {LEVEL}", "0.0 ev 3 3 -12", "0.000001 poll", f"0.05 in {level}")
    replay = ReplayBackend(path)
    assert replay.remaining_polls == 2 and replay.calibration.zero == (500, 500, 500)


def test_line_numbers_count_from_the_format_line_whatever_its_padding(tmp_path):
    path = tmp_path / "s.txt"
    path.write_text(f"{FORMAT_LINE}      \r\n# source: hidraw\r\n0.0 poll\r\nx poll\r\n")
    with pytest.raises(ValueError, match=r"s\.txt:4: bad record 'x poll'"):
        ReplayBackend(path)
    path.write_bytes(b"\xff" * 100)
    with pytest.raises(ValueError, match="not a Wii Remote session"):
        ReplayBackend(path)
    path.write_bytes(f"{FORMAT_LINE}\n# source: hidraw\n".encode() + b"0.0 poll\n" * 5000 + b"0.1 \xff poll\n")
    with pytest.raises(ValueError, match=r"s\.txt:5003: not UTF-8 text"):
        ReplayBackend(path)
