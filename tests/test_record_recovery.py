"""A recorder killed outright (SIGKILL: the OOM killer, `kill -9`, a power loss) loses no finished
episode: each is on disk as it ends, with a journal naming its dataset, and granular-recover
(scripts/recover.py, agents/recovery.py) saves them as that dataset."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import textwrap

import gymnasium as gym
import h5py
import numpy as np
import pytest

import granular_env  # noqa: F401
from agents import recovery
from agents.record import episode_seeds, record_episodes, recording_metadata
from agents.teleop.session import ReplayBackend
from agents.teleop.wiimote import WiimotePolicy

minari = pytest.importorskip("minari")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE = os.path.join(ROOT, "tests", "data", "wiimote_gather_session.txt")
SCRIPTS = os.path.join(ROOT, "scripts")
sys.path.insert(0, SCRIPTS)
from replay_dataset import replay_dataset  # noqa: E402
from test_record_transactional import long_session  # noqa: E402


def environment(datasets) -> dict:
    path = os.pathsep.join(p for p in (ROOT, os.environ.get("PYTHONPATH")) if p)
    return dict(os.environ, MINARI_DATASETS_PATH=str(datasets), SDL_VIDEODRIVER="dummy", PYTHONPATH=path)


NO_FCNTL = "import sys; sys.modules['fcntl'] = None  # as on Windows: import fcntl raises ImportError\n"


def granular_recover(datasets, *args: str, fcntl: bool = True) -> subprocess.CompletedProcess:
    """scripts/recover.py `args`; fcntl=False: in an interpreter without fcntl (no file locks, as on Windows)."""
    run = [os.path.join(SCRIPTS, "recover.py")] if fcntl else ["-c", NO_FCNTL + textwrap.dedent(f"""
        sys.path.insert(0, {SCRIPTS!r})
        import recover
        sys.exit(recover.main(sys.argv[1:]))""")]
    return subprocess.run([sys.executable, *run, *args], capture_output=True, text=True, env=environment(datasets),
                          timeout=300)  # fmt: skip


def left_in(datasets) -> list[str]:
    """What a recording or a recovery left in the datasets root besides the datasets' namespaces."""
    return sorted(name for name in os.listdir(datasets) if name != "test")


def assert_replays(dataset_id: str, count: int):
    dataset = minari.load_dataset(dataset_id)
    assert [len(e.actions) for e in dataset.iterate_episodes()] == [40] * count  # finished episodes only
    assert [match for *_, match in replay_dataset(dataset_id)] == [True] * count
    return dataset


def test_teleop_killed_with_sigkill_keeps_its_finished_episodes_and_granular_recover_saves_them(datasets, tmp_path):
    """kill -9 of scripts/teleop.py after three episodes: Minari's temporary storage held them with no
    dataset id, player or device, and nothing in the project could make them a dataset."""
    session = long_session(tmp_path / "long.txt", repeats=20)  # 60 episodes: the kill lands mid-recording
    teleop = [sys.executable, os.path.join(SCRIPTS, "teleop.py"), "--device", f"replay:{session}", "--headless"]
    cmd = teleop + ["--record", "test/gather/killed-v0", "--episodes", "60", "--seed", "5", "--player", "kim"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=environment(datasets))
    seen = b""
    while b" 3/60 " not in seen:  # the progress bar: three episodes finished
        chunk = proc.stderr.read1(4096)
        assert chunk, f"teleop ended early: {seen[-2000:]!r}"
        seen += chunk
    proc.kill()
    assert proc.wait(timeout=60) == -signal.SIGKILL
    assert not os.path.exists(datasets / "test")  # no dataset: the save never ran

    listed = granular_recover(datasets, "--list")
    assert listed.returncode == 0 and listed.stdout.startswith("unsaved 'test/gather/killed-v0': ")
    count = int(listed.stdout.split(": ")[1].split()[0])
    assert 3 <= count < 60
    again = subprocess.run(teleop + ["--record", "test/gather/other-v0", "--episodes", "1"], capture_output=True,
                           text=True, env=environment(datasets), timeout=300)  # the next session says so
    assert again.returncode == 0 and "teleop.py: note: 1 recording(s) stopped without saving" in again.stderr
    assert "'test/gather/killed-v0'; save them with granular-recover" in again.stderr

    done = granular_recover(datasets)
    assert done.returncode == 0 and done.stdout == f"recovered 'test/gather/killed-v0': {count} episode(s)\n"
    dataset = assert_replays("test/gather/killed-v0", count)
    meta = recording_metadata(dataset)
    assert meta["ended_by"] == "killed" and meta["player"] == "kim" and meta["device"] == "replay:long.txt"
    assert meta["seeds"] == episode_seeds(dataset) == list(range(5, 5 + count))
    assert dataset.storage.metadata["author"] == {"kim"} and dataset.recover_environment() is not None
    assert left_in(datasets) == []  # no journal, no temporary storage
    assert granular_recover(datasets).stdout == f"nothing to recover in {datasets}\n"


