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

A replayed file is checked line by line as it is read (`read_session`), and any rule broken
is a ValueError naming the file, the line and the rule: times finite, in [0,
MAX_SESSION_SECONDS], never going back within a kind (each kind has one clock); 1 to 22 hex
bytes per report; ev type, code and value in the kernel's ranges (accelerometer values in
-512..511); the calibration header JSON with 3 integer 10-bit counts for zero and one_g and
zero < one_g on every axis. Polls are cut lazily, so memory follows the file's size.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from typing import Any

from granular_env.checks import is_int

from .control import DEFAULT_CTRL_DT, DeviceDisconnected
from .protocol import (
    ABS_RX,
    ABS_RY,
    ABS_RZ,
    DEFAULT_CALIBRATION,
    EV_ABS,
    EVDEV_ACCEL_OFFSET,
    IN_READ_DATA,
    Calibration,
    EvdevDecoder,
    HidSession,
)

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


# What a replayed session may hold (every rejection is a ValueError naming the file, the line
# and the rule; scripts/teleop.py turns it into exit status 2).
MAX_SESSION_SECONDS = 6 * 3600.0  # a session's times lie in [0, 6 h]: longer is no teleop session
MAX_REPORT_BYTES = 22  # the longest report the backends read or write (0x21, report id included)
EV_TYPE_MAX, EV_CODE_MAX = 0x1F, 0x2FF  # linux/input-event-codes.h: EV_MAX, KEY_MAX
EV_VALUE_RANGE = (-(2 ** 31), 2 ** 31 - 1)  # an input_event's value is an __s32
ACCEL_VALUE_RANGE = (-EVDEV_ACCEL_OFFSET, 1023 - EVDEV_ACCEL_OFFSET)  # 10-bit counts - 0x200
COUNT_RANGE = (0, 1023)  # accelerometer counts are 10-bit
RECORD_KINDS = ("in", "out", "ev", "poll")


