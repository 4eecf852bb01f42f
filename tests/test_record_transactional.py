"""Recording is transactional: signals, a second signal during the save, an exception mid-episode
and --overwrite never lose a finished episode nor the old dataset."""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import gymnasium as gym
import numpy as np
import pytest

import granular_env  # noqa: F401
from agents import dataset_save, record
from agents.record import NothingRecorded, RecordingFailed, episode_seeds, record_episodes, recording_metadata
from agents.teleop.session import ReplayBackend
from agents.teleop.web.recording import DatasetNames
from agents.teleop.wiimote import WiimotePolicy

minari = pytest.importorskip("minari")
from minari.dataset.minari_storage import MinariStorage  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE = os.path.join(ROOT, "tests", "data", "wiimote_gather_session.txt")
SCRIPTS = os.path.join(ROOT, "scripts")
sys.path.insert(0, SCRIPTS)
from replay_dataset import main as replay_main  # noqa: E402
from replay_dataset import replay_dataset  # noqa: E402
from teleop import exit_status as teleop_exit_status  # noqa: E402


def fixture_policy():
    return WiimotePolicy(ReplayBackend(FIXTURE))


def assert_replays(dataset_id, lengths):
    dataset = minari.load_dataset(dataset_id)
    assert [len(e.actions) for e in dataset.iterate_episodes()] == lengths
    results = replay_dataset(dataset_id)
    assert [match for *_, match in results] == [True] * len(lengths)
    for _, stored, replayed, _ in results:
        np.testing.assert_array_equal(stored, replayed)
    return dataset


def leftovers(root):
    """Hidden staging or swapped-out folders left in the datasets root (there must be none)."""
    found = []
    for folder, dirs, _ in os.walk(root):
        found += [os.path.join(folder, d) for d in dirs if d.startswith(".")]
    return found


def test_sigint_stops_after_the_step_and_keeps_every_episode(datasets):
    def interrupt(obs, reward, info, step, episode):
        if episode == 1 and step == 10:
            os.kill(os.getpid(), signal.SIGINT)  # a real Ctrl-C, handled by the recorder

    env = gym.make("granular_env/Gather-v1")
    previous = signal.getsignal(signal.SIGINT)
    dataset, summary = record_episodes(env, fixture_policy(), "test/gather/sigint-v0", episodes=4, seed=3,
                                       on_step=interrupt)
    assert signal.getsignal(signal.SIGINT) is previous  # the recorder's handler is gone again
    assert (summary.ended_by, summary.detail, summary.lengths) == ("interrupted", "Ctrl-C", [40, 10])
    assert episode_seeds(dataset) == [3, 4]
    episodes = list(dataset.iterate_episodes())
    assert episodes[1].truncations[-1] and not episodes[1].terminations.any()
    assert recording_metadata(dataset)["ended_by"] == "interrupted"
    assert_replays("test/gather/sigint-v0", [40, 10])
    assert leftovers(datasets) == []


@pytest.mark.parametrize("sig, label", [(signal.SIGTERM, "SIGTERM"), (signal.SIGHUP, "SIGHUP"),
                                        (signal.SIGINT, "Ctrl-C")])
def test_three_signals_in_one_step_are_named_as_received(datasets, sig, label):
    """The third signal before the step ends gives up on the step (KeyboardInterrupt): three SIGTERMs
    were recorded as "Ctrl-C", so scripts/teleop.py exited 0 instead of 143."""
    def burst(obs, reward, info, step, episode):
        if episode == 1 and step == 10:
            for _ in range(3):
                os.kill(os.getpid(), sig)

    env = gym.make("granular_env/Gather-v1")
    dataset, summary = record_episodes(env, fixture_policy(), "test/gather/burst-v0", episodes=3, on_step=burst)
    assert (summary.ended_by, summary.detail, summary.lengths, summary.signals) == ("interrupted", label, [40, 10], 3)
    assert recording_metadata(dataset)["detail"] == label
    assert teleop_exit_status(summary) == {"SIGTERM": 143, "SIGHUP": 129, "Ctrl-C": 0}[label]


