"""The live Wii Remote backends behind one small interface, and `open_backend(spec)`.

Interface (what `WiimotePolicy` uses; `session.ReplayBackend` has it too):
    poll() -> list[Sample]     every reading since the last call (raises DeviceDisconnected)
    set_leds(mask)             player LEDs, bit i = LED i+1 (a no-op where the backend can't)
    pulse_rumble(seconds)      a short buzz (likewise)
    name, connected, battery (0..1 or None), calibration, skipped, info(), close()

- `EvdevBackend`: the Linux hid-wiimote kernel driver's input devices, through python-evdev
  (`pip install evdev-binary`). The driver does not expose the EEPROM calibration, so a
  default one (about 104 counts per g) is used unless one is given.
- `HidrawBackend`: raw HID through cython-hidapi (`pip install hidapi`): module `hidraw`
  (Linux hidraw, sees Bluetooth remotes) or `hid` (libusb). Reads the EEPROM calibration,
  sets mode 0x31 and re-sends it after every status report.
Both write what they read and write to a `SessionRecorder` when given one (`--record-raw`).
Optional libraries are imported only when a backend is opened.
"""

from __future__ import annotations

import glob
import os
import time
from typing import Any

from .control import DeviceDisconnected
from .protocol import (
    ACCEL_DEVICE_NAME,
    CALIBRATION_ADDRESS,
    CALIBRATION_SIZE,
    DEFAULT_CALIBRATION,
    IN_READ_DATA,
    PRODUCT_IDS,
    REMOTE_DEVICE_NAME,
    VENDOR_ID,
    Calibration,
    EvdevDecoder,
    HidSession,
    leds_report,
    player_leds,
    read_memory_report,
    rumble_report,
    status_request,
    with_rumble,
)
from .session import SessionRecorder, session_time

EVDEV_PERMISSION_FIX = (
    "To read the remote without root, let your user open its input devices: either\n"
    "  sudo usermod -aG input $USER   (then log out and in), or a udev rule\n"
    '  /etc/udev/rules.d/70-wiimote.rules:  SUBSYSTEM=="input", ATTRS{name}=="Nintendo Wii Remote*", TAG+="uaccess"\n'
    "  then: sudo udevadm control --reload && sudo udevadm trigger (or reconnect the remote)."
)
HIDRAW_PERMISSION_FIX = (
    "To open the remote's hidraw node without root, add a udev rule\n"
    '  /etc/udev/rules.d/70-wiimote-hidraw.rules:  SUBSYSTEM=="hidraw", KERNELS=="0005:057E:0306.*", TAG+="uaccess"\n'
    '                                            SUBSYSTEM=="hidraw", KERNELS=="0005:057E:0330.*", TAG+="uaccess"\n'
    "  then: sudo udevadm control --reload && sudo udevadm trigger (or reconnect the remote)."
)
PAIRING_HINT = (
    "Pair and connect the remote first: bluetoothctl, then `scan on`, press the red SYNC button\n"
    "under the battery cover, `pair <MAC>`, `trust <MAC>`, `connect <MAC>` (see README, Wii Remote)."
)


class WiimoteNotFound(RuntimeError):
    """No usable remote (not paired, driver missing, or no permission): the message says which fix."""


def _missing_library(package: str, module: str, err: Exception) -> ImportError:
    return ImportError(f"the {module!r} module is needed for this backend: pip install {package} "
                       f"(or pip install 'granular-env[teleop]'); import failed with: {err}")