def killed_recording(datasets, *, kill_at: str, episodes: int = 5, overwrite: bool = False, fcntl: bool = True) -> int:
    """A process that records the fixture's session as test/gather/k-v0 and SIGKILLs itself at
    `kill_at` (see the snippet); fcntl=False: without fcntl (as on Windows); returns its exit status."""
    snippet = ("" if fcntl else NO_FCNTL) + textwrap.dedent(f"""
        import os, signal
        import gymnasium as gym
        import granular_env
        from agents import dataset_save
        from agents.record import record_episodes
        from agents.teleop.session import ReplayBackend
        from agents.teleop.wiimote import WiimotePolicy

        def die(*args, **kwargs):
            os.kill(os.getpid(), signal.SIGKILL)

        def on_step(obs, reward, info, step, episode):
            if {kill_at!r} == "episode 3" and episode == 2 and step == 10:
                die()

        if {kill_at!r} == "save":  # the save began: the journal names the staging folder
            import minari
            minari.DataCollector._save_to_disk = die
        if {kill_at!r} == "staged":  # the episodes are in the staging folder
            dataset_save._move_in = dataset_save._swap_in = die
        if {kill_at!r} == "placed":  # the dataset is in place, the journal not yet removed
            from agents import journal
            journal.Journal.dataset_placed = die
        if {kill_at!r} == "staging made":  # the save made its staging folder; the journal does not name it yet
            dataset_save._drop_a_stored_buffer = die
        if {kill_at!r} == "journal rewrite":  # the journal's copy that names the staging folder, before its rename
            from agents import journal
            saving_to = journal.Journal.saving_to
            journal.Journal.saving_to = lambda self, staging: (setattr(os, "replace", die), saving_to(self, staging))
        if {kill_at!r} == "in place":  # the dataset is in place and the journal gone, its folders not yet
            from agents import journal
            placed = journal.Journal.dataset_placed
            journal.Journal.dataset_placed = lambda self: (placed(self), die())
        record_episodes(gym.make("granular_env/Gather-v1"), WiimotePolicy(ReplayBackend({FIXTURE!r})),
                        "test/gather/k-v0", episodes={episodes}, seed=3, device="replay", player="pat",
                        overwrite={overwrite}, on_step=on_step)
        """)
    return subprocess.run([sys.executable, "-c", snippet], env=environment(datasets), timeout=300).returncode


@pytest.mark.parametrize("kill_at", ["save", "staged"])
def test_a_kill_during_the_save_is_recovered_from_where_the_episodes_were(datasets, kill_at):
    """SIGKILL inside the save, before or after the episodes moved to the staging folder: the
    journal names both places."""
    assert killed_recording(datasets, kill_at=kill_at, episodes=3) == -signal.SIGKILL
    [found] = recovery.recover_all()
    assert (found.status, found.saved_as, found.episodes) == ("recovered", "test/gather/k-v0", 3)
    dataset = assert_replays("test/gather/k-v0", 3)
    assert recording_metadata(dataset)["seeds"] == [3, 4, 5] and recording_metadata(dataset)["ended_by"] == "killed"
    assert left_in(datasets) == []


