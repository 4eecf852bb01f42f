"""The page's inputs as WiimotePolicy backends, so the browser drives the very policy the Linux path uses.

- `PhoneBackend`: a phone held flat like the pan, its top edge towards the far rim. The page
  relays `deviceorientation` (beta, gamma in degrees), `devicemotion` (the magnitude of
  accelerationIncludingGravity, in g) and its on-screen buttons. Each reading becomes the
  `Sample` a still Wii Remote held the same way would give: the unit reaction to gravity for
  that orientation (`accel_for_orientation`) times the last motion magnitude. So the
  WiimotePolicy's filter, dead zone, gain and flick detector (a sharp jerk > 1.8 g) apply
  unchanged, and its buttons too: Centre = A (zero pose := now), Clutch held = B, +/- gain.
  Browsers send an orientation event only when the angles change (Chromium: by 0.1 degree or
  more), while the policy's filter expects a remote's steady stream; so a poll that found no
  reading repeats the last one as a still reading (1 g) at the page's clock moved on by the
  time since, and the filter settles on a phone held still.

  Orientation. The W3C DeviceOrientation angles (alpha = 0) give the reaction to gravity in
  the phone's frame (x right, y to its top, z out of the screen) as
  (-sin gamma cos beta, sin beta, cos gamma cos beta). The remote's +x points to its left
  (agents/teleop/wiimote.py), so in its frame the same reading is
  (sin gamma cos beta, sin beta, cos gamma cos beta) = accel_for_orientation(-beta, gamma):
  top edge down (beta < 0) is pitch > 0, rice to the far rim; right edge down (gamma > 0) is
  roll > 0, rice to +x. Exact for any beta, gamma, not only small ones.

- `WebHidBackend`: a Wii Remote opened by the page through WebHID. It is the raw-HID backend
  (`HidrawBackend`: handshake, calibration read, mode 0x31, rumble, one decoder in
  agents/teleop/protocol.py) over `RelayedHidDevice`, whose reads are the input reports the
  page forwards and whose writes go back to the page, which sends them to the remote.

Both are fed from the server's event loop and polled from the player's thread; a closed
page makes the next poll raise DeviceDisconnected (what a remote's disconnect does).
"""

from __future__ import annotations

import math
import queue
import threading
import time

import numpy as np

from granular_env.checks import check_int, is_real

from ..backends import HidrawBackend
from ..control import DeviceDisconnected
from ..protocol import Sample
from ..wiimote import accel_for_orientation

STANDARD_GRAVITY = 9.80665  # m/s^2: devicemotion reports m/s^2, the policy reads g
# On-screen buttons of the phone page -> the Wii Remote buttons WiimotePolicy acts on.
PHONE_BUTTONS = {"centre": "A", "clutch": "B", "gain_up": "PLUS", "gain_down": "MINUS"}
MAX_REPORT_BYTES = 64  # a Wii Remote input report is at most 22 bytes
# How far a message's t (the page's clock: event.timeStamp, performance.now(), ms since the page's
# time origin) may run ahead of this server's clock by more than any accepted reading has: t less
# the server's time at arrival is the clocks' offset less the message's transit delay, so the
# largest such lead so far is the least-delayed reading's, and a late message never lowers it (the
# last reading's lead would: after one message 5 s late, every reading of a phone then lying still,
# which sends nothing new, counted as ahead and was refused). A real page's lead varies only by the
# transit delays, which Wi-Fi stalls and TCP retransmissions (1 s, then 2 s, ... backoff) keep to a
# few seconds, and a phone's clock drifts from the server's by well under 0.1 s an hour. A t further
# ahead would set the clock the pan's filter follows there, and every later reading would count
# as stale: the pan froze.
MAX_T_LEAD_S = 5.0
# The first reading sets that lead, whatever its t: a bogus one (t = 1e9 ms, or 0 on a page whose
# clock is at an hour) had every later reading stale, or refused as ahead, for the whole session.
# So this many readings in a row that are off the lead so far by more than MAX_T_LEAD_S, either way,
# and within MAX_T_LEAD_S of each other, move it to theirs (one bogus t, or a few, never does).
REANCHOR_READINGS = 5


