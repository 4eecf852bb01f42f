"""The signals that stop a recording (agents/record.py): SIGINT, SIGTERM and SIGHUP, how a recording's
summary names them, and the terminal a hang-up leaves behind. Re-exported by agents.record."""

from __future__ import annotations

import contextlib
import os
import signal
import stat
import sys
import threading
from collections.abc import Callable

GIVE_UP_SIGNALS = 3  # this many signals before the current step ends abandon the step

# The signals that stop a recording, and how summary.detail names them. SIGHUP is a closed terminal
# or a dropped SSH session: without it the default action kills the process, and the session is lost.
SIGNAL_NAMES = {
    getattr(signal, name): label
    for name, label in (("SIGINT", "Ctrl-C"), ("SIGTERM", "SIGTERM"), ("SIGHUP", "SIGHUP"))
    if hasattr(signal, name)  # Windows has no SIGHUP
}


def stop_detail(received: list[int], default: str = "Ctrl-C") -> str:
    """How summary.detail names a stop: the first of the `received` signals (SIGNAL_NAMES), or
    `default` when none was received."""
    return SIGNAL_NAMES.get(received[0], "a signal") if received else default


def leave_the_terminal(fds: tuple[int, ...] = (1, 2), *, ttys_only: bool = True) -> None:
    """Point `fds` (stdout, stderr) at os.devnull. Once the terminal has hung up, every write to it
    raises OSError (EIO): a progress bar, a log line, a summary or the interpreter's last flush
    would then stop a save, or change the exit status. ttys_only: only those that are a terminal
    (after a SIGHUP, output to a file or a pipe is still read). A terminal is told by its kind of
    file, a character device: once hung up, isatty() is False (tcgetattr fails with EIO)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            if not ttys_only or _is_character_device(fd):
                os.dup2(devnull, fd)
    finally:
        os.close(devnull)


def _is_character_device(fd: int) -> bool:
    try:
        return stat.S_ISCHR(os.fstat(fd).st_mode)
    except OSError:  # a closed fd: nothing to point elsewhere
        return False


class StopRequested(KeyboardInterrupt):
    """A stop asked for by whoever runs the recording (a server stopping on a signal): it ends the
    recording as a Ctrl-C does, and summary.detail is its `detail` ("Ctrl-C", "SIGTERM", "SIGHUP")."""

    def __init__(self, detail: str = "Ctrl-C"):
        super().__init__(detail)
        self.detail = detail


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP while recording (main thread only; elsewhere Python's default
    KeyboardInterrupt is caught instead). The first asks the loop to stop after the current
    step; GIVE_UP_SIGNALS of them before it does raise KeyboardInterrupt (a hung step), once:
    after it, as during the save (`saving`), they are only counted (another raise, before the
    save began, would have lost every episode).

    hold_after_save: once the dataset is saved (`saved`), they stay held past the recording,
    until the caller has said where the dataset is and calls release() (scripts/teleop.py): a
    SIGTERM there killed the process before its "saved dataset" line, a Ctrl-C said "nothing
    recorded". They are counted in `after_save`; GIVE_UP_SIGNALS of them (a hung close) end the
    hold, and the last one then acts as it would have without it.

    on_signal(signum): called by the handler for each signal, for a caller whose main thread does not
    poll stop_requested but waits in an event loop while others record (granular-serve-teleop): it
    wakes that loop. Such a caller's code is never the hung step, so no signal raises there before
    `saved` (a KeyboardInterrupt in the loop would end it before the sessions' saves)."""

    SIGNALS = tuple(SIGNAL_NAMES)

    def __init__(self, *, hold_after_save: bool = False, on_signal: Callable[[int], None] | None = None):
        if on_signal is not None and not callable(on_signal):
            raise TypeError(f"on_signal must be a callable or None, got {type(on_signal).__name__} {on_signal!r}")
        self.received: list[int] = []
        self.saving = on_signal is not None  # no give-up raise where the main thread only waits
        self.hold_after_save, self.saved, self.after_save = hold_after_save, False, 0
        self.on_signal = on_signal
        self._previous: dict = {}

    def _handle(self, signum, frame):
        self.received.append(signum)
        if signum == getattr(signal, "SIGHUP", None):  # the terminal is gone: its writes fail from now on
            leave_the_terminal()
        if self.on_signal is not None:
            self.on_signal(signum)
        if self.saved:
            self.after_save += 1
            if self.after_save >= GIVE_UP_SIGNALS:
                self.release()
                signal.raise_signal(signum)  # to the handler from before the recording
        elif not self.saving and len(self.received) >= GIVE_UP_SIGNALS:
            self.saving = True  # the play is given up: what comes next is the save
            raise KeyboardInterrupt

    @property
    def stop_requested(self) -> bool:
        return bool(self.received)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc):
        if not (self.hold_after_save and self.saved):
            self.release()
        return False

    def release(self) -> None:
        """Give the signals back to the handlers they had before (again: nothing), once what was
        written to stdout and stderr meanwhile is out (a signal's default action does not flush)."""
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):  # a closed pipe, a hung-up terminal: nothing more to say
                stream.flush()
        previous, self._previous = self._previous, {}
        for sig, handler in previous.items():
            signal.signal(sig, handler)
