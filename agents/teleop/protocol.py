"""The Wii Remote's HID protocol as bytes: input report parsers, calibration, output reports.

Pure functions and one small state machine (`HidSession`), no I/O and no optional
dependency, so the raw-HID backend, the replay backend and the tests share one decoder.

Sources (checked against the Linux kernel's drivers/hid/hid-wiimote-*.c and WiiBrew's
"Wiimote" page):
- Vendor 0x057e, products 0x0306 (RVL-CNT-01) and 0x0330 (RVL-CNT-01-TR, "Wii Remote Plus").
- Every output report's first data byte carries the rumble motor in bit 0.
- 0x10 rumble, 0x11 player LEDs (bits 4-7 = LEDs 1-4), 0x12 data reporting mode
  (`12 TT MM`, TT bit 2 = continuous), 0x15 status request, 0x17 read memory
  (`17 SS AA AA AA NN NN`: SS bit 2 selects control registers, 0 = EEPROM).
- Input 0x20 status (`20 BB BB LF 00 00 VV`: LF bits 4-7 LEDs, bit 1 extension, bit 0 battery
  low; VV battery level). An unrequested status report resets the remote's reporting mode,
  so the host must send 0x12 again or no more data reports arrive.
- Input 0x21 memory data (`21 BB BB SE AA AA D*16`: SE high nibble = size - 1, low nibble =
  error), 0x22 acknowledge, 0x30 buttons, 0x31 buttons + accelerometer (`31 B0 B1 X Y Z`,
  the low bits in the button bytes: x = X<<2 | (B0>>5)&3, y = Y<<2 | (B1>>4)&2,
  z = Z<<2 | (B1>>5)&2, exactly as hid-wiimote-modules.c:wiimod_accel_in_accel).
- Button bits (hid-wiimote-modules.c:wiimod_keys_in_keys): B0 0x01 left, 0x02 right,
  0x04 down, 0x08 up, 0x10 plus; B1 0x01 two, 0x02 one, 0x04 B, 0x08 A, 0x10 minus, 0x80 home.
- Accelerometer calibration in EEPROM at 0x16 (copy at 0x20), 10 bytes: zero-g X, Y, Z high
  bytes, their low bits packed as --XXYYZZ, one-g X, Y, Z, their low bits, one unused byte,
  and a checksum = (sum of the 9 bytes + 0x55) & 0xff.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from granular_env.checks import check_int

VENDOR_ID = 0x057E
PRODUCT_IDS = (0x0306, 0x0330)

OUT_RUMBLE = 0x10
OUT_LEDS = 0x11
OUT_MODE = 0x12
OUT_STATUS_REQUEST = 0x15
OUT_READ_MEMORY = 0x17

IN_STATUS = 0x20
IN_READ_DATA = 0x21
IN_ACK = 0x22
IN_BUTTONS = 0x30
IN_BUTTONS_ACCEL = 0x31

MODE_BUTTONS_ACCEL = 0x31
CONTINUOUS = 0x04
RUMBLE_BIT = 0x01

CALIBRATION_ADDRESS = 0x0016
CALIBRATION_BACKUP_ADDRESS = 0x0020
CALIBRATION_SIZE = 10
CHECKSUM_MAGIC = 0x55

# Bit of each button in the 16-bit word B0 | B1 << 8 (the accelerometer's bits 0x6060 excluded).
BUTTON_BITS = {
    "LEFT": 0x0001,
    "RIGHT": 0x0002,
    "DOWN": 0x0004,
    "UP": 0x0008,
    "PLUS": 0x0010,
    "TWO": 0x0100,
    "ONE": 0x0200,
    "B": 0x0400,
    "A": 0x0800,
    "MINUS": 0x1000,
    "HOME": 0x8000,
}
BUTTON_NAMES = tuple(BUTTON_BITS)

# Length of each input report we read, report id included.
REPORT_LENGTHS = {IN_STATUS: 7, IN_READ_DATA: 22, IN_ACK: 6, IN_BUTTONS: 3, IN_BUTTONS_ACCEL: 6}


class MalformedReportWarning(UserWarning):
    """A report that is too short, of an unknown id, or inconsistent was skipped."""


def decode_buttons(b0: int, b1: int) -> frozenset[str]:
    word = (b0 & 0xFF) | ((b1 & 0xFF) << 8)
    return frozenset(name for name, bit in BUTTON_BITS.items() if word & bit)


def encode_buttons(buttons: Any) -> tuple[int, int]:
    """(B0, B1) with the given button names set and the accelerometer bits clear."""
    word = 0
    for name in buttons:
        if name not in BUTTON_BITS:
            raise ValueError(f"buttons: unknown button {name!r}; allowed: {list(BUTTON_NAMES)}")
        word |= BUTTON_BITS[name]
    return word & 0xFF, word >> 8


def _as_bytes(report, name: str = "report") -> bytes:
    if isinstance(report, (bytes, bytearray, memoryview)):
        return bytes(report)
    try:
        return bytes(report)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be bytes or a sequence of ints in 0..255, got {report!r}") from err


@dataclass(frozen=True)
class AccelReport:
    buttons: frozenset
    raw: tuple[int, int, int]  # 10-bit counts x, y, z


def parse_accel_report(report: Any) -> AccelReport:
    """Decode input report 0x31 (`31 B0 B1 X Y Z`) to buttons and 10-bit accelerometer counts."""
    data = _as_bytes(report)
    if len(data) < REPORT_LENGTHS[IN_BUTTONS_ACCEL] or data[0] != IN_BUTTONS_ACCEL:
        raise ValueError(f"report: expected 6 bytes starting 0x31, got {data.hex(' ')!r}")
    b0, b1, hx, hy, hz = data[1:6]
    x = (hx << 2) | ((b0 >> 5) & 0x3)
    y = (hy << 2) | ((b1 >> 4) & 0x2)
    z = (hz << 2) | ((b1 >> 5) & 0x2)
    return AccelReport(decode_buttons(b0, b1), (x, y, z))


def encode_accel_report(raw: Any, buttons: Any = ()) -> bytes:
    """Input report 0x31 carrying 10-bit counts `raw` (the inverse of `parse_accel_report`).

    The protocol keeps only bit 1 of y's and z's low bits, so odd y and z cannot be encoded.
    """
    x, y, z = (int(v) for v in raw)
    for axis, value in zip("xyz", (x, y, z)):
        if not 0 <= value <= 1023:
            raise ValueError(f"raw.{axis} must be a 10-bit count in 0..1023, got {value}")
    if y & 1 or z & 1:
        raise ValueError(f"raw y and z must be even (report 0x31 drops their bit 0), got y={y}, z={z}")
    b0, b1 = encode_buttons(buttons)
    b0 |= (x & 0x3) << 5
    b1 |= ((y & 0x2) << 4) | ((z & 0x2) << 5)
    return bytes([IN_BUTTONS_ACCEL, b0, b1, x >> 2, y >> 2, z >> 2])


@dataclass(frozen=True)
class Calibration:
    """Accelerometer zero-g and one-g counts per axis (10-bit), as stored in the EEPROM."""

    zero: tuple[int, int, int]
    one_g: tuple[int, int, int]
    source: str = "eeprom"

    def __post_init__(self):
        if len(self.zero) != 3 or len(self.one_g) != 3:
            raise ValueError(f"Calibration needs 3 zero and 3 one_g counts, got {self.zero}, {self.one_g}")
        for z, g in zip(self.zero, self.one_g):
            if g == z:
                raise ValueError(f"Calibration: one_g must differ from zero on every axis, "
                                 f"got {self.zero}, {self.one_g}")

    def to_g(self, raw: Any) -> np.ndarray:
        """Counts -> acceleration in g along the remote's x, y, z axes."""
        raw = np.asarray(raw, dtype=float)
        zero = np.asarray(self.zero, dtype=float)
        return (raw - zero) / (np.asarray(self.one_g, dtype=float) - zero)

    def to_dict(self) -> dict:
        return {"zero": list(self.zero), "one_g": list(self.one_g), "source": self.source}