def _finite(name: str, value, lo: float = -math.inf, hi: float = math.inf) -> float:
    if not is_real(value) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def phone_orientation(beta_deg: float, gamma_deg: float) -> tuple[float, float]:
    """(pitch, roll) in rad of the pan held as the phone is (see the module doc)."""
    return math.radians(-beta_deg), math.radians(gamma_deg)


class PhoneBackend:
    """Readings and buttons relayed by the phone page; `poll()` hands them to WiimotePolicy."""

    name = "phone"
    battery = None
    skipped = 0

    def __init__(self, vibrate=None, clock=time.monotonic):
        self._vibrate = vibrate  # vibrate(milliseconds), or None
        self._clock = clock
        self._received_at = clock()  # when the last reading came, on this clock
        self._lock = threading.Lock()
        self._samples: list[Sample] = []
        self._direction: np.ndarray | None = None
        self._magnitude = 1.0
        self._buttons: frozenset = frozenset()
        self._t = 0.0
        # the largest t less this clock's time at its arrival, s (MAX_T_LEAD_S); -inf until a reading
        # is accepted (the first one, on the page's clock, is free; REANCHOR_READINGS in a row move it)
        self._lead = -math.inf
        self._off: tuple[float, int] | None = None  # (the lead, count) of the readings in a row off the lead
        self._received_seq = 0
        self._closed: str | None = None
        self.applied_seq = 0  # the last orientation message the policy has been given
        self.leds = 0

    @property
    def connected(self) -> bool:
        return self._closed is None

    def _time(self, t_ms: float) -> float:
        """The reading's time on the page's clock, in s; ValueError (the reading is not used) for a t
        before the page's time origin, or running ahead of this server's clock by MAX_T_LEAD_S more
        than any accepted reading has, unless REANCHOR_READINGS readings in a row say the page's clock
        is there (then it is: the lead and the time so far were a bogus t's)."""
        now, t = self._clock(), t_ms / 1000.0
        if t < 0:
            raise ValueError(f"t must be >= 0 (ms on the page's clock, performance.now()), got {t_ms!r}")
        lead = t - now
        if self._lead != -math.inf and abs(lead - self._lead) > MAX_T_LEAD_S:
            if self._off_the_lead(lead):
                self._lead, self._t = lead, t
            elif lead > self._lead:
                raise ValueError(f"t must follow the page's clock: {t_ms!r} ms runs {lead - self._lead:.3g} s further "
                                 f"ahead of this server's clock than the page's readings have (at most "
                                 f"{MAX_T_LEAD_S:g} s)")
        else:
            self._off = None
        self._t = max(self._t, t)  # event times from one page only grow; never go back
        self._lead = max(self._lead, lead)
        self._received_at = now
        return self._t

    def _off_the_lead(self, lead: float) -> bool:
        """Count a reading off the lead so far; whether it is the REANCHOR_READINGS-th in a row, each
        within MAX_T_LEAD_S of the first (the page's clock is theirs)."""
        first, count = self._off if self._off is not None else (lead, 0)
        if abs(lead - first) > MAX_T_LEAD_S:
            first, count = lead, 0
        self._off = (first, count + 1) if count + 1 < REANCHOR_READINGS else None
        return self._off is None

    def _emit(self, t: float) -> None:
        if self._direction is not None:
            self._samples.append(Sample(t, self._direction * self._magnitude, self._buttons))

    def orientation(self, beta, gamma, t_ms, seq: int | None = None) -> None:
        """A `deviceorientation` reading: beta in [-180, 180], gamma in [-90, 90] degrees."""
        pitch, roll = phone_orientation(_finite("beta", beta, -180, 180), _finite("gamma", gamma, -90, 90))
        if seq is not None:
            seq = check_int("seq", seq, 0, note=" (the page's count of orientation events)")
        t = _finite("t", t_ms)
        with self._lock:
            t = self._time(t)
            self._direction = accel_for_orientation(pitch, roll)
            self._received_seq = seq if seq is not None else self._received_seq + 1
            self._emit(t)

    def motion(self, g, t_ms) -> None:
        """The magnitude of a `devicemotion` accelerationIncludingGravity, in g (1 = still)."""
        magnitude = _finite("g", g, 0.0, 100.0)
        t = _finite("t", t_ms)
        with self._lock:
            t = self._time(t)
            self._magnitude = magnitude
            self._emit(t)

    def button(self, name: str, down: bool, t_ms) -> None:
        if name not in PHONE_BUTTONS:
            raise ValueError(f"button must be one of {sorted(PHONE_BUTTONS)}, got {name!r}")
        if not isinstance(down, bool):
            raise ValueError(f"down must be true or false, got {down!r}")
        key = PHONE_BUTTONS[name]
        t = _finite("t", t_ms)
        with self._lock:
            t = self._time(t)
            self._buttons = self._buttons | {key} if down else self._buttons - {key}
            self._samples.append(Sample(t, None, self._buttons))

    def disconnect(self, reason: str) -> None:
        with self._lock:
            self._closed = reason

    # --- the backend interface WiimotePolicy uses --------------------------------------------
    def poll(self) -> list[Sample]:
        with self._lock:
            samples, self._samples = self._samples, []
            if not samples and self._closed is not None:
                raise DeviceDisconnected(self._closed)
            if self._direction is not None and not any(s.accel is not None for s in samples):
                t = self._t + max(self._clock() - self._received_at, 0.0)
                samples.append(Sample(t, self._direction.copy(), self._buttons))  # still, as last seen
            self.applied_seq = self._received_seq
        return samples

    def set_leds(self, mask: int) -> None:
        self.leds = mask

    def pulse_rumble(self, seconds: float) -> None:
        if self._vibrate is not None:
            self._vibrate(int(round(1000 * seconds)))

    def info(self) -> dict:
        return {"backend": "phone", "orientation": "deviceorientation beta/gamma, phone flat, top to the far rim"}

    def close(self) -> None:
        self.disconnect("closed")


