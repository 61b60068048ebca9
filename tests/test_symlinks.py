"""No write leaves the run folder, and a refusal changes nothing.

Each file a run creates, rewrites, appends to or replaces (the lock, observables.h5,
analysis.h5, the GSD trajectory, checkpoint.npz, run.json, config.yaml, the movie, the
latest and snapshot PNGs) is planted as a symbolic link to a file outside the folder
before a new run, a ``--resume``, an extension (a later ``integrator.t_end``) and a
``--force``: the run refuses with one line naming the file, and neither the file outside
nor the folder changes. The same for a hard link where a file is appended to in place,
for the checks that refuse a resume or an extension (a bad GSD, a 0-byte observables.h5,
other physics ...: the folder is hashed before and after), and for ``render`` into a
read-only run folder or through a link in its ``render/`` folder.

The runs are a school of 40 agents on one thread over 20 steps, every writer on; the
tests drive the command line (``taichi_school.cli.main``) in a temporary current
directory, so they read the same on any layout of the package.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
import yaml

import taichi_school as ts
from taichi_school.cli import main

from conftest import tiny_config

pytest.importorskip("h5py")
pytest.importorskip("gsd.hoomd")
pytest.importorskip("imageio_ffmpeg")

#: 20 steps of 40 agents on one thread, every writer on (snapshot at t = 0.05, step 10).
CFG = tiny_config("links", t_end=0.1, seed=4, backend={"threads": 1},
                  output={"observe_every": 0.05, "trajectory_every": 0.05},
                  analysis={"swirl_every": 0.05, "density_every": 0.05},
                  render={"every": 0.05, "size": [64, 48], "snapshot_times": [0.05]})

#: Every file of the run folder that a run writes.
FILES = [".lock", "observables.h5", "analysis.h5", "trajectory.gsd", "checkpoint.npz", "run.json",
         "config.yaml", "movie.mp4", "latest.png", "snapshot-final.png", "snapshot-t0.05.png"]
#: The files a resume or an extension appends to in place.
APPENDED = [".lock", "observables.h5", "analysis.h5", "trajectory.gsd"]
MODES = ["new", "resume", "extend", "force"]


# --------------------------------------------------------------------------- helpers

def folder_hash(folder: Path) -> str:
    """One hash of everything below ``folder``: the listing, each file's bytes, each
    link's target (links are not followed)."""
    h = hashlib.sha256()
    for root, dirs, files in os.walk(folder, followlinks=False):
        dirs.sort()
        for name in sorted(dirs + files):
            p = Path(root) / name
            h.update(str(p.relative_to(folder)).encode() + b"\0")
            if p.is_symlink():
                h.update(b"link:" + os.readlink(p).encode())
            elif p.is_file():
                h.update(p.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


def file_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def error_line(capsys) -> str:
    """The one line the command wrote on stderr: an error, no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("taichi-school: error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """``done``: a completed run of :data:`CFG`; ``stopped``: one interrupted by a
    SIGTERM at step 10 of 20 (t = 0.05), as a user or a batch system would."""
    base = tmp_path_factory.mktemp("links")
    (base / "cfg.yaml").write_text(yaml.safe_dump(CFG), encoding="utf-8")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(base)
        assert main(["run", "cfg.yaml", "--out", "done"]) == 0
        original = ts.Simulation.step
        sent = []

        def step(self, *args, **kwargs):
            out = original(self, *args, **kwargs)
            if self.step_count >= 10 and not sent:
                sent.append(1)
                os.kill(os.getpid(), signal.SIGTERM)
            return out

        mp.setattr(ts.Simulation, "step", step)
        assert main(["run", "cfg.yaml", "--out", "stopped"]) == 128 + signal.SIGTERM
    return base


@pytest.fixture
def here(runs, tmp_path, monkeypatch) -> Path:
    """A fresh current directory holding ``cfg.yaml`` and the folder ``outside/``."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(runs / "cfg.yaml", tmp_path / "cfg.yaml")
    (tmp_path / "outside").mkdir()
    return tmp_path


def prepare(here: Path, runs: Path, mode: str) -> tuple[Path, list[str]]:
    """The run folder ``r`` for ``mode`` and the command that continues or starts it."""
    r = here / "r"
    if mode == "new":
        r.mkdir()
        return r, ["run", "cfg.yaml", "--out", "r"]
    shutil.copytree(runs / ("stopped" if mode == "resume" else "done"), r, symlinks=True)
    return r, {"resume": ["run", "r", "--resume"],
               "extend": ["run", "r", "--set", "integrator.t_end=0.2"],
               "force": ["run", "cfg.yaml", "--out", "r", "--force"]}[mode]


def outside_copy(here: Path, runs: Path, r: Path, name: str) -> Path:
    """A file outside the run folder: a copy of the run's ``name`` (of the completed run's
    when the folder has none), else a few bytes of a user's."""
    target = here / "outside" / (name.lstrip(".") or "file")
    source = next((p for p in (r / name, runs / "done" / name) if p.is_file()), None)
    if source is not None:
        shutil.copy(source, target)
    else:
        target.write_bytes(b"precious bytes of another run\n")
    return target


# --------------------------------------------------------------------------- symbolic links

@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", FILES)
def test_a_file_planted_as_a_symlink_is_refused_and_never_followed(here, runs, capsys, name,
                                                                    mode):
    r, cmd = prepare(here, runs, mode)
    target = outside_copy(here, runs, r, name)
    (r / name).unlink(missing_ok=True)
    (r / name).symlink_to(target)
    before, outside = folder_hash(r), file_hash(target)
    capsys.readouterr()
    rc = main(cmd)
    assert file_hash(target) == outside, "written through the link"
    assert folder_hash(r) == before, "the folder changed"
    line = error_line(capsys)
    assert rc == 2
    assert f"r/{name} is a symbolic link" in line, line


@pytest.mark.parametrize("mode", ["resume", "extend"])
@pytest.mark.parametrize("name", APPENDED)
def test_a_hard_link_where_a_file_is_appended_to_is_refused(here, runs, capsys, name, mode):
    r, cmd = prepare(here, runs, mode)
    target = here / "outside" / (name.lstrip(".") or "file")
    if (r / name).is_file():
        os.link(r / name, target)
    else:  # the lock: a file of the user's, linked into the folder
        target.write_bytes(b"precious bytes of another run\n")
        os.link(target, r / name)
    before, outside = folder_hash(r), file_hash(target)
    capsys.readouterr()
    rc = main(cmd)
    assert file_hash(target) == outside, "written into the file's other name"
    assert folder_hash(r) == before, "the folder changed"
    line = error_line(capsys)
    assert rc == 2
    assert f"r/{name} is a hard link (2 names" in line, line


# --------------------------------------------------------------------------- refusals change nothing

def _garbage(p: Path) -> None:
    p.write_bytes(b"not what it should be\n" * 50)


def _empty(p: Path) -> None:
    p.write_bytes(b"")


def _half(p: Path) -> None:
    data = p.read_bytes()
    p.write_bytes(data[:len(data) // 2])


def _one_frame(p: Path) -> None:
    """Keep the first frame of the GSD file ``p`` (fewer than the checkpoint counts)."""
    import gsd.hoomd
    with gsd.hoomd.open(str(p), "r") as src:
        first = src[0]
    tmp = p.with_name("one-frame.gsd")
    with gsd.hoomd.open(str(tmp), "w") as dst:
        dst.append(first)
    os.replace(tmp, p)


def _one_record(p: Path) -> None:
    """Cut every time series of observables.h5 ``p`` to its first record."""
    import h5py
    with h5py.File(p, "r+") as f:
        for ds in f.values():
            if isinstance(ds, h5py.Dataset) and str(ds.attrs.get("dims", "")).startswith("t"):
                ds.resize(1, axis=0)


#: (file, how it is spoiled, what the one line says), for a resume and an extension.
SPOILED = {
    "bad-gsd": ("trajectory.gsd", _garbage, "trajectory.gsd cannot be read"),
    "half-gsd": ("trajectory.gsd", _half, "trajectory.gsd cannot be read"),
    "short-gsd": ("trajectory.gsd", _one_frame, "holds 1 frames but the checkpoint"),
    "no-gsd": ("trajectory.gsd", None, "trajectory.gsd is missing"),
    "empty-observables": ("observables.h5", _empty, "observables.h5 cannot be opened"),
    "short-observables": ("observables.h5", _one_record, "observables.h5 holds 1 records"),
    "empty-analysis": ("analysis.h5", _empty, "analysis.h5 cannot be opened"),
    "bad-checkpoint": ("checkpoint.npz", _garbage, "checkpoint.npz cannot be read"),
}


@pytest.mark.parametrize("mode", ["resume", "extend"])
@pytest.mark.parametrize("case", sorted(SPOILED))
def test_a_refused_resume_or_extension_changes_nothing(here, runs, capsys, case, mode):
    name, spoil, says = SPOILED[case]
    r, cmd = prepare(here, runs, mode)
    if spoil is None:
        (r / name).unlink()
    else:
        spoil(r / name)
    before = folder_hash(r)
    capsys.readouterr()
    rc = main(cmd)
    assert folder_hash(r) == before, "the refused run changed the folder"
    line = error_line(capsys)
    assert rc == 2
    assert says in line, line


@pytest.mark.parametrize("how", [["--set", "model.zeta=0.7"], ["--set", "output.observe_every=0.1"]],
                         ids=["other-physics", "other-recording"])
def test_an_extension_refused_for_other_settings_changes_nothing(here, runs, capsys, how):
    r, _ = prepare(here, runs, "extend")
    before = folder_hash(r)
    capsys.readouterr()
    assert main(["run", "r", "--set", "integrator.t_end=0.2", *how]) == 2
    assert folder_hash(r) == before
    error_line(capsys)


# --------------------------------------------------------------------------- render

@pytest.fixture
def read_only(here):
    """A read-only bind mount of ``here / "ro"`` (root ignores chmod); skips where it
    cannot be made. Unmounted afterwards."""
    ro = here / "ro"
    ro.mkdir()
    mounted = False

    def sh(*args) -> bool:
        try:
            return subprocess.run(args, capture_output=True, timeout=30).returncode == 0
        except (OSError, subprocess.SubprocessError):
            return False

    def mount() -> Path:
        nonlocal mounted
        if not (shutil.which("mount") and sh("mount", "--bind", str(ro), str(ro))):
            pytest.skip("no read-only bind mount here (needs root and mount)")
        mounted = True
        if not sh("mount", "-o", "remount,bind,ro", str(ro)):
            pytest.skip("cannot remount the bind mount read-only")
        if os.access(ro, os.W_OK) and _writable(ro):
            pytest.skip("the read-only mount is writable")
        return ro

    yield mount
    if mounted:
        sh("umount", str(ro))


def _writable(folder: Path) -> bool:
    try:
        (folder / ".probe").write_bytes(b"")
    except OSError:
        return False
    (folder / ".probe").unlink()
    return True


@pytest.mark.parametrize("with_render_folder", [False, True], ids=["no-render-folder", "render-folder"])
def test_render_into_a_read_only_run_folder_is_one_line(here, runs, capsys, read_only,
                                                        with_render_folder):
    shutil.copytree(runs / "done", here / "ro", dirs_exist_ok=True)
    if with_render_folder:
        (here / "ro" / "render").mkdir()
    ro = read_only()
    before = folder_hash(ro)
    capsys.readouterr()
    rc = main(["render", "ro", "--size", "64x48"])
    assert folder_hash(ro) == before
    line = error_line(capsys)
    assert rc == 2
    assert "cannot write ro/render" in line and "Read-only file system" in line, line


@pytest.mark.parametrize("name", ["movie.mp4", ".movie.partial.mp4", "snapshot-final.png"])
def test_render_never_writes_through_a_link_in_its_folder(here, runs, capsys, name):
    shutil.copytree(runs / "done", here / "r")
    (here / "r" / "render").mkdir()
    target = here / "outside" / "picture"
    target.write_bytes(b"a picture of another run\n")
    (here / "r" / "render" / name).symlink_to(target)
    outside = file_hash(target)
    capsys.readouterr()
    rc = main(["render", "r", "--size", "64x48"])
    assert file_hash(target) == outside, "written through the link"
    assert (here / "r" / "render" / name).is_symlink()
    line = error_line(capsys)
    assert rc == 2
    assert f"r/render/{name}" in line and "symbolic link" in line, line