@pytest.mark.parametrize("kill_at", ["staging made", "journal rewrite", "in place"])
def test_what_a_kill_inside_the_save_leaves_is_recovered_or_listed_with_its_removal(datasets, kill_at):
    """A SIGKILL inside a normal save left empty folders (its staging folder, the emptied temporary storage) and a
    journal's unfinished copy that granular-recover neither removed nor listed: --list said "nothing to recover"
    beside them. Now a recovery removes the copies of the journal it saves (and the empty staging folder a copy
    names), and what is left and holds no file is listed with the rmdir (or, for a copy, the rm) that removes it."""
    assert killed_recording(datasets, kill_at=kill_at, episodes=2) == -signal.SIGKILL
    before = granular_recover(datasets, "--list").stdout
    done = granular_recover(datasets)
    assert done.returncode == 0, done.stderr
    assert ("recovered 'test/gather/k-v0': 2 episode(s)" in done.stdout) == (kill_at != "in place")
    left = [line for line in done.stdout.splitlines() if line.startswith("left over ")]
    assert len(left) == {"staging made": 1, "journal rewrite": 0, "in place": 2}[kill_at], done.stdout
    assert all(line in before for line in left)  # --list names them too, before the recovery
    for line in left:
        command = line.split("; remove it with: ")[1]
        assert command.startswith("rmdir ")  # nothing but empty folders can go
        subprocess.run(command, shell=True, check=True)
    assert left_in(datasets) == []
    assert_replays("test/gather/k-v0", 2)
    assert granular_recover(datasets, "--list").stdout == f"nothing to recover in {datasets}\n"


def test_an_unfinished_journal_copy_without_its_journal_is_listed_with_its_removal(datasets):
    """A kill while a journal is first written leaves its copy and no journal (nothing recorded yet)."""
    copy = datasets / ".unsaved-tmpabcdefgh.json.123-456.partial"
    datasets.mkdir()
    copy.write_text("{")
    [found] = recovery.recover_all(dry_run=True)
    assert found.line() == (f"left over {copy}: an unfinished copy of the journal .unsaved-tmpabcdefgh.json, left by "
                            f"a kill while it was written; that journal is gone and no episode is in the copy; remove "
                            f"it with: rm {copy}")
    assert recovery.unsaved_note("teleop.py") is None  # nothing recorded waits


def test_what_a_kill_while_minari_stores_an_episode_leaves_is_recovered_up_to_that_episode(datasets):
    """A kill while Minari writes an episode leaves its group half-made and metadata.json (rewritten in
    place after each episode) possibly empty: the complete episodes before it are saved all the same,
    under the next free version when the id was taken meanwhile."""
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    [journal] = recovery.journals()
    storage = json.load(open(journal))["storage"]
    open(os.path.join(storage, "metadata.json"), "w").close()  # truncated, not yet rewritten
    with h5py.File(os.path.join(storage, "main_data.hdf5"), "a") as f:  # the third episode, cut short
        f.create_group("episode_2").create_dataset("rewards", data=np.zeros(7))
    record_episodes(gym.make("granular_env/Gather-v1"), WiimotePolicy(ReplayBackend(FIXTURE)), "test/gather/k-v0",
                    episodes=1)
    [found] = recovery.recover_all()
    assert (found.status, found.dataset_id, found.saved_as, found.episodes) == ("recovered", "test/gather/k-v0",
                                                                                "test/gather/k-v1", 2)
    assert found.line() == "recovered 'test/gather/k-v0': 2 episode(s) (that id was taken: saved as 'test/gather/k-v1')"
    assert episode_seeds(assert_replays("test/gather/k-v1", 2)) == [3, 4]
    assert minari.load_dataset("test/gather/k-v0").total_episodes == 1  # the other one, untouched
    assert left_in(datasets) == []