class RelayedHidDevice:
    """A hidapi-like device (read(n, timeout_ms), write(data), close()) whose reports go through
    the page: `deliver` queues what the remote sent, `write` hands a report to `send_report`."""

    def __init__(self, send_report):
        self._send_report = send_report
        self._queue: queue.Queue = queue.Queue()
        self._closed: str | None = None
        self.reports_read = 0

    def deliver(self, report: bytes) -> None:
        if not 1 <= len(report) <= MAX_REPORT_BYTES:
            raise ValueError(f"report must be 1 to {MAX_REPORT_BYTES} bytes (report id first), got {len(report)}")
        self._queue.put(bytes(report))

    def disconnect(self, reason: str) -> None:
        self._closed = reason
        self._queue.put(None)  # wakes a read waiting for the handshake

    def read(self, size: int, timeout_ms: int = 0):
        try:
            data = self._queue.get(timeout=timeout_ms / 1000.0) if timeout_ms > 0 else self._queue.get_nowait()
        except queue.Empty:
            data = None
        if data is None:  # nothing queued, or the close marker (queued after every report)
            if self._closed is not None:
                raise OSError(self._closed)
            return []
        self.reports_read += 1
        return list(data[:size])

    def write(self, data) -> int:
        if self._closed is not None:
            raise OSError(self._closed)
        self._send_report(bytes(data))
        return len(data)

    def close(self) -> None:  # the page owns the remote; nothing to release here
        pass


class WebHidBackend(HidrawBackend):
    """The raw-HID backend over a remote the page opened with WebHID (see the module doc)."""

    name = "webhid"

    def __init__(self, device: RelayedHidDevice, *, product: str | None = None, **kwargs):
        self.product = product
        super().__init__(device, **kwargs)

    @property
    def applied_seq(self) -> int:
        return self.device.reports_read

    def disconnect(self, reason: str) -> None:
        self.device.disconnect(reason)

    def info(self) -> dict:
        return {"backend": "webhid", "product": self.product, "calibration": self.calibration.to_dict(),
                "calibration_note": getattr(self, "calibration_note", "")}
