"""Checkpoints and atomic folders on real files: manifests, damage refused by name, fallback, crashes (no TORCS)."""

import itertools
import json
import os
import random
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from racer import atomic
from racer.atomic import MANIFEST, atomic_dir, atomic_path, verify_dir, versions, write_text
from racer.keys import ACTION, DONE, NEXT, OBSERVATION, REWARD, TERMINATED
from racer.models import Student
from racer.training import checkpoint as ck
from racer.training.builders import build_actor_and_loss, make_optimisers, make_replay_buffer
from racer.transforms import TransformsConfig

SETTINGS = SimpleNamespace(
    transforms=TransformsConfig(),
    model=SimpleNamespace(hidden=(16, 16)),
    loss=SimpleNamespace(name="sac", gamma=0.99, alpha_init=1.0, fixed_alpha=False),
)
SCRATCH = itertools.count()


@pytest.fixture(autouse=True)
def _forget_verifications():
    ck._VERIFIED.clear()
    yield
    ck._VERIFIED.clear()


def transitions(n: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    next_ = TensorDict({OBSERVATION: torch.rand(n, 32, generator=g) + 0.1, REWARD: torch.rand(n, 1, generator=g),
                        DONE: torch.zeros(n, 1, dtype=torch.bool), TERMINATED: torch.zeros(n, 1, dtype=torch.bool)},
                       batch_size=[n])  # fmt: skip
    return TensorDict({OBSERVATION: torch.rand(n, 32, generator=g), ACTION: torch.rand(n, 2, generator=g) * 2 - 1,
                       NEXT: next_}, batch_size=[n])  # fmt: skip


def save(run: Path, steps: int):
    """A checkpoint of a tiny SAC run with ``steps`` transitions; returns (loss, buffer)."""
    _, loss = build_actor_and_loss(SETTINGS)
    optimisers = make_optimisers(loss, 1e-3, False)
    buffer = make_replay_buffer(500, 8, run / f"replay-{steps}")
    buffer.extend(transitions(steps, seed=steps))
    counters = {"env_steps": steps, "updates": steps // 2, "episodes": 1}
    ck.save_checkpoint(run, loss, optimisers, counters, buffer, best_lap=90.0)
    return loss, buffer


def load(run: Path):
    """Resume like OffPolicyTrainer.restore: (counters, buffer)."""
    _, loss = build_actor_and_loss(SETTINGS)
    optimisers = make_optimisers(loss, 1e-3, False)
    counters = {"env_steps": 0, "updates": 0, "episodes": 0}
    ck.load_checkpoint(run, loss, optimisers, counters)
    buffer = ck.load_replay(run, make_replay_buffer(500, 8, run / f"replay-resumed-{next(SCRATCH)}"))
    return counters, buffer


def memmap(run: Path) -> Path:
    return run / "checkpoint" / "replay" / "storage" / "next" / "observation.memmap"


# -- the checkpoint round trip ---------------------------------------------------------------


def test_a_checkpoint_carries_a_manifest_and_loads_back(tmp_path):
    run = tmp_path / "run"
    _, saved = save(run, 40)
    link = run / "checkpoint"
    assert link.is_symlink() and os.readlink(link) == ".checkpoint.versions/1"
    manifest = json.loads((link / MANIFEST).read_text())
    assert manifest["format"] == "racer.manifest/1"
    assert {"state.pt", "replay/storage/next/observation.memmap"} <= set(manifest["files"])
    entry = manifest["files"]["state.pt"]
    assert entry["size"] == (link / "state.pt").stat().st_size and len(entry["sha256"]) == 64
    counters, buffer = load(run)
    assert counters == {"env_steps": 40, "updates": 20, "episodes": 1} and len(buffer) == 40
    got = buffer.storage[:40][NEXT][OBSERVATION]
    assert torch.equal(got, saved.storage[:40][NEXT][OBSERVATION]) and (got != 0).all()


def test_the_previous_checkpoint_is_kept_and_older_ones_removed(tmp_path):
    run = tmp_path / "run"
    for steps in (10, 20, 30):
        save(run, steps)
    assert os.readlink(run / "checkpoint") == ".checkpoint.versions/3"
    assert sorted(p.name for p in (run / ".checkpoint.versions").iterdir()) == ["2", "3"]
    assert versions(run / "checkpoint") == [run / "checkpoint", run / ".checkpoint.versions" / "2"]


# -- damage ---------------------------------------------------------------------------------------


def test_a_truncated_replay_file_is_refused_by_name_when_there_is_no_earlier_checkpoint(tmp_path):
    """The report: truncate next/observation.memmap, resume: it loaded (zeros padded in); now it is refused."""
    run = tmp_path / "run"
    save(run, 60)
    os.truncate(memmap(run), 1000)
    with pytest.raises(ValueError) as e:
        load(run)
    message = str(e.value)
    assert str(memmap(run)) in message and "1000 bytes" in message and "truncated" in message
    assert "no good earlier one" in message and "without resume=" in message


def test_a_damaged_checkpoint_falls_back_to_the_previous_good_one(tmp_path, capsys):
    run = tmp_path / "run"
    save(run, 30)
    save(run, 60)
    os.truncate(memmap(run), 1000)
    counters, buffer = load(run)
    assert counters["env_steps"] == 30 and len(buffer) == 30  # the previous checkpoint, whole: state and buffer
    assert (buffer.storage[:30][NEXT][OBSERVATION] != 0).all()
    err = capsys.readouterr().err
    assert err.count("warning:") == 1 and str(memmap(run)) in err and ".checkpoint.versions/1" in err


def test_a_flipped_byte_is_caught_by_the_hash(tmp_path):
    run = tmp_path / "run"
    save(run, 30)
    path = run / "checkpoint" / "replay" / "storage" / "observation.memmap"
    data = bytearray(path.read_bytes())
    data[100] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256") as e:
        load(run)
    assert str(path) in str(e.value)


def test_a_missing_file_is_refused_by_name(tmp_path):
    run = tmp_path / "run"
    save(run, 30)
    (run / "checkpoint" / "replay" / "storage" / "meta.json").unlink()
    with pytest.raises(ValueError, match="meta.json is missing"):
        load(run)


def test_a_truncated_state_file_is_refused_by_name_without_torchs_advice(tmp_path):
    run = tmp_path / "run"
    save(run, 30)
    state = run / "checkpoint" / "state.pt"
    os.truncate(state, state.stat().st_size // 2)
    with pytest.raises(ValueError) as e:
        load(run)
    assert str(state) in str(e.value) and "truncated" in str(e.value)
    # unverifiable (a folder written before manifests): torch's failure, reworded, still names the file
    make_legacy(run)
    for size in (0, 10, 100, state.stat().st_size - 10):
        os.truncate(state, size)
        with pytest.raises(ValueError) as e:
            ck.read_state(run)
        assert f"{state} is damaged or not a racer checkpoint" in str(e.value)
        assert "weights_only=False" not in str(e.value) and "PytorchStreamReader" not in str(e.value)


def make_legacy(run: Path) -> None:
    """Turn a run's only checkpoint into what the earlier atomic_dir left: a real folder, no manifest."""
    legacy = run.parent / "legacy"
    os.rename(os.path.realpath(run / "checkpoint"), legacy)
    (run / "checkpoint").unlink()
    (run / ".checkpoint.versions").rmdir()
    os.rename(legacy, run / "checkpoint")
    (run / "checkpoint" / MANIFEST).unlink()


def test_a_legacy_checkpoint_without_manifest_is_read_with_a_warning_then_kept_as_the_previous(tmp_path, capsys):
    run = tmp_path / "run"
    save(run, 30)
    make_legacy(run)
    assert load(run)[0]["env_steps"] == 30
    assert "no MANIFEST.json" in capsys.readouterr().err
    save(run, 60)
    assert (run / "checkpoint").is_symlink()
    assert sorted(p.name for p in (run / ".checkpoint.versions").iterdir()) == ["1", "2"]
    verify_dir(run / ".checkpoint.versions" / "1")  # kept with a manifest of its own, as every version is
    assert load(run)[0]["env_steps"] == 60


def test_a_kept_version_without_its_manifest_is_damaged_and_the_verified_one_serves(tmp_path, capsys):
    """The report: the current version's MANIFEST.json gone and its replay memmap truncated, a verified version
    beside it: it was read unverified and 2,992 observations zero-filled; now the verified one serves."""
    run = tmp_path / "run"
    save(run, 30)
    save(run, 60)
    current = Path(os.path.realpath(run / "checkpoint"))
    (current / MANIFEST).unlink()
    os.truncate(memmap(run), 100)
    counters, buffer = load(run)
    assert counters["env_steps"] == 30 and len(buffer) == 30
    err = capsys.readouterr().err
    assert f"{run / 'checkpoint'} has no MANIFEST.json, which every kept version has" in err
    assert "previous checkpoint" in err and "unverified" not in err


def test_load_networks_reads_a_verified_checkpoint(tmp_path):
    run = tmp_path / "run"
    loss, _ = save(run, 30)
    _, other = build_actor_and_loss(SETTINGS)
    state = ck.load_networks(run, other)
    assert state["counters"]["env_steps"] == 30
    assert all(torch.equal(a, b) for a, b in zip(loss.state_dict().values(), other.state_dict().values()))


# -- student.pt -------------------------------------------------------------------------------------


def test_a_random_bytes_student_checkpoint_is_refused_by_name(tmp_path):
    path = tmp_path / "student.pt"
    rng = random.Random(0)
    for i in range(20):
        path.write_bytes(bytes(rng.getrandbits(8) for _ in range(3000)))
        with pytest.raises(ValueError) as e:
            Student.load(path)
        message = str(e.value)
        assert f"{path} is damaged or not a racer student checkpoint" in message, message
        assert "weights_only=False" not in message and e.value.__cause__ is None


def test_a_truncated_student_checkpoint_is_refused_and_a_good_one_loads(tmp_path):
    path = tmp_path / "student.pt"
    Student(hidden=(8,)).save(path)
    assert Student.load(path).hidden == (8,)
    os.truncate(path, path.stat().st_size - 5)
    with pytest.raises(ValueError, match="is damaged or not a racer student checkpoint"):
        Student.load(path)


def test_a_cached_base_students_manifest_entry_is_checked(tmp_path):
    folder = tmp_path / "bases" / "abc"
    with atomic_dir(folder) as tmp:
        Student(hidden=(8,)).save(tmp / "student.pt")
    data = bytearray((folder / "student.pt").read_bytes())
    data[-30] ^= 0x01  # still a readable zip, perhaps: the hash tells
    (folder / "student.pt").write_bytes(bytes(data))
    with pytest.raises(ValueError, match="sha256") as e:
        Student.load(folder / "student.pt")
    assert str(folder / "student.pt") in str(e.value)
    assert list((tmp_path / "bases").glob("*/student.pt")) == [folder / "student.pt"]  # the versions are hidden


# -- atomic_dir and atomic_path: crashes ------------------------------------------------------------


def write(folder: Path, text: str) -> None:
    with atomic_dir(folder) as tmp:
        (tmp / "sub").mkdir()
        (tmp / "sub" / "a.txt").write_text(text)


def test_an_exception_inside_the_block_leaves_the_old_folder(tmp_path):
    folder = tmp_path / "f"
    write(folder, "old")
    with pytest.raises(RuntimeError), atomic_dir(folder) as tmp:
        (tmp / "sub").mkdir()
        (tmp / "sub" / "a.txt").write_text("half")
        raise RuntimeError("killed")
    assert (folder / "sub" / "a.txt").read_text() == "old"
    verify_dir(folder)
    assert sorted(p.name for p in (tmp_path / ".f.versions").iterdir()) == ["1"]


@pytest.mark.parametrize("step", ["rename", "symlink", "replace"])
def test_a_crash_between_the_steps_leaves_the_old_folder_readable(tmp_path, monkeypatch, step):
    folder = tmp_path / "f"
    write(folder, "old")
    real = {"rename": os.rename, "symlink": os.symlink, "replace": os.replace}[step]

    def crash(*args, **kwargs):
        raise OSError("killed here")

    monkeypatch.setattr(atomic.os, step, crash)
    with pytest.raises(OSError, match="killed here"):
        write(folder, "new")
    monkeypatch.setattr(atomic.os, step, real)
    assert (folder / "sub" / "a.txt").read_text() == "old"
    verify_dir(folder)
    write(folder, "newer")  # the next write cleans up and succeeds
    assert (folder / "sub" / "a.txt").read_text() == "newer"
    assert sorted(p.name for p in (tmp_path / ".f.versions").iterdir()) == ["1", "2"]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_a_write_killed_midway_is_cleaned_up_by_the_next(tmp_path):
    """A SIGKILL leaves the temporary version behind (no except clause runs): the next write removes it."""
    folder = tmp_path / "f"
    write(folder, "old")
    stale = tmp_path / ".f.versions" / "2.tmp"
    (stale / "sub").mkdir(parents=True)
    (stale / "sub" / "a.txt").write_text("half")
    (tmp_path / ".f.link.tmp").symlink_to("nowhere")
    assert versions(folder) == [folder]  # a reader never sees it
    write(folder, "new")
    assert (folder / "sub" / "a.txt").read_text() == "new" and not stale.exists()
    assert not (tmp_path / ".f.link.tmp").is_symlink()


def test_a_legacy_folder_left_between_the_old_renames_is_adopted(tmp_path):
    """The earlier atomic_dir renamed the folder to .NAME.old before renaming the new one in: a crash between
    left no folder, only .NAME.old; it is a reader's fallback and becomes a version at the next write."""
    (tmp_path / ".f.old").mkdir()
    (tmp_path / ".f.old" / "x").write_text("old")
    (tmp_path / ".f.tmp").mkdir()
    assert versions(tmp_path / "f") == [tmp_path / ".f.old"]
    write(tmp_path / "f", "new")
    assert not (tmp_path / ".f.old").exists() and not (tmp_path / ".f.tmp").exists()
    assert (tmp_path / ".f.versions" / "1" / "x").read_text() == "old"


def test_nested_atomic_folders_survive_the_outer_rename(tmp_path):
    """A base build: atomic_dir(cache/key) around a run that writes atomic_dir(run/dataset) inside."""
    folder = tmp_path / "key"
    with atomic_dir(folder) as tmp, atomic_dir(tmp / "dataset") as inner:
        TensorDict(observation=torch.rand(8, 32), batch_size=[8]).memmap_(inner)
    manifest = verify_dir(folder)
    assert manifest["links"] == {"dataset": ".dataset.versions/1"}
    assert TensorDict.load_memmap(folder / "dataset")["observation"].shape == (8, 32)
    verify_dir(folder / "dataset")


def test_atomic_path_leaves_the_old_file_when_the_rename_fails(tmp_path, monkeypatch):
    path = tmp_path / "a.txt"
    write_text(path, "old")
    monkeypatch.setattr(atomic.os, "replace", lambda *a: (_ for _ in ()).throw(OSError("killed here")))
    with pytest.raises(OSError), atomic_path(path) as tmp:
        tmp.write_text("new")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_verify_dir_names_an_unreadable_manifest(tmp_path):
    write(tmp_path / "f", "x")
    (tmp_path / "f" / MANIFEST).write_text("{not json")
    with pytest.raises(ValueError, match="MANIFEST.json is damaged"):
        verify_dir(tmp_path / "f")
    (tmp_path / "f" / MANIFEST).unlink()
    with pytest.raises(FileNotFoundError, match="has no MANIFEST.json"):
        verify_dir(tmp_path / "f")


def test_a_first_write_that_fails_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError), atomic_dir(tmp_path / "f"):
        raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


WRITER = """
import os, sys
from pathlib import Path
from racer.atomic import atomic_dir
folder, i = Path(sys.argv[1]), 0
print("ready", flush=True)
while True:
    i += 1
    with atomic_dir(folder) as tmp:
        for k in range(4):
            (tmp / f"{k}.bin").write_bytes(bytes([i % 256]) * 200_000)
        (tmp / "n.txt").write_text(str(i))
"""


def test_a_writer_killed_at_random_moments_always_leaves_a_complete_folder(tmp_path):
    """SIGKILL (no except clause, no cleanup) at random points of a loop of writes: ``path`` is always there,
    complete and verified, and the next writer carries on."""
    import signal
    import subprocess
    import sys
    import time

    folder = tmp_path / "f"
    write(folder, "first")
    rng = random.Random(1)
    seen = set()
    for _ in range(8):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder)], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.01, 0.2))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        assert folder.is_dir()
        verify_dir(folder)
        if (folder / "n.txt").exists():
            n = (folder / "n.txt").read_text()
            assert all((folder / f"{k}.bin").read_bytes() == bytes([int(n) % 256]) * 200_000 for k in range(4))
            seen.add(n)
        # current, previous, and what a kill left: a stale .tmp, or a complete version never linked (or both)
        assert len(list((tmp_path / ".f.versions").iterdir())) <= 4
    assert seen  # some writes completed