def test_a_recording_still_running_is_left_alone(datasets):
    """A recovery while another recorder plays (its journal is locked) must not take its episodes."""
    seen = []

    def recover_meanwhile(obs, reward, info, step, episode):
        if episode == 1 and step == 1:
            seen.extend(recovery.recover_all())

    dataset, _ = record_episodes(gym.make("granular_env/Gather-v1"), WiimotePolicy(ReplayBackend(FIXTURE)),
                                 "test/gather/live-v0", episodes=2, on_step=recover_meanwhile)
    [found] = seen
    assert found.status == "recording" and found.dataset_id == "test/gather/live-v0"
    assert found.line().startswith(f"recording 'test/gather/live-v0': still recording (process {os.getpid()})")
    assert dataset.total_episodes == 2 and recovery.journals() == [] and left_in(datasets) == []


def test_serve_teleop_killed_with_sigkill_keeps_the_finished_episodes_of_its_player(datasets):
    """kill -9 of scripts/serve_teleop.py while a phone plays its third episode: its two finished
    episodes are saved by granular-recover as the player's dataset, with the calibration its Centre
    set in the first."""
    pytest.importorskip("aiohttp")
    import aiohttp
    from browser_support import serve_teleop_process

    async def play_two_episodes(url: str, server: subprocess.Popen) -> None:
        async with aiohttp.ClientSession() as client, client.ws_connect(url.replace("http", "ws") + "ws") as ws:
            await ws.send_json({"type": "hello", "player": "Noor", "device": "phone"})
            t = 1000.0
            while True:
                t += 1000 / 30
                await ws.send_json({"type": "orientation", "beta": 5.0, "gamma": 3.0, "t": t})
                try:
                    reply = await ws.receive(timeout=1 / 30)
                except asyncio.TimeoutError:
                    continue
                if reply.type == aiohttp.WSMsgType.BINARY:
                    await ws.send_json({"type": "ack"})
                    continue
                data = json.loads(reply.data)
                if data["type"] == "state" and data["episode"] == 0 and data["step"] == 2:  # level = as held now
                    await ws.send_json({"type": "button", "name": "centre", "down": True, "t": t})
                    await ws.send_json({"type": "button", "name": "centre", "down": False, "t": t})
                if data["type"] == "state" and data["step"] == 4:
                    if data["episode"] == 2:
                        server.kill()
                        return
                    await ws.send_json({"type": "button", "name": "end", "down": True})

    args = ("--episodes", "5", "--countdown", "0", "--record", "test/gather/phone", "--no-qr")
    with serve_teleop_process(datasets, *args) as (server, url):
        asyncio.run(play_two_episodes(url, server))
        assert server.wait(timeout=60) == -signal.SIGKILL
    done = granular_recover(datasets)
    assert done.returncode == 0 and done.stdout == "recovered 'test/gather/phone-noor-v0': 2 episode(s)\n"
    dataset = minari.load_dataset("test/gather/phone-noor-v0")
    lengths = [len(e.actions) for e in dataset.iterate_episodes()]
    assert len(lengths) == 2 and min(lengths) >= 5  # each ended by End, sent at its 4th step
    meta = recording_metadata(dataset)
    assert meta["device"] == "phone" and meta["player"] == "Noor" and meta["seeds"] == [0, 1]
    assert meta["device_info"]["calibration"]["zero_pose_deg"] == pytest.approx([-5.0, 3.0], abs=0.5)
    assert left_in(datasets) == []