def _check_int(text: str, name: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{name} must be an integer, got {text!r}") from None
    if not lo <= value <= hi:
        raise ValueError(f"{name} must be in {lo}..{hi}, got {value}")
    return value


def parse_record(text: str) -> Record:
    """One record line (stripped, not a comment); ValueError saying which rule it breaks."""
    fields = text.split()
    if len(fields) < 2:
        raise ValueError("a record is: time kind [fields] (kinds: in, out, ev, poll)")
    try:
        t = float(fields[0])
    except ValueError:
        raise ValueError(f"time must be a number of seconds, got {fields[0]!r}") from None
    if not math.isfinite(t):
        raise ValueError(f"time must be a finite number of seconds, got {fields[0]!r}")
    if not 0.0 <= t <= MAX_SESSION_SECONDS:
        raise ValueError(f"time must be in [0, {MAX_SESSION_SECONDS:g}] s (the longest session), got {t:g}")
    kind = fields[1]
    if kind in ("in", "out"):
        hex_bytes = "".join(fields[2:])
        if not 1 <= len(hex_bytes) // 2 <= MAX_REPORT_BYTES or len(hex_bytes) % 2:
            raise ValueError(f"an {kind} record holds 1..{MAX_REPORT_BYTES} bytes in hex, got {len(fields) - 2} "
                             "field(s)")
        try:
            payload: tuple = (bytes.fromhex(hex_bytes),)
        except ValueError:
            shown = " ".join(fields[2:])
            raise ValueError(f"an {kind} record's bytes must be hex pairs 00..ff, got {shown!r}") from None
    elif kind == "ev":
        if len(fields) != 5:
            raise ValueError("an ev record is: time ev type code value")
        ev_type = _check_int(fields[2], "ev type", 0, EV_TYPE_MAX)
        code = _check_int(fields[3], "ev code", 0, EV_CODE_MAX)
        lo, hi = ACCEL_VALUE_RANGE if (ev_type == EV_ABS and code in (ABS_RX, ABS_RY, ABS_RZ)) else EV_VALUE_RANGE
        payload = (ev_type, code, _check_int(fields[4], "ev value", lo, hi))
    elif kind == "poll":
        if len(fields) != 2:
            raise ValueError("a poll record is: time poll")
        payload = ()
    else:
        raise ValueError(f"unknown record kind {kind!r} (allowed: {', '.join(RECORD_KINDS)})")
    return Record(t, kind, payload)


def parse_calibration_header(text: str) -> Calibration:
    """The '# calibration:' header's JSON; ValueError naming the field and its rule."""
    like = '{"zero": [x, y, z], "one_g": [x, y, z]}'
    try:
        spec = json.loads(text)
    except ValueError as err:
        raise ValueError(f"must be JSON like {like}, got {text!r} ({err})") from None
    if not isinstance(spec, dict) or "zero" not in spec or "one_g" not in spec:
        raise ValueError(f"must be JSON like {like}, got {text!r}")
    counts = {}
    for name in ("zero", "one_g"):
        value = spec[name]
        if not (isinstance(value, list) and len(value) == 3
                and all(is_int(v) for v in value)
                and all(COUNT_RANGE[0] <= v <= COUNT_RANGE[1] for v in value)):
            lo, hi = COUNT_RANGE
            raise ValueError(f"calibration.{name} must be 3 integer 10-bit counts in {lo}..{hi}, got {value!r}")
        counts[name] = tuple(value)
    for axis, z, g in zip("xyz", counts["zero"], counts["one_g"]):
        if not z < g:
            raise ValueError(f"calibration: zero < one_g on every axis, got {axis}: zero {z}, one_g {g}")
    source = spec.get("source", "recorded")
    if not isinstance(source, str):
        raise ValueError(f"calibration.source must be a string, got {source!r}")
    return Calibration(counts["zero"], counts["one_g"], source)


def read_session(path: Any) -> tuple[dict, list[Record]]:
    """(headers, records) of a session file, read line by line (memory follows the file's size);
    ValueError naming the line and the rule for anything malformed: a bad record, a time that
    goes back within its kind (each kind has one clock), a bad source or calibration header."""
    headers: dict = {}
    header_lines: dict = {}
    records: list[Record] = []
    last_t: dict = {}
    with open(path, "rb") as f:  # bytes, decoded line by line: a bad byte is named by its line
        first = f.readline(4096)  # bounded: a file without newlines is not read whole
        if first.decode("utf-8", errors="replace").strip() != FORMAT_LINE:
            raise ValueError(f"{path}: not a Wii Remote session (first line must be {FORMAT_LINE!r})")
        for number, raw in enumerate(f, start=2):
            try:
                text = raw.decode("utf-8").strip()
            except UnicodeDecodeError as err:
                raise ValueError(f"{path}:{number}: not UTF-8 text ({err.reason})") from None
            if not text:
                continue
            if text.startswith("#"):
                key, sep, value = text[1:].partition(":")
                if sep:
                    headers[key.strip()] = value.strip()
                    header_lines[key.strip()] = number
                continue
            try:
                record = parse_record(text)
                previous = last_t.get(record.kind)
                if previous is not None and record.t < previous:
                    raise ValueError(f"times must not go back: {record.t:g} s after a {record.kind} "
                                     f"record at {previous:g} s")
            except ValueError as err:
                shown = text if len(text) <= 80 else text[:77] + "..."
                raise ValueError(f"{path}:{number}: bad record {shown!r}: {err}") from None
            last_t[record.kind] = record.t
            records.append(record)
    source = headers.get("source")
    if source not in SOURCES:
        where = f"{path}:{header_lines['source']}" if "source" in header_lines else str(path)
        raise ValueError(f"{where}: header '# source:' must be one of {SOURCES}, got {source!r}")
    if "calibration" in headers:
        try:
            parse_calibration_header(headers["calibration"])  # checked here; ReplayBackend builds it
        except ValueError as err:
            raise ValueError(f"{path}:{header_lines['calibration']}: header '# calibration:' {err}") from None
    return headers, records


class PollGroups:
    """The records each poll() delivers, found lazily: by the poll markers, or (a file without
    them) by time, every `poll_interval` seconds. Nothing is built per empty poll, so a long
    gap costs no memory."""

    def __init__(self, records: list[Record], poll_interval: float) -> None:
        if not (isinstance(poll_interval, (int, float)) and math.isfinite(poll_interval) and poll_interval > 0):
            raise ValueError(f"poll_interval must be a finite number of seconds > 0, got {poll_interval!r}")
        self.marked = any(r.kind == "poll" for r in records)
        self.records = records
        self.interval = float(poll_interval)
        self._i = 0  # the next record
        self.delivered = 0
        if self.marked:
            self.total = sum(r.kind == "poll" for r in records) + (records[-1].kind != "poll")
        else:
            data = [r for r in records if r.kind != "poll"]
            self.records = sorted(data, key=lambda r: r.t)
            # poll k takes the records with t < (k + 1) * interval, as many polls as reach the last
            self.total = int(self.records[-1].t // self.interval) + 1 if self.records else 0

    def __len__(self) -> int:
        return self.total

    def next(self) -> list[Record]:
        """The next poll's records; IndexError once all were delivered."""
        if self.delivered >= self.total:
            raise IndexError("no more polls")
        group = []
        records = self.records
        if self.marked:
            while self._i < len(records) and records[self._i].kind != "poll":
                group.append(records[self._i])
                self._i += 1
            self._i += 1  # the marker
        else:
            last = self.delivered == self.total - 1  # takes the rest, whatever the rounding of t // interval
            end = (self.delivered + 1) * self.interval
            while self._i < len(records) and (last or records[self._i].t < end):
                group.append(records[self._i])
                self._i += 1
        self.delivered += 1
        return group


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
        calibration = (parse_calibration_header(self.headers["calibration"]) if "calibration" in self.headers
                       else DEFAULT_CALIBRATION)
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
        self._groups = PollGroups(records, poll_interval)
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
        return len(self._groups) - self._groups.delivered

    def poll(self) -> list:
        try:
            group = self._groups.next()
        except IndexError:
            self.connected = False
            raise DeviceDisconnected(f"replay {self.path} ended after {len(self._groups)} polls") from None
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
