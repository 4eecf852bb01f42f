"""Shared by the browser tests: Debian's Chromium through Playwright, and a TeleopServer in a thread.

Chromium runs headless as root on a closed network, so it gets --no-sandbox and no
background traffic; Playwright's own browser download is never used (executable_path).
Servers listen on 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import select
import shutil
import subprocess
import sys
import threading
import time

import pytest

CHROMIUM = os.environ.get("GRANULAR_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]
PHONE = {"viewport": {"width": 390, "height": 844}, "is_mobile": True, "has_touch": True, "device_scale_factor": 2}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def require_browser():
    """Skip (with the install command) where Chromium or Playwright is missing; in CI (CI set, where
    .ci/run installs both) that is an error instead, so the browser tests cannot quietly not run."""
    missing = None
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing = "no playwright: pip install playwright (in the dev extra)"
    if missing is None and not (os.path.isfile(CHROMIUM) or shutil.which(CHROMIUM)):
        missing = f"no Chromium at {CHROMIUM}: apt-get install chromium (as .ci/run does)"
    if missing is not None:
        if os.environ.get("CI"):
            raise RuntimeError(f"CI runs the browser tests, but {missing}")
        pytest.skip(missing, allow_module_level=True)


def launch_chromium(playwright):
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


STARTUP_TIMEOUT_S = 600


class ServerThread:
    """A TeleopServer on 127.0.0.1 with its own event loop thread; `stop()` is the server's graceful stop."""

    def __init__(self, server, ssl_context=None):
        self.server = server
        self.loop = asyncio.new_event_loop()
        started = threading.Event()
        failure = []

        def run():
            asyncio.set_event_loop(self.loop)
            try:
                try:
                    self.url = self.loop.run_until_complete(server.start("127.0.0.1", 0, ssl_context))
                except BaseException as err:  # noqa: BLE001 - handed to the test's thread
                    failure.append(err)
                    return
                finally:
                    started.set()
                self.loop.run_forever()
            finally:
                self.loop.run_until_complete(self.loop.shutdown_asyncgens())
                self.loop.close()

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        # the server's env compiles its kernels on a cold numba cache (minutes on a fresh clone)
        if not started.wait(STARTUP_TIMEOUT_S):
            raise TimeoutError(f"the teleop server did not start within {STARTUP_TIMEOUT_S} s")
        if failure:
            raise failure[0]

    def stop(self, timeout: float = 120.0) -> None:
        if self.thread.is_alive():
            asyncio.run_coroutine_threadsafe(self.server.stop(), self.loop).result(timeout)
            self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def join_as(page, url: str, player: str, button: str = "#play-phone") -> None:
    page.goto(url)
    page.fill("#player", player)
    page.click(button)


@contextlib.contextmanager
def serve_teleop_process(datasets, *args: str):
    """scripts/serve_teleop.py --http on a free port of 127.0.0.1, recording into `datasets`,
    with `args`: yields (the process, the address it serves on), and kills it at the end if it
    still runs."""
    env = dict(os.environ, MINARI_DATASETS_PATH=str(datasets), PYTHONPATH=ROOT)
    server = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, "scripts", "serve_teleop.py"), "--http", "--host", "127.0.0.1",
         "--port", "0", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip
    try:
        yield server, serving_address(server)[0]
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()


def serving_address(server: subprocess.Popen) -> tuple[str, list[str]]:
    """(the address a starting serve_teleop process serves on, the lines it wrote up to its
    "serving on" line); the test fails with those lines if it ends first."""
    lines = []
    for line in server.stdout:
        lines.append(line)
        if line.startswith("serving on "):
            return line.split()[-1], lines
    pytest.fail("the server did not start:\n" + "".join(lines))


async def phone_messages(ws, beta: float = 5.0, gamma: float = 3.0):
    """Each text message (parsed) that a phone page on the websocket `ws` gets while it holds
    (beta, gamma) and acks the frames, sending an orientation every 1/60 s; ends when the
    socket closes or sends anything else."""
    import aiohttp

    t0 = time.monotonic()
    while True:
        await ws.send_json({"type": "orientation", "beta": beta, "gamma": gamma, "t": 1000.0 * (time.monotonic() - t0)})
        try:
            reply = await ws.receive(timeout=1 / 60)
        except asyncio.TimeoutError:
            continue
        if reply.type == aiohttp.WSMsgType.BINARY:  # a frame
            await ws.send_json({"type": "ack"})
            continue
        if reply.type != aiohttp.WSMsgType.TEXT:
            return
        yield json.loads(reply.data)


def on_a_terminal(cmd, env) -> tuple[subprocess.Popen, int]:
    """`cmd` on a new pty, its controlling terminal (in its own session, like a login shell's):
    (the process, the pty's master fd). Closing the master is a real hang-up (a closed terminal
    window, a dropped SSH session): the kernel sends SIGHUP and every later write to it fails (EIO)."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    # a terminal's size, 24 x 80: on a pty of 0 columns tqdm draws no bar
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    process = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env, start_new_session=True,
                               preexec_fn=lambda: fcntl.ioctl(0, termios.TIOCSCTTY, 0))  # fmt: skip
    os.close(slave)
    return process, master


def read_terminal_until(master: int, text: bytes, timeout: float = 300.0) -> bytes:
    """What the process on the pty `master` wrote, up to and including `text`."""
    seen, deadline = b"", time.monotonic() + timeout
    while text not in seen:
        assert time.monotonic() < deadline, f"no {text!r} in {timeout} s: {seen[-2000:]!r}"
        if select.select([master], [], [], 1.0)[0]:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the process closed the terminal's other side
                chunk = b""
            assert chunk, f"the process ended before {text!r}: {seen[-2000:]!r}"
            seen += chunk
    return seen
