"""The browser teleop server (aiohttp): the page and its assets, one websocket and PlayerSession per player.

Protocol on /ws (JSON text unless said otherwise):
  page -> server  hello {player, device: "phone" | "webhid", product?, user_agent?} first, then
                  orientation {beta, gamma, t, seq} and motion {g, t} (phone), binary messages
                  = raw Wii Remote input reports, report id first (webhid), button {name, down}
                  (centre, clutch, gain_up, gain_down on the phone; end, finish on both), ack
                  (the last frame is drawn)
  server -> page  ready, episode {episode, countdown}, state {step, pose_deg, input_seq, ...}
                  followed by a binary JPEG frame when state.frame, hid_out {report: hex} (to
                  send to the remote), vibrate {ms}, saved {dataset, episodes, ...}, error {message}
A malformed message gets an error reply and changes nothing; a bad hello closes the socket.
`stop(detail)` ends every session as Ctrl-C does (their recordings are written, their detail the
server's stop signal) before it closes.
"""

from __future__ import annotations

import asyncio
import json
import os
from typing import Any

from agents.record import check_seed
from granular_env.checks import check_int, is_real

from .player import DEVICES, PlayerSession
from .recording import MAX_PLAYER_NAME, DatasetNames

STATIC_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "static")
MAX_MESSAGE_BYTES = 1 << 16
HELLO_TIMEOUT_S = 60.0
SLOTS = 4  # the Wii Remote has four player LEDs


def _aiohttp():
    try:
        from aiohttp import WSMsgType, web
    except ImportError as err:
        raise ImportError("the browser teleop server needs aiohttp: pip install aiohttp "
                          "(or pip install 'granular-env[web]')") from err
    return web, WSMsgType


def parse_hello(message) -> dict:
    """The page's first message, checked: ValueError naming the field and what is allowed."""
    if not isinstance(message, dict) or message.get("type") != "hello":
        raise ValueError(f"the first message must be {{'type': 'hello', 'player': ..., 'device': ...}}, "
                         f"got {message!r}")
    player = message.get("player")
    if not isinstance(player, str) or not player.strip() or len(player.strip()) > MAX_PLAYER_NAME:
        raise ValueError(f"player must be a name of 1 to {MAX_PLAYER_NAME} characters, got {player!r}")
    if not player.strip().isprintable():
        raise ValueError(f"player must be printable text, got {player!r}")
    device = message.get("device")
    if device not in DEVICES:
        raise ValueError(f"device must be one of {list(DEVICES)}, got {device!r}")
    extras = {}
    for key, limit in (("product", 100), ("user_agent", 400)):
        value = message.get(key)
        if value is not None and (not isinstance(value, str) or len(value) > limit):
            raise ValueError(f"{key} must be text of at most {limit} characters, got {value!r}")
        extras[key] = value
    return {"player": player.strip(), "device": device, **extras}


def _join_each(players: list[PlayerSession], timeout: float) -> None:
    for player in players:
        player.join(timeout)


