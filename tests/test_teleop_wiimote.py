"""Wii Remote protocol, orientation, policy and backends, driven by recorded and synthetic input.

No /dev/input, /dev/uinput or hidraw here: a fake hidapi device records writes and replays
reads, and constructed python-evdev InputEvents stand in for the kernel driver.
"""

from __future__ import annotations

import math
import warnings
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.teleop import protocol as P
from agents.teleop.backends import EvdevBackend, HidrawBackend, WiimoteNotFound
from agents.teleop.control import (
    DEFAULT_CTRL_DT,
    DEFAULT_MAX_TILT,
    DEFAULT_MAX_TILT_RATE,
    GAIN_STEP,
    DeviceDisconnected,
)
from agents.teleop.session import ReplayBackend, SessionRecorder
from agents.teleop.wiimote import (
    WiimotePolicy,
    accel_for_orientation,
    flick_strength,
    remote_orientation,
)
from granular_env.actions import flick_action

# WiiBrew's EEPROM dump of one remote's calibration copy at 0x20.
REAL_CALIBRATION_BLOCK = bytes.fromhex("82 82 82 15 9c 9c 9e 38 40 3e")
CAL = P.Calibration((521, 521, 521), (627, 626, 632))


def obs_at(pitch=0.0, roll=0.0):
    state = np.zeros(10, dtype=np.float32)
    state[0], state[1] = pitch / DEFAULT_MAX_TILT, roll / DEFAULT_MAX_TILT
    return {"grid": np.zeros((3, 5, 5), dtype=np.float32), "state": state}


def raw_for(accel_g, calibration=CAL):
    """Even 10-bit counts (report 0x31 keeps only even y, z) for an acceleration in g."""
    zero, one = np.array(calibration.zero, float), np.array(calibration.one_g, float)
    raw = np.rint(zero + np.asarray(accel_g) * (one - zero)).astype(int)
    raw[1:] -= raw[1:] % 2
    return tuple(int(v) for v in np.clip(raw, 0, 1022))


def calibration_reply(block, address=P.CALIBRATION_ADDRESS, error=0):
    data = bytes(block) + bytes(16 - len(block))
    return bytes([P.IN_READ_DATA, 0, 0, ((len(block) - 1) << 4) | error, address >> 8, address & 0xFF]) + data


# --- protocol ----------------------------------------------------------------------------------
def test_worked_example_decodes_exactly():
    report = P.parse_accel_report(bytes.fromhex("31 40 20 86 8a a5"))
    assert report.raw == (538, 554, 660)
    assert report.buttons == frozenset()  # 0x40 / 0x20 are accelerometer bits, not buttons


def test_accel_report_round_trip_and_buttons():
    data = P.encode_accel_report((538, 554, 660), buttons={"A", "HOME", "PLUS"})
    parsed = P.parse_accel_report(data)
    assert parsed.raw == (538, 554, 660)
    assert parsed.buttons == {"A", "HOME", "PLUS"}
    assert data[1] & 0x10 and data[2] & 0x88 == 0x88


def test_button_bits_follow_the_kernel_driver():
    assert P.decode_buttons(0x01, 0x00) == {"LEFT"}
    assert P.decode_buttons(0x08, 0x00) == {"UP"}
    assert P.decode_buttons(0x00, 0x08) == {"A"}
    assert P.decode_buttons(0x00, 0x04) == {"B"}
    assert P.decode_buttons(0x00, 0x80) == {"HOME"}
    assert P.decode_buttons(0x10, 0x10) == {"PLUS", "MINUS"}
    assert P.decode_buttons(0x60, 0x60) == frozenset()
    with pytest.raises(ValueError, match="unknown button 'Z'"):
        P.encode_buttons({"Z"})


def test_real_calibration_block_parses():
    cal = P.parse_calibration(REAL_CALIBRATION_BLOCK)
    assert cal.zero == (521, 521, 521)
    assert cal.one_g == (627, 626, 632)
    assert P.encode_calibration(cal) == REAL_CALIBRATION_BLOCK