class WiimoteBackend:
    """Shared parts: rumble pulses timed by a clock, the recorder, session time."""

    name = "wiimote"

    def __init__(self, recorder: SessionRecorder | None = None, clock: Any = time.monotonic) -> None:
        self.recorder = recorder
        self.clock = clock
        self.connected = True
        self._origin = clock()
        self._rumble_on = False
        self._rumble_off_at: float | None = None

    def now(self) -> float:
        return session_time(self.clock() - self._origin)

    def pulse_rumble(self, seconds: float) -> None:
        self._rumble_off_at = self.clock() + float(seconds)
        if not self._rumble_on:
            self._rumble_on = True
            self.set_rumble(True)

    def _service_rumble(self) -> None:
        if self._rumble_on and self._rumble_off_at is not None and self.clock() >= self._rumble_off_at:
            self._rumble_on = False
            self._rumble_off_at = None
            self.set_rumble(False)

    def set_rumble(self, on: bool) -> None:  # pragma: no cover - overridden
        pass

    def set_leds(self, mask: int) -> None:  # pragma: no cover - overridden
        pass

    def _record_poll(self) -> None:
        if self.recorder is not None:
            self.recorder.poll(self.now())

    def close(self) -> None:
        self.connected = False
        if self.recorder is not None:
            self.recorder.close()


class HidrawBackend(WiimoteBackend):
    """Raw HID. `device`: an opened hidapi-like object (read(n, timeout_ms), write(bytes)), or
    None to find and open the first remote with `module` ("hidraw" or "hid")."""

    name = "hidraw"

    def __init__(self, device: Any = None, *, module: str = "hidraw", path: Any = None, player: int = 1,
                 recorder: SessionRecorder | None = None, clock: Any = time.monotonic,
                 handshake_timeout: float = 1.0) -> None:
        super().__init__(recorder, clock)
        if module not in ("hidraw", "hid"):
            raise ValueError(f"module must be 'hidraw' or 'hid', got {module!r}")
        self.device = device if device is not None else self._open(module, path)
        self.session = HidSession()
        self.writes: list[bytes] = []
        self._backlog: list = []
        try:
            self._handshake(player, handshake_timeout)
        except BaseException:
            if device is None:  # we opened it: do not leave it open behind the error
                try:
                    self.device.close()
                except (OSError, ValueError):
                    pass
            raise

    @staticmethod
    def _open(module: str, path):
        try:
            hidlib = __import__(module)
        except ImportError as err:
            raise _missing_library("hidapi", module, err) from err
        if path is None:
            found = [d for pid in PRODUCT_IDS for d in hidlib.enumerate(VENDOR_ID, pid)]
            if not found:
                raise WiimoteNotFound(
                    f"no Wii Remote (vendor 0x{VENDOR_ID:04x}, product 0x0306/0x0330) among the {module} devices.\n"
                    f"{PAIRING_HINT}\nIf it is connected but not listed, it may be a permission problem:\n"
                    f"{HIDRAW_PERMISSION_FIX}")
            path = found[0]["path"]
        device = hidlib.device()
        try:
            device.open_path(path if isinstance(path, bytes) else os.fsencode(path))
        except OSError as err:
            raise WiimoteNotFound(f"cannot open the Wii Remote at {path!r} ({err}).\n{HIDRAW_PERMISSION_FIX}") from err
        return device

    # --- I/O ---------------------------------------------------------------------------------
    def write(self, report: bytes) -> None:
        data = with_rumble(report, self._rumble_on)
        self.writes.append(data)
        if self.recorder is not None:
            self.recorder.output_report(self.now(), data)
        try:
            self.device.write(data)
        except (OSError, ValueError) as err:
            self.connected = False
            raise DeviceDisconnected(f"Wii Remote write failed: {err}") from err

    def _read(self, timeout_ms: int):
        try:
            data = self.device.read(22, timeout_ms)
        except (OSError, ValueError) as err:
            self.connected = False
            raise DeviceDisconnected(f"Wii Remote read failed (disconnected?): {err}") from err
        return bytes(data) if data else None

    def _feed(self, data: bytes) -> list:
        t = self.now()
        if self.recorder is not None:
            self.recorder.input_report(t, data)
        samples = self.session.feed(data, t)
        while self.session.pending_writes:
            self.write(self.session.pending_writes.pop(0))
        return samples

    def _handshake(self, player: int, timeout: float) -> None:
        """LEDs, then the EEPROM calibration (and its backup copy if the first fails its
        checksum), then mode 0x31, then a status request for the battery level (whose reply
        makes the session send the mode once more, as the protocol requires)."""
        self.write(leds_report(player_leds(player)))
        self.write(read_memory_report(CALIBRATION_ADDRESS, CALIBRATION_SIZE))
        deadline = self.clock() + timeout
        replies = 0
        while replies < 2 and self.session.calibration.source == "default" and self.clock() < deadline:
            data = self._read(timeout_ms=20)
            if data is None:
                continue
            self._backlog += self._feed(data)
            if data[0] == IN_READ_DATA:
                replies += 1
                if self.session.calibration_error is None or not self.session.backup_requested:
                    break
        self.calibration_note = self.session.calibration_error or (
            "no calibration reply; using defaults" if self.session.calibration.source == "default" else "")
        self.write(self.session.mode)
        self.write(status_request())

    def poll(self) -> list:
        self._service_rumble()
        samples, self._backlog = self._backlog, []
        while True:
            data = self._read(timeout_ms=0)
            if data is None:
                break
            samples += self._feed(data)
        self._record_poll()
        return samples

    # --- outputs ------------------------------------------------------------------------------
    def set_leds(self, mask: int) -> None:
        self.write(leds_report(mask))

    def set_rumble(self, on: bool) -> None:
        self.write(rumble_report(on))

    @property
    def calibration(self) -> Calibration:
        return self.session.calibration

    @property
    def battery(self) -> float | None:
        return self.session.battery

    @property
    def skipped(self) -> int:
        return self.session.skipped

    def info(self) -> dict:
        return {"backend": "hidraw", "calibration": self.calibration.to_dict()}

    def close(self) -> None:
        try:
            if self._rumble_on:
                self.set_rumble(False)
            self.device.close()
        except (OSError, ValueError, DeviceDisconnected):
            pass
        super().close()


