"""A run folder is the run's alone (issue 9): what ``taichi-school run`` does to folders it
did not make, what ``--force`` removes, the one-line errors of unwritable or impossible
folders and of a run.json of the wrong shape, the ``.lock`` and the files' modes.

Each test drives the command line (``taichi_school.cli.main``) in a temporary current
directory, so it reads the same on any layout of the package; the few real runs are a
school of 30 agents over 20 steps.
"""
from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import taichi_school as ts
from taichi_school.cli import main

from conftest import tiny_config

#: One replica, 20 steps: observables every 10, trajectory frames every 10.
CFG = tiny_config("safety", N=30, t_end=0.1, seed=2,
                  output={"observe_every": 0.05, "trajectory_every": 0.05})
#: The same school with every writer on: online analysis, movie, latest.png, snapshots.
CFG_ALL = tiny_config("safety-all", N=30, t_end=0.1, seed=2,
                      output={"observe_every": 0.05, "trajectory_every": 0.05},
                      analysis={"swirl_every": 0.05, "density_every": 0.05},
                      render={"every": 0.05, "size": [96, 64], "snapshot_times": [0.05]})


@pytest.fixture
def here(tmp_path, monkeypatch) -> Path:
    """A fresh current directory holding ``cfg.yaml`` (:data:`CFG`) and ``all.yaml``."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(CFG), encoding="utf-8")
    (tmp_path / "all.yaml").write_text(yaml.safe_dump(CFG_ALL), encoding="utf-8")
    return tmp_path


def error_line(capsys) -> str:
    """The one line the command wrote on stderr: an error, no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("taichi-school: error: "), err
    return lines[0]


def snapshot(folder: Path) -> dict:
    """Every entry below ``folder`` (hidden ones and the lock included): its content or "dir"."""
    out = {}
    for p in sorted(folder.rglob("*")):
        out[str(p.relative_to(folder))] = "dir" if p.is_dir() else p.read_bytes()
    return out


def user_folder(folder: Path) -> dict:
    """A folder of a user's own files, some with the names a run uses."""
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text("my own config\n")
    (folder / "important.tmp").write_text("keep me\n")
    (folder / ".checkpoint-x.npz").write_text("mine\n")
    (folder / "observables.h5").write_text("not HDF5\n")
    (folder / "sub").mkdir()
    (folder / "sub" / "notes.txt").write_text("notes\n")
    return snapshot(folder)


def fake_run_json(folder: Path, cfg=None, **extra) -> None:
    """A run.json as a run of this project writes it (format, hash, status, files)."""
    folder.mkdir(parents=True, exist_ok=True)
    from taichi_school.runfolder import RUN_FORMAT
    meta = {"format": RUN_FORMAT, "name": "old", "status": "completed",
            "hash": ts.load_config(cfg).hash8() if cfg is not None else "0badf00d",
            "config": cfg or {}, "t": 1.0, "sessions": [], **extra}
    (folder / "run.json").write_text(json.dumps(meta), encoding="utf-8")


# --------------------------------------------------------------------------- a user's folder

@pytest.mark.parametrize("force", [False, True], ids=["plain", "force"])
def test_a_folder_that_holds_no_run_is_refused_and_left_as_it_was(here, capsys, force):
    before = user_folder(here / "mine")
    rc = main(["run", "cfg.yaml", "--out", "mine"] + (["--force"] if force else []))
    assert rc == 2
    line = error_line(capsys)
    assert "mine" in line and "no run.json" in line and "--out" in line
    assert snapshot(here / "mine") == before  # nothing overwritten, nothing removed, no .lock


def test_an_empty_folder_and_one_with_only_a_stale_lock_are_fine(here, capsys):
    (here / "empty").mkdir()
    (here / "empty" / ".lock").write_text("pid 1 on gone\n")  # left by a killed run
    assert main(["run", "cfg.yaml", "--out", "empty"]) == 0, capsys.readouterr().err
    assert (here / "empty" / "run.json").is_file() and not (here / "empty" / ".lock").exists()