def test_a_fourth_signal_just_after_the_third_gave_up_the_step_still_saves(datasets, monkeypatch):
    """The third signal abandons the step (KeyboardInterrupt); a fourth that came before the save
    began (a key held down, a script's kill loop) raised again, out of record_episodes: every
    episode was lost, the finished ones too. Here it lands as the recorder names the stop."""
    named = record.stop_detail

    def a_fourth_meanwhile(received, default="Ctrl-C"):
        os.kill(os.getpid(), signal.SIGINT)
        return named(received, default)

    def burst(obs, reward, info, step, episode):
        if episode == 1 and step == 10:
            for _ in range(3):
                os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(record, "stop_detail", a_fourth_meanwhile)
    env = gym.make("granular_env/Gather-v1")
    dataset, summary = record_episodes(env, fixture_policy(), "test/gather/fourth-v0", episodes=3, on_step=burst)
    assert (summary.ended_by, summary.detail, summary.signals) == ("interrupted", "Ctrl-C", 4)
    assert_replays("test/gather/fourth-v0", [40, 10])
    assert leftovers(datasets) == []


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.2])
def test_a_second_sigint_during_the_save_is_held_until_it_is_done(datasets, monkeypatch, delay):
    move_in = dataset_save._move_in

    def slow_move_in(staged, dataset_id):  # the save lasts >= 0.3 s, so the second signal lands inside it
        time.sleep(0.3)
        return move_in(staged, dataset_id)

    monkeypatch.setattr(dataset_save, "_move_in", slow_move_in)

    def interrupt(obs, reward, info, step, episode):
        if episode == 2 and step == 5:
            os.kill(os.getpid(), signal.SIGINT)
            threading.Timer(delay, os.kill, (os.getpid(), signal.SIGINT)).start()

    env = gym.make("granular_env/Gather-v1")
    dataset, summary = record_episodes(env, fixture_policy(), "test/gather/twice-v0", episodes=5, on_step=interrupt)
    assert summary.ended_by == "interrupted" and summary.signals == 2
    assert summary.signals_during_save == (1 if delay > 0 else summary.signals_during_save)  # 0 ms: either
    assert dataset.total_episodes == 3
    assert_replays("test/gather/twice-v0", [40, 40, 5])
    assert leftovers(datasets) == []


@pytest.mark.parametrize("when", ["before", "after"])
def test_three_sigints_as_minari_stores_an_episode_keep_it_once_in_the_summary_too(datasets, monkeypatch, when):
    """The third signal raises inside collector.step, as Minari writes the finished episode 2 (before:
    it is still in the buffer; after: already stored, the buffer not yet reset). Either way it is kept,
    once, and the summary and the "recording" entry list it: it was dropped from both, or from storage too."""
    from minari.dataset._storages import hdf5_storage

    update = hdf5_storage.HDF5Storage.update_episodes
    calls = []

    def interrupted_update(self, episodes):
        calls.append(len(calls))
        if len(calls) == 2 and when == "before":
            for _ in range(3):
                os.kill(os.getpid(), signal.SIGINT)
        update(self, episodes)
        if len(calls) == 2 and when == "after":
            for _ in range(3):
                os.kill(os.getpid(), signal.SIGINT)

    env = gym.make("granular_env/Gather-v1")
    with monkeypatch.context() as patched:
        patched.setattr(hdf5_storage.HDF5Storage, "update_episodes", interrupted_update)
        dataset, summary = record_episodes(env, fixture_policy(), "test/gather/late-v0", episodes=3, seed=5)
    assert (summary.ended_by, summary.lengths, summary.seeds) == ("interrupted", [40, 40], [5, 6])
    stored = [sum(float(r) for r in e.rewards) for e in dataset.iterate_episodes()]
    assert summary.returns == stored
    meta = recording_metadata(dataset)
    assert (meta["seeds"], meta["returns"]) == (summary.seeds, summary.returns)
    assert episode_seeds(dataset) == [5, 6]
    assert_replays("test/gather/late-v0", [40, 40])
    assert leftovers(datasets) == []


class FailingPolicy:
    """The fixture's remote, raising at one step of one episode (a bad record, a bug)."""

    def __init__(self, episode: int, step: int):
        self.inner = fixture_policy()
        self.episode, self.step = episode, step
        self.episodes_started, self.steps = -1, 0

    @property
    def end_requested(self):
        return self.inner.end_requested

    def reset(self):
        self.inner.reset()
        self.episodes_started += 1
        self.steps = 0

    def act(self, obs):
        self.steps += 1
        if (self.episodes_started, self.steps) == (self.episode, self.step):
            raise OverflowError("int too large to convert to float")
        return self.inner.act(obs)


