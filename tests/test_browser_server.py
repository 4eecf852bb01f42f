"""The browser teleop server without a browser: the phone's orientation mapping through WiimotePolicy,
the websocket protocol's checks (an aiohttp client as the page), dataset names, the HTTPS
certificate, the QR code and the command line's errors."""

from __future__ import annotations

import asyncio
import datetime
import json
import math
import os
import signal
import ssl
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from browser_support import ROOT, ServerThread, on_a_terminal, phone_messages, read_terminal_until, serve_teleop_process

from granular_env.actions import flick_action

pytest.importorskip("aiohttp")
import aiohttp  # noqa: E402

from agents.teleop.control import DEFAULT_MAX_TILT, DeviceDisconnected  # noqa: E402
from agents.teleop.web import cli  # noqa: E402
from agents.teleop.web.devices import (  # noqa: E402
    REANCHOR_READINGS,
    PhoneBackend,
    RelayedHidDevice,
    phone_orientation,
)
from agents.teleop.web.player import PlayerSession  # noqa: E402
from agents.teleop.web.recording import DatasetNames, player_slug  # noqa: E402
from agents.teleop.web.server import TeleopServer, parse_hello  # noqa: E402
from agents.teleop.web.tls import certificate_covers, ensure_certificate, server_ssl_context  # noqa: E402
from agents.teleop.wiimote import WiimotePolicy, flick_strength, remote_orientation  # noqa: E402


def level_obs(pitch=0.0, roll=0.0, max_tilt=DEFAULT_MAX_TILT):
    state = np.zeros(10, dtype=np.float32)
    state[:2] = pitch / max_tilt, roll / max_tilt
    return {"grid": np.zeros((3, 5, 5), np.float32), "state": state}


def feed_still(backend, beta, gamma, t0_ms, seconds=1.0, rate_hz=60):
    for k in range(int(seconds * rate_hz)):
        backend.orientation(beta, gamma, t0_ms + 1000.0 * k / rate_hz)
    return t0_ms + 1000.0 * seconds


# --- the phone as a Wii Remote backend --------------------------------------------------------
@pytest.mark.parametrize("beta", [-75.0, -32.0, -5.0, 0.0, 12.0, 60.0])
@pytest.mark.parametrize("gamma", [-70.0, -9.0, 0.0, 25.0, 80.0])
def test_phone_angles_become_the_remote_reading_of_the_same_pose(beta, gamma):
    backend = PhoneBackend()
    backend.orientation(beta, gamma, 0.0)
    (sample,) = backend.poll()
    assert np.linalg.norm(sample.accel) == pytest.approx(1.0)
    pitch, roll = remote_orientation(sample.accel)
    assert (pitch, roll) == pytest.approx(phone_orientation(beta, gamma), abs=1e-12)
    assert (pitch, roll) == pytest.approx((math.radians(-beta), math.radians(gamma)), abs=1e-12)


def test_phone_drives_wiimote_policy_tilt_centre_clutch_and_flick():
    backend = PhoneBackend()
    policy = WiimotePolicy(backend)
    t = feed_still(backend, -12.0, 5.0, 0.0)  # top edge down 12 degrees, right edge down 5
    action = policy.act(level_obs())
    assert np.degrees(policy.target_pose()) == pytest.approx([10.0, 3.0], abs=0.05)  # minus the 2 degree dead zone
    assert action[0] > 0 and action[1] > 0 and action[2] == 0
    backend.button("centre", True, t)
    backend.button("centre", False, t)
    t = feed_still(backend, -12.0, 5.0, t, seconds=0.2)
    policy.act(level_obs())
    assert np.degrees(policy.target_pose()) == pytest.approx([0.0, 0.0], abs=0.05)  # this pose is level now
    backend.button("clutch", True, t)
    t = feed_still(backend, -30.0, 0.0, t, seconds=0.5)
    assert np.all(policy.act(level_obs()) == 0) and policy.clutched  # held: the pan stays
    backend.button("clutch", False, t)
    policy.act(level_obs())
    assert not policy.clutched
    for g, dt in ((2.6, 10), (2.9, 20), (1.0, 30)):  # a jerk: the motion magnitude spikes
        backend.motion(g, t + dt)
    action = policy.act(level_obs())
    assert action[2] == pytest.approx(flick_action(flick_strength(2.9)))