def test_a_kill_once_the_save_placed_the_dataset_leaves_nothing_to_recover_twice(datasets):
    """The recorder's own window: SIGKILL once its dataset is in place, before its journal goes."""
    assert killed_recording(datasets, kill_at="placed", episodes=2) == -signal.SIGKILL
    assert minari.load_dataset("test/gather/k-v0").total_episodes == 2
    done = granular_recover(datasets)
    assert done.returncode == 0 and done.stdout.startswith("empty 'test/gather/k-v0': no episode left to save")
    assert sorted(os.listdir(datasets / "test" / "gather")) == ["k-v0", "namespace_metadata.json"]
    assert left_in(datasets) == []


def recover_killed(datasets, at: str) -> int:
    """granular-recover SIGKILLing itself at `at`: "copying" (its second episode into its staging folder), "placed"
    (its dataset just renamed into place) or "journal" (as it removes the journal, the temporary files already
    gone); returns its exit status."""
    snippet = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {SCRIPTS!r})
        import recover
        from agents import dataset_save, recovery

        def die(*args, **kwargs):
            os.kill(os.getpid(), signal.SIGKILL)

        place, remove, copy = dataset_save.place, recovery._remove, recovery._copy_episode
        if {at!r} == "copying":  # its dataset half-written in its staging folder
            recovery._copy_episode = lambda source, target, index: die() if index == 1 else copy(source, target, index)
        if {at!r} == "placed":
            dataset_save.place = lambda *args, **kwargs: (place(*args, **kwargs), die())
        if {at!r} == "journal":
            recovery._remove = lambda path: die() if path.endswith(".json") else remove(path)
        sys.exit(recover.main([]))
        """)
    return subprocess.run([sys.executable, "-c", snippet], env=environment(datasets), timeout=300).returncode


@pytest.mark.parametrize("at", ["placed", "journal"])
def test_a_recovery_killed_before_it_removed_the_journal_is_not_saved_twice(datasets, at):
    """granular-recover killed between placing the dataset and removing its journal: the next one placed the
    same episodes again, as test/gather/k-v1. Now it finds them in place (the dataset names its journal), and
    only removes what is left."""
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    assert recover_killed(datasets, at) == -signal.SIGKILL
    assert minari.load_dataset("test/gather/k-v0").total_episodes == 2
    assert len(recovery.journals()) == 1  # what the kill left
    listed = granular_recover(datasets, "--list")
    assert listed.returncode == 0 and listed.stdout.startswith("saved 'test/gather/k-v0' as 'test/gather/k-v0': ")
    done = granular_recover(datasets)
    assert done.returncode == 0, done.stderr
    assert done.stdout == ("recovered 'test/gather/k-v0': 2 episode(s) (saved already, by a granular-recover "
                           "killed before it removed the journal: only that journal and its files were left)\n")
    assert sorted(os.listdir(datasets / "test" / "gather")) == ["k-v0", "namespace_metadata.json"]  # no k-v1
    assert episode_seeds(assert_replays("test/gather/k-v0", 2)) == [3, 4]
    assert left_in(datasets) == []


def test_a_recovery_killed_while_it_copies_the_episodes_leaves_nothing_behind_the_next_one(datasets):
    """Its half-made copy was in a staging folder of a random name that nothing named: every later recovery left
    it there. Now it has the journal's name, and the next recovery replaces it."""
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    assert recover_killed(datasets, "copying") == -signal.SIGKILL
    assert any(name.startswith(".recording-recovery-tmp") for name in left_in(datasets))
    assert not os.path.exists(datasets / "test" / "gather" / "k-v0")
    done = granular_recover(datasets)
    assert done.returncode == 0 and done.stdout == "recovered 'test/gather/k-v0': 2 episode(s)\n"
    assert episode_seeds(assert_replays("test/gather/k-v0", 2)) == [3, 4]
    assert recording_metadata(minari.load_dataset("test/gather/k-v0"))["recovered_from"]["journal"].startswith(
        ".unsaved-tmp")
    assert left_in(datasets) == []