# Used when the EEPROM cannot be read (evdev: the kernel driver does not expose it). Zero at
# mid-scale and 0x9a << 2 for one g, the values Dolphin's emulated remote reports: about
# 104 counts per g, matching "about 100 counts per g" of the hid-wiimote input device.
DEFAULT_CALIBRATION = Calibration((512, 512, 512), (616, 616, 616), source="default")


def parse_calibration(block: Any) -> Calibration:
    """Decode the 10-byte EEPROM calibration block; ValueError when its checksum is wrong."""
    data = _as_bytes(block, "block")
    if len(data) < CALIBRATION_SIZE:
        raise ValueError(f"block: calibration needs {CALIBRATION_SIZE} bytes, got {len(data)}")
    data = data[:CALIBRATION_SIZE]
    expected = (sum(data[:9]) + CHECKSUM_MAGIC) & 0xFF
    if data[9] != expected:
        raise ValueError(f"block: calibration checksum mismatch (stored 0x{data[9]:02x}, computed 0x{expected:02x})")

    def unpack(high: bytes, low: int) -> tuple[int, int, int]:
        return ((high[0] << 2) | ((low >> 4) & 3), (high[1] << 2) | ((low >> 2) & 3), (high[2] << 2) | (low & 3))

    return Calibration(unpack(data[0:3], data[3]), unpack(data[4:7], data[7]))