def test_phone_gain_buttons_and_a_close_after_the_last_readings():
    backend = PhoneBackend()
    policy = WiimotePolicy(backend)
    backend.button("gain_up", True, 0.0)
    backend.button("gain_up", False, 0.0)
    backend.orientation(-5.0, 0.0, 10.0)
    backend.disconnect("the page was closed")
    policy.act(level_obs())  # the readings sent before the close still arrive
    assert policy.gain == pytest.approx(1.25) and policy.remote_pose is not None
    with pytest.raises(DeviceDisconnected, match="the page was closed"):
        policy.act(level_obs())


def test_a_phone_held_still_sends_one_event_and_the_filter_still_settles_on_it():
    now = [100.0]
    backend = PhoneBackend(clock=lambda: now[0])
    policy = WiimotePolicy(backend)
    backend.orientation(0.0, 0.0, 1000.0)
    policy.act(level_obs())
    backend.orientation(0.0, 12.0, 1010.0)  # one change, then no more events (nothing changes)
    for _ in range(30):  # one second of 30 Hz polls
        now[0] += 1 / 30
        policy.act(level_obs())
    assert np.degrees(policy.remote_pose) == pytest.approx([0.0, 12.0], abs=0.01)
    assert np.degrees(policy.target_pose()) == pytest.approx([0.0, 10.0], abs=0.01)


@pytest.mark.parametrize("call, match", [
    (lambda b: b.orientation(200.0, 0.0, 0.0), r"beta must be in \[-180, 180\]"),
    (lambda b: b.orientation(0.0, float("nan"), 0.0), "gamma must be a finite number"),
    (lambda b: b.orientation(0.0, 0.0, "soon"), "t must be a finite number"),
    (lambda b: b.orientation(0.0, 0.0, 5.0, seq="7"), "seq must be an int >= 0"),
    (lambda b: b.button("centre", True, None), "t must be a finite number"),
    (lambda b: b.orientation(0.0, 0.0, -1.0), r"t must be >= 0 \(ms on the page's clock"),
    (lambda b: b.motion(1.0, -0.5), "t must be >= 0"),
    (lambda b: b.motion(-1.0, 0.0), r"g must be in \[0, 100\]"),
    (lambda b: b.button("home", True, 0.0), "button must be one of"),
    (lambda b: b.button("clutch", "yes", 0.0), "down must be true or false"),
])
def test_phone_readings_are_checked_before_anything_changes(call, match):
    backend = PhoneBackend()
    with pytest.raises(ValueError, match=match):
        call(backend)
    assert backend.poll() == [] and backend.applied_seq == 0
    backend.orientation(0.0, 0.0, 1.0)  # time did not move on either
    assert backend.poll()[0].t == 0.001


def test_a_t_far_ahead_of_the_pages_clock_is_refused_and_the_pan_keeps_following():
    """One reading stamped 1e300 ms set the clock the filter follows there: every later reading was
    then stale, and the pan froze for the rest of the session. A t may run ahead of the server's
    clock by at most MAX_T_LEAD_S more than any accepted reading has (the transit delays' spread)."""
    now = [100.0]
    backend = PhoneBackend(clock=lambda: now[0])
    policy = WiimotePolicy(backend)
    backend.orientation(0.0, 0.0, 1000.0, seq=1)  # the first: any t >= 0 (the page may be old)
    policy.act(level_obs())
    now[0] += 0.5
    for call in (lambda: backend.orientation(0.0, 20.0, 1e300, seq=2), lambda: backend.motion(3.0, 6501.0),
                 lambda: backend.button("clutch", True, 1000.0 + 500.0 + 5000.0 + 1.0)):
        with pytest.raises(ValueError, match=r"t must follow the page's clock: .* further ahead of this server's "
                                             r"clock than the page's readings have \(at most 5 s\)"):
            call()
    [still] = backend.poll()  # nothing changed: the last reading, still, half a second on
    assert still.t == pytest.approx(1.5) and not still.buttons and backend.applied_seq == 1
    backend.motion(1.0, 6499.0)  # 4.999 s ahead of 1.5 s: a delayed earlier message, accepted
    t = 6499.0
    for _ in range(60):  # two seconds of readings tilted 12 degrees: the pan follows
        now[0] += 1 / 30
        t += 1000 / 30
        backend.orientation(0.0, 12.0, t)
        policy.act(level_obs())
    assert np.degrees(policy.remote_pose) == pytest.approx([0.0, 12.0], abs=0.01)