def test_an_exception_in_episode_3_keeps_episodes_1_and_2_and_the_steps_of_3(datasets):
    env = gym.make("granular_env/Gather-v1")
    with pytest.raises(RecordingFailed, match=r"OverflowError: int too large.*3 episode\(s\) played were saved") as err:
        record_episodes(env, FailingPolicy(episode=2, step=7), "test/gather/boom-v0", episodes=5)
    assert isinstance(err.value.__cause__, OverflowError)
    assert err.value.summary.ended_by == "error" and err.value.summary.lengths == [40, 40, 6]
    assert err.value.dataset.total_episodes == 3
    dataset = assert_replays("test/gather/boom-v0", [40, 40, 6])
    assert recording_metadata(dataset)["detail"] == "OverflowError: int too large to convert to float"
    assert leftovers(datasets) == []


def test_an_exception_in_the_first_step_is_nothing_recorded_and_names_the_cause(datasets):
    env = gym.make("granular_env/Gather-v1")
    with pytest.raises(NothingRecorded, match=r"stopped \(error: OverflowError: int too large"):
        record_episodes(env, FailingPolicy(episode=0, step=1), "test/gather/early-v0", episodes=2)
    assert not record.dataset_exists("test/gather/early-v0")


def test_overwrite_swaps_the_old_dataset_out_only_when_the_new_one_is_saved(datasets, monkeypatch):
    env = gym.make("granular_env/Gather-v1")
    record_episodes(env, fixture_policy(), "test/gather/keep-v0", episodes=1)
    old_actions = next(minari.load_dataset("test/gather/keep-v0").iterate_episodes()).actions

    def stop(episode):
        raise KeyboardInterrupt

    with pytest.raises(NothingRecorded):
        record_episodes(env, fixture_policy(), "test/gather/keep-v0", episodes=2, overwrite=True, before_episode=stop)
    kept = minari.load_dataset("test/gather/keep-v0")
    np.testing.assert_array_equal(next(kept.iterate_episodes()).actions, old_actions)

    def failing_save(*args, **kwargs):
        raise OSError("disk full")

    with monkeypatch.context() as patch, pytest.raises(OSError, match="disk full") as failed:
        patch.setattr(minari.DataCollector, "_save_to_disk", failing_save)
        record_episodes(env, fixture_policy(), "test/gather/keep-v0", episodes=1, overwrite=True)
    kept_in = failed.value.__notes__[0].split(" kept in ")[1].split(" (")[0]
    assert "main_data.hdf5" in os.listdir(kept_in)  # the played episode is not thrown away
    shutil.rmtree(kept_in)
    assert minari.load_dataset("test/gather/keep-v0").total_episodes == 1
    assert leftovers(datasets) == []

    for exchange in (True, False):  # the atomic exchange, and the two renames where it is missing
        if not exchange:
            monkeypatch.setattr(dataset_save, "_exchange", lambda a, b: False)
        dataset, _ = record_episodes(env, fixture_policy(), "test/gather/keep-v0", episodes=2, overwrite=True)
        assert dataset.total_episodes == 2
        assert_replays("test/gather/keep-v0", [40, 40])
        assert leftovers(datasets) == []


def test_a_half_written_dataset_of_an_older_version_is_named_with_its_fix(datasets, capsys):
    dataset_id = "test/gather/half-v0"
    data = datasets / "test" / "gather" / "half-v0" / "data"
    data.mkdir(parents=True)  # what two quick Ctrl-Cs left behind before: an empty data folder
    with pytest.raises(ValueError, match=r"is half-written \(its data folder has no metadata.json\).*"
                                         r"remove it with: rm -r '.*half-v0'"):
        record.check_dataset_id(dataset_id)
    with pytest.raises(SystemExit) as exit_status:
        replay_main([dataset_id])
    assert exit_status.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "half-written" in err and "rm -r" in err
    (data / "metadata.json").write_text('{"total_episodes": 0}')
    assert "no dataset_id" in record.incomplete_reason(dataset_id)
    env = gym.make("granular_env/Gather-v1")
    dataset, _ = record_episodes(env, fixture_policy(), dataset_id, episodes=1, overwrite=True)  # replaces it
    assert record.incomplete_reason(dataset_id) is None and dataset.total_episodes == 1


def _teleop(datasets, *extra):
    env_vars = dict(os.environ, MINARI_DATASETS_PATH=str(datasets), SDL_VIDEODRIVER="dummy")
    return [sys.executable, os.path.join(SCRIPTS, "teleop.py"), "--device", f"replay:{FIXTURE}", "--headless",
            *extra], env_vars