def encode_calibration(calibration: Calibration, spare: int = 0x40) -> bytes:
    """The 10-byte EEPROM block for `calibration` (checksum included); `spare` is byte 8."""

    def pack(counts) -> tuple[bytes, int]:
        for v in counts:
            if not 0 <= v <= 1023:
                raise ValueError(f"calibration counts must be in 0..1023, got {counts}")
        high = bytes(v >> 2 for v in counts)
        low = ((counts[0] & 3) << 4) | ((counts[1] & 3) << 2) | (counts[2] & 3)
        return high, low

    zh, zl = pack(calibration.zero)
    gh, gl = pack(calibration.one_g)
    body = zh + bytes([zl]) + gh + bytes([gl, spare & 0xFF])
    return body + bytes([(sum(body) + CHECKSUM_MAGIC) & 0xFF])


# --- output reports ------------------------------------------------------------------------
def _rumble(rumble: bool) -> int:
    return RUMBLE_BIT if rumble else 0


def mode_report(mode: int = MODE_BUTTONS_ACCEL, continuous: bool = True, rumble: bool = False) -> bytes:
    """`12 TT MM`: report `mode` (0x31: buttons + accelerometer), continuously or on change."""
    if mode not in (IN_BUTTONS, IN_BUTTONS_ACCEL):
        raise ValueError(f"mode must be 0x30 or 0x31, got 0x{mode:02x}")
    return bytes([OUT_MODE, (CONTINUOUS if continuous else 0) | _rumble(rumble), mode])


def leds_report(mask: int, rumble: bool = False) -> bytes:
    """`11 LL`: LEDs 1-4 from bits 0-3 of `mask` (sent in the high nibble)."""
    check_int("mask", mask, 0, 0xF, note=" (bit i = LED i+1)")
    return bytes([OUT_LEDS, (int(mask) << 4) | _rumble(rumble)])


def player_leds(slot: int) -> int:
    """LED mask for player `slot` 1..4 (one LED, as the Wii lights it)."""
    if not (isinstance(slot, (int, np.integer)) and 1 <= slot <= 4):
        raise ValueError(f"slot must be a player number in 1..4, got {slot!r}")
    return 1 << (int(slot) - 1)


def rumble_report(on: bool) -> bytes:
    return bytes([OUT_RUMBLE, _rumble(on)])


def status_request(rumble: bool = False) -> bytes:
    return bytes([OUT_STATUS_REQUEST, _rumble(rumble)])


def read_memory_report(address: int, size: int, rumble: bool = False) -> bytes:
    """`17 00 AA AA AA NN NN`: read `size` bytes of EEPROM at `address`."""
    if not 0 <= address <= 0xFFFFFF:
        raise ValueError(f"address must be a 24-bit EEPROM address, got {address!r}")
    if not 1 <= size <= 0xFFFF:
        raise ValueError(f"size must be in 1..65535, got {size!r}")
    return bytes([OUT_READ_MEMORY, _rumble(rumble), (address >> 16) & 0xFF, (address >> 8) & 0xFF, address & 0xFF,
                  size >> 8, size & 0xFF])


def with_rumble(report: bytes, rumble: bool) -> bytes:
    """`report` with its rumble bit set or cleared (every output report carries it)."""
    data = bytearray(report)
    if len(data) >= 2:
        data[1] = (data[1] & ~RUMBLE_BIT) | _rumble(rumble)
    return bytes(data)


# --- the decoder -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Sample:
    """One reading: time (s), acceleration in g (remote axes) or None, buttons held."""

    t: float
    accel: np.ndarray | None
    buttons: frozenset