def test_bad_checksum_is_rejected():
    bad = bytearray(REAL_CALIBRATION_BLOCK)
    bad[9] ^= 0x01
    with pytest.raises(ValueError, match="checksum mismatch"):
        P.parse_calibration(bytes(bad))
    corrupt = bytearray(REAL_CALIBRATION_BLOCK)
    corrupt[0] = 0x83  # data changed, checksum not
    with pytest.raises(ValueError, match="checksum"):
        P.parse_calibration(bytes(corrupt))
    with pytest.raises(ValueError, match="needs 10 bytes"):
        P.parse_calibration(REAL_CALIBRATION_BLOCK[:9])


def test_output_reports_are_exact():
    assert P.mode_report() == bytes([0x12, 0x04, 0x31])
    assert P.mode_report(rumble=True) == bytes([0x12, 0x05, 0x31])
    assert P.leds_report(P.player_leds(1)) == bytes([0x11, 0x10])
    assert P.leds_report(P.player_leds(4), rumble=True) == bytes([0x11, 0x81])
    assert P.rumble_report(True) == bytes([0x10, 0x01])
    assert P.status_request() == bytes([0x15, 0x00])
    assert P.read_memory_report(0x16, 10) == bytes([0x17, 0x00, 0x00, 0x00, 0x16, 0x00, 0x0A])
    with pytest.raises(ValueError, match="slot must be a player number in 1..4"):
        P.player_leds(5)
    with pytest.raises(ValueError, match="mask must be an int in 0..15"):
        P.leds_report(16)


# --- orientation -----------------------------------------------------------------------------
def test_orientation_signs_match_the_env():
    # Tip down 25 deg (the remote's +y axis, its tip, points below the horizon).
    tip_down = accel_for_orientation(math.radians(25), 0.0)
    assert tip_down[1] < 0 and tip_down[2] > 0
    pitch, roll = remote_orientation(tip_down)
    assert pitch == pytest.approx(math.radians(25)) and roll == pytest.approx(0.0, abs=1e-12)
    # Right side down 15 deg: the remote's +x (its left side) rises, so x reads positive.
    right_down = accel_for_orientation(0.0, math.radians(15))
    assert right_down[0] > 0
    assert remote_orientation(right_down) == pytest.approx((0.0, math.radians(15)))
    # atan2 conventions: upside down reads roll near +-pi, not a small angle.
    assert abs(remote_orientation([0.0, 0.0, -1.0])[1]) == pytest.approx(math.pi)


@pytest.mark.parametrize("pitch_deg, roll_deg", [(0, 0), (30, 0), (-20, 10), (10, -35), (-38, -38)])
def test_orientation_from_synthetic_reports(pitch_deg, roll_deg):
    pitch, roll = math.radians(pitch_deg), math.radians(roll_deg)
    report = P.encode_accel_report(raw_for(accel_for_orientation(pitch, roll)))
    accel = CAL.to_g(P.parse_accel_report(report).raw)
    got = remote_orientation(accel)
    # One count is about 1/106 g: the angles are good to about a degree.
    assert got == pytest.approx((pitch, roll), abs=math.radians(1.2))
    for want, have in zip((pitch, roll), got):
        assert want == 0 or np.sign(have) == np.sign(want)


# --- HID session: fuzzing and skipped reports -------------------------------------------------
def _valid(data: bytes) -> bool:
    return bool(data) and data[0] in P.REPORT_LENGTHS and len(data) >= P.REPORT_LENGTHS[data[0]]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=30), max_size=20))
def test_random_bytes_never_crash_and_are_counted(chunks):
    session = P.HidSession(calibration=CAL)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k, chunk in enumerate(chunks):
            samples = session.feed(chunk, k * 0.01)
            assert all(s.accel is None or s.accel.shape == (3,) for s in samples)
    invalid = sum(not _valid(c) for c in chunks)
    assert session.skipped == invalid
    flagged = [w for w in caught if issubclass(w.category, P.MalformedReportWarning)]
    assert (len(flagged) > 0) == (invalid > 0)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 1023), st.integers(0, 511), st.integers(0, 511), st.integers(0, 5))
