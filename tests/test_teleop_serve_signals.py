"""granular-serve-teleop's stop signals, on a real server process with an aiohttp client as the phone: they are
agents/stop_signals.py's StopSignals, held as scripts/teleop.py holds them (from the moment the server listens
until its lines saying where the datasets are, and its event loop's close, are done), and a page that joins
while the server stops is refused instead of playing on, unsaved, into the exit."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys

import pytest
from browser_support import ROOT, phone_messages, serve_teleop_process, serving_address

aiohttp = pytest.importorskip("aiohttp")
minari = pytest.importorskip("minari")


async def _phone(url: str, player: str, steps: int = 5, at_steps=None) -> list[dict]:
    """A phone page that plays, calls `at_steps()` once it has played `steps` steps, and returns
    every message but the states and frames, up to "saved" or the socket's end."""
    got: list[dict] = []
    async with aiohttp.ClientSession() as client, client.ws_connect(url.replace("http", "ws") + "ws") as ws:
        await ws.send_json({"type": "hello", "player": player, "device": "phone"})
        called = False
        async for data in phone_messages(ws):
            if data["type"] != "state":
                got.append(data)
            elif data["step"] >= steps and not called and at_steps is not None:
                called = True
                at_steps()
            if data["type"] == "saved":
                break
    return got


def _left_over(root) -> list[str]:
    """What a recording leaves in the datasets root when it is not saved: journals, temporary storage, staging."""
    return sorted(n for n in os.listdir(root) if n.startswith((".", "tmp")))


def test_a_page_that_joins_while_the_server_stops_is_refused_not_lost(datasets):
    """A SIGTERM while alice plays; bob's hello arrives while alice's session saves. His session started, played
    (100+ steps of a page that sees the pan move) and was cut by the exit: nothing of it was saved, the server said
    "1 dataset(s) saved", and his journal (with a .partial) and an empty staging folder were left behind."""
    args = ("--episodes", "3", "--countdown", "0", "--record", "test/gather/late", "--no-qr")
    with serve_teleop_process(datasets, *args) as (server, url):
        late: list = []

        async def play():
            def stop_then_join():
                server.send_signal(signal.SIGTERM)
                late.append(asyncio.ensure_future(_phone(url, "bob", steps=10**9)))

            saved = await _phone(url, "alice", at_steps=stop_then_join)
            return saved, await late[0]

        alice, bob = asyncio.run(play())
        out, _ = server.communicate(timeout=120)
    assert server.returncode == 0, out
    assert alice[-1]["type"] == "saved" and alice[-1]["dataset"] == "test/gather/late-alice-v0"
    assert [m["type"] for m in bob] == ["error"] and "the server is stopping" in bob[0]["message"]
    assert "bob joined" not in out and out.rstrip().endswith("stopped; 1 dataset(s) saved")
    assert minari.load_dataset("test/gather/late-alice-v0").total_episodes == 1
    assert _left_over(datasets) == []


