"""Recorded Wii Remote sessions: the text format, the recorder (`--record-raw`) and the replay backend.

Format (UTF-8 text, one record a line, `#` lines are comments or headers):

    # wiimote-session v1
    # source: hidraw                      hidraw | evdev (what the records are)
    # calibration: {"zero": [...], "one_g": [...], "source": "eeprom"}   optional, JSON
    0.000000 in 20 00 00 10 00 00 c8        an input report read from the remote (hex bytes)
    0.000000 out 12 04 31                   an output report written to it (not replayed)
    0.004000 ev 3 3 -12                     an evdev event: type code value
    0.033333 poll                           the policy polled here: the records since the
                                            previous poll reached it together

The first field is the session time in seconds (microseconds, from when the backend was
opened). It is the time the decoder saw, so a replay feeds the decoder the very same
numbers; with the poll markers it also hands the policy the same samples per control step,
so a replayed session drives the env bit for bit as the live one did. A file without poll
markers (written by hand) is cut into polls every `poll_interval` seconds instead.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from typing import Any

from .control import DEFAULT_CTRL_DT, DeviceDisconnected
from .protocol import DEFAULT_CALIBRATION, IN_READ_DATA, Calibration, EvdevDecoder, HidSession

FORMAT_LINE = "# wiimote-session v1"
SOURCES = ("hidraw", "evdev")


def session_time(t: float) -> float:
    """Session times are kept to the microsecond, as the file stores them."""
    return round(float(t), 6)


class SessionRecorder:
    """Writes the session format; the real backends call it for everything they read or write."""

    def __init__(self, path: Any, source: str, calibration: Calibration | None = None, **headers: Any) -> None:
        if source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {source!r}")
        self.path = os.fspath(path)
        self._file = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self._file.write(FORMAT_LINE + "\n")
        self._file.write(f"# source: {source}\n")
        if calibration is not None:
            self.header("calibration", json.dumps(calibration.to_dict()))
        for key, value in headers.items():
            self.header(key, value)
        self._last_t = 0.0

    def header(self, key: str, value: Any) -> None:
        self._file.write(f"# {key}: {value}\n")

    def input_report(self, t: float, data: Any) -> None:
        self._last_t = t
        self._file.write(f"{t:.6f} in {bytes(data).hex(' ')}\n")

    def output_report(self, t: float, data: Any) -> None:
        self._file.write(f"{t:.6f} out {bytes(data).hex(' ')}\n")

    def event(self, t: float, ev_type: int, code: int, value: int) -> None:
        self._last_t = t
        self._file.write(f"{t:.6f} ev {int(ev_type)} {int(code)} {int(value)}\n")

    def poll(self, t: float | None = None) -> None:
        self._file.write(f"{self._last_t if t is None else t:.6f} poll\n")

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


@dataclass(frozen=True)
class Record:
    t: float
    kind: str  # "in", "out", "ev", "poll"
    payload: tuple = ()


def read_session(path: Any) -> tuple[dict, list[Record]]:
    """(headers, records) of a session file; ValueError naming the line for anything malformed."""
    headers: dict = {}
    records: list[Record] = []
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    if not lines or lines[0].strip() != FORMAT_LINE:
        raise ValueError(f"{path}: not a Wii Remote session (first line must be {FORMAT_LINE!r})")
    for number, line in enumerate(lines[1:], start=2):
        text = line.strip()
        if not text:
            continue
        if text.startswith("#"):
            key, sep, value = text[1:].partition(":")
            if sep:
                headers[key.strip()] = value.strip()
            continue
        fields = text.split()
        try:
            t = float(fields[0])
            if not math.isfinite(t):
                raise ValueError(f"time must be a finite number of seconds, got {fields[0]!r}")
            kind = fields[1]
            if kind in ("in", "out"):
                payload: tuple = (bytes.fromhex("".join(fields[2:])),)
            elif kind == "ev":
                if len(fields) != 5:
                    raise ValueError("an ev record is: time ev type code value")
                payload = tuple(int(v) for v in fields[2:5])
            elif kind == "poll":
                payload = ()
            else:
                raise ValueError(f"unknown record kind {kind!r} (allowed: in, out, ev, poll)")
        except (IndexError, ValueError) as err:
            raise ValueError(f"{path}:{number}: bad record {text!r}: {err}") from err
        records.append(Record(t, kind, payload))
    source = headers.get("source")
    if source not in SOURCES:
        raise ValueError(f"{path}: header '# source:' must be one of {SOURCES}, got {source!r}")
    return headers, records


def _polls(records: list[Record], poll_interval: float) -> list[list[Record]]:
    if any(r.kind == "poll" for r in records):
        groups: list[list[Record]] = []
        current: list[Record] = []
        for r in records:
            if r.kind == "poll":
                groups.append(current)
                current = []
            else:
                current.append(r)
        if current:
            groups.append(current)
        return groups
    groups = []
    k = 0
    i = 0
    while i < len(records):
        end = (k + 1) * poll_interval
        group = []
        while i < len(records) and records[i].t < end:
            group.append(records[i])
            i += 1
        groups.append(group)
        k += 1
    return groups


class ReplayBackend:
    """Replays a session file through the same decoders as the live backends.

    Each poll() delivers the next poll's worth of records; once they run out poll() raises
    DeviceDisconnected, the same end a live remote's disconnect gives.
    """

    def __init__(self, path: Any, poll_interval: float = DEFAULT_CTRL_DT) -> None:
        self.path = os.fspath(path)
        self.headers, records = read_session(self.path)
        self.source = self.headers["source"]
        self.name = f"replay:{os.path.basename(self.path)}"
        calibration = DEFAULT_CALIBRATION
        if "calibration" in self.headers:
            try:
                spec = json.loads(self.headers["calibration"])
                calibration = Calibration(tuple(spec["zero"]), tuple(spec["one_g"]), spec.get("source", "recorded"))
            except (ValueError, TypeError, KeyError, AttributeError) as err:
                raise ValueError(f"{self.path}: header '# calibration:' must be JSON like "
                                 f'{{"zero": [x, y, z], "one_g": [x, y, z]}}, got {self.headers["calibration"]!r} '
                                 f"({type(err).__name__}: {err})") from err
        self._hid = HidSession(calibration=calibration)
        self._evdev = EvdevDecoder(calibration=calibration)
        # What the recorded remote's calibration turns out to be, known before the replay
        # reaches its 0x21 reply (for metadata); the decoder itself learns it in stream order.
        scan = HidSession(calibration=calibration)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for r in records:
                if r.kind == "in" and r.payload[0][:1] == bytes([IN_READ_DATA]):
                    scan.feed(r.payload[0], r.t)
        self.recorded_calibration = scan.calibration
        self._groups = _polls(records, poll_interval)
        self._next = 0
        self.connected = True
        self.leds = 0
        self.rumble_pulses = 0

    @property
    def calibration(self) -> Calibration:
        return self.recorded_calibration if self.source == "hidraw" else self._evdev.calibration

    @property
    def battery(self) -> float | None:
        return self._hid.battery

    @property
    def skipped(self) -> int:
        return self._hid.skipped + self._evdev.skipped

    @property
    def remaining_polls(self) -> int:
        return len(self._groups) - self._next

    def poll(self) -> list:
        if self._next >= len(self._groups):
            self.connected = False
            raise DeviceDisconnected(f"replay {self.path} ended after {len(self._groups)} polls")
        group = self._groups[self._next]
        self._next += 1
        samples = []
        for r in group:
            if r.kind == "in":
                samples += self._hid.feed(r.payload[0], r.t)
            elif r.kind == "ev":
                samples += self._evdev.feed(r.t, *r.payload)
        self._hid.pending_writes.clear()  # a replay has nobody to answer
        return samples

    def set_leds(self, mask: int) -> None:
        self.leds = mask

    def pulse_rumble(self, seconds: float) -> None:
        self.rumble_pulses += 1

    def info(self) -> dict:
        return {"backend": "replay", "file": self.path, "source": self.source,
                "calibration": self.calibration.to_dict()}

    def close(self) -> None:
        self.connected = False