def test_truncated_accel_reports_are_skipped(x, y2, z2, cut):
    full = P.encode_accel_report((x, 2 * y2, 2 * z2))
    session = P.HidSession()
    with pytest.warns(P.MalformedReportWarning, match="truncated" if cut else "empty"):
        assert session.feed(full[:cut], 0.0) == []
    assert session.skipped == 1
    assert session.feed(full, 0.0)[0].accel is not None


def test_status_report_mid_stream_asks_for_the_mode_again():
    session = P.HidSession()
    session.feed(P.encode_accel_report((512, 512, 616)), 0.0)
    assert session.pending_writes == []
    session.feed(bytes([0x20, 0x00, 0x00, 0x10, 0x00, 0x00, 0xC8]), 0.01)
    assert session.pending_writes == [bytes([0x12, 0x04, 0x31])]
    assert session.battery == pytest.approx(200 / 255) and session.leds == 1


# --- a fake hidraw device ----------------------------------------------------------------------
class FakeHidDevice:
    """Records writes; replays reads chunk by chunk (an empty read ends a chunk, like a poll)."""

    def __init__(self, *chunks):
        self.chunks = deque(deque(bytes(r) for r in chunk) for chunk in chunks)
        self.writes: list[bytes] = []
        self.closed = False

    def write(self, data):
        self.writes.append(bytes(data))
        return len(data)

    def read(self, max_length, timeout_ms=0):
        if not self.chunks:
            return []
        chunk = self.chunks[0]
        if not chunk:
            self.chunks.popleft()
            return []
        return list(chunk.popleft())[:max_length]

    def close(self):
        self.closed = True