@pytest.mark.parametrize("first_t, page_t", [(1e9, 2000.0), (0.0, 3.6e6)], ids=["far-ahead", "far-behind"])
def test_a_bogus_first_t_does_not_set_the_pages_clock_for_the_session(first_t, page_t):
    """The first reading is free (a page's clock may be at any time), and it set the lead the later
    ones were held to: after one stamped 1e9 ms every real reading was stale (the pan froze for the
    session), after one stamped 0 on a page whose clock was at an hour every real one was refused
    as ahead. A few readings in a row that agree with each other move the page's clock to theirs."""
    now = [100.0]
    backend = PhoneBackend(clock=lambda: now[0])
    policy = WiimotePolicy(backend)
    backend.orientation(0.0, 0.0, first_t, seq=1)
    policy.act(level_obs())
    refused, t = 0, page_t
    for k in range(90):  # three seconds of readings tilted 12 degrees, on the page's real clock
        now[0] += 1 / 30
        t += 1000 / 30
        try:
            backend.orientation(0.0, 12.0, t, seq=2 + k)
        except ValueError:
            refused += 1
        policy.act(level_obs())
    assert refused == (REANCHOR_READINGS - 1 if first_t < page_t else 0)  # then the page's clock is theirs
    assert np.degrees(policy.remote_pose) == pytest.approx([0.0, 12.0], abs=0.01)
    assert backend.poll()[0].t == pytest.approx(t / 1000, abs=0.05)
    with pytest.raises(ValueError, match="t must follow the page's clock"):  # and one bogus t is refused again
        backend.orientation(0.0, 12.0, t + 60_000.0)


def test_a_reading_that_came_late_does_not_freeze_the_readings_after_it():
    """One message 5.5 s late (a Wi-Fi stall), then a phone lying still (a browser sends no event
    while the angles hold), then a tilt: each reading is on time against the page's least-delayed
    one. The lead was measured from the last reading, the late one, so every later reading counted
    as ahead and was refused: the pan stayed where it was for the rest of the session."""
    now = [100.0]
    backend = PhoneBackend(clock=lambda: now[0])
    policy = WiimotePolicy(backend)
    backend.orientation(0.0, 0.0, 1000.0, seq=1)  # page time 1 s at server time 100 s
    policy.act(level_obs())
    now[0] = 106.5
    backend.orientation(0.0, 0.0, 2000.0, seq=2)  # sent at page time 2 s, arrives 5.5 s late
    now[0] = 107.0
    t = 8000.0  # on time again: page time 8 s at server time 107 s
    for k in range(60):
        backend.orientation(0.0, 12.0, t, seq=3 + k)
        policy.act(level_obs())
        now[0] += 1 / 30
        t += 1000 / 30
    assert np.degrees(policy.remote_pose) == pytest.approx([0.0, 12.0], abs=0.01)


def test_relayed_hid_device_reads_writes_and_disconnects():
    written = []
    device = RelayedHidDevice(written.append)
    device.deliver(bytes([0x31, 0, 0, 0x80, 0x80, 0x9E]))
    assert device.read(22, 0) == [0x31, 0, 0, 0x80, 0x80, 0x9E] and device.read(22, 0) == []
    assert device.write(b"\x12\x04\x31") == 3 and written == [b"\x12\x04\x31"]
    with pytest.raises(ValueError, match="report must be 1 to 64 bytes"):
        device.deliver(bytes(65))
    device.deliver(b"\x30\x00\x00")
    device.disconnect("gone")
    assert device.read(22, 20) == [0x30, 0, 0]  # what came before the close
    with pytest.raises(OSError, match="gone"):
        device.read(22, 20)
    with pytest.raises(OSError, match="gone"):
        device.write(b"\x15\x00")


def test_session_messages_are_checked():
    phone = PlayerSession(player="p", device="phone", task_id="granular_env/Gather-v1", dataset_id=None, episodes=1,
                          seed=0, countdown=0.0, slot=1, send=lambda m: None)
    with pytest.raises(ValueError, match="message type must be one of ack, button, orientation, motion"):
        phone.handle_text({"type": "teleport"})
    with pytest.raises(ValueError, match="raw Wii Remote reports, and this is a phone session"):
        phone.handle_binary(b"\x31\x00\x00\x80\x80\x80")
    for down in ("false", 0, None):  # as for a phone button: a non-boolean down presses nothing
        with pytest.raises(ValueError, match="down must be true or false"):
            phone.handle_text({"type": "button", "name": "finish", "down": down})
    assert not phone._finish
    phone.handle_text({"type": "button", "name": "finish", "down": False})
    assert not phone._finish
    with pytest.raises(ValueError, match="down must be true or false, got None"):  # as a phone button's
        phone.handle_text({"type": "button", "name": "finish"})
    assert not phone._finish
    phone.handle_text({"type": "button", "name": "finish", "down": True})
    assert phone._finish
    with pytest.raises(ValueError, match="device must be one of"):
        PlayerSession(player="p", device="joystick", task_id="granular_env/Gather-v1", dataset_id=None, episodes=1,
                      seed=0, countdown=0.0, slot=1, send=lambda m: None)


