"""Play a pan task by hand (Wii Remote or keyboard) in a live window, optionally recording a Minari dataset.

    python scripts/teleop.py --task gather --device auto --record granular/gather/alice-v0 --player alice
    python scripts/teleop.py --device replay:tests/data/wiimote_gather_session.txt --headless --record ...

--device: auto (evdev if the kernel driver's remote is there, else raw HID, else keyboard),
evdev, hidraw, hid (hidapi over libusb), replay:FILE (a recorded session, see
agents/teleop/session.py) or keyboard. --record-raw FILE writes the live remote's session
(to a new FILE; an existing one only with --overwrite, and only once the remote is open).
Each episode starts after a countdown (the window shows the pan; press A to centre the
remote); Home / Escape ends an episode; closing the window, Ctrl-C, SIGTERM or SIGHUP (a closed
terminal) stops and keeps what was recorded (the dataset appears only once complete; signals during its save, and
after it until the lines saying where it is are out, wait for them and change no exit status; an unexpected error
also saves what was played, then exits 1 with its traceback). Killed outright (SIGKILL, the OOM killer, a power
loss), it keeps every finished episode on disk: granular-recover (scripts/recover.py) saves them.
--headless runs without a window and without pacing (tests, replays), with a progress bar;
there --device auto never falls back to the keyboard. A user error (no remote, a missing file or
library, a dataset id in use) is one message on stderr and exit status 2, no traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import time
import traceback

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from granular_env import ENV_IDS  # noqa: E402

HUD_HEIGHT = 150
SPILL_RUMBLE_STEP = 0.005  # rumble each time another 0.5 % of the rice has spilled
DEVICES = ("auto", "evdev", "hidraw", "hid", "keyboard")
PROG = "teleop.py"
HEADLESS_NEEDS = "--headless needs --device replay:FILE, evdev or hidraw (the keyboard needs the window)"


class UsageError(Exception):
    """A user error (no remote, missing file or library): one message, exit status 2, no traceback."""


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(ENV_IDS), default="gather")
    p.add_argument(
        "--device", default="auto", help="auto | evdev | hidraw | hid | keyboard | replay:FILE (default: auto)"
    )
    p.add_argument("--record", metavar="DATASET_ID", help="save the episodes as this Minari dataset")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing dataset of that id (swapped out only once the new one is saved), "
        "and an existing --record-raw FILE (only once the remote is open)",
    )
    p.add_argument(
        "--record-raw", metavar="FILE", help="write the remote's raw session (evdev/hidraw) to FILE (a new file)"
    )
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i")
    p.add_argument("--player", default=None, help="your name, stored as the dataset's author")
    p.add_argument("--headless", action="store_true", help="no window, no pacing, no countdown")
    p.add_argument("--countdown", type=float, default=3.0, help="seconds before each episode (window only)")
    p.add_argument("--gain", type=float, default=1.0)
    p.add_argument("--invert-pitch", action="store_true", help="if tipping the remote down moves rice towards you")
    p.add_argument("--invert-roll", action="store_true", help="if tilting right moves rice to the left")
    p.add_argument("--scale", type=int, default=2, help="window pixels per frame pixel")
    p.add_argument("--screenshot", metavar="PNG", help="save the window as PNG after --screenshot-step steps")
    p.add_argument("--screenshot-step", type=int, default=60)
    args = p.parse_args(argv)
    from agents.record import max_first_seed
    from agents.teleop.control import GAIN_RANGE

    replay = args.device.startswith("replay:")
    if not (replay or args.device in DEVICES):
        p.error(f"--device must be auto, evdev, hidraw, hid, keyboard or replay:FILE, got {args.device!r}")
    if replay and not args.device.split(":", 1)[1]:
        p.error("--device replay:FILE needs a file name after 'replay:'")
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if not 0 <= args.seed <= max_first_seed(args.episodes):
        p.error(f"--seed must be in 0..{max_first_seed(args.episodes)} (episode i is reset with seed + i), "
                f"got {args.seed}")
    if args.headless and args.device == "keyboard":
        p.error("--device keyboard needs the window (drop --headless)")
    if args.record_raw and (replay or args.device == "keyboard"):
        p.error(f"--record-raw records a live remote (--device auto, evdev, hidraw or hid), not {args.device!r}")
    if args.record_raw and os.path.isdir(args.record_raw):
        p.error(f"--record-raw {args.record_raw}: it is a directory; name the session file to write")
    if args.record_raw and os.path.lexists(args.record_raw) and not args.overwrite:
        p.error(f"--record-raw {args.record_raw}: the file exists; pick a new name or pass --overwrite")
    if not (GAIN_RANGE[0] <= args.gain <= GAIN_RANGE[1]):
        p.error(f"--gain must be in [{GAIN_RANGE[0]}, {GAIN_RANGE[1]}], got {args.gain}")
    if not (args.countdown >= 0 and np.isfinite(args.countdown)):
        p.error(f"--countdown must be a number of seconds >= 0, got {args.countdown}")
    if args.scale < 1:
        p.error(f"--scale must be >= 1 window pixel per frame pixel, got {args.scale}")
    if args.screenshot_step < 1:
        p.error(f"--screenshot-step must be >= 1, got {args.screenshot_step}")
    return args


def open_policy(device: str, env, args):
    """(policy, device name, device info) for a --device value; UsageError when it cannot be opened."""
    from agents.teleop.backends import WiimoteNotFound
    from agents.teleop.control import DeviceDisconnected

    try:
        return _open_policy(device, env, args)
    except (WiimoteNotFound, ImportError) as err:
        raise UsageError(str(err)) from err
    except DeviceDisconnected as err:
        raise UsageError(f"the Wii Remote went away while connecting: {err}") from err


def _open_policy(device: str, env, args):
    from agents.teleop.backends import EvdevBackend, HidrawBackend, WiimoteNotFound, evdev_available
    from agents.teleop.keyboard import KeyboardPolicy
    from agents.teleop.session import ReplayBackend
    from agents.teleop.wiimote import WiimotePolicy

    core = env.unwrapped.core
    limits = {
        "max_tilt": core.sim.sim_params.max_tilt,
        "max_tilt_rate": core.sim.sim_params.max_tilt_rate,
        "ctrl_dt": core.ctrl_dt,
    }
    wiimote_opts = dict(limits, gain=args.gain, invert_pitch=args.invert_pitch, invert_roll=args.invert_roll)
    if device == "auto":
        if evdev_available():
            device = "evdev"
        else:
            try:
                backend = _with_recorder(args, "hidraw", lambda recorder: HidrawBackend(recorder=recorder))
                return WiimotePolicy(backend, **wiimote_opts), "hidraw", backend.info()
            except (ImportError, WiimoteNotFound) as err:
                reason = f"no hid-wiimote input device; hidraw: {str(err).splitlines()[0].rstrip('.')}"
                if args.headless:
                    raise UsageError(f"no Wii Remote found ({reason}); {HEADLESS_NEEDS}") from err
                print(f"no Wii Remote found ({reason}); using the keyboard", file=sys.stderr)
                if args.record_raw:
                    print(f"--record-raw {args.record_raw}: ignored, the keyboard has no raw session", file=sys.stderr)
                device = "keyboard"
    if device.startswith("replay:"):
        path = device.split(":", 1)[1]
        if not os.path.isfile(path):
            where = "" if os.path.isabs(path) else f", relative to {os.getcwd()}"
            raise UsageError(
                f"--device replay:{path}: no such session file "
                f"({'it is a directory' if os.path.isdir(path) else 'not found'}{where})"
            )
        try:
            backend = ReplayBackend(path, poll_interval=core.ctrl_dt)
        except (OSError, ValueError) as err:  # unreadable, not a session, or a malformed line (named)
            raise UsageError(f"--device replay:{path}: {err}") from err
        return WiimotePolicy(backend, **wiimote_opts), backend.name, backend.info()
    if device == "evdev":
        backend = EvdevBackend(recorder=None)
        if args.record_raw:
            try:
                backend.recorder = _open_recorder(args.record_raw, "evdev", calibration=backend.calibration)
            except UsageError:
                backend.close()
                raise
        return WiimotePolicy(backend, **wiimote_opts), "evdev", backend.info()
    if device in ("hidraw", "hid"):
        backend = _with_recorder(args, "hidraw", lambda recorder: HidrawBackend(module=device, recorder=recorder))
        return WiimotePolicy(backend, **wiimote_opts), device, backend.info()
    if device == "keyboard":
        policy = KeyboardPolicy(**limits, gain=args.gain)
        return policy, policy.controls.name, {"backend": "keyboard"}
    raise UsageError(f"--device must be auto, evdev, hidraw, hid, keyboard or replay:FILE, got {device!r}")


def _open_recorder(path, source, shown=None, **kwargs):
    from agents.teleop.session import SessionRecorder

    try:
        return SessionRecorder(path, source, **kwargs)
    except OSError as err:
        raise UsageError(f"--record-raw {shown or path}: cannot write it ({err.strerror or err})") from err


# What link() says on a file system without hard links (FAT/exFAT: EPERM; some network and FUSE ones)
NO_HARD_LINKS = {errno.EPERM, errno.EOPNOTSUPP, getattr(errno, "ENOTSUP", errno.EOPNOTSUPP), errno.ENOSYS}


def _with_recorder(args, source, open_backend):
    """open_backend(recorder) with the --record-raw recorder (None without). The session is
    written to a new file beside FILE that becomes FILE once the backend is open, so a backend
    that fails to open (no remote) leaves FILE as it was and no half-written file behind."""
    if not args.record_raw:
        return open_backend(None)
    path = args.record_raw
    partial = os.path.join(os.path.dirname(path) or ".", f".{os.path.basename(path)}.opening-{os.getpid()}")
    recorder = _open_recorder(partial, source, shown=path)
    backend = None
    try:
        backend = open_backend(recorder)
        if args.overwrite:
            os.replace(partial, path)
        else:
            _name_new_file(partial, path)
    except BaseException as err:
        recorder.close()
        if hasattr(backend, "close"):  # the remote opened, but its session file could not take the name
            backend.close()
        with contextlib.suppress(OSError):
            os.remove(partial)
        if isinstance(err, FileExistsError):
            raise UsageError(f"--record-raw {path}: the file appeared meanwhile; pick a new name or pass "
                             "--overwrite") from err
        if isinstance(err, OSError) and not isinstance(err, FileNotFoundError):
            raise UsageError(f"--record-raw {path}: cannot write it ({err.strerror or err})") from err
        raise
    recorder.path = path
    return backend


def _name_new_file(partial: str, path: str) -> None:
    """Give the written file `partial` the name `path`, never replacing a file made there since
    parse_args checked (FileExistsError): a hard link, or where the file system has none (FAT,
    exFAT, some network ones), a rename that refuses to replace (atomic where the kernel can)."""
    from agents.dataset_save import rename_noreplace

    try:
        os.link(partial, path)
    except OSError as err:
        if err.errno not in NO_HARD_LINKS:
            raise
        rename_noreplace(partial, path)
    else:
        os.remove(partial)


class TeleopWindow:
    """The env's frame scaled up, with a HUD strip below it (pygame)."""

    def __init__(self, frame_shape, scale: int, title: str):
        try:
            import pygame
        except ImportError as err:
            raise UsageError(
                "the teleop window needs pygame: pip install pygame (or pip install "
                "'granular-env[teleop]'); without a window use --headless"
            ) from err

        self.pg = pygame
        pygame.init()
        h, w = frame_shape[:2]
        self.scale = scale
        self.size = (w * scale, h * scale + HUD_HEIGHT)
        try:
            self.screen = pygame.display.set_mode(self.size)
        except pygame.error as err:
            pygame.quit()
            raise UsageError(
                f"cannot open a window ({err}); is there a display (DISPLAY / WAYLAND_DISPLAY)? "
                f"Without one use --headless with --device replay:FILE, evdev or hidraw"
            ) from err
        pygame.display.set_caption(title)
        self.font = pygame.font.Font(None, 22)
        self.big = pygame.font.Font(None, 120)
        self.clock = pygame.time.Clock()

    def check_quit(self) -> None:
        for event in self.pg.event.get(self.pg.QUIT):
            if event.type == self.pg.QUIT:
                raise KeyboardInterrupt

    def draw(self, frame, lines, banner=None) -> None:
        pg = self.pg
        surface = pg.surfarray.make_surface(np.ascontiguousarray(np.transpose(frame, (1, 0, 2))))
        surface = pg.transform.scale(surface, (frame.shape[1] * self.scale, frame.shape[0] * self.scale))
        self.screen.fill((24, 24, 28))
        self.screen.blit(surface, (0, 0))
        y = frame.shape[0] * self.scale + 8
        for line in lines:
            self.screen.blit(self.font.render(line, True, (235, 235, 235)), (10, y))
            y += 20
        if banner is not None:
            text = self.big.render(banner, True, (255, 220, 80))
            self.screen.blit(text, text.get_rect(center=(self.size[0] // 2, frame.shape[0] * self.scale // 2)))
        pg.display.flip()

    def save(self, path) -> None:
        self.pg.image.save(self.screen, path)

    def close(self) -> None:
        self.pg.quit()


def hud_lines(policy, env, episode, episodes, step, episode_return, info) -> list[str]:
    status = policy.status()
    sim = env.unwrapped.sim
    pitch, roll = np.degrees(sim.pose[0])
    battery = status.get("battery")
    remote = ""
    if "remote_pitch_deg" in status:
        remote = f"   remote {status['remote_pitch_deg']:+5.1f} / {status['remote_roll_deg']:+5.1f} deg"
    spilled = 100.0 * info.get("spilled_fraction", 0.0) if info else 0.0
    return [
        f"{status['device']}: {'connected' if status['connected'] else 'DISCONNECTED'}"
        f"   battery {'--' if battery is None else f'{100 * battery:.0f} %'}   gain {status['gain']:.2f}"
        f"{'   CLUTCH' if status.get('clutched') else ''}",
        f"tilt pitch {pitch:+5.1f} deg  roll {roll:+5.1f} deg{remote}",
        f"episode {episode + 1}/{episodes}   step {step}/{env.spec.max_episode_steps if env.spec else '?'}"
        f"   return {episode_return:+.2f}   spilled {spilled:.1f} %"
        f"{'   SUCCESS' if info and info.get('is_success') else ''}   flicks {status.get('flicks', 0)}",
        "remote: A centre, B clutch, Home end, +/- gain, jerk = flick",
        "keys: arrows/WASD tilt, Shift full tilt, Space flick, Esc end",
    ]


def main(argv=None) -> int:
    """Exit status: 0 done, 1 nothing recorded or an error stopped it (what was played is saved),
    2 a user error (one message on stderr), 130 Ctrl-C outside the recording, 143 SIGTERM and
    129 SIGHUP (after saving)."""
    args = parse_args(argv)
    args.saved = None  # the dataset id once it is saved
    args.signals = None  # agents.record.StopSignals: from the save until the lines saying where it is are out
    try:
        return _run(args)
    except UsageError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.saved is not None:  # a Ctrl-C after the save: the dataset is in place
            print(f"{PROG}: interrupted after saving {args.saved!r}", file=sys.stderr)
        else:
            print(f"{PROG}: interrupted before the first episode; nothing recorded", file=sys.stderr)
        return 130
    finally:
        if args.signals is not None:
            args.signals.release()


def check_record_target(args) -> None:
    """Before the window or the remote: the dataset id is valid, Minari is there, and nothing is
    overwritten without --overwrite (the old dataset is deleted only when recording saves)."""
    from agents.datasets import DatasetsRootError
    from agents.record import check_dataset_id, dataset_exists, datasets_root, incomplete_message, incomplete_reason

    try:
        check_dataset_id(args.record, overwrite=True, delete=False)
    except (ImportError, DatasetsRootError) as err:
        raise UsageError(str(err)) from err
    except ValueError as err:
        raise UsageError(f"--record: {err}") from err
    reason = incomplete_reason(args.record)
    if reason is not None and not args.overwrite:
        raise UsageError(f"--record: {incomplete_message(args.record, reason, '--overwrite')}")
    if dataset_exists(args.record) and not args.overwrite:
        raise UsageError(
            f"--record: dataset {args.record!r} already exists in {datasets_root()} "
            "(MINARI_DATASETS_PATH); pick a new version or pass --overwrite"
        )


def _run(args) -> int:
    if args.headless:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    import gymnasium as gym

    import granular_env  # noqa: F401  (registers the ids)
    from agents.record import NothingRecorded, RecordingFailed, StopSignals, record_episodes

    if args.record:
        check_record_target(args)
        from agents.recovery import unsaved_note

        note = unsaved_note(PROG)  # a recording of an earlier run that was killed
        if note is not None:
            print(note, file=sys.stderr)
    windowed = not args.headless or bool(args.screenshot)  # a screenshot draws to a dummy window
    env = gym.make(ENV_IDS[args.task], render_mode="rgb_array" if windowed else None)
    window = policy = None
    state = {"return": 0.0, "spilled": 0.0, "rumbled_at": 0.0, "frame": None, "steps": 0}

    def before_episode(episode):
        state.update({"return": 0.0, "spilled": 0.0, "rumbled_at": 0.0})
        if window is None or args.headless:
            return
        frame = env.render()
        for k in range(int(np.ceil(args.countdown)), 0, -1):
            window.check_quit()
            window.draw(frame, hud_lines(policy, env, episode, args.episodes, 0, 0.0, None), banner=str(k))
            time.sleep(min(1.0, args.countdown))

    def on_step(obs, reward, info, step, episode):
        state["return"] += reward
        state["steps"] += 1
        spilled = info.get("spilled_fraction", 0.0)
        if spilled - state["rumbled_at"] >= SPILL_RUMBLE_STEP:
            state["rumbled_at"] = spilled
            policy.notify_spill()
        if window is not None:
            window.check_quit()
            window.draw(env.render(), hud_lines(policy, env, episode, args.episodes, step, state["return"], info))
            if args.screenshot and state["steps"] == args.screenshot_step:
                window.save(args.screenshot)
            if not args.headless:
                window.clock.tick(env.metadata.get("render_fps", 30))

    try:
        if windowed:
            env.reset(seed=args.seed)
            window = TeleopWindow(env.render().shape, args.scale, f"granular-env teleop: {args.task}")
        policy, device_name, device_info = open_policy(args.device, env, args)
        args.signals = StopSignals(hold_after_save=True)  # a signal after the save waits for the lines below
        try:
            dataset, summary = record_episodes(
                env,
                policy,
                args.record,
                episodes=args.episodes,
                seed=args.seed,
                device=device_name,
                player=args.player,
                device_info=device_info,
                overwrite=args.overwrite,
                description=f"human teleoperation of {ENV_IDS[args.task]} with {device_name}",
                on_step=on_step,
                before_episode=before_episode,
                progress=args.headless,
                signals=args.signals,
            )
        except NothingRecorded as err:
            print(f"{PROG}: {err}", file=sys.stderr)
            return 1
        except RecordingFailed as err:  # a bug or a bad input file: its traceback, and what was saved
            traceback.print_exception(err.__cause__, file=sys.stderr)
            print(f"{PROG}: error: {err}", file=sys.stderr)
            args.saved = err.summary.dataset_id
            return 1
        if dataset is not None:
            args.saved = summary.dataset_id
    finally:
        backend = getattr(policy, "backend", None)
        if hasattr(backend, "close"):
            backend.close()
        if window is not None:
            window.close()
        env.close()
    print(
        f"{summary.episodes} episode(s), ended by {summary.ended_by}"
        f"{': ' + summary.detail if summary.detail else ''}; returns " + ", ".join(f"{r:+.2f}" for r in summary.returns)
    )
    if dataset is not None:
        if summary.dataset_id != args.record:
            print(
                f"{PROG}: {args.record!r} was saved by another recording meanwhile; it is kept, and "
                f"these episodes are saved as {summary.dataset_id!r}",
                file=sys.stderr,
            )
        print(
            f"saved dataset {summary.dataset_id!r}: {dataset.total_episodes} episodes, {dataset.total_steps} steps "
            f"(replay: python scripts/replay_dataset.py {summary.dataset_id})"
        )
    return exit_status(summary)


def exit_status(summary) -> int:
    """Exit as the stop signal would have terminated the process: 143 SIGTERM, 129 SIGHUP; else 0
    (a Ctrl-C too: the dataset was the point)."""
    if summary.ended_by != "interrupted":
        return 0
    return {"SIGTERM": 128 + signal.SIGTERM, "SIGHUP": 128 + signal.SIGHUP}.get(summary.detail, 0)


if __name__ == "__main__":
    sys.exit(main())
