"""granular-serve-teleop's stop, on a real server process with an aiohttp client as the phone: a page that joins
while the server stops is refused instead of playing on, unsaved, into the exit."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time

import pytest
from browser_support import serve_teleop_process

aiohttp = pytest.importorskip("aiohttp")
minari = pytest.importorskip("minari")


async def _phone(url: str, player: str, steps: int = 5, at_steps=None) -> list[dict]:
    """A phone page that plays, calls `at_steps()` once it has played `steps` steps, and returns
    every message but the states and frames, up to "saved" or the socket's end."""
    got: list[dict] = []
    async with aiohttp.ClientSession() as client, client.ws_connect(url.replace("http", "ws") + "ws") as ws:
        await ws.send_json({"type": "hello", "player": player, "device": "phone"})
        t0, called = time.monotonic(), False
        while True:
            await ws.send_json({"type": "orientation", "beta": 5.0, "gamma": 3.0,
                                "t": 1000.0 * (time.monotonic() - t0)})
            try:
                reply = await ws.receive(timeout=1 / 60)
            except asyncio.TimeoutError:
                continue
            if reply.type == aiohttp.WSMsgType.BINARY:  # a frame
                await ws.send_json({"type": "ack"})
                continue
            if reply.type != aiohttp.WSMsgType.TEXT:
                return got
            data = json.loads(reply.data)
            if data["type"] != "state":
                got.append(data)
            elif data["step"] >= steps and not called and at_steps is not None:
                called = True
                at_steps()
            if data["type"] == "saved":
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