class TeleopServer:
    """Serves the page; each websocket is one player with their own env and dataset."""

    def __init__(self, *, task_id: str, record_prefix: str | None, episodes: int = 5, seed: int = 0,
                 countdown: float = 3.0, max_players: int = 8, jpeg_quality: int = 80, log=print):
        episodes, max_players = check_int("episodes", episodes, 1), check_int("max_players", max_players, 1)
        if not (is_real(countdown) and 0 <= countdown <= 60):
            raise ValueError(f"countdown must be 0 to 60 seconds, got {countdown!r}")
        jpeg_quality = check_int("jpeg_quality", jpeg_quality, 1, 95)
        seed = check_seed(seed, episodes)  # here, not when each player joins
        self.task_id, self.episodes, self.seed, self.countdown = task_id, episodes, seed, float(countdown)
        self.max_players, self.jpeg_quality, self.log = max_players, jpeg_quality, log
        self.names = DatasetNames(record_prefix) if record_prefix is not None else None
        self.players: list[PlayerSession] = []
        self.stopping: str | None = None  # stop()'s detail once it began
        self._runner: Any = None
        self.url: str | None = None

    @property
    def active_players(self) -> list[PlayerSession]:
        return [p for p in self.players if not p.finished.is_set()]

    def make_app(self):
        web, _ = _aiohttp()
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_static("/static/", STATIC_DIR)
        return app

    def warm_up(self) -> None:
        """Load what a player's first step needs (the env's compiled kernels, the renderer and the
        recorder's jax, which Minari imports on its first step: seconds), so they wait for none of it."""
        import gymnasium as gym

        import granular_env  # noqa: F401  (registers the ids)

        env = gym.make(self.task_id, render_mode="rgb_array")
        env.reset(seed=0)
        env.step(env.action_space.sample() * 0)
        env.render()
        env.close()
        if self.names is not None:
            try:
                import jax  # noqa: F401
            except ImportError:  # the recorder will say what is missing
                pass

    async def start(self, host: str = "127.0.0.1", port: int = 0, ssl_context=None) -> str:
        """Warm up, then listen on host:port (0: any free port); returns the page's URL."""
        web, _ = _aiohttp()
        await asyncio.to_thread(self.warm_up)
        self._runner = web.AppRunner(self.make_app(), access_log=None, shutdown_timeout=2.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, host, port, ssl_context=ssl_context)
        await site.start()
        bound = self._runner.addresses[0]  # (host, port, ...): the port actually chosen when port=0
        shown = f"[{host}]" if ":" in host else host
        self.url = f"{'https' if ssl_context is not None else 'http'}://{shown}:{bound[1]}/"
        return self.url

    async def stop(self, timeout: float = 120.0, detail: str = "Ctrl-C") -> None:
        """End every session like Ctrl-C (summary.detail `detail`: the signal that stopped the
        server), wait for their datasets (saying which are still saving every `timeout` s), then
        close. From its start, a page that joins is refused. Neither is let go: a session still
        running when the server exits loses its episodes (its thread dies with the process, and
        its temporary storage is removed at the exit), while a SIGKILL leaves them to granular-recover."""
        self.stopping = detail
        for player in self.players:
            player.stop(detail)
        waiting = [p for p in self.players if not p.finished.is_set()]
        if waiting:
            self.log(f"stopping: saving {len(waiting)} player session(s)...")
        while waiting:
            await asyncio.to_thread(_join_each, waiting, timeout)
            waiting = [p for p in self.players if not p.finished.is_set()]
            if waiting:
                self.log(f"stopping: still saving after {timeout:g} s: {', '.join(p.player for p in waiting)} (a "
                         f"SIGKILL leaves their finished episodes to granular-recover)")
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    # --- handlers -------------------------------------------------------------------------------
    async def _index(self, request):
        web, _ = _aiohttp()
        return web.FileResponse(os.path.join(STATIC_DIR, "index.html"), headers={"Cache-Control": "no-cache"})

    def _free_slot(self) -> int:
        used = {p.slot for p in self.active_players}
        return next((s for s in range(1, SLOTS + 1) if s not in used), len(self.players) % SLOTS + 1)

    async def _websocket(self, request):
        web, WSMsgType = _aiohttp()
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=MAX_MESSAGE_BYTES)
        await ws.prepare(request)
        loop = asyncio.get_running_loop()
        outbox: asyncio.Queue = asyncio.Queue()

        def send(message) -> None:  # from the player's thread
            try:
                loop.call_soon_threadsafe(outbox.put_nowait, message)
            except RuntimeError:  # the loop has closed: the server is gone
                pass

        try:
            first = await ws.receive(timeout=HELLO_TIMEOUT_S)
            hello = parse_hello(json.loads(first.data) if first.type == WSMsgType.TEXT else None)
            if self.stopping is not None:
                raise ValueError("the server is stopping (its sessions are being saved); no new session starts")
            if len(self.active_players) >= self.max_players:
                raise ValueError(f"the server is full ({self.max_players} players); try again later")
        except (ValueError, TypeError, asyncio.TimeoutError) as err:
            await ws.send_json({"type": "error", "message": str(err) or "no hello in time"})
            await ws.close()
            return ws
        dataset_id = self.names.allocate(hello["player"]) if self.names is not None else None
        player = PlayerSession(
            player=hello["player"], device=hello["device"], task_id=self.task_id, dataset_id=dataset_id,
            episodes=self.episodes, seed=self.seed, countdown=self.countdown, slot=self._free_slot(), send=send,
            product=hello["product"], user_agent=hello["user_agent"], jpeg_quality=self.jpeg_quality, log=self.log)
        self.players.append(player)
        self.log(f"{player.player} joined ({player.device})" + (f", recording to {dataset_id}" if dataset_id else ""))
        writer = asyncio.create_task(self._drain(outbox, ws))
        writer.add_done_callback(self._writer_done)
        player.start()
        try:
            async for message in ws:
                try:
                    if message.type == WSMsgType.TEXT:
                        player.handle_text(json.loads(message.data))
                    elif message.type == WSMsgType.BINARY:
                        player.handle_binary(message.data)
                except (ValueError, TypeError, AttributeError) as err:
                    await ws.send_json({"type": "error", "message": f"ignored a message: {err}"})
        finally:
            player.page_closed()
            if ws.closed:
                writer.cancel()
        return ws

    def _writer_done(self, task: asyncio.Task) -> None:
        if not task.cancelled() and task.exception() is not None:
            self.log(f"sending to a page failed: {type(task.exception()).__name__}: {task.exception()}")

    @staticmethod
    async def _drain(outbox: asyncio.Queue, ws) -> None:
        while True:
            message = await outbox.get()
            try:
                if message is None:
                    await ws.close()
                    return
                if isinstance(message, bytes):
                    await ws.send_bytes(message)
                else:
                    await ws.send_str(json.dumps(message))
            except (ConnectionError, RuntimeError):  # the page went away; the session saves regardless
                return
