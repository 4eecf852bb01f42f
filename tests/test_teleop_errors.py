"""Bad input to the teleop tools: one clear message and exit status 2, no traceback; devices closed."""

from __future__ import annotations

import errno
import os
import re
import subprocess
import sys
import types

import gymnasium as gym
import pytest

import granular_env  # noqa: F401
from agents import record
from agents.teleop import backends
from agents.teleop.backends import EvdevBackend, HidrawBackend, evdev_available
from agents.teleop.control import DeviceDisconnected
from agents.teleop.session import FORMAT_LINE, ReplayBackend
from agents.teleop.wiimote import WiimotePolicy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE = os.path.join(ROOT, "tests", "data", "wiimote_gather_session.txt")
SCRIPTS = os.path.join(ROOT, "scripts")
sys.path.insert(0, SCRIPTS)
import replay_dataset  # noqa: E402
import teleop  # noqa: E402

ACCEL, KEYS = "Nintendo Wii Remote Accelerometer", "Nintendo Wii Remote"


class FakeInputDevice:
    """What python-evdev's InputDevice gives _find: a name, a physical address, close()."""

    def __init__(self, path, name, phys):
        self.path, self.name, self.phys = path, name, phys
        self.closed = False

    def close(self):
        self.closed = True


@pytest.fixture
def input_devices(monkeypatch):
    """Installs fake /dev/input nodes: call it with [(name, phys), ...]; returns the opened devices."""
    def install(specs):
        opened: list[FakeInputDevice] = []
        table = {f"/dev/input/event{k}": spec for k, spec in enumerate(specs)}

        def open_device(path):
            dev = FakeInputDevice(path, *table[path])
            opened.append(dev)
            return dev

        monkeypatch.setattr(backends.glob, "glob", lambda pattern: sorted(table) if pattern.startswith("/dev/input")
                            else [])
        monkeypatch.setattr(backends.os, "access", lambda path, mode: True)
        monkeypatch.setitem(sys.modules, "evdev", types.SimpleNamespace(InputDevice=open_device))
        return opened

    return install


@pytest.fixture
def no_remote(monkeypatch, input_devices):
    """No remote on either backend: no hid-wiimote input devices, an empty hidraw list."""
    input_devices([("AT Translated Set 2 keyboard", "isa0060/serio0/input0")])
    fake_hidraw = types.SimpleNamespace(enumerate=lambda vendor, product: [], device=None)
    monkeypatch.setitem(sys.modules, "hidraw", fake_hidraw)
    monkeypatch.setitem(sys.modules, "hid", fake_hidraw)
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")


# --- evdev_available and _find close what they open ------------------------------------------
def test_evdev_available_closes_every_device_it_opens(input_devices):
    opened = input_devices([("AT Translated Set 2 keyboard", "kbd"), (KEYS, "remote-1"), (ACCEL, "remote-1")])
    assert evdev_available()
    assert [d.name for d in opened] == ["AT Translated Set 2 keyboard", KEYS, ACCEL]
    assert all(d.closed for d in opened), [(d.name, d.closed) for d in opened]


def test_evdev_find_closes_a_lone_key_device_and_other_remotes(input_devices):
    opened = input_devices([(KEYS, "remote-1")])  # the accelerometer device is missing
    assert not evdev_available()
    assert opened and all(d.closed for d in opened)

    opened = input_devices([(KEYS, "remote-2"), (ACCEL, "remote-1"), (KEYS, "remote-1"), (ACCEL, "remote-2")])
    backend = EvdevBackend()
    kept = [(d.name, d.phys) for d in backend.devices]
    assert kept == [(ACCEL, "remote-1"), (KEYS, "remote-1")]
    assert [(d.name, d.phys) for d in opened if d.closed] == [(KEYS, "remote-2"), (ACCEL, "remote-2")]
    backend.close()
    assert all(d.closed for d in opened)


def test_hidraw_handshake_failure_closes_the_device_it_opened(monkeypatch):
    class DeadDevice:
        closed = False

        def write(self, data):
            raise OSError("No such device")

        def close(self):
            self.closed = True

    dead = DeadDevice()
    monkeypatch.setattr(HidrawBackend, "_open", staticmethod(lambda module, path: dead))
    with pytest.raises(DeviceDisconnected, match="Wii Remote write failed: No such device"):
        HidrawBackend()
    assert dead.closed