@pytest.mark.parametrize("hello, match", [
    ({"type": "orientation"}, "the first message must be"),
    ([1, 2], "the first message must be"),
    ({"type": "hello", "device": "phone"}, "player must be a name of 1 to 40 characters"),
    ({"type": "hello", "player": "x" * 41, "device": "phone"}, "player must be a name of 1 to 40"),
    ({"type": "hello", "player": "a\x00b", "device": "phone"}, "player must be printable"),
    ({"type": "hello", "player": "al", "device": "mouse"}, r"device must be one of \['phone', 'webhid'\]"),
    ({"type": "hello", "player": "al", "device": "webhid", "product": 7}, "product must be text"),
])
def test_bad_hello_is_refused_with_the_reason(hello, match):
    with pytest.raises(ValueError, match=match):
        parse_hello(hello)
    assert parse_hello({"type": "hello", "player": "  Al ", "device": "webhid"})["player"] == "Al"


# --- the websocket, with aiohttp's client as the page -------------------------------------------
async def _talk(url, messages, receive=1, timeout=30.0):
    replies = []
    async with aiohttp.ClientSession() as client, client.ws_connect(url.replace("http", "ws") + "ws") as ws:
        for message in messages:
            await ws.send_str(json.dumps(message))
        while len(replies) < receive:
            reply = await ws.receive(timeout=timeout)
            if reply.type != aiohttp.WSMsgType.TEXT:
                replies.append(("closed", None))
                break
            data = json.loads(reply.data)
            if data["type"] in ("error", "saved", "ready"):
                replies.append((data["type"], data))
    return replies


def test_websocket_refuses_a_bad_hello_and_reports_a_bad_message(datasets):
    server = TeleopServer(task_id="granular_env/Gather-v1", record_prefix="test/gather/ws", episodes=1,
                          countdown=30.0, log=lambda line: None)
    with ServerThread(server) as running:
        [(kind, reply)] = asyncio.run(_talk(running.url, [{"type": "hello", "player": "", "device": "phone"}]))
        assert kind == "error" and "player must be a name" in reply["message"]
        replies = asyncio.run(_talk(running.url, [{"type": "hello", "player": "bob", "device": "phone"},
                                                  {"type": "orientation", "beta": 999, "gamma": 0, "t": 1}],
                                    receive=2))
        kinds = [k for k, _ in replies]
        assert "error" in kinds and "ignored a message: beta must be in" in dict(replies)["error"]["message"]
        replies = asyncio.run(_talk(running.url, [{"type": "hello", "player": "tim", "device": "phone"},
                                                  {"type": "orientation", "beta": 0, "gamma": 0, "t": 1000},
                                                  {"type": "orientation", "beta": 0, "gamma": 0, "t": 1e300}],
                                    receive=2))
        assert "ignored a message: t must follow the page's clock" in dict(replies)["error"]["message"]
        for player in server.players:
            assert player.finished.wait(30)  # left during the countdown: nothing played, nothing written
            assert player.error is None and player.summary is None
    assert not (datasets / "test").exists()


# --- dataset names ----------------------------------------------------------------------------------
def test_each_session_gets_a_fresh_dataset_id(datasets):
    names = DatasetNames("test/gather/web")
    assert names.allocate("Alice B.") == "test/gather/web-alice_b-v0"
    assert names.allocate("alice b") == "test/gather/web-alice_b-v1"  # the first is still playing
    assert names.allocate("Bob") == "test/gather/web-bob-v0"
    assert player_slug("ñ!") == "player"
    (datasets / "test" / "gather" / "web-carol-v0" / "data").mkdir(parents=True)  # on disk already
    assert names.allocate("carol") == "test/gather/web-carol-v1"


@pytest.mark.parametrize("prefix, match", [
    ("test/gather/web-v2", "must not end in a version"),
    ("test/gather/", "prefix must be a dataset id without its version"),
    ("bad prefix!", "does not make Minari ids"),
])
def test_bad_dataset_prefix_is_refused(datasets, prefix, match):
    with pytest.raises(ValueError, match=match):
        DatasetNames(prefix)


