"""PlayerSession: one connected page's env, device and recording, run in its own thread at the control rate.

The server's event loop hands the page's messages to the session (`handle_text`,
`handle_binary`) and learns of a closed page (`page_closed`) or a stopping server (`stop`);
the thread plays episodes through `recording.record_player` and sends back, after every
step, a state message and (while fewer than FRAMES_IN_FLIGHT frames await the page's
"drawn" ack, so a slow phone gets fewer frames, never a backlog) the env's rgb_array frame
as JPEG, the renderer's own look. Messages to the page go through `send`, which the
server makes thread-safe: a dict is JSON text, bytes a binary message, None closes.

A closed page raises DeviceDisconnected in the device's next poll and a stopping server
StopRequested (a KeyboardInterrupt naming the server's stop signal) in the pacing wait: the
recorder keeps every finished episode and the current one up to its last step, as for a remote
that drops out or Ctrl-C in scripts/teleop.py.
Between episodes (the countdown) the same events stop the session before a new one starts.
"""

from __future__ import annotations

import gc
import io
import threading
import time
import traceback
from typing import Any

import numpy as np

from ..control import DeviceDisconnected
from ..wiimote import WiimotePolicy
from .devices import PHONE_BUTTONS, PhoneBackend, RelayedHidDevice, WebHidBackend
from .recording import NothingRecorded, RecordingFailed, StopRequested, record_player

DEVICES = ("phone", "webhid")
SESSION_BUTTONS = ("end", "finish")  # handled by the session for either device
FRAMES_IN_FLIGHT = 2  # frames sent but not yet drawn: two keep 30 fps over a round trip of up to 2 steps
FRAME_RESEND_S = 1.0  # frames the page never acknowledged stop blocking the next after this
FINISHED_BY_PLAYER = "the player pressed Finish"
PAGE_CLOSED = "the page was closed or lost its connection"


def encode_jpeg(frame: np.ndarray, quality: int = 80) -> bytes:
    try:
        from PIL import Image
    except ImportError as err:
        raise ImportError("the browser teleop streams JPEG frames with Pillow: pip install pillow "
                          "(or pip install 'granular-env[web]')") from err
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(frame)).save(buffer, "JPEG", quality=quality)
    return buffer.getvalue()


class PagePolicy:
    """The device's WiimotePolicy, stepped on the wall clock's control ticks, plus the page's End."""

    def __init__(self, inner: WiimotePolicy, ctrl_dt: float, session: PlayerSession, clock=time.monotonic):
        self.inner = inner
        self.ctrl_dt = float(ctrl_dt)
        self.session = session
        self.clock = clock
        self._end = False
        self._next_tick: float | None = None

    @property
    def end_requested(self) -> bool:
        return self._end or self.inner.end_requested

    def request_end(self) -> None:
        self._end = True

    def reset(self, env_ids=None) -> None:
        self.inner.reset()
        self._end = False
        self._next_tick = None

    def act(self, obs) -> np.ndarray:
        now = self.clock()
        # the next tick, without a burst of catch-up steps after a stall
        self._next_tick = now if self._next_tick is None else max(self._next_tick + self.ctrl_dt, now)
        self.session.wait_until(self._next_tick, self.clock)
        return self.inner.act(obs)