def test_teleop_cli_overwrite_with_nothing_recorded_keeps_the_old_and_names_half_written(datasets, tmp_path):
    env = gym.make("granular_env/Gather-v1")
    record_episodes(env, fixture_policy(), "test/gather/cli-v0", episodes=1)
    empty = tmp_path / "empty.txt"
    empty.write_text("# wiimote-session v1\n# source: hidraw\n")  # disconnects at the first poll
    cmd, env_vars = _teleop(datasets, "--record", "test/gather/cli-v0", "--overwrite")
    cmd[cmd.index(f"replay:{FIXTURE}")] = f"replay:{empty}"
    done = subprocess.run(cmd, capture_output=True, text=True, env=env_vars, timeout=300)
    assert done.returncode == 1 and "nothing recorded" in done.stderr
    assert "deleted" not in done.stdout + done.stderr
    assert minari.load_dataset("test/gather/cli-v0").total_episodes == 1

    (datasets / "test" / "gather" / "old-v0" / "data").mkdir(parents=True)
    cmd, env_vars = _teleop(datasets, "--record", "test/gather/old-v0")
    done = subprocess.run(cmd, capture_output=True, text=True, env=env_vars, timeout=300)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
    assert "half-written" in done.stderr and "rm -r" in done.stderr and "--overwrite" in done.stderr


def long_session(path, repeats: int):
    """The fixture's three episodes played `repeats` times in a row (times shifted, one file)."""
    lines = open(FIXTURE).read().splitlines()
    headers = [line for line in lines if line.startswith("#")]
    records = [line.split(" ", 1) for line in lines if line and not line.startswith("#")]
    span = float(records[-1][0]) + 0.01
    body = [f"{float(t) + k * span:.6f} {rest}" for k in range(repeats) for t, rest in records]
    path.write_text("\n".join(headers + body) + "\n")
    return path


def test_teleop_cli_two_ctrl_c_100_ms_apart_keep_the_finished_episodes(datasets, tmp_path):
    session = long_session(tmp_path / "long.txt", repeats=20)  # 60 episodes: the signals land mid-recording
    cmd, env_vars = _teleop(datasets, "--record", "test/gather/cli2-v0", "--episodes", "60")
    cmd[cmd.index(f"replay:{FIXTURE}")] = f"replay:{session}"
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env_vars)
    seen = b""
    while b" 2/60 " not in seen:  # the progress bar: two episodes finished
        chunk = proc.stderr.read1(4096)
        assert chunk, f"teleop ended early: {seen[-2000:]!r}"
        seen += chunk
    proc.send_signal(signal.SIGINT)
    time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    # 0, or the second Ctrl-C's own exit (130, -SIGINT) when it came after the save: the dataset is kept
    assert proc.returncode in (0, 130, -signal.SIGINT), (seen + err)[-2000:]
    assert b"saved dataset 'test/gather/cli2-v0'" in out
    dataset = minari.load_dataset("test/gather/cli2-v0")
    lengths = [len(e.actions) for e in dataset.iterate_episodes()]
    assert 2 <= len(lengths) < 60 and lengths[:2] == [40, 40]
    assert_replays("test/gather/cli2-v0", lengths)
    assert leftovers(datasets) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_teleop_cli_a_stop_signal_saves_then_exits_128_plus_it(datasets, tmp_path, sig):
    """SIGTERM, and SIGHUP (a closed terminal, a dropped SSH session), end the recording: the
    episodes are saved, then the process exits as the signal asked (128 + its number)."""
    name = sig.name
    dataset_id = f"test/gather/{name.lower()}-v0"
    session = long_session(tmp_path / "long.txt", repeats=20)
    cmd, env_vars = _teleop(datasets, "--record", dataset_id, "--episodes", "60")
    cmd[cmd.index(f"replay:{FIXTURE}")] = f"replay:{session}"
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env_vars)
    seen = b""
    while b" 1/60 " not in seen:
        chunk = proc.stderr.read1(4096)
        assert chunk, f"teleop ended early: {seen[-2000:]!r}"
        seen += chunk
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err[-2000:]  # terminated as asked, once saved
    assert f"ended by interrupted: {name}".encode() in out and f"saved dataset '{dataset_id}'".encode() in out
    dataset = minari.load_dataset(dataset_id)
    assert recording_metadata(dataset)["detail"] == name
    lengths = [len(e.actions) for e in dataset.iterate_episodes()]
    assert 1 <= len(lengths) < 60 and lengths[0] == 40
    assert_replays(dataset_id, lengths)
    assert leftovers(datasets) == []