def test_force_removes_only_the_files_the_run_recorded(here, capsys):
    assert main(["run", "cfg.yaml", "--out", "r"]) == 0, capsys.readouterr().err
    r = here / "r"
    ours = {"run.json", "config.yaml", "checkpoint.npz", "observables.h5", "trajectory.gsd"}
    assert {p.name for p in r.iterdir()} == ours
    users = {"important.tmp": b"keep me", ".checkpoint-x.npz": b"mine",
             "trajectory-r1.gsd": b"not this run's (R = 1)", "notes.txt": b"notes",
             "trajectory.gsd.bak": b"a copy"}
    for name, data in users.items():
        (r / name).write_bytes(data)
    debris = r / ".checkpoint.npz.k2j4h5.tmp"  # an atomic write of a run killed meanwhile
    debris.write_bytes(b"half a checkpoint")
    # A hard link keeps the old file's inode alive, so the new file cannot reuse its number.
    old = here / "trajectory-before-force.gsd"
    os.link(r / "trajectory.gsd", old)
    capsys.readouterr()
    assert main(["run", "cfg.yaml", "--out", "r", "--force"]) == 0, capsys.readouterr().err
    for name, data in users.items():
        assert (r / name).read_bytes() == data, name
    assert not debris.exists()
    assert {p.name for p in r.iterdir()} == ours | set(users)
    assert not (r / "trajectory.gsd").samefile(old)  # written anew
    assert json.loads((r / "run.json").read_text())["status"] == "completed"


def test_force_on_an_old_run_folder_removes_what_its_run_json_lists(here, capsys):
    old = here / "old"
    listed = ["observables.h5", "trajectory-r000.gsd", "trajectory-r001.gsd", "analysis.h5",
              "movie-r000.mp4", "latest-r000.png", "snapshot-final-r000.png", "config.yaml",
              "checkpoint.npz"]
    fake_run_json(old, files={"run": "run.json", "config": "config.yaml",
                              "checkpoint": "checkpoint.npz", "observables": ["observables.h5"],
                              "trajectory": ["trajectory-r000.gsd", "trajectory-r001.gsd"],
                              "analysis": ["analysis.h5"],
                              "movie": ["movie-r000.mp4", "latest-r000.png",
                                        "snapshot-final-r000.png"],
                              "hostile": ["../outside.txt", str(here / "abs.txt"), "", 7, None]})
    for name in listed:
        (old / name).write_text("old run\n")
    (here / "outside.txt").write_text("outside\n")
    (here / "abs.txt").write_text("absolute\n")
    (old / "trajectory-r002.gsd").write_text("a user's, not listed\n")
    (old / "snapshot-mine.png").write_text("a user's picture\n")
    assert main(["run", "cfg.yaml", "--out", "old", "--force"]) == 0, capsys.readouterr().err
    names = {p.name for p in old.iterdir()}
    assert names == {"run.json", "config.yaml", "checkpoint.npz", "observables.h5",
                     "trajectory.gsd", "trajectory-r002.gsd", "snapshot-mine.png"}
    assert (old / "trajectory-r002.gsd").read_text() == "a user's, not listed\n"
    assert (here / "outside.txt").read_text() == "outside\n"
    assert (here / "abs.txt").read_text() == "absolute\n"


def test_force_refuses_to_overwrite_a_file_the_run_did_not_record(here, capsys):
    f = here / "f"
    fake_run_json(f, files={"run": "run.json", "observables": ["observables.h5"]})
    (f / "observables.h5").write_text("old run\n")
    (f / "trajectory.gsd").write_text("a user's trajectory, not the run's\n")
    before = snapshot(f)
    assert main(["run", "cfg.yaml", "--out", "f", "--force"]) == 2
    line = error_line(capsys)
    assert "trajectory.gsd" in line and "did not record" in line
    assert snapshot(f) == before


# --------------------------------------------------------------------------- one line, exit 2

def _sys_is_read_only() -> bool:
    try:
        os.mkdir("/sys/taichi-school-probe")
    except OSError:
        return True
    os.rmdir("/sys/taichi-school-probe")
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux") or not os.path.isdir("/sys/fs")
                    or not _sys_is_read_only(), reason="needs Linux's read-only /sys")
@pytest.mark.parametrize("out", ["/sys/taichi-school-test/run", "/sys/fs"],
                         ids=["cannot-create", "cannot-write-in"])