@dataclass
class HidSession:
    """Decodes a stream of input reports; never raises on bad input.

    Reports that are too short or of an unknown id are skipped and counted (`skipped`) with a
    `MalformedReportWarning` (the first one and then every 100th, to keep a noisy link quiet).
    Output reports the host must send in reply (the mode again after a status report; the
    backup calibration block after a bad checksum) collect in `pending_writes`.
    """

    calibration: Calibration = DEFAULT_CALIBRATION
    mode: bytes = field(default_factory=mode_report)
    buttons: frozenset = frozenset()
    battery: float | None = None  # 0..1
    leds: int = 0
    skipped: int = 0
    calibration_error: str | None = None
    backup_requested: bool = False
    pending_writes: list = field(default_factory=list)

    def skip(self, reason: str) -> None:
        self.skipped += 1
        if self.skipped == 1 or self.skipped % 100 == 0:
            warnings.warn(f"Wii Remote: skipped a report ({reason}); {self.skipped} skipped so far",
                          MalformedReportWarning, stacklevel=3)

    def feed(self, report: Any, t: float) -> list[Sample]:
        try:
            data = _as_bytes(report)
        except TypeError:
            self.skip("not bytes")
            return []
        if not data:
            self.skip("empty")
            return []
        rid = data[0]
        need = REPORT_LENGTHS.get(rid)
        if need is None:
            self.skip(f"unknown report id 0x{rid:02x}")
            return []
        if len(data) < need:
            self.skip(f"report 0x{rid:02x} truncated to {len(data)} of {need} bytes")
            return []
        self.buttons = decode_buttons(data[1], data[2])
        if rid == IN_BUTTONS_ACCEL:
            parsed = parse_accel_report(data)
            return [Sample(float(t), self.calibration.to_g(parsed.raw), parsed.buttons)]
        if rid == IN_STATUS:
            self.leds = data[3] >> 4
            self.battery = data[6] / 255.0
            self.pending_writes.append(self.mode)
        elif rid == IN_READ_DATA:
            self._memory(data)
        return [Sample(float(t), None, self.buttons)]

    def _memory(self, data: bytes) -> None:
        size = (data[3] >> 4) + 1
        error = data[3] & 0x0F
        address = (data[4] << 8) | data[5]
        if address not in (CALIBRATION_ADDRESS, CALIBRATION_BACKUP_ADDRESS):
            return
        if error or size < CALIBRATION_SIZE:
            self.calibration_error = f"read at 0x{address:04x} failed (error {error}, {size} bytes)"
            return
        try:
            self.calibration = parse_calibration(data[6:6 + CALIBRATION_SIZE])
            self.calibration_error = None
        except ValueError as err:
            self.calibration_error = str(err)
            if address == CALIBRATION_ADDRESS:  # Nintendo's own fallback: try the second copy
                self.backup_requested = True
                self.pending_writes.append(read_memory_report(CALIBRATION_BACKUP_ADDRESS, CALIBRATION_SIZE))


# --- Linux input events from the hid-wiimote kernel driver -----------------------------------
# Codes from linux/input-event-codes.h (a stable ABI), so a recorded evdev session replays
# without python-evdev installed. The driver's two devices (hid-wiimote-modules.c):
# "Nintendo Wii Remote" (keys, FF_RUMBLE) and "Nintendo Wii Remote Accelerometer" (ABS_RX,
# ABS_RY, ABS_RZ = raw counts - 0x200, range -500..500, streaming only while it is open).
EV_SYN, EV_KEY, EV_ABS = 0x00, 0x01, 0x03
SYN_REPORT = 0
ABS_RX, ABS_RY, ABS_RZ = 0x03, 0x04, 0x05
EVDEV_KEY_CODES = {
    105: "LEFT",  # KEY_LEFT
    106: "RIGHT",  # KEY_RIGHT
    103: "UP",  # KEY_UP
    108: "DOWN",  # KEY_DOWN
    407: "PLUS",  # KEY_NEXT
    412: "MINUS",  # KEY_PREVIOUS
    257: "ONE",  # BTN_1
    258: "TWO",  # BTN_2
    304: "A",  # BTN_A
    305: "B",  # BTN_B
    316: "HOME",  # BTN_MODE
}
EVDEV_ACCEL_OFFSET = 0x200
REMOTE_DEVICE_NAME = "Nintendo Wii Remote"
ACCEL_DEVICE_NAME = "Nintendo Wii Remote Accelerometer"


@dataclass
class EvdevDecoder:
    """Decodes the merged event streams of the driver's key and accelerometer devices.

    Each SYN_REPORT closes a packet: one Sample with the new acceleration (None when the
    packet held only keys) and the buttons held. Events of other types are ignored.
    """

    calibration: Calibration = DEFAULT_CALIBRATION
    buttons: frozenset = frozenset()
    skipped: int = 0
    _raw: list = field(default_factory=lambda: [EVDEV_ACCEL_OFFSET] * 3)
    _accel_changed: bool = False

    def feed(self, t: float, ev_type: int, code: int, value: int) -> list[Sample]:
        if ev_type == EV_ABS and code in (ABS_RX, ABS_RY, ABS_RZ):
            self._raw[code - ABS_RX] = int(value) + EVDEV_ACCEL_OFFSET
            self._accel_changed = True
        elif ev_type == EV_KEY and code in EVDEV_KEY_CODES:
            name = EVDEV_KEY_CODES[code]
            self.buttons = self.buttons | {name} if value else self.buttons - {name}
        elif ev_type == EV_SYN and code == SYN_REPORT:
            accel = self.calibration.to_g(self._raw) if self._accel_changed else None
            self._accel_changed = False
            return [Sample(float(t), accel, self.buttons)]
        return []

    def feed_event(self, event: Any, t: float | None = None) -> list[Sample]:
        """Feed a python-evdev InputEvent (its own timestamp unless `t` is given)."""
        return self.feed(event.timestamp() if t is None else t, event.type, event.code, event.value)