class EvdevBackend(WiimoteBackend):
    """The hid-wiimote driver's devices. `devices`: opened evdev-like objects (a `.name`, and
    `.read()` yielding InputEvents and raising BlockingIOError when empty), or None to find them."""

    name = "evdev"

    def __init__(self, devices: Any = None, *, calibration: Calibration | None = None,
                 recorder: SessionRecorder | None = None, clock: Any = time.monotonic) -> None:
        super().__init__(recorder, clock)
        self.devices = list(devices) if devices is not None else self._find()
        names = [getattr(d, "name", "?") for d in self.devices]
        if ACCEL_DEVICE_NAME not in names:
            raise WiimoteNotFound(f"no {ACCEL_DEVICE_NAME!r} input device among {names}.\n{PAIRING_HINT}\n"
                                  f"{EVDEV_PERMISSION_FIX}")
        self.decoder = EvdevDecoder(calibration=calibration or DEFAULT_CALIBRATION)
        self._event_origin: float | None = None
        self._effect_id = None
        self.battery = self._read_battery()

    @staticmethod
    def _find():
        try:
            import evdev
        except ImportError as err:
            raise _missing_library("evdev-binary", "evdev", err) from err
        paths = sorted(glob.glob("/dev/input/event*"))
        unreadable = [p for p in paths if not os.access(p, os.R_OK)]
        devices = []
        for path in paths:
            if path in unreadable:
                continue
            try:
                dev = evdev.InputDevice(path)
            except OSError:
                continue
            if dev.name in (REMOTE_DEVICE_NAME, ACCEL_DEVICE_NAME):
                devices.append(dev)
            else:
                dev.close()
        if not any(d.name == ACCEL_DEVICE_NAME for d in devices):
            _close_all(devices)  # a key device without its accelerometer is no use
            detail = (f"{len(unreadable)} of {len(paths)} /dev/input/event* nodes are not readable by you, so the "
                      "remote may be among them." if unreadable else "no such device is listed by the kernel "
                      "(is the hid_wiimote module loaded? `lsmod | grep hid_wiimote`).")
            raise WiimoteNotFound(f"no {ACCEL_DEVICE_NAME!r} input device: {detail}\n{PAIRING_HINT}\n"
                                  f"{EVDEV_PERMISSION_FIX}")
        # One remote: keep the accelerometer and the key device that share its physical address.
        accel = next(d for d in devices if d.name == ACCEL_DEVICE_NAME)
        keys = [d for d in devices if d.name == REMOTE_DEVICE_NAME and getattr(d, "phys", None) == accel.phys]
        chosen = [accel] + (keys[:1] or [d for d in devices if d.name == REMOTE_DEVICE_NAME][:1])
        _close_all([d for d in devices if not any(d is c for c in chosen)])  # another remote's devices
        return chosen

    def _sysfs_hid_dir(self, dev) -> str | None:
        path = getattr(dev, "path", None)
        if not isinstance(path, str) or not path.startswith("/dev/input/"):
            return None
        hid_dir = os.path.realpath(f"/sys/class/input/{os.path.basename(path)}/device/device")
        return hid_dir if os.path.isdir(hid_dir) else None

    def _read_battery(self):
        for dev in self.devices:
            hid_dir = self._sysfs_hid_dir(dev)
            for cap in glob.glob(f"{hid_dir}/power_supply/wiimote_battery_*/capacity") if hid_dir else []:
                try:
                    with open(cap) as f:
                        return int(f.read().strip()) / 100.0
                except (OSError, ValueError):
                    return None
        return None

    @property
    def calibration(self) -> Calibration:
        return self.decoder.calibration

    @property
    def skipped(self) -> int:
        return self.decoder.skipped

    def poll(self) -> list:
        self._service_rumble()
        events: list = []
        for order, dev in enumerate(self.devices):
            try:
                for event in dev.read():
                    events.append((event.timestamp(), order, len(events), event))
            except BlockingIOError:
                pass
            except OSError as err:
                self.connected = False
                name = getattr(dev, "name", "?")
                raise DeviceDisconnected(f"Wii Remote input device {name} went away: {err}") from err
        events.sort(key=lambda item: item[:3])
        samples = []
        for stamp, _, _, event in events:
            if self._event_origin is None:
                self._event_origin = stamp
            t = session_time(stamp - self._event_origin)
            if self.recorder is not None:
                self.recorder.event(t, event.type, event.code, event.value)
            samples += self.decoder.feed(t, event.type, event.code, event.value)
        self._record_poll()
        return samples

    def set_leds(self, mask: int) -> None:
        """The driver's LEDs are /sys/class/leds/<hid>:blue:p0..3; writable only with a udev rule."""
        for dev in self.devices:
            hid_dir = self._sysfs_hid_dir(dev)
            for k in range(4) if hid_dir else ():
                for brightness in glob.glob(f"{hid_dir}/leds/*:blue:p{k}/brightness"):
                    try:
                        with open(brightness, "w") as f:
                            f.write("1" if mask & (1 << k) else "0")
                    except OSError:
                        return

    def set_rumble(self, on: bool) -> None:
        keys = next((d for d in self.devices if getattr(d, "name", "") == REMOTE_DEVICE_NAME), None)
        if keys is None or not hasattr(keys, "upload_effect"):
            return
        try:
            from evdev import ecodes, ff

            if self._effect_id is None:
                effect = ff.Effect(ecodes.FF_RUMBLE, -1, 0, ff.Trigger(0, 0), ff.Replay(1000, 0),
                                   ff.EffectType(ff_rumble_effect=ff.Rumble(strong_magnitude=0xC000)))
                self._effect_id = keys.upload_effect(effect)
            keys.write(ecodes.EV_FF, self._effect_id, 1 if on else 0)
        except OSError:
            pass  # opened read-only: no rumble

    def info(self) -> dict:
        return {"backend": "evdev", "devices": [getattr(d, "name", "?") for d in self.devices],
                "calibration": self.calibration.to_dict()}

    def close(self) -> None:
        _close_all(self.devices)
        super().close()


def _close_all(devices) -> None:
    for dev in devices:
        try:
            dev.close()
        except (OSError, AttributeError):
            pass


def evdev_available() -> bool:
    """Whether a readable hid-wiimote accelerometer device exists (for --device auto).
    Closes every device it opened, so the backend opened next finds them free."""
    try:
        devices = EvdevBackend._find()
    except (ImportError, WiimoteNotFound):
        return False
    _close_all(devices)
    return True