def test_an_unwritable_out_is_one_line(here, capsys, out):
    assert main(["run", "cfg.yaml", "--out", out]) == 2
    line = error_line(capsys)
    assert out in line and ("permitted" in line or "denied" in line)
    assert not os.path.exists("/sys/taichi-school-test")


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0,
                    reason="permissions do not stop root")
def test_a_read_only_folder_is_one_line(here, capsys):
    (here / "ro").mkdir()
    (here / "ro").chmod(0o555)
    try:
        assert main(["run", "cfg.yaml", "--out", "ro/run"]) == 2
        assert "Permission denied" in error_line(capsys)
        assert main(["run", "cfg.yaml", "--out", "ro"]) == 2
        assert "Permission denied" in error_line(capsys)
    finally:
        (here / "ro").chmod(0o755)
    assert list((here / "ro").iterdir()) == []


def test_a_name_too_long_is_one_line_and_leaves_no_folder(here, capsys):
    long = tiny_config("x" * 300, N=30, t_end=0.1)
    (here / "long.yaml").write_text(yaml.safe_dump(long), encoding="utf-8")
    assert main(["run", "long.yaml"]) == 2
    assert "too long" in error_line(capsys)
    assert not (here / "renders").exists()  # the default folder's parent is not left behind
    assert main(["run", "cfg.yaml", "--out", "a/b/" + "y" * 300]) == 2
    assert "too long" in error_line(capsys)
    assert not (here / "a").exists()
    assert main(["run", "z" * 300]) == 2  # a CONFIG name too long for the file system
    assert "too long" in error_line(capsys)
    assert sorted(p.name for p in here.iterdir()) == ["all.yaml", "cfg.yaml", "long.yaml"]


@pytest.mark.parametrize("text", ["[1, 2]", '"a string"', "3", "null", "true"])
@pytest.mark.parametrize("how", [[], ["--resume"], ["--force"], "folder"],
                         ids=["plain", "resume", "force", "as-config"])
def test_a_run_json_that_is_not_an_object_is_one_line(here, capsys, text, how):
    (here / "j").mkdir()
    (here / "j" / "run.json").write_text(text + "\n")
    (here / "j" / "observables.h5").write_text("whatever\n")
    before = snapshot(here / "j")
    argv = ["run", "j"] if how == "folder" else ["run", "cfg.yaml", "--out", "j", *how]
    assert main(argv) == 2
    line = error_line(capsys)
    assert "run.json" in line and "not an object" in line
    assert snapshot(here / "j") == before


def test_a_run_json_of_another_program_is_refused_even_with_force(here, capsys):
    (here / "o").mkdir()
    (here / "o" / "run.json").write_text('{"tool": "something else", "files": ["x"]}\n')
    (here / "o" / "x").write_text("theirs\n")
    before = snapshot(here / "o")
    assert main(["run", "cfg.yaml", "--out", "o", "--force"]) == 2
    assert "not a taichi-school run" in error_line(capsys)
    assert snapshot(here / "o") == before


# --------------------------------------------------------------------------- the lock

def test_the_lock_is_removed_when_a_run_is_refused_or_ends(here, capsys):
    fake_run_json(here / "done", CFG)  # a completed run of this config: refused
    assert main(["run", "cfg.yaml", "--out", "done"]) == 2
    assert "completed run" in error_line(capsys)
    assert sorted(p.name for p in (here / "done").iterdir()) == ["run.json"]
    assert main(["run", "cfg.yaml", "--out", "done", "--resume"]) == 0  # nothing to do
    assert not (here / "done" / ".lock").exists()
    assert main(["run", "cfg.yaml", "--out", "new", "--resume"]) == 2  # nothing to resume
    assert not (here / "new").exists()


def test_a_held_lock_stays_and_keeps_a_second_run_out(here, capsys):
    fcntl = pytest.importorskip("fcntl")
    fake_run_json(here / "busy", CFG, status="running")
    with open(here / "busy" / ".lock", "a+") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(["run", "cfg.yaml", "--out", "busy", "--resume"]) == 2
        assert "another taichi-school process" in error_line(capsys)
        assert (here / "busy" / ".lock").exists()  # not the refused run's to remove