def test_teleop_cli_on_a_terminal_that_closes_saves_then_exits_129(datasets, tmp_path):
    """A real hang-up, not kill -HUP: teleop.py on a pty (its controlling terminal) that closes
    mid-recording. Every later write to it fails (EIO), the progress bar's and the closing
    summary's too; the episodes are saved and the exit status is still 129."""
    from browser_support import on_a_terminal, read_terminal_until

    session = long_session(tmp_path / "long.txt", repeats=20)
    cmd, env_vars = _teleop(datasets, "--record", "test/gather/tty-v0", "--episodes", "60")
    cmd[cmd.index(f"replay:{FIXTURE}")] = f"replay:{session}"
    proc, master = on_a_terminal(cmd, env_vars)
    try:
        read_terminal_until(master, b" 1/60 ")
        os.close(master)  # the terminal closes
        assert proc.wait(timeout=120) == 128 + signal.SIGHUP
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    dataset = minari.load_dataset("test/gather/tty-v0")
    assert recording_metadata(dataset)["detail"] == "SIGHUP" and dataset.total_episodes >= 1
    assert leftovers(datasets) == []


def test_a_dataset_saved_under_the_same_id_meanwhile_is_kept_without_overwrite(datasets):
    """Two servers with one prefix hand out the same id (each knows only its own sessions); the
    session that saves second saves as the next free version, says so, and deletes nothing."""
    first, second = (DatasetNames("test/gather/web").allocate("ann") for _ in range(2))
    assert first == second == "test/gather/web-ann-v0"
    env = gym.make("granular_env/Gather-v1")

    def the_other_server_saves_first(obs, reward, info, step, episode):
        if episode == 0 and step == 3:
            record_episodes(gym.make("granular_env/Gather-v1"), fixture_policy(), second, episodes=1)

    dataset, summary = record_episodes(env, fixture_policy(), first, episodes=2,
                                       on_step=the_other_server_saves_first)
    assert summary.dataset_id == "test/gather/web-ann-v1" == dataset.spec.dataset_id
    assert dataset.total_episodes == 2 and minari.load_dataset(second).total_episodes == 1
    assert_replays("test/gather/web-ann-v1", [40, 40])

    rename, raced = dataset_save.rename_noreplace, []

    def taken_just_before_the_rename(staged, target):  # the race inside the save itself
        if not raced:
            raced.append(shutil.copytree(datasets / "test" / "gather" / "web-ann-v0", target))
        return rename(staged, target)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(dataset_save, "rename_noreplace", taken_just_before_the_rename)
        dataset, summary = record_episodes(env, fixture_policy(), "test/gather/web-bo-v0", episodes=1)
    assert summary.dataset_id == "test/gather/web-bo-v1" == dataset.spec.dataset_id
    assert minari.load_dataset("test/gather/web-bo-v1").total_episodes == 1
    assert os.path.isfile(datasets / "test" / "gather" / "web-bo-v0" / "data" / "main_data.hdf5")
    assert leftovers(datasets) == []


@pytest.mark.parametrize("where", ["_move_in", "_swap_in"])
def test_a_save_failing_once_the_episodes_are_staged_keeps_them_where_it_says(datasets, monkeypatch, where):
    """_save_to_disk moves the episodes into the staging folder and leaves the collector an empty
    storage: a failure after it (a full disk at the rename) kept that empty storage, named it as
    "the episodes played", and removed the staging folder with the episodes."""
    def no_space(staged, target):
        raise OSError(errno.ENOSPC, "No space left on device", staged)

    env = gym.make("granular_env/Gather-v1")
    with monkeypatch.context() as patch, pytest.raises(OSError, match="No space left") as failed:
        patch.setattr(dataset_save, where, no_space)
        record_episodes(env, fixture_policy(), "test/gather/full-v0", episodes=2, seed=4,
                        overwrite=where == "_swap_in")
    (note,) = failed.value.__notes__
    kept = note.split(" kept in ")[1].split(" (")[0]
    assert MinariStorage.read(os.path.join(kept, "data")).total_episodes == 2
    assert [p for p in os.listdir(datasets) if not p.startswith(".") and p != "test"] == []  # no empty tmp storage
    subprocess.run(note.split("datasets root: ")[1], shell=True, check=True)  # the recovery it names
    dataset = assert_replays("test/gather/full-v0", [40, 40])
    assert recording_metadata(dataset)["seeds"] == [4, 5] and episode_seeds(dataset) == [4, 5]
    assert leftovers(datasets) == []