class FakeClock:
    """Time that moves only when a test moves it, plus 1 us a call so no wait loop spins forever."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        self.t += 1e-6
        return self.t


def test_hidraw_handshake_mode_leds_rumble_bytes():
    clock = FakeClock()
    status = bytes([0x20, 0x00, 0x00, 0x10, 0x00, 0x00, 0x80])
    level = P.encode_accel_report(raw_for([0, 0, 1]))
    device = FakeHidDevice([calibration_reply(REAL_CALIBRATION_BLOCK)], [level, status, level], [level])
    backend = HidrawBackend(device, clock=clock, player=2)
    assert device.writes == [
        bytes([0x11, 0x20]),  # LED 2: player 2
        bytes([0x17, 0x00, 0x00, 0x00, 0x16, 0x00, 0x0A]),  # read the calibration
        bytes([0x12, 0x04, 0x31]),  # continuous buttons + accelerometer
        bytes([0x15, 0x00]),  # status request (battery)
    ]
    assert backend.calibration.zero == (521, 521, 521) and backend.calibration.source == "eeprom"

    policy = WiimotePolicy(backend, player=3)
    assert device.writes[-1] == bytes([0x11, 0x40])
    device.writes.clear()
    policy.act(obs_at())  # the handshake's chunk ends: its backlog only
    assert device.writes == []
    policy.act(obs_at())  # the chunk with a status report in the middle
    assert device.writes == [bytes([0x12, 0x04, 0x31])]
    assert backend.battery == pytest.approx(0x80 / 255)

    device.writes.clear()
    backend.pulse_rumble(0.1)
    assert device.writes == [bytes([0x10, 0x01])]
    backend.set_leds(0b1001)  # while rumbling, every report keeps the rumble bit
    assert device.writes[-1] == bytes([0x11, 0x91])
    clock.t += 0.2
    backend.poll()
    assert device.writes[-1] == bytes([0x10, 0x00])


def test_hidraw_falls_back_to_the_backup_calibration():
    bad = bytearray(REAL_CALIBRATION_BLOCK)
    bad[9] ^= 0xFF
    device = FakeHidDevice(
        [calibration_reply(bytes(bad)), calibration_reply(REAL_CALIBRATION_BLOCK, P.CALIBRATION_BACKUP_ADDRESS)]
    )
    backend = HidrawBackend(device, clock=FakeClock())
    assert bytes([0x17, 0x00, 0x00, 0x00, 0x20, 0x00, 0x0A]) in device.writes
    assert backend.calibration.zero == (521, 521, 521)


def test_hidraw_read_error_is_a_disconnect():
    class Broken(FakeHidDevice):
        def read(self, max_length, timeout_ms=0):
            raise OSError("read error")

    with pytest.raises(DeviceDisconnected, match="disconnected"):
        HidrawBackend(Broken(), clock=FakeClock())


# --- evdev: constructed InputEvents -----------------------------------------------------------
evdev = pytest.importorskip("evdev")
ecodes = evdev.ecodes


class FakeEvdevDevice:
    def __init__(self, name):
        self.name = name
        self.phys = "00:11:22:33:44:55"
        self.queue: deque = deque()

    def push(self, t, ev_type, code, value):
        sec = int(t)
        self.queue.append(evdev.InputEvent(sec, int(round((t - sec) * 1e6)), ev_type, code, value))

    def read(self):
        if not self.queue:
            raise BlockingIOError
        while self.queue:
            yield self.queue.popleft()

    def close(self):
        pass


def test_evdev_codes_match_python_evdev():
    assert P.EVDEV_KEY_CODES == {
        ecodes.KEY_LEFT: "LEFT",
        ecodes.KEY_RIGHT: "RIGHT",
        ecodes.KEY_UP: "UP",
        ecodes.KEY_DOWN: "DOWN",
        ecodes.KEY_NEXT: "PLUS",
        ecodes.KEY_PREVIOUS: "MINUS",
        ecodes.BTN_1: "ONE",
        ecodes.BTN_2: "TWO",
        ecodes.BTN_A: "A",
        ecodes.BTN_B: "B",
        ecodes.BTN_MODE: "HOME",
    }
    assert (P.ABS_RX, P.ABS_RY, P.ABS_RZ) == (ecodes.ABS_RX, ecodes.ABS_RY, ecodes.ABS_RZ)
    assert (P.EV_SYN, P.EV_KEY, P.EV_ABS, P.SYN_REPORT) == (
        ecodes.EV_SYN,
        ecodes.EV_KEY,
        ecodes.EV_ABS,
        ecodes.SYN_REPORT,
    )


class Remote:
    """A fake hid-wiimote pair of devices and helpers that speak like the driver."""

    def __init__(self):
        self.keys = FakeEvdevDevice(P.REMOTE_DEVICE_NAME)
        self.accel = FakeEvdevDevice(P.ACCEL_DEVICE_NAME)
        self.t = 1000.0
        self.cal = P.DEFAULT_CALIBRATION

    def tilt(self, pitch, roll, n=1, dt=0.01):
        self.g(accel_for_orientation(pitch, roll), n, dt)

    def g(self, accel, n=1, dt=0.01):
        counts = np.rint(np.array(self.cal.zero) + np.asarray(accel) * (np.array(self.cal.one_g) - self.cal.zero))
        for _ in range(n):
            self.t += dt
            for code, value in zip((ecodes.ABS_RX, ecodes.ABS_RY, ecodes.ABS_RZ), counts - P.EVDEV_ACCEL_OFFSET):
                self.accel.push(self.t, ecodes.EV_ABS, code, int(value))
            self.accel.push(self.t, ecodes.EV_SYN, ecodes.SYN_REPORT, 0)

    def press(self, code, value=1):
        self.t += 0.001
        self.keys.push(self.t, ecodes.EV_KEY, code, value)
        self.keys.push(self.t, ecodes.EV_SYN, ecodes.SYN_REPORT, 0)

    def click(self, code):
        self.press(code, 1)
        self.press(code, 0)


def make_policy(**kwargs):
    remote = Remote()
    backend = EvdevBackend([remote.keys, remote.accel])
    kwargs.setdefault("smoothing", 0.0)
    return remote, backend, WiimotePolicy(backend, **kwargs)


def expected_rate(target, pose):
    return np.clip((np.asarray(target) - pose) / DEFAULT_CTRL_DT / DEFAULT_MAX_TILT_RATE, -1, 1)


def test_evdev_events_drive_the_policy_to_expected_actions():
    remote, backend, policy = make_policy(dead_zone=0.0)
    pitch, roll = math.radians(12), math.radians(-8)
    remote.tilt(pitch, roll, n=3)
    pose = np.array([math.radians(10), math.radians(-5)])
    action = policy.act(obs_at(*pose))
    measured = remote_orientation(
        P.DEFAULT_CALIBRATION.to_g(np.rint(np.array(remote.cal.zero) + accel_for_orientation(pitch, roll) * 104))
    )
    assert measured == pytest.approx((pitch, roll), abs=math.radians(1))
    pose32 = obs_at(*pose)["state"][:2].astype(float) * DEFAULT_MAX_TILT
    np.testing.assert_allclose(action[:2], expected_rate(measured, pose32), atol=1e-6)
    assert np.sign(action[0]) > 0 and np.sign(action[1]) < 0  # towards more tip-down, more left-down
    assert action[2] == 0.0
    # Pan already at the remote's pose: hold still.
    np.testing.assert_allclose(policy.act(obs_at(*measured)), [0, 0, 0], atol=2e-6)


def test_dead_zone_and_gain_buttons():
    remote, backend, policy = make_policy(dead_zone=math.radians(3))
    remote.tilt(math.radians(2), 0.0)
    assert policy.act(obs_at())[0] == 0.0  # inside the dead zone
    remote.tilt(math.radians(6), 0.0)
    policy.act(obs_at())
    target = policy.target_pose()[0]
    assert target == pytest.approx(policy.remote_pose[0] - math.radians(3))
    remote.click(ecodes.KEY_NEXT)
    policy.act(obs_at())
    assert policy.gain == pytest.approx(GAIN_STEP)
    assert policy.target_pose()[0] == pytest.approx(GAIN_STEP * target)
    remote.click(ecodes.KEY_PREVIOUS)
    remote.click(ecodes.KEY_PREVIOUS)
    policy.act(obs_at())
    assert policy.gain == pytest.approx(1 / GAIN_STEP)


def test_a_recentres_and_home_ends_the_episode():
    remote, backend, policy = make_policy(dead_zone=0.0)
    remote.tilt(math.radians(20), math.radians(5), n=2)
    remote.click(ecodes.BTN_A)
    action = policy.act(obs_at())
    np.testing.assert_allclose(action, [0, 0, 0], atol=1e-9)
    assert not policy.end_requested
    remote.click(ecodes.BTN_MODE)
    policy.act(obs_at())
    assert policy.end_requested
    policy.reset()
    assert not policy.end_requested


def test_b_is_a_clutch_without_a_jump_on_release():
    remote, backend, policy = make_policy(dead_zone=math.radians(2))
    pan = np.array([math.radians(15), 0.0])
    remote.tilt(math.radians(15), 0.0)
    remote.press(ecodes.BTN_B, 1)
    remote.tilt(math.radians(-10), math.radians(20), n=3)  # re-grip while clutched
    assert np.all(policy.act(obs_at(*pan)) == 0)
    assert policy.clutched
    remote.press(ecodes.BTN_B, 0)
    action = policy.act(obs_at(*pan))
    assert not policy.clutched
    np.testing.assert_allclose(action[:2], 0.0, atol=1e-5)
    remote.tilt(math.radians(-5), math.radians(20))  # tip 5 deg further down from the new grip
    assert policy.act(obs_at(*pan))[0] > 0


def test_a_jerk_is_one_flick_whose_strength_grows_with_the_peak():
    strengths = []
    for peak in (2.2, 3.0):
        remote, backend, policy = make_policy()
        remote.tilt(0.0, 0.0, n=2)
        assert policy.act(obs_at())[2] == 0.0
        remote.g([0.0, -0.5 * peak, 0.87 * peak], n=2)  # the jerk
        remote.g([0.0, -0.3, 0.5])  # the swing back below 1 g
        remote.g([0.0, 0.2, 1.3])
        remote.tilt(0.0, 0.0, n=2)
        flick = policy.act(obs_at())[2]
        magnitude = np.linalg.norm(
            P.DEFAULT_CALIBRATION.to_g(
                np.rint(np.array(remote.cal.zero) + np.array([0.0, -0.5 * peak, 0.87 * peak]) * 104)
            )
        )
        assert flick == pytest.approx(flick_action(flick_strength(magnitude)), abs=1e-6)
        assert policy.act(obs_at())[2] == 0.0  # one flick, one step
        strengths.append(flick)
    assert 0 < strengths[0] < strengths[1] <= 1


def test_missing_evdev_device_names_the_udev_fix():
    with pytest.raises(WiimoteNotFound, match="uaccess") as info:
        EvdevBackend([FakeEvdevDevice("AT Translated Set 2 keyboard")])
    assert "usermod -aG input" in str(info.value) and "bluetoothctl" in str(info.value)
    with pytest.raises(WiimoteNotFound, match="udev"):
        EvdevBackend()  # this machine has no remote (and no /dev/input)


def test_policy_rejects_bad_arguments():
    _, backend, _ = make_policy()
    with pytest.raises(TypeError, match="backend must have a poll"):
        WiimotePolicy(object())
    with pytest.raises(ValueError, match="gain must be in"):
        WiimotePolicy(backend, gain=10)
    with pytest.raises(ValueError, match="flick_threshold"):
        WiimotePolicy(backend, flick_threshold=0.5)
    with pytest.raises(ValueError, match="obs must hold a 'state'"):
        WiimotePolicy(backend).act({"grid": 0})


def test_smoothing_converges_and_is_replayable(tmp_path):
    remote, backend, policy = make_policy(smoothing=0.05)
    backend.recorder = SessionRecorder(tmp_path / "s.txt", "evdev", calibration=backend.calibration)
    actions = []
    for k in range(20):
        remote.tilt(math.radians(10 if k < 10 else -10), 0.0, n=3)
        if k == 12:
            remote.click(ecodes.BTN_A)
        actions.append(policy.act(obs_at(0.0, 0.0)))
    assert policy.remote_pose[0] == pytest.approx(math.radians(-10), abs=math.radians(1))
    backend.close()
    replay = ReplayBackend(tmp_path / "s.txt")
    again = WiimotePolicy(replay, smoothing=0.05)
    replayed = [again.act(obs_at(0.0, 0.0)) for _ in range(20)]
    np.testing.assert_array_equal(np.array(actions), np.array(replayed))
    with pytest.raises(DeviceDisconnected, match="ended"):
        again.act(obs_at())


def test_hidraw_session_replays_bit_for_bit(tmp_path):
    reports = [[calibration_reply(REAL_CALIBRATION_BLOCK)]]
    for k in range(12):
        accel = accel_for_orientation(math.radians(3 * k - 10), math.radians(8 - k))
        reports.append([P.encode_accel_report(raw_for(accel), buttons={"A"} if k == 5 else ())] * 3)
    clock = FakeClock()
    recorder = SessionRecorder(tmp_path / "h.txt", "hidraw")
    backend = HidrawBackend(FakeHidDevice(*reports), clock=clock, recorder=recorder)
    policy = WiimotePolicy(backend)
    live = []
    for _ in range(12):
        clock.t += DEFAULT_CTRL_DT
        live.append(policy.act(obs_at(0.1, -0.1)))
    backend.close()
    replay = ReplayBackend(tmp_path / "h.txt")
    assert replay.calibration.zero == (521, 521, 521)
    again = WiimotePolicy(replay)
    np.testing.assert_array_equal(np.array(live), np.array([again.act(obs_at(0.1, -0.1)) for _ in range(12)]))


def test_replay_file_errors_name_the_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("# wiimote-session v1\n# source: hidraw\n0.0 in 31 40 20 86 8a a5\n0.1 jump 3\n")
    with pytest.raises(ValueError, match=r"bad.txt:4: bad record .*unknown record kind 'jump'"):
        ReplayBackend(path)
    path.write_text("hello\n")
    with pytest.raises(ValueError, match="not a Wii Remote session"):
        ReplayBackend(path)


def test_replay_without_poll_markers_cuts_by_time(tmp_path):
    path = tmp_path / "hand.txt"
    lines = ["# wiimote-session v1", "# source: hidraw"]
    level = P.encode_accel_report((512, 512, 616)).hex(" ")
    lines += [f"{0.01 * k:.6f} in {level}" for k in range(9)]  # 0.00 .. 0.08 s
    path.write_text("\n".join(lines) + "\n")
    replay = ReplayBackend(path, poll_interval=0.05)
    assert [len(replay.poll()), len(replay.poll())] == [5, 4]
    with pytest.raises(DeviceDisconnected):
        replay.poll()