def _signalled_server(datasets, at: str, signals: list[str]) -> subprocess.Popen:
    """serve_teleop in a process that sends itself `signals` (after the SIGTERM the test sends) at `at`: "placed"
    (a session's dataset is in place, in its thread), "line" (the line saying where it is) or "closed" (the event
    loop has closed, before the process exits)."""
    snippet = f"""
import asyncio, os, signal, sys
from agents import journal
from agents.teleop.web import cli

def send():
    for name in {signals!r}:
        os.kill(os.getpid(), getattr(signal, name))

if {at!r} == "placed":
    placed = journal.Journal.dataset_placed
    journal.Journal.dataset_placed = lambda self: (placed(self), send())
say = cli.say

def say_then(line):
    say(line)
    if {at!r} == "line" and line.startswith("saved test/"):
        send()

cli.say = say_then
close = asyncio.unix_events._UnixSelectorEventLoop.close

def close_then(self):
    close(self)
    if {at!r} == "closed":
        send()

asyncio.unix_events._UnixSelectorEventLoop.close = close_then
sys.exit(cli.main(sys.argv[1:]))
"""
    env = dict(os.environ, MINARI_DATASETS_PATH=str(datasets), PYTHONPATH=ROOT)
    args = ["--http", "--host", "127.0.0.1", "--port", "0", "--episodes", "3", "--countdown", "0", "--record",
            "test/gather/held", "--no-qr"]
    return subprocess.Popen([sys.executable, "-c", snippet, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip


def _play_and_stop(server: subprocess.Popen) -> tuple[list[dict], str]:
    """One phone session of 5 steps, then a SIGTERM: (the page's messages, all the server wrote)."""
    try:
        url, lines = serving_address(server)
        got = asyncio.run(_phone(url, "ann", at_steps=lambda: server.send_signal(signal.SIGTERM)))
        out, _ = server.communicate(timeout=120)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    return got, "".join(lines) + out


@pytest.mark.parametrize("at, sig", [("placed", "SIGTERM"), ("line", "SIGINT"), ("line", "SIGHUP"),
                                     ("closed", "SIGTERM"), ("closed", "SIGINT")])
def test_a_signal_during_or_after_a_sessions_save_waits_for_the_lines_saying_where(datasets, at, sig):
    """The server's own handlers were the event loop's, removed when the loop closed: a SIGTERM after the last line
    killed it (status -15 for a stop that saved), a Ctrl-C there was a KeyboardInterrupt traceback, and a signal at
    the last lines had "still saving the players' datasets" said after "stopped". Now the signals are held from
    listening to the exit, by the StopSignals scripts/teleop.py holds them with, and change nothing."""
    server = _signalled_server(datasets, at, [sig])
    got, out = _play_and_stop(server)
    assert server.returncode == 0, out  # the stop's status: the first signal's, SIGTERM (a SIGHUP first: 129)
    assert got[-1]["type"] == "saved" and got[-1]["detail"] == "SIGTERM" and got[-1]["episodes"] == 1
    assert "saved test/gather/held-ann-v0: 1 episode(s) by ann" in out, out
    assert out.rstrip().endswith("stopped; 1 dataset(s) saved") and "Traceback" not in out, out
    assert minari.load_dataset("test/gather/held-ann-v0").total_episodes == 1
    assert _left_over(datasets) == []


def test_three_signals_after_the_save_end_the_hold_as_the_signal_would(datasets):
    """The hold's escape is teleop.py's: a third signal once the datasets are saved (an exit that hangs) acts."""
    server = _signalled_server(datasets, "closed", ["SIGTERM"] * 3)
    got, out = _play_and_stop(server)
    assert server.returncode == -signal.SIGTERM
    assert out.rstrip().endswith("stopped; 1 dataset(s) saved"), out  # what was printed before is out
    assert minari.load_dataset("test/gather/held-ann-v0").total_episodes == 1


def test_stop_signals_on_signal_is_checked_and_called_for_each_signal():
    from agents.record import StopSignals

    with pytest.raises(TypeError, match="on_signal must be a callable or None, got str 'x'"):
        StopSignals(on_signal="x")
    seen: list[int] = []
    with StopSignals(on_signal=seen.append) as signals:
        for _ in range(4):  # past GIVE_UP_SIGNALS: a caller that only waits is never interrupted
            signal.raise_signal(signal.SIGTERM)
    assert seen == [signal.SIGTERM] * 4 and signals.received == seen
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_a_session_that_fails_after_playing_is_named_as_saved(datasets, monkeypatch):
    """An error in a step (here: the frame's JPEG) saves what was played and raises RecordingFailed; the session
    kept no summary of it, so the server's last lines said "stopped; 0 dataset(s) saved" of a saved dataset."""
    from browser_support import ServerThread

    from agents.teleop.web import player as player_module
    from agents.teleop.web.server import TeleopServer

    encode, calls = player_module.encode_jpeg, []

    def failing_on_the_fourth(frame, quality=80):
        calls.append(1)
        if len(calls) == 4:
            raise RuntimeError("no more frames")
        return encode(frame, quality)

    monkeypatch.setattr(player_module, "encode_jpeg", failing_on_the_fourth)
    server = TeleopServer(task_id="granular_env/Gather-v1", record_prefix="test/gather/fail", episodes=2,
                          countdown=0.0, log=lambda line: None)
    with ServerThread(server) as running:
        got = asyncio.run(_phone(running.url, "cy", steps=10**9))
        [session] = server.players
        assert session.finished.wait(60)
    assert got[-1]["type"] == "saved" and got[-1]["dataset"] == "test/gather/fail-cy-v0"  # then the error
    assert isinstance(session.error.__cause__, RuntimeError)
    assert session.summary.episodes == 1 and session.dataset_id == "test/gather/fail-cy-v0"
    assert minari.load_dataset("test/gather/fail-cy-v0").total_episodes == 1
    assert _left_over(datasets) == []


def test_a_signal_during_the_saves_says_they_are_waited_for_and_how_a_hung_one_ends(capsys):
    """Signals during the saves only count (none ends a save: three end the hold only once the saves are done), so
    a save that hangs is left by a SIGKILL alone. The line each such signal printed said only that the datasets are
    written before the server exits, and the README said "three of them end the wait": a user pressing Ctrl-C at a
    hung save was told neither."""
    from agents.record import StopSignals
    from agents.teleop.web import cli

    loop = asyncio.new_event_loop()
    try:
        stopping, signals = asyncio.Event(), StopSignals(hold_after_save=True, on_signal=lambda sig: None)
        for _ in range(2):  # the stop, then one during the saves
            cli._wake(loop, stopping, signals)
            loop.run_until_complete(asyncio.sleep(0))
    finally:
        loop.close()
    out = capsys.readouterr().out
    assert stopping.is_set() and out.count("\n") == 1, out
    assert "still saving the players' datasets" in out and "a SIGKILL" in out and "granular-recover" in out, out