def test_a_namespace_another_saver_creates_meanwhile_is_taken(datasets, monkeypatch):
    """Two savers of one new namespace: the loser's create_namespace raised "Namespace 'x' already
    exists" (a raw ValueError), and its episode was lost."""
    import minari.namespace

    create = minari.namespace.create_namespace

    def created_first_by_another(namespace, *args, **kwargs):
        create(namespace)  # the other saver, between the check and this call
        return create(namespace, *args, **kwargs)

    monkeypatch.setattr(minari.namespace, "create_namespace", created_first_by_another)
    env = gym.make("granular_env/Gather-v1")
    dataset, summary = record_episodes(env, fixture_policy(), "race/gather-v0", episodes=1)
    assert summary.dataset_id == "race/gather-v0" and "race" in minari.namespace.list_local_namespaces()
    assert_replays("race/gather-v0", [40])
    assert leftovers(datasets) == []


def teleop_signalled_after_the_save(datasets, dataset_id: str, at: str, signals: list[str]):
    """scripts/teleop.py recording one episode, which sends itself `signals` once the dataset is saved: at "journal"
    (record_episodes closing the journal, before it returns) or "print" (just before the "saved dataset" line)."""
    snippet = f"""
import builtins, os, signal, sys
sys.argv = ["teleop.py", "--device", "replay:{FIXTURE}", "--headless", "--record", "{dataset_id}", "--episodes", "1"]
sys.path.insert(0, {SCRIPTS!r})
import teleop
from agents import journal

def send():
    for name in {signals!r}:
        os.kill(os.getpid(), getattr(signal, name))

close = journal.Journal.close
if {at!r} == "journal":
    journal.Journal.close = lambda self: (close(self), send())

def print_after(*args, **kwargs):
    if {at!r} == "print" and str(args[0]).startswith("saved dataset"):
        send()
    builtins.print(*args, **kwargs)

teleop.print = print_after
sys.exit(teleop.main())
"""
    env_vars = dict(os.environ, MINARI_DATASETS_PATH=str(datasets), SDL_VIDEODRIVER="dummy",
                    PYTHONPATH=os.pathsep.join(p for p in (ROOT, os.environ.get("PYTHONPATH")) if p))
    return subprocess.run([sys.executable, "-c", snippet], capture_output=True, text=True, env=env_vars, timeout=300)


@pytest.mark.parametrize("at, sig", [("journal", "SIGTERM"), ("journal", "SIGINT"), ("print", "SIGTERM"),
                                     ("print", "SIGHUP")])
def test_teleop_cli_a_signal_once_the_dataset_is_saved_waits_for_the_line_that_says_where(datasets, at, sig):
    """A SIGTERM once the dataset was in place killed teleop.py before its "saved dataset" line (the user never
    learnt where the episodes went), and a Ctrl-C there printed "interrupted before the first episode; nothing
    recorded" of a saved dataset. Now the signal waits for the line, and the recording's exit status stands."""
    done = teleop_signalled_after_the_save(datasets, "test/gather/told-v0", at, [sig])
    assert done.returncode == 0, done.stderr[-2000:]  # a finished recording, held signal or not
    assert "saved dataset 'test/gather/told-v0': 1 episodes, 40 steps" in done.stdout
    assert "nothing recorded" not in done.stderr and "interrupted" not in done.stderr
    assert_replays("test/gather/told-v0", [40])
    assert leftovers(datasets) == []


def test_teleop_cli_three_signals_after_the_save_end_the_hold_as_the_signal_would(datasets):
    """The hold after the save has the recording's escape too: a third signal (a close that hangs) ends it."""
    done = teleop_signalled_after_the_save(datasets, "test/gather/gone-v0", "print", ["SIGTERM"] * 3)
    assert done.returncode == -signal.SIGTERM
    assert "1 episode(s), ended by done" in done.stdout  # what was printed before is out
    assert_replays("test/gather/gone-v0", [40])
    assert leftovers(datasets) == []