# --- record.py ---------------------------------------------------------------------------------
def test_dataset_exists_gives_the_clear_missing_minari_error(monkeypatch):
    for name in [n for n in sys.modules if n == "minari" or n.startswith("minari.")] + ["minari"]:
        monkeypatch.setitem(sys.modules, name, None)  # None in sys.modules: importing it fails
    with pytest.raises(ImportError, match=r"recording datasets needs Minari: pip install 'minari>=0\.5' h5py"):
        record.dataset_exists("test/gather/x-v0")


def test_stopping_before_the_first_step_is_nothing_recorded(datasets):
    pytest.importorskip("minari")

    def stop(episode):
        raise KeyboardInterrupt

    env = gym.make("granular_env/Gather-v1")
    with pytest.raises(record.NothingRecorded, match=r"nothing recorded for 'test/gather/none-v0': stopped "
                                                     r"\(interrupted\) before the first step"):
        record.record_episodes(env, WiimotePolicy(ReplayBackend(FIXTURE)), "test/gather/none-v0", episodes=2,
                               before_episode=stop)


# --- the session format -----------------------------------------------------------------------
def test_a_bad_calibration_header_names_the_file(tmp_path):
    path = tmp_path / "s.txt"
    path.write_text(f"{FORMAT_LINE}\n# source: hidraw\n# calibration: {{\"zero\": [1, 2, 3]}}\n0.0 poll\n")
    with pytest.raises(ValueError, match=r"s\.txt:3: header .# calibration:. must be JSON like"):
        ReplayBackend(path)
    path.write_text(f"{FORMAT_LINE}\n# source: hidraw\nnan poll\n")
    with pytest.raises(ValueError, match=r"s\.txt:3: bad record 'nan poll': time must be a finite number"):
        ReplayBackend(path)


# --- scripts/teleop.py --------------------------------------------------------------------------
def test_teleop_cli_headless_auto_without_a_remote_exits_2_without_a_traceback(tmp_path):
    env_vars = dict(os.environ, SDL_VIDEODRIVER="dummy", MINARI_DATASETS_PATH=str(tmp_path))
    done = subprocess.run([sys.executable, os.path.join(SCRIPTS, "teleop.py"), "--headless", "--episodes", "1"],
                          capture_output=True, text=True, env=env_vars, timeout=300)
    if done.returncode == 0:  # pragma: no cover - a machine with a paired remote
        pytest.skip("a Wii Remote is connected here")
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr and "video system not initialized" not in done.stderr
    assert "teleop.py: error: no Wii Remote found" in done.stderr
    assert "--headless needs --device replay:FILE, evdev or hidraw" in done.stderr