def test_folders_with_episodes_that_no_journal_names_are_listed_and_never_touched(datasets):
    """A recorder from before journals, killed, left its temporary storage (and a failed save of one, its staging
    folder) with no journal: granular-recover said "nothing to recover", though they held finished episodes. Now
    it names each, with what it holds, and leaves it as it is (it cannot tell their dataset, nor whether another
    program's Minari DataCollector still writes there); a complete staged dataset comes with its move command."""
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    [journal] = recovery.journals()
    storage = json.load(open(journal))["storage"]
    os.remove(journal)  # as a recorder from before journals left it
    assert killed_recording(datasets, kill_at="staged", episodes=1) == -signal.SIGKILL
    [journal] = recovery.journals()
    staging, emptied = (json.load(open(journal))[key] for key in ("staging", "storage"))  # emptied by the save
    os.remove(journal)
    before = {folder: sorted(os.listdir(folder)) for folder in (storage, staging)}

    for args in (("--list",), ()):
        done = granular_recover(datasets, *args)
        assert done.returncode == 0, done.stderr
        lines = sorted(done.stdout.splitlines())
        assert lines.pop(0) == (f"left over {emptied}: empty (no file in it), left by a save or a recovery killed "
                                f"before it removed it; remove it with: rmdir {emptied}")
        assert len(lines) == 2, done.stdout
        assert lines[0].startswith(f"no journal for {staging}: a complete dataset 'test/gather/k-v0' of 1 episode(s)")
        assert lines[1].startswith(f"no journal for {storage}: 2 episode(s) by its metadata.json, in Minari's "
                                   "temporary storage of a recording from before journals")
        assert "leaves them as they are" in lines[1]
        assert {folder: sorted(os.listdir(folder)) for folder in before} == before  # nothing touched
    subprocess.run(lines[0].split("move it into place with: ")[1], shell=True, check=True)
    assert episode_seeds(assert_replays("test/gather/k-v0", 1)) == [3]
    assert granular_recover(datasets).stdout.startswith(f"no journal for {storage}: 2 episode(s)")