def test_a_prefix_is_checked_with_the_longest_player_name_the_server_accepts(datasets):
    """<prefix>-<player>-v<n> must fit the file system's 255-byte names for every player who may
    join: checked with a 40-character name, not found only when a long-named player's save fails."""
    DatasetNames("test/" + "p" * 190)  # 190 + len("-" + 40 + "-v0") = 234 bytes: fits, with the save's own names
    with pytest.raises(ValueError, match=r"checked with the longest player name, 40 characters.*too long for the "
                                         r"file system: its name .* must be at most 237 bytes"):
        DatasetNames("test/" + "p" * 200)
    (datasets / "test" / "gather" / "int1-v0" / "data").mkdir(parents=True)  # a dataset
    with pytest.raises(ValueError, match=r"would be stored inside the dataset 'test/gather/int1-v0'"):
        DatasetNames("test/gather/int1-v0/web")


def test_cli_datasets_folder_under_a_file_is_one_line_and_status_2(tmp_path, monkeypatch, capsys):
    (tmp_path / "afile").write_text("")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "afile" / "datasets"))
    status = cli.main(["--http", "--host", "127.0.0.1", "--port", "0"])
    assert status == 2 and capsys.readouterr().err == (
        f"serve_teleop: error: MINARI_DATASETS_PATH '{tmp_path / 'afile' / 'datasets'}' cannot hold datasets: "
        f"'{tmp_path / 'afile'}' is a file, not a folder; set MINARI_DATASETS_PATH to a folder\n")


# --- HTTPS and the terminal ---------------------------------------------------------------------------
def test_certificate_is_made_once_and_remade_for_a_new_address(tmp_path):
    cert, key = ensure_certificate(str(tmp_path), ["192.168.1.20"])
    first = Path(cert).read_bytes()
    assert certificate_covers(cert, ["192.168.1.20", "localhost", "127.0.0.1"])
    assert not certificate_covers(cert, ["192.168.1.21"])
    later = datetime.datetime.now(datetime.timezone.utc) + datetime.timedelta(days=360)
    assert not certificate_covers(cert, [], now=later)  # renewed in its last week
    assert ensure_certificate(str(tmp_path), ["192.168.1.20"]) == (cert, key)
    assert Path(cert).read_bytes() == first  # reused
    ensure_certificate(str(tmp_path), ["10.0.0.7"])
    assert Path(cert).read_bytes() != first and certificate_covers(cert, ["10.0.0.7"])
    assert isinstance(server_ssl_context(cert, key), ssl.SSLContext)
    assert (tmp_path / "teleop-key.pem").stat().st_mode & 0o077 == 0  # the key is private
    with pytest.raises(ValueError, match="no such file"):
        server_ssl_context(str(tmp_path / "missing.pem"), key)
    with pytest.raises(ValueError, match="not a PEM certificate and its key"):
        server_ssl_context(key, key)


def test_terminal_qr_code_is_a_square_of_blocks():
    lines = [line for line in cli.terminal_qr("https://192.168.1.20:8443/").splitlines() if line.strip()]
    assert len(lines) >= 10 and len({len(line) for line in lines}) == 1
    assert any("█" in line or "▀" in line or "▄" in line for line in lines)


def test_announcement_points_phones_at_the_lan_address_with_a_qr_code():
    lines = cli.announcement("https://0.0.0.0:8443/", "0.0.0.0", "192.168.1.20", http=False, qr=True,
                             prefix="granular/gather/web")
    assert lines[0] == "serving on https://0.0.0.0:8443/"
    assert lines[1].startswith("on your phone (same Wi-Fi), open https://192.168.1.20:8443/ and accept")
    assert lines[2] == cli.terminal_qr("https://192.168.1.20:8443/")
    assert lines[3] == "recording to granular/gather/web-<player>-v<n>; Ctrl-C stops and saves"
    plain = cli.announcement("http://0.0.0.0:8000/", "0.0.0.0", None, http=True, qr=True, prefix=None)
    assert "phones give the page no sensors" in plain[1] and "http://127.0.0.1:8000/" in plain[2]
    assert plain[3].startswith("recording to nothing")