def test_teleop_headless_auto_does_not_fall_back_to_the_keyboard(no_remote, capsys):
    assert teleop.main(["--headless", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("teleop.py: error: no Wii Remote found (no hid-wiimote input device; hidraw: no Wii "
                          "Remote (vendor 0x057e, product 0x0306/0x0330) among the hidraw devices); --headless "
                          "needs --device replay:FILE, evdev or hidraw")
    assert "using the keyboard" not in err


@pytest.mark.parametrize("device, first_line", [
    ("evdev", "teleop.py: error: no 'Nintendo Wii Remote Accelerometer' input device: no such device is listed"),
    ("hidraw", "teleop.py: error: no Wii Remote (vendor 0x057e, product 0x0306/0x0330) among the hidraw devices."),
])
def test_teleop_device_without_a_remote_prints_the_pairing_and_udev_fix(no_remote, capsys, device, first_line):
    assert teleop.main(["--headless", "--device", device, "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert err.splitlines()[0].startswith(first_line)
    assert "bluetoothctl" in err and "uaccess" in err and "udevadm" in err and "Traceback" not in err


def test_teleop_replay_file_errors_say_which_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert teleop.main(["--headless", "--device", "replay:nope.txt"]) == 2
    assert capsys.readouterr().err == (f"teleop.py: error: --device replay:nope.txt: no such session file "
                                       f"(not found, relative to {tmp_path})\n")
    (tmp_path / "bad.txt").write_text(f"{FORMAT_LINE}\n# source: evdev\n0.1 ev 3 3\n")
    assert teleop.main(["--headless", "--device", "replay:bad.txt"]) == 2
    assert capsys.readouterr().err == ("teleop.py: error: --device replay:bad.txt: bad.txt:3: bad record "
                                       "'0.1 ev 3 3': an ev record is: time ev type code value\n")


@pytest.mark.parametrize("argv, message", [
    (["--device", "joystick"], "--device must be auto, evdev, hidraw, hid, keyboard or replay:FILE, got 'joystick'"),
    (["--device", "replay:"], "--device replay:FILE needs a file name after 'replay:'"),
    (["--gain", "10"], r"--gain must be in \[0.25, 4.0\], got 10.0"),
    (["--device", "keyboard", "--record-raw", "x.txt"], "--record-raw records a live remote"),
    (["--countdown", "-1"], "--countdown must be a number of seconds >= 0, got -1.0"),
    (["--scale", "0"], "--scale must be >= 1 window pixel per frame pixel, got 0"),
    (["--seed", "-1"], r"--seed must be in 0\.\.18446744073709551611 \(episode i is reset with seed \+ i\), got -1"),
    (["--seed", str(2**64 - 4)], r"--seed must be in 0\.\.18446744073709551611"),  # 5 episodes: the last is 2**64
])
def test_teleop_bad_options_are_argparse_errors(capsys, argv, message):
    with pytest.raises(SystemExit) as exited:
        teleop.parse_args(argv)
    assert exited.value.code == 2
    assert re.search(f"teleop.py: error: {message}", capsys.readouterr().err)


def test_teleop_record_target_is_checked_before_playing(datasets, capsys):
    pytest.importorskip("minari")
    assert teleop.main(["--headless", "--device", f"replay:{FIXTURE}", "--record", "not an id"]) == 2
    assert capsys.readouterr().err.startswith("teleop.py: error: --record: dataset_id 'not an id' is not a Minari id")
    for bad in ("foo", "granular/gather/x"):  # no -v<N>: minari raises a TypeError, named here as a usage error
        assert teleop.main(["--headless", "--device", f"replay:{FIXTURE}", "--record", bad]) == 2
        assert capsys.readouterr().err.startswith(f"teleop.py: error: --record: dataset_id {bad!r} is not a Minari id")
    assert teleop.main(["--headless", "--device", f"replay:{FIXTURE}", "--record", "test/gather/one-v0",
                        "--episodes", "1"]) == 0
    capsys.readouterr()
    assert teleop.main(["--headless", "--device", f"replay:{FIXTURE}", "--record", "test/gather/one-v0"]) == 2
    assert capsys.readouterr().err == (f"teleop.py: error: --record: dataset 'test/gather/one-v0' already exists "
                                       f"in {datasets} (MINARI_DATASETS_PATH); pick a new version or pass "
                                       f"--overwrite\n")

    # scripts/replay_dataset.py on the same dataset: episodes out of range, then an unknown id.
    with pytest.raises(ValueError, match=r"episodes \[1, -1\] out of range: 'test/gather/one-v0' has 1 "
                                         r"episode\(s\), indices 0\.\.0"):
        replay_dataset.replay_dataset("test/gather/one-v0", episodes=[0, 1, -1])
    with pytest.raises(SystemExit) as exited:
        replay_dataset.main(["test/gather/one-v0", "--episodes", "0", "3"])
    assert exited.value.code == 2
    assert capsys.readouterr().err == ("replay_dataset.py: error: episodes [3] out of range: 'test/gather/one-v0' "
                                       "has 1 episode(s), indices 0..0\n")
    assert replay_dataset.main(["test/gather/one-v0", "--episodes", "0"]) == 0
    capsys.readouterr()
    with pytest.raises(SystemExit) as exited:  # replayed nothing, and passed (exit status 0)
        replay_dataset.main(["test/gather/one-v0", "--episodes"])
    assert exited.value.code == 2
    assert capsys.readouterr().err.endswith("replay_dataset.py: error: --episodes needs at least one episode index, "
                                            "like --episodes 0 2 (leave it out to replay all)\n")
    with pytest.raises(ValueError, match=r"episodes must name at least one episode index \(None: every episode\)"):
        replay_dataset.replay_dataset("test/gather/one-v0", episodes=[])


def _teleop_record(dataset_id, *extra):
    return teleop.main(["--headless", "--device", f"replay:{FIXTURE}", "--record", dataset_id, "--episodes", "1",
                        *extra])


def test_ids_the_save_cannot_write_are_refused_before_playing(datasets, capsys, monkeypatch):
    """Each failed only at the save, after the whole session: a name over the 255-byte limit (with
    room for the '.<name>.replaced-<pid>' an overwrite moves the old dataset aside to), a dataset
    inside another's folder (Minari hides it), or an id whose folder is a namespace (overwrite deleted it)."""
    pytest.importorskip("minari")
    monkeypatch.setattr(record.dataset_save, "_exchange", lambda a, b: False)  # overwrites move the old one aside
    for dataset_id, match in [
        ("x" * 300 + "-v0", r"its name 'x{40}\.\.\.' \(303 bytes\) must be at most 237 bytes \(the limit is "
                            r"255 per name; the save also makes '\.<name>\.replaced-<pid>' beside the dataset\)"),
        ("x" * 235 + "-v0", r"its name .* \(238 bytes\) must be at most 237 bytes"),
        ("tt/" + "y" * 256 + "/b-v0", r"its namespace part 'y{40}\.\.\.' \(256 bytes\) must be at most 255 bytes"),
    ]:
        assert _teleop_record(dataset_id) == 2
        err = capsys.readouterr().err
        assert re.match(r"teleop\.py: error: --record: dataset_id .* is too long for the file system: " + match, err)
        assert err.count("\n") == 1
    assert not datasets.exists() or not os.listdir(datasets)  # nothing played, nothing kept
    longest = "x" * 234 + "-v0"  # 237 bytes: saved, then replaced through '.<name>.replaced-<pid>' (255 bytes)
    assert _teleop_record(longest) == 0 and _teleop_record(longest, "--overwrite") == 0
    capsys.readouterr()

    assert _teleop_record("tt/gather/int1-v0") == 0 and _teleop_record("tt/ns-v0/inner-v0") == 0
    capsys.readouterr()
    assert _teleop_record("tt/gather/int1-v0/x-v1") == 2
    assert capsys.readouterr().err == (
        "teleop.py: error: --record: dataset_id 'tt/gather/int1-v0/x-v1' would be stored inside the dataset "
        "'tt/gather/int1-v0' (its namespace 'tt/gather/int1-v0' is that dataset's folder): Minari would not list "
        "it, and deleting that dataset would delete it; pick a namespace that is no dataset\n")
    for extra in ((), ("--overwrite",)):
        assert _teleop_record("tt/ns-v0", *extra) == 2
        assert capsys.readouterr().err == (
            f"teleop.py: error: --record: dataset_id 'tt/ns-v0': '{datasets / 'tt' / 'ns-v0'}' is no dataset's "
            "folder; it holds inner-v0, namespace_metadata.json (a namespace, or other datasets), which the save "
            "would hide or delete; pick another id\n")
    assert record._minari().load_dataset("tt/ns-v0/inner-v0").total_episodes == 1  # not deleted by the overwrite
    assert not (datasets / "tt" / "gather" / "int1-v0" / "x-v1").exists()


@pytest.mark.parametrize("under", ["afile", "afile/datasets", ""])
def test_a_datasets_folder_that_cannot_be_one_is_refused_before_playing(tmp_path, monkeypatch, capsys, under):
    pytest.importorskip("minari")
    (tmp_path / "afile").write_text("kept")
    root = str(tmp_path / under) if under else ""
    monkeypatch.setenv("MINARI_DATASETS_PATH", root)
    assert _teleop_record("test/gather/one-v0") == 2
    expected = ("MINARI_DATASETS_PATH is set but empty: set it to a folder, or unset it (then ~/.minari/datasets)"
                if not under else f"MINARI_DATASETS_PATH '{root}' cannot hold datasets: '{tmp_path / 'afile'}' is "
                "a file, not a folder; set MINARI_DATASETS_PATH to a folder")
    assert capsys.readouterr().err == f"teleop.py: error: {expected}\n"
    assert (tmp_path / "afile").read_text() == "kept" and sorted(os.listdir(tmp_path)) == ["afile"]


def test_replay_dataset_unknown_id_says_where_it_looked(datasets, capsys):
    pytest.importorskip("minari")
    with pytest.raises(SystemExit) as exited:
        replay_dataset.main(["test/gather/missing-v0"])
    assert exited.value.code == 2
    assert capsys.readouterr().err == (f"replay_dataset.py: error: no dataset 'test/gather/missing-v0' in "
                                       f"{datasets} (MINARI_DATASETS_PATH)\n")


def test_teleop_record_raw_never_replaces_or_deletes_a_file_it_did_not_make(no_remote, tmp_path, capsys):
    earlier = tmp_path / "session.txt"
    earlier.write_text("an earlier session\n")
    with pytest.raises(SystemExit) as exited:
        teleop.parse_args(["--device", "hidraw", "--record-raw", str(earlier)])
    assert exited.value.code == 2
    assert f"--record-raw {earlier}: the file exists; pick a new name or pass --overwrite" in capsys.readouterr().err
    for device in ("hidraw", "auto"):  # no remote: FILE stays as it was, even with --overwrite
        argv = ["--headless", "--device", device, "--record-raw", str(earlier), "--overwrite", "--episodes", "1"]
        assert teleop.main(argv) == 2
        assert earlier.read_text() == "an earlier session\n"
    assert teleop.main(["--headless", "--device", "hidraw", "--record-raw", str(tmp_path / "new.txt")]) == 2
    assert os.listdir(tmp_path) == ["session.txt"]  # nor a half-written new one
    capsys.readouterr()

    opened = []  # a remote that opens: the session file is FILE from then on
    args = teleop.parse_args(["--device", "hidraw", "--record-raw", str(tmp_path / "new.txt")])
    assert teleop._with_recorder(args, "hidraw", lambda recorder: opened.append(recorder) or "backend") == "backend"
    opened[0].close()
    assert opened[0].path == str(tmp_path / "new.txt") and sorted(os.listdir(tmp_path)) == ["new.txt", "session.txt"]
    assert (tmp_path / "new.txt").read_text().startswith(FORMAT_LINE)


class OpenedRemote:
    closed = False

    def close(self):
        self.closed = True


@pytest.mark.parametrize("refusal", [errno.EPERM, errno.EOPNOTSUPP], ids=["EPERM", "EOPNOTSUPP"])
def test_record_raw_on_a_file_system_without_hard_links_still_writes_the_session(tmp_path, monkeypatch, capsys,
                                                                                 refusal):
    """The new session file took its name through a hard link (which never replaces a file), and a
    FAT/exFAT stick or a network share has none: link() failed (EPERM), and the remote, just opened,
    was refused with "cannot write it (Operation not permitted)". Now a rename that never replaces."""
    def no_hard_links(src, dst, *args, **kwargs):
        raise OSError(refusal, os.strerror(refusal), src, None, dst)

    monkeypatch.setattr(teleop.os, "link", no_hard_links)
    opened = []
    args = teleop.parse_args(["--device", "hidraw", "--record-raw", str(tmp_path / "new.txt")])
    assert teleop._with_recorder(args, "hidraw", lambda recorder: opened.append(recorder) or "backend") == "backend"
    opened[0].close()
    assert opened[0].path == str(tmp_path / "new.txt") and os.listdir(tmp_path) == ["new.txt"]
    assert (tmp_path / "new.txt").read_text().startswith(FORMAT_LINE)

    remote = OpenedRemote()  # a file of that name made since the check is never replaced, and the remote closed
    args = teleop.parse_args(["--device", "hidraw", "--record-raw", str(tmp_path / "other.txt")])

    def opened_meanwhile(recorder):
        (tmp_path / "other.txt").write_text("another program's\n")
        return remote

    with pytest.raises(teleop.UsageError, match=r"other.txt: the file appeared meanwhile; pick a new name or pass "
                                                r"--overwrite"):
        teleop._with_recorder(args, "hidraw", opened_meanwhile)
    assert (tmp_path / "other.txt").read_text() == "another program's\n" and remote.closed
    assert sorted(os.listdir(tmp_path)) == ["new.txt", "other.txt"]  # no half-written session either


@pytest.mark.parametrize("bad", [dict(seed=-1), dict(seed=1.0), dict(seed=2**64 - 1, episodes=2), dict(player=123),
                                 dict(device=None), dict(device_info=[1]), dict(description=b"x")])
def test_a_refused_argument_creates_nothing_in_the_datasets_folder(datasets, bad):
    """The collector was built before the seed and metadata checks: each refusal left the datasets
    folder and an empty tmpXXXX storage in it behind."""
    class Idle:
        def act(self, obs):
            raise AssertionError("played")

    with pytest.raises((TypeError, ValueError)):
        record.record_episodes(gym.make("granular_env/Gather-v1"), Idle(), "test/gather/refused-v0",
                               **{"episodes": 1, **bad})
    assert not datasets.exists()