def test_after_a_fallback_the_next_write_keeps_the_good_version_not_the_damaged_one(tmp_path):
    run = tmp_path / "run"
    save(run, 30)  # version 1
    save(run, 60)  # version 2, current
    os.truncate(memmap(run), 1000)
    assert load(run)[0]["env_steps"] == 30  # fell back to 1
    save(run, 40)  # version 3: the resumed run's next checkpoint
    assert sorted(p.name for p in (run / ".checkpoint.versions").iterdir()) == ["1", "3"]


# -- the report, end to end on real TORCS -------------------------------------------------------------


@pytest.mark.torcs
def test_a_resumed_run_falls_back_from_a_truncated_checkpoint_on_real_torcs(tmp_path, port):
    import subprocess
    import sys

    run = tmp_path / "run"  # checkpoints at 200 (kept as the previous) and 300 (the current, truncated below)
    first = subprocess.run([sys.executable, "-m", "racer.train", f"hydra.run.dir={run}", f"env.port={port}",
                            "+exp=sac", "loss.compile=false", "total_steps=300", "checkpoint_every=200", "collector.warmup_steps=150",
                            "replay.size=5000", "logger.log_every=50"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    os.truncate(memmap(run), 100000)  # as in the report
    out = subprocess.run([sys.executable, "-m", "racer.train", f"resume={run}", f"env.port={port}", "total_steps=350",
                          f"hydra.run.dir={tmp_path / 'resume-log'}"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert f"warning: {memmap(run)} is 100000 bytes" in out.stderr and ".checkpoint.versions/1 instead" in out.stderr
    assert f"resumed {run} at 200 steps, 200 transitions" in out.stdout
    state = torch.load(run / "checkpoint" / "state.pt", weights_only=True)
    assert state["counters"]["env_steps"] == 350
    assert sorted(p.name for p in (run / ".checkpoint.versions").iterdir()) == ["1", "3"]  # the damaged one dropped
    verify_dir(run / "checkpoint")
    verify_dir(run / ".checkpoint.versions" / "1")  # the resumed run copied it, never wrote into it


def test_a_checkpoint_link_to_a_deleted_version_falls_back_with_a_warning(tmp_path, capsys):
    run = tmp_path / "run"
    save(run, 30)
    save(run, 60)
    atomic._remove(run / ".checkpoint.versions" / "2")
    assert load(run)[0]["env_steps"] == 30
    err = capsys.readouterr().err
    assert err.count("warning:") == 1 and "links to .checkpoint.versions/2, which is missing" in err


def test_when_every_kept_checkpoint_is_damaged_the_message_names_the_current_ones_file(tmp_path):
    run = tmp_path / "run"
    save(run, 30)
    save(run, 60)
    os.truncate(memmap(run), 1000)
    os.truncate(run / ".checkpoint.versions" / "1" / "state.pt", 10)
    with pytest.raises(ValueError) as e:
        load(run)
    message = str(e.value)
    assert message.startswith(f"{memmap(run)} is 1000 bytes") and "the 1 earlier one kept beside it too" in message


@pytest.mark.torcs
def test_a_resume_with_an_edited_config_is_refused_by_setting_and_leaves_no_torcs_folder(tmp_path, port):
    import subprocess
    import sys
    import tempfile

    run = tmp_path / "run"
    first = subprocess.run([sys.executable, "-m", "racer.train", f"hydra.run.dir={run}", f"env.port={port}",
                            "+exp=sac", "loss.compile=false", "total_steps=200", "checkpoint_every=200", "collector.warmup_steps=150",
                            "replay.size=5000", "logger.log_every=50"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    config = run / "config.yaml"
    text = config.read_text()
    assert "  size: 5000\n" in text
    config.write_text(text.replace("  size: 5000\n", "  size: 6000\n"))
    folders = lambda: set(Path(tempfile.gettempdir()).glob(f"racer-torcs-{port}-*"))  # noqa: E731
    before = folders()
    out = subprocess.run([sys.executable, "-m", "racer.train", f"resume={run}", f"env.port={port}", "total_steps=300",
                          f"hydra.run.dir={tmp_path / 'resume-log'}"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 2, out.stdout[-2000:] + out.stderr[-2000:]
    assert f"error: {config} differs" in out.stderr and "replay.size=6000 (the checkpoint's: 5000)" in out.stderr
    assert "Traceback" not in out.stderr
    assert folders() == before  # the refused resume closed its TORCS and removed its work folder


FULL_DISK_CHILD = """
import sys
from pathlib import Path
import torch
sys.path.insert(0, "tests")
from test_checkpoint_integrity import save
from racer.atomic import atomic_dir, verify_dir
from racer.errors import exit_on_error

run = Path(sys.argv[1]) / "run"
save(run, 30)  # fits
first = (run / "checkpoint").resolve()

@exit_on_error
def main():
    try:
        with atomic_dir(run / "checkpoint") as tmp:  # as save_checkpoint writes state.pt: 8 MB does not fit
            torch.save({"loss": torch.zeros(2_000_000)}, tmp / "state.pt")
    finally:
        verify_dir(first)  # the previous version is intact, and still the current one
        assert (run / "checkpoint").resolve() == first
main()
"""


def test_a_checkpoint_that_fills_the_disk_is_one_error_line_and_the_previous_one_stays(tmp_path):
    """On a 4 MB file system of its own (a private mount namespace): the second checkpoint does not fit."""
    import subprocess
    import sys

    disk = tmp_path / "disk"
    disk.mkdir()
    script = f"mount -t tmpfs -o size=4m tmpfs {disk} && exec {sys.executable} -c \"$0\" {disk}"
    proc = subprocess.run(["unshare", "--mount", "--map-root-user", "sh", "-c", script, FULL_DISK_CHILD],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith(f"error: no space left on the device of {disk / 'run'}") and "Traceback" not in proc.stderr
    assert "what it replaces is intact" in lines[-1]