def test_the_start_up_note_names_the_folders_no_journal_names_too(datasets):
    """teleop.py --record and serve_teleop said nothing at their start of a tmpXXXXXXXX/ with episodes that no
    journal names (granular-recover --list lists it): with a killed recording beside it, the note named only that
    one. Now the one line counts those folders too, with the command that lists them."""
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    [journal] = recovery.journals()
    os.remove(journal)  # as a recorder from before journals left it
    teleop = [sys.executable, os.path.join(SCRIPTS, "teleop.py"), "--device", f"replay:{FIXTURE}", "--headless",
              "--episodes", "1", "--record"]
    done = subprocess.run([*teleop, "test/gather/n-v0"], capture_output=True, text=True, env=environment(datasets),
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert f"teleop.py: note: 1 folder(s) in {datasets} hold episodes that no journal names (a tmpXXXXXXXX/ of an " \
           "older recorder, a .recording-*/ a failed save kept), which granular-recover lists but does not save: " \
           "see them with granular-recover --list (python scripts/recover.py --list)\n" in done.stderr
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    server = subprocess.Popen([sys.executable, os.path.join(SCRIPTS, "serve_teleop.py"), "--http", "--host",
                               "127.0.0.1", "--port", "0", "--record", "test/gather/web", "--no-qr"],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=environment(datasets))
    out = []
    try:
        for line in server.stdout:
            out.append(line)
            if line.startswith("serving on "):
                server.terminate()  # no one played: it stops at once
    finally:
        server.wait(timeout=120)
    [note] = [line for line in out if "note:" in line]
    assert note.startswith(f"serve_teleop: note: 1 recording(s) stopped without saving (a killed process) are in "
                           f"{datasets}: 'test/gather/k-v0'; save them with granular-recover (python "
                           f"scripts/recover.py); and 1 folder(s) hold episodes that no journal names (a tmpXXXXXXXX/")
    assert note.endswith("see them with granular-recover --list (python scripts/recover.py --list)\n")


def test_without_file_locks_granular_recover_saves_only_when_told_nothing_records(datasets):
    """Without fcntl (Windows) a recording still running looked like a killed one: granular-recover took its
    episodes and removed its files while it played. Now it refuses, says why and what to do; --list still works,
    and says that a recording found may be running; --nothing-records saves. The recorder itself records and
    journals without fcntl."""
    assert killed_recording(datasets, kill_at="episode 3", fcntl=False) == -signal.SIGKILL
    [journal] = recovery.journals()
    refused = granular_recover(datasets, fcntl=False)
    assert refused.returncode == 2 and refused.stdout == ""
    assert refused.stderr == ("recover.py: error: no file locks here (no fcntl, as on Windows): a recording still "
                              "running cannot be told from a killed one, and saving it would take its episodes while "
                              "it plays; stop every teleop.py and granular-serve-teleop, then run granular-recover "
                              "--nothing-records (--list changes nothing)\n")
    listed = granular_recover(datasets, "--list", fcntl=False)
    assert listed.returncode == 0 and listed.stdout.startswith("unsaved 'test/gather/k-v0': 2 finished episode(s)")
    assert listed.stdout.endswith("(no file locks here (no fcntl, as on Windows): it may be a recording still "
                                  "running)\n")
    assert recovery.journals() == [journal] and not os.path.exists(datasets / "test")
    done = granular_recover(datasets, "--nothing-records", fcntl=False)
    assert done.returncode == 0 and done.stdout == "recovered 'test/gather/k-v0': 2 episode(s)\n"
    assert episode_seeds(assert_replays("test/gather/k-v0", 2)) == [3, 4]
    assert left_in(datasets) == []


def test_without_file_locks_a_recording_still_running_is_not_taken(datasets, monkeypatch):
    """The same, in the recorder's own process: without locks, a recovery while it plays refuses to save."""
    monkeypatch.setattr(recovery, "fcntl", None)
    seen = []

    def recover_meanwhile(obs, reward, info, step, episode):
        if episode == 1 and step == 1:
            with pytest.raises(recovery.NoFileLocks, match="granular-recover --nothing-records"):
                recovery.recover_all()
            seen.extend(recovery.recover_all(dry_run=True))
            seen.append(recovery.unsaved_note("teleop.py"))  # what a recorder starting now would say

    dataset, _ = record_episodes(gym.make("granular_env/Gather-v1"), WiimotePolicy(ReplayBackend(FIXTURE)),
                                 "test/gather/live-v0", episodes=2, on_step=recover_meanwhile)
    [found, note] = seen
    assert found.status == "unsaved" and found.detail.endswith("it may be a recording still running)")
    assert "'test/gather/live-v0' (no file locks here (no fcntl, as on Windows): some may be recordings still " \
           "running); save them with granular-recover" in note
    assert dataset.total_episodes == 2 and recovery.journals() == [] and left_in(datasets) == []


class WindowsLikeOS:
    """The os module, but its replace and remove refuse a file this process has open, as Windows does (Python
    opens files there without FILE_SHARE_DELETE), and its fsync a read-only file (Windows' _commit: EBADF): for
    the journal's module, which would not run there otherwise."""

    def __getattr__(self, name):
        return getattr(os, name)

    @staticmethod
    def _refuse_open(*paths: str) -> None:
        for path in paths:
            if os.path.exists(path) and any(os.path.samefile(path, f"/proc/self/fd/{fd}")
                                            for fd in os.listdir("/proc/self/fd") if _is_file(f"/proc/self/fd/{fd}")):
                raise PermissionError(13, "The process cannot access the file because it is being used by another "
                                          "process", path)

    def replace(self, src, dst):
        self._refuse_open(src, dst)
        os.replace(src, dst)

    def remove(self, path):
        self._refuse_open(path)
        os.remove(path)

    @staticmethod
    def fsync(fd):  # FlushFileBuffers needs a handle that may write
        import fcntl
        import stat

        if stat.S_ISREG(os.fstat(fd).st_mode) and fcntl.fcntl(fd, fcntl.F_GETFL) & os.O_ACCMODE == os.O_RDONLY:
            raise OSError(9, "Bad file descriptor")
        os.fsync(fd)


def _is_file(path: str) -> bool:
    try:
        return os.path.isfile(path)
    except OSError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="tells the open files by /proc/self/fd")