def test_a_newcomer_that_opened_a_removed_lock_takes_the_new_one(tmp_path, monkeypatch):
    """The holder removes .lock while holding it; a process that opened the file just
    before must not lock that orphan (two runs would then both "hold" the folder)."""
    pytest.importorskip("fcntl")
    from taichi_school.errors import RunError
    from taichi_school.run import folder as folder_mod
    lock = folder_mod.FolderLock(tmp_path)
    real_open = open
    calls = []

    def racing_open(path, *args, **kwargs):
        handle = real_open(path, *args, **kwargs)
        if not calls:  # the holder before us releases right after our open
            os.unlink(path)
        calls.append(path)
        return handle

    monkeypatch.setattr(folder_mod, "open", racing_open, raising=False)
    lock.acquire()
    try:
        assert len(calls) == 2
        assert os.path.samestat(os.fstat(lock.handle.fileno()), os.stat(tmp_path / ".lock"))
        second = folder_mod.FolderLock(tmp_path)
        with pytest.raises(RunError, match="another taichi-school process"):
            second.acquire()
    finally:
        lock.release()
    assert not (tmp_path / ".lock").exists()


# --------------------------------------------------------------------------- modes

def sigterm_after(monkeypatch, step_count: int):
    """``Simulation.step`` sends this process one SIGTERM once the step count reaches
    ``step_count``; returns the original (to put back before the resume)."""
    import signal
    original = ts.Simulation.step
    sent = []

    def step(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        if self.step_count >= step_count and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGTERM)
        return out

    monkeypatch.setattr(ts.Simulation, "step", step)
    return original


def modes(folder: Path) -> dict:
    return {p.name: stat.S_IMODE(p.stat().st_mode) for p in folder.iterdir()}


@pytest.mark.parametrize("umask, resumed", [(0o022, True), (0o027, False)],
                         ids=["022-interrupted-and-resumed", "027"])
def test_every_file_of_a_run_gets_the_mode_of_the_umask(here, capsys, monkeypatch, umask, resumed):
    """0644 under the usual umask (GSD creates its files 0640, mkstemp 0600), 0640 under 027."""
    want = 0o666 & ~umask
    old = os.umask(umask)
    try:
        if resumed:
            original = sigterm_after(monkeypatch, 3)  # interrupted at step 5 of 20
            assert main(["run", "all.yaml", "--out", "m"]) == 143, capsys.readouterr().err
            monkeypatch.setattr(ts.Simulation, "step", original)
            got = modes(here / "m")
            assert got and set(got.values()) == {want}, {n: oct(m) for n, m in got.items()}
            assert main(["run", "m", "--resume"]) == 0, capsys.readouterr().err
        else:
            assert main(["run", "all.yaml", "--out", "m"]) == 0, capsys.readouterr().err
    finally:
        os.umask(old)
    names = modes(here / "m")
    assert {"trajectory.gsd", "observables.h5", "analysis.h5", "movie.mp4", "latest.png",
            "snapshot-final.png", "checkpoint.npz", "config.yaml", "run.json"} <= set(names), names
    assert ("movie.part2.mp4" in names) == resumed
    assert ".lock" not in names
    assert set(names.values()) == {want}, {n: oct(m) for n, m in names.items()}


def test_a_truncated_trajectory_keeps_the_usual_mode(tmp_path):
    gsd_hoomd = pytest.importorskip("gsd.hoomd")
    import taichi_school.run as run_package
    truncate_gsd = getattr(run_package, "truncate_gsd", None)  # an older layout had it there
    if truncate_gsd is None:
        from taichi_school.writers.trajectory_gsd import truncate_gsd
    path = tmp_path / "t.gsd"
    with gsd_hoomd.open(str(path), "w") as f:
        for step in range(3):
            frame = gsd_hoomd.Frame()
            frame.configuration.step = step
            frame.particles.N = 2
            frame.particles.position = np.zeros((2, 3), dtype=np.float32)
            f.append(frame)
    old = os.umask(0o022)
    try:
        path.chmod(0o644)
        assert truncate_gsd(path, 1) == 3
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert not list(tmp_path.glob("*.tmp"))