class PlayerSession:
    """One page's game: see the module doc. `send` must be safe to call from this thread."""

    def __init__(self, *, player: str, device: str, task_id: str, dataset_id: str | None, episodes: int,
                 seed: int, countdown: float, slot: int, send, product: str | None = None,
                 user_agent: str | None = None, jpeg_quality: int = 80, log=print):
        if device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {device!r}")
        self.player, self.device, self.task_id, self.dataset_id = player, device, task_id, dataset_id
        self.episodes, self.seed, self.countdown, self.slot = episodes, seed, countdown, slot
        self.send, self.product, self.user_agent, self.jpeg_quality, self.log = (
            send, product, user_agent, jpeg_quality, log)
        self._stopping = threading.Event()
        self._stop_detail = "Ctrl-C"
        self._page_gone = threading.Event()
        self._finish = False
        self._frames_lock = threading.Lock()
        self._frames_in_flight = 0
        self._frame_sent_at = 0.0
        self._hid: Any = RelayedHidDevice(self._send_hid) if device == "webhid" else None
        self.backend: Any = PhoneBackend(vibrate=self._vibrate) if device == "phone" else None
        self.env: Any = None
        self.policy: Any = None
        self.summary: Any = None
        self.error: Any = None
        self.device_info: dict = {}
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"player-{player}", daemon=True)

    # --- from the server's event loop -------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def handle_text(self, message: dict) -> None:
        """One JSON message from the page; ValueError for anything malformed (nothing changes)."""
        kind = message.get("type")
        if kind == "ack":
            with self._frames_lock:
                self._frames_in_flight = max(self._frames_in_flight - 1, 0)
        elif kind == "button" and message.get("name") in SESSION_BUTTONS:
            down = message.get("down")
            if not isinstance(down, bool):  # as a phone button's: "false", 0 or none must not press it
                raise ValueError(f"down must be true or false, got {down!r}")
            if down:
                self._session_button(message["name"])
        elif self.device == "phone" and kind == "orientation":
            self.backend.orientation(message.get("beta"), message.get("gamma"), message.get("t"), message.get("seq"))
        elif self.device == "phone" and kind == "motion":
            self.backend.motion(message.get("g"), message.get("t"))
        elif self.device == "phone" and kind == "button":
            self.backend.button(message.get("name"), message.get("down"), message.get("t"))
        else:
            allowed = "ack, button" + (", orientation, motion" if self.device == "phone" else "")
            buttons = sorted(SESSION_BUTTONS + (tuple(PHONE_BUTTONS) if self.device == "phone" else ()))
            raise ValueError(f"message type must be one of {allowed} (buttons: {buttons}) for a "
                             f"{self.device} session, got {message!r}")

    def handle_binary(self, data: bytes) -> None:
        if self._hid is None:
            raise ValueError("binary messages are raw Wii Remote reports, and this is a phone session")
        self._hid.deliver(data)

    def page_closed(self) -> None:
        self._page_gone.set()
        self._disconnect(PAGE_CLOSED)

    def stop(self, detail: str = "Ctrl-C") -> None:
        """The server is stopping: end like Ctrl-C (the recording is kept), its detail `detail`
        (the signal that stopped the server: "Ctrl-C", "SIGTERM", "SIGHUP")."""
        self._stop_detail = detail
        self._stopping.set()

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    # --- inside the session's thread --------------------------------------------------------
    def wait_until(self, deadline: float, clock=time.monotonic) -> None:
        """Sleep until `deadline`; StopRequested when the server stops (a closed page is the
        device's DeviceDisconnected, raised by its next poll once what it sent is used)."""
        while True:
            if self._stopping.is_set():
                raise StopRequested(self._stop_detail)
            left = deadline - clock()
            if left <= 0:
                return
            self._stopping.wait(min(left, 0.05))

    def _run(self) -> None:
        import gymnasium as gym

        import granular_env  # noqa: F401  (registers the ids)

        try:
            self.env = gym.make(self.task_id, render_mode="rgb_array")
            core = self.env.unwrapped.core
            if self.device == "webhid":
                self.backend = WebHidBackend(self._hid, product=self.product, player=self.slot)
            inner = WiimotePolicy(self.backend, max_tilt=core.sim.sim_params.max_tilt,
                                  max_tilt_rate=core.sim.sim_params.max_tilt_rate, ctrl_dt=core.ctrl_dt,
                                  player=self.slot)
            self.policy = PagePolicy(inner, core.ctrl_dt, self)
            self.device_info = dict(self.backend.info(), user_agent=self.user_agent)
            self._update_calibration()
            self.send({"type": "ready", "player": self.player, "device": self.device, "dataset": self.dataset_id,
                       "episodes": self.episodes, "control_hz": round(1.0 / core.ctrl_dt, 3),
                       "device_info": self.device_info})
            try:
                dataset, summary = record_player(
                    self.env, self.policy, self.dataset_id, episodes=self.episodes, seed=self.seed,
                    device=self.device, player=self.player, device_info=self.device_info, on_step=self._on_step,
                    before_episode=self._before_episode)
            except RecordingFailed as err:  # what was played is saved: the server's last lines name it too
                self._recorded(err.dataset, err.summary)
                raise
            self._recorded(dataset, summary)
        except NothingRecorded as err:
            self.send({"type": "saved", "dataset": None, "episodes": 0, "steps": 0, "detail": str(err)})
            self.log(f"{self.player} ({self.device}): {err}")
        except DeviceDisconnected as err:  # the page went away during the remote's handshake
            self.log(f"{self.player} ({self.device}): left before playing ({err})")
        except Exception as err:  # noqa: BLE001 - the page and the terminal are told; the server goes on
            self.error = err
            self.log(f"{self.player} ({self.device}): session failed:\n{traceback.format_exc()}")
            self.send({"type": "error", "message": f"the server's session failed: {type(err).__name__}: {err}"})
        finally:
            if self.env is not None:
                self.env.close()
            # The recorder drops its Minari collector unclosed; free it (and its temporary folder)
            # now, in this session, rather than at whatever later moment the cyclic GC runs.
            gc.collect()
            self.finished.set()
            self.send(None)

    def _recorded(self, dataset, summary) -> None:
        """The recording is over (`dataset`: the saved MinariDataset, None when only playing):
        keep its summary and tell the page and the terminal where it is."""
        self.summary = summary
        if dataset is not None and summary.dataset_id != self.dataset_id:
            self.log(f"{self.player}: {self.dataset_id} was saved by another server meanwhile; it is kept, "
                     f"and this session is saved as {summary.dataset_id}")
            self.dataset_id = summary.dataset_id
        saved = self.dataset_id if dataset is not None else None
        self.send({"type": "saved", "dataset": saved, "episodes": summary.episodes,
                   "steps": int(sum(summary.lengths)), "returns": summary.returns,
                   "ended_by": summary.ended_by, "detail": summary.detail})
        self.log(f"{self.player} ({self.device}): {summary.episodes} episode(s), ended by "
                 f"{summary.ended_by}" + (f"; saved {saved}" if saved else ""))

    def _before_episode(self, episode: int) -> None:
        if self._finish:
            raise DeviceDisconnected(FINISHED_BY_PLAYER)
        self.send({"type": "episode", "episode": episode, "episodes": self.episodes, "countdown": self.countdown})
        deadline = time.monotonic() + self.countdown
        while True:
            if self._page_gone.is_set():
                raise DeviceDisconnected(PAGE_CLOSED)
            self.wait_until(min(deadline, time.monotonic() + 0.05))
            if time.monotonic() >= deadline:
                return

    def _on_step(self, obs, reward, info, step, episode) -> None:
        self._update_calibration()
        status = self.policy.inner.status()
        pose = np.degrees(self.env.unwrapped.sim.pose[0])
        now = time.monotonic()
        with self._frames_lock:
            if now - self._frame_sent_at > FRAME_RESEND_S:
                self._frames_in_flight = 0
            with_frame = self._frames_in_flight < FRAMES_IN_FLIGHT
            if with_frame:
                self._frames_in_flight += 1
                self._frame_sent_at = now
        self.send({
            "type": "state", "episode": episode, "step": step, "reward": float(reward),
            "max_steps": self.env.spec.max_episode_steps if self.env.spec else None,
            "pose_deg": [round(float(v), 3) for v in pose],
            "target_deg": [round(float(v), 3) for v in np.degrees(self.policy.inner.target_pose())],
            "input_seq": int(getattr(self.backend, "applied_seq", 0)),
            "spilled": float(info.get("spilled_fraction", 0.0)), "success": bool(info.get("is_success", False)),
            "clutched": status["clutched"], "gain": status["gain"], "flicks": status["flicks"],
            "frame": with_frame})
        if with_frame:
            self.send(encode_jpeg(self.env.render(), self.jpeg_quality))

    def _update_calibration(self) -> None:
        """The phone's calibration is its zero pose (Centre); the remote's is its EEPROM's."""
        if self.device == "phone" and self.policy is not None:
            zero = [round(float(v), 4) for v in np.degrees(self.policy.inner.zero)]
            if self.device_info.get("calibration", {}).get("zero_pose_deg") != zero:
                self.device_info["calibration"] = {"zero_pose_deg": zero, "source": "Centre button (level = 0)"}

    def _session_button(self, name: str) -> None:
        if name == "finish":
            self._finish = True
        if self.policy is not None:
            self.policy.request_end()

    def _disconnect(self, reason: str) -> None:
        if self._hid is not None:
            self._hid.disconnect(reason)
        if isinstance(self.backend, PhoneBackend):
            self.backend.disconnect(reason)

    def _send_hid(self, report: bytes) -> None:
        self.send({"type": "hid_out", "report": report.hex()})

    def _vibrate(self, milliseconds: int) -> None:
        self.send({"type": "vibrate", "ms": milliseconds})