def test_without_file_locks_no_journal_is_renamed_replaced_or_removed_while_it_is_open(datasets, tmp_path,
                                                                                       monkeypatch):
    """Windows renames no file that is open, nor onto one, and removes none. The journal's new copy took its name
    while open, onto the old journal, open too, and both were removed while open: there every recording with a
    dataset id failed at its start (PermissionError from Journal.start), and a recovery left its journal (the
    removal's error is ignored), to be found again by every later one. Without locks (no fcntl: Windows) the
    journal is now open only while it is written, closed (flushed to the disk first) before it takes its name.
    And each episode's flush to the disk opened the storage file read-only, which Windows does not flush (EBADF):
    the recording stopped at the end of its first episode there."""
    from agents import journal

    fake = WindowsLikeOS()
    held = tmp_path / "held"
    held.write_text("x")
    with open(held), pytest.raises(PermissionError):  # the stand-in refuses as Windows does
        fake.replace(str(tmp_path / "held"), str(tmp_path / "other"))
    monkeypatch.setattr(journal, "os", fake)
    monkeypatch.setattr(journal, "fcntl", None)
    monkeypatch.setattr(recovery, "fcntl", None)
    dataset, _ = record_episodes(gym.make("granular_env/Gather-v1"), WiimotePolicy(ReplayBackend(FIXTURE)),
                                 "test/gather/win-v0", episodes=2)  # the save rewrites the journal, then removes it
    assert dataset.total_episodes == 2 and recovery.journals() == [] and left_in(datasets) == []
    assert killed_recording(datasets, kill_at="episode 3", fcntl=False) == -signal.SIGKILL
    [found] = recovery.recover_all(nothing_records=True)
    assert (found.status, found.saved_as, found.episodes) == ("recovered", "test/gather/k-v0", 2)
    assert recovery.journals() == [] and left_in(datasets) == []


def test_a_datasets_folder_moved_since_the_kill_is_recovered_where_it_is_now(datasets, tmp_path, monkeypatch):
    """The journal names its folders by absolute path: once the datasets folder was moved (or reached through
    another path, a symlink), granular-recover found "no episode left to save" there and deleted the journal,
    leaving the episodes with nothing that named their dataset. Its folders are beside it, by name."""
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    moved = tmp_path / "moved"
    os.rename(datasets, moved)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(moved))
    done = granular_recover(moved)
    assert done.returncode == 0 and done.stdout == "recovered 'test/gather/k-v0': 2 episode(s)\n"
    assert episode_seeds(assert_replays("test/gather/k-v0", 2)) == [3, 4]
    assert left_in(moved) == []


def test_a_placed_dataset_that_names_the_journal_but_differs_keeps_everything(datasets):
    """The journal's episodes are removed only when the dataset that names it holds as many: else it says so."""
    assert killed_recording(datasets, kill_at="episode 3") == -signal.SIGKILL
    assert recover_killed(datasets, "placed") == -signal.SIGKILL
    meta_file = datasets / "test" / "gather" / "k-v0" / "data" / "metadata.json"
    meta = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps({**meta, "total_episodes": 1}))  # not what a recovery writes
    [journal] = recovery.journals()
    storage = json.load(open(journal))["storage"]
    done = granular_recover(datasets)
    assert done.returncode == 1
    assert done.stdout == (f"failed 'test/gather/k-v0': 'test/gather/k-v0' names this journal but holds 1 "
                           f"episode(s), and {storage} holds 2; left as it is\n")
    assert recovery.journals() == [journal] and os.path.isfile(os.path.join(storage, "main_data.hdf5"))