@pytest.mark.parametrize("argv, match", [
    (["--cert", "c.pem"], "--cert and --key go together"),
    (["--http", "--cert", "c.pem", "--key", "k.pem"], "--http serves plain HTTP"),
    (["--episodes", "0"], "--episodes must be >= 1"),
    (["--no-record", "--record", "a/b"], "exclude each other"),
    (["--seed", "-1"], "--seed must be in 0..18446744073709551611 (episode i is reset with seed + i), got -1"),
    (["--seed", str(2**64 - 1), "--episodes", "2"], "--seed must be in 0..18446744073709551614"),
])
def test_cli_argument_errors(argv, match, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.parse_args(argv)
    assert exit_info.value.code == 2 and match in capsys.readouterr().err


def test_cli_bad_record_prefix_is_one_line_and_status_2(datasets, capsys):
    status = cli.main(["--http", "--host", "127.0.0.1", "--port", "0", "--record", "granular/web-v1"])
    err = capsys.readouterr().err
    assert status == 2 and err.startswith("serve_teleop: error: --record: prefix 'granular/web-v1' must not end")


async def _play_then_signal(url: str, server: subprocess.Popen, sig: int, steps: int = 5, stop=None) -> dict:
    """A phone page that plays until `steps` steps, then `sig` to the server (or `stop()`); the page's
    "saved" reply."""
    async with aiohttp.ClientSession() as client, client.ws_connect(url.replace("http", "ws") + "ws") as ws:
        await ws.send_json({"type": "hello", "player": "hup", "device": "phone"})
        signalled = False
        async for data in phone_messages(ws):
            if data["type"] == "state" and data["step"] >= steps and not signalled:
                server.send_signal(sig) if stop is None else stop()
                signalled = True
            if data["type"] == "saved":
                return data
    pytest.fail("the page was closed before 'saved'")


@pytest.mark.parametrize("sig, status", [(signal.SIGHUP, 129), (signal.SIGTERM, 0)], ids=["SIGHUP", "SIGTERM"])
def test_cli_stop_signal_saves_every_session_named_for_the_signal(datasets, sig, status):
    """A closed terminal (SIGHUP) stops the server as SIGTERM does, keeping the sessions played;
    the page's saved message and the recording's metadata name the signal (not "Ctrl-C")."""
    args = ("--episodes", "3", "--countdown", "0", "--record", "test/gather/hup", "--no-qr")
    with serve_teleop_process(datasets, *args) as (server, url):
        saved = asyncio.run(_play_then_signal(url, server, sig))
        out, _ = server.communicate(timeout=120)
    assert server.returncode == status, out
    assert saved["episodes"] == 1 and saved["ended_by"] == "interrupted" and saved["detail"] == sig.name
    assert "saved test/gather/hup-hup-v0: 1 episode(s) by hup" in out
    minari = pytest.importorskip("minari")
    from agents.record import recording_metadata

    dataset = minari.load_dataset("test/gather/hup-hup-v0")
    assert dataset.total_episodes == 1 and recording_metadata(dataset)["detail"] == sig.name


def test_cli_a_closed_terminal_saves_every_session_then_exits_129(datasets):
    """A real hang-up: the server runs on a pty, its controlling terminal, which closes while a
    phone plays. Every later write to it fails (EIO); the session is saved regardless, and the
    server exits 129 (its log lines, "stopping: saving..." among them, must not stop it)."""
    env = dict(os.environ, MINARI_DATASETS_PATH=str(datasets), PYTHONPATH=ROOT)
    cmd = [sys.executable, os.path.join(ROOT, "scripts", "serve_teleop.py"), "--http", "--host", "127.0.0.1",
           "--port", "0", "--episodes", "3", "--countdown", "0", "--record", "test/gather/tty", "--no-qr"]
    server, master = on_a_terminal(cmd, env)
    try:
        url = read_terminal_until(master, b"; Ctrl-C stops and saves").split(b"serving on ")[1].split()[0].decode()
        saved = asyncio.run(_play_then_signal(url, server, signal.SIGHUP, stop=lambda: os.close(master)))
        assert server.wait(timeout=120) == 128 + signal.SIGHUP
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    assert saved["episodes"] == 1 and saved["detail"] == "SIGHUP" and saved["dataset"] == "test/gather/tty-hup-v0"
    minari = pytest.importorskip("minari")
    assert minari.load_dataset("test/gather/tty-hup-v0").total_episodes == 1


@pytest.mark.parametrize("seed, error", [(-1, ValueError), (2**64 - 4, ValueError), (1.5, TypeError)])
def test_server_refuses_a_bad_seed_before_anyone_joins(seed, error):
    with pytest.raises(error, match="seed must be an int"):
        TeleopServer(task_id="granular_env/Gather-v1", record_prefix=None, episodes=5, seed=seed)
