"""Disk full, file too large, I/O errors: writes that cannot corrupt what was recorded.

A run whose files cannot be written any more (``ulimit -f``: EFBIG; a full
filesystem: ENOSPC; an I/O error: EIO) must stop with exit 1, never crash in a C
library (exit 139), leave run.json saying the truth (``failed``, a reason naming
the file and the OS error, the last good checkpoint), leave every HDF5 and GSD
file readable up to its last complete record, and, once the limit is lifted,
``--resume`` must give the files of an uninterrupted run (bit for bit: CPU,
float64).

The runs are the real command in a subprocess on tiny schools (40 agents); the
file-size limit is set in the child (``RLIMIT_FSIZE`` via ``preexec_fn``), the
full filesystem is a small tmpfs mounted for the test (root only; skipped with
the reason otherwise), the I/O error is injected into the HDF5 writes of one file.
"""
from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

h5py = pytest.importorskip("h5py")
pytest.importorskip("gsd.hoomd")
import gsd.fl  # noqa: E402

from taichi_school.errors import OutputError, TaichiSchoolError  # noqa: E402
from taichi_school.runfolder import RUN_JSON_RESERVE, write_json_atomic  # noqa: E402
from taichi_school.writers import h5 as h5_module  # noqa: E402
from taichi_school.writers.h5 import RecordFile  # noqa: E402

from conftest import subprocess_env, tiny_config  # noqa: E402

#: Two replicas of 80 agents, every writer but the movie; the GSD files grow the most (a
#: frame every 0.01), checkpoints every 0.1 wall seconds.
WIDE = tiny_config("wide", N=80, t_end=1.5, replicas=2, seed=3,
                   output={"observe_every": 0.05, "trajectory_every": 0.01, "checkpoint_every": 0.1},
                   analysis={"start": 0.5, "msd_every": 0.05, "density_every": 0.5,
                             "swirl_every": 0.05})
#: The same school (the same kernels), a record every 0.01 and no trajectory:
#: observables.h5 takes a new chunk in the middle of the run.
DENSE = tiny_config("dense", N=80, t_end=1.2, replicas=2, seed=3,
                    output={"observe_every": 0.01, "trajectory_every": None, "checkpoint_every": 0.1})

KIB = 1024


# --------------------------------------------------------------------------- helpers

def quiet_subprocess_env() -> dict:
    env = subprocess_env()
    env.setdefault("TI_LOG_LEVEL", "error")
    return env


#: Run the command with the HDF5 writes to one file failing with EIO after a number of
#: writes (argv: the file's name, the writes that succeed, then the command's arguments).
INJECT_EIO = """
import errno, os, runpy, sys
import taichi_school.writers.h5 as h5
target, allowed = sys.argv.pop(1), int(sys.argv.pop(1))
real, seen = h5._pwrite_all, [0]
def failing(fd, data, offset):
    if os.readlink(f"/proc/self/fd/{fd}").endswith(os.sep + target):
        seen[0] += 1
        if seen[0] > allowed:
            raise OSError(errno.EIO, os.strerror(errno.EIO))
    return real(fd, data, offset)
h5._pwrite_all = failing
sys.argv[0] = "taichi_school"
runpy.run_module("taichi_school", run_name="__main__", alter_sys=True)
"""


def run_cli(workdir: Path, *args, fsize: int | None = None, inject=None) -> subprocess.CompletedProcess:
    """``taichi-school ARGS`` in ``workdir``; ``fsize``: the file-size limit (bytes) of
    the child; ``inject``: (file name, writes) for :data:`INJECT_EIO`."""
    def limit():
        hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, hard))

    if inject is None:
        cmd = [sys.executable, "-m", "taichi_school", *args]
    else:
        cmd = [sys.executable, "-c", INJECT_EIO, inject[0], str(inject[1]), *args]
    return subprocess.run(cmd, cwd=workdir, env=quiet_subprocess_env(), capture_output=True, text=True,
                          timeout=240, preexec_fn=limit if fsize is not None else None)


def meta_of(folder: Path) -> dict:
    return json.loads((folder / "run.json").read_text(encoding="utf-8"))


def h5_arrays(path: Path) -> dict:
    """Every dataset of an HDF5 file by path (opening it proves it is readable)."""
    out = {}
    with h5py.File(path, "r", locking=False) as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
        f.visititems(visit)
    return out


def gsd_chunks(path: Path) -> list[dict]:
    with gsd.fl.open(str(path), "r") as f:
        names = f.find_matching_chunk_names("")
        return [{n: f.read_chunk(i, n) for n in names if f.chunk_exists(i, n)}
                for i in range(f.nframes)]


def same(x, y) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    return x.shape == y.shape and x.dtype == y.dtype and \
        np.array_equal(x, y, equal_nan=x.dtype.kind in "fc")


def assert_same_arrays(a: Path, b: Path) -> None:
    """Every dataset of the HDF5 files, every chunk of every GSD frame and the final
    checkpoint's arrays of two run folders are equal, bit for bit."""
    for name in ("observables.h5", "analysis.h5"):
        assert (a / name).exists() == (b / name).exists(), name
        if (a / name).exists():
            x, y = h5_arrays(a / name), h5_arrays(b / name)
            assert sorted(x) == sorted(y), name
            bad = [k for k in x if not same(x[k], y[k])]
            assert not bad, f"{name}: {bad}"
    names = sorted(p.name for p in a.glob("*.gsd"))
    assert names == sorted(p.name for p in b.glob("*.gsd"))
    for name in names:
        fa, fb = gsd_chunks(a / name), gsd_chunks(b / name)
        assert len(fa) == len(fb), name
        for i, (x, y) in enumerate(zip(fa, fb)):
            assert sorted(x) == sorted(y) and all(same(x[k], y[k]) for k in x), (name, i)
    with np.load(a / "checkpoint.npz") as x, np.load(b / "checkpoint.npz") as y:
        keys = [k for k in x.files if k.startswith(("records_", "state_"))] + \
            ["wrapped_positions", "images", "velocities", "attraction", "timer", "step", "time"]
        assert sorted(k for k in x.files if k.startswith(("records_", "state_"))) == \
            sorted(k for k in y.files if k.startswith(("records_", "state_")))
        bad = [k for k in keys if not same(x[k], y[k])]
        assert not bad, bad


def assert_failed_cleanly(p: subprocess.CompletedProcess, folder: Path, filenames,
                          oserror: str) -> dict:
    """Exit 1 with a one-line reason naming the file (one of ``filenames``) and
    ``oserror``; run.json says so and names the last good checkpoint; every file
    readable. Returns run.json."""
    if isinstance(filenames, str):
        filenames = (filenames,)
    assert p.returncode == 1, f"exit {p.returncode}\n{p.stderr}"
    for bad in ("Traceback", "HDF5-DIAG", "Segmentation", "Exception ignored"):
        assert bad not in p.stderr, p.stderr
    assert any(f"{os.sep}{n}" in p.stderr for n in filenames) and oserror in p.stderr, p.stderr
    meta = meta_of(folder)
    assert meta["status"] == "failed", meta["status"]
    assert any(f"{os.sep}{n}" in meta["reason"] for n in filenames), meta["reason"]
    assert oserror in meta["reason"], meta["reason"]
    ckpt = folder / "checkpoint.npz"
    assert (meta["checkpoint"] is not None) == ckpt.is_file(), (meta["checkpoint"], ckpt.is_file())
    if ckpt.is_file():
        with np.load(ckpt) as data:
            assert int(data["step"]) == meta["checkpoint"]["step"]
            for name, count in meta["checkpoint"]["records"].items():
                assert int(data[f"records_{name}"]) == count, name
    for name in ("observables.h5", "analysis.h5"):
        if (folder / name).exists():
            h5_arrays(folder / name)  # readable
    for path in folder.glob("*.gsd"):
        gsd_chunks(path)  # readable
    observed = h5_arrays(folder / "observables.h5").get("t", np.zeros(0))
    kept = (meta["checkpoint"] or {}).get("records", {}).get("observables", 0)
    assert len(observed) >= kept  # a resume finds every record the checkpoint counts
    assert not (folder / RUN_JSON_RESERVE).exists()
    return meta


def resume_and_compare(workdir: Path, folder: Path, reference: Path, **kwargs) -> None:
    p = run_cli(workdir, "run", str(folder), "--resume", "--progress", "none", **kwargs)
    assert p.returncode == 0, p.stderr
    assert meta_of(folder)["status"] == "completed"
    assert_same_arrays(reference, folder)
    assert not (folder / RUN_JSON_RESERVE).exists()


def file_sizes(folder: Path) -> dict:
    return {p.name: p.stat().st_size for p in folder.iterdir() if p.is_file()}


# --------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("diskfull")
    for cfg in (WIDE, DENSE):
        (d / f"{cfg['name']}.yaml").write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return d


def reference_run(workdir: Path, name: str) -> Path:
    folder = workdir / f"{name}-reference"
    p = run_cli(workdir, "run", f"{name}.yaml", "--out", folder.name, "--progress", "none")
    assert p.returncode == 0, p.stderr
    return folder


@pytest.fixture(scope="module")
def wide_reference(workdir) -> Path:
    return reference_run(workdir, "wide")


@pytest.fixture(scope="module")
def dense_reference(workdir) -> Path:
    return reference_run(workdir, "dense")


@pytest.fixture
def tmpfs(tmp_path):
    """A function ``mount(size_bytes) -> folder`` that mounts a tmpfs of that size (and
    ``mount(size, remount=True)`` that resizes it); unmounted at the end. Skipped with
    the reason where a tmpfs cannot be mounted (not root, no permission, no mount)."""
    point = tmp_path / "tmpfs"
    point.mkdir()
    mounted = []

    def mount(size: int, remount: bool = False) -> Path:
        if shutil.which("mount") is None:
            pytest.skip("no mount command to make a small filesystem")
        if not remount and hasattr(os, "geteuid") and os.geteuid() != 0:
            pytest.skip("mounting a small tmpfs needs root")
        opts = f"{'remount,' if remount else ''}size={size}"
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(point)],
                           capture_output=True, text=True)
        if p.returncode != 0:
            if remount:
                raise AssertionError(f"remounting the tmpfs failed: {p.stderr.strip()}")
            pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip() or p.returncode}")
        if not remount:
            mounted.append(point)
        return point

    try:
        yield mount
    finally:
        for m in mounted:
            r = subprocess.run(["umount", str(m)], capture_output=True, text=True)
            if r.returncode != 0:
                subprocess.run(["umount", "-l", str(m)], capture_output=True, text=True)


# --------------------------------------------------------------------------- RecordFile

class FailingWrites:
    """Replaces the disk writes of :mod:`taichi_school.writers.h5`: the ``fail_at``-th
    write (from 0) writes half its bytes, then raises ``code``; None counts only."""

    def __init__(self, fail_at=None, code=errno.ENOSPC):
        self.real = h5_module._pwrite_all
        self.fail_at, self.code, self.calls = fail_at, code, 0

    def __call__(self, fd, data, offset):
        k, self.calls = self.calls, self.calls + 1
        if k == self.fail_at:
            view = memoryview(data).cast("B")
            self.real(fd, view[:len(view) // 2], offset)
            raise OSError(self.code, os.strerror(self.code))
        return self.real(fd, data, offset)


def write_records(path: Path, n: int, start: int = 0, mode: str = "w"):
    """Append records ``start .. n-1`` (a time series and a (3, 3) series in chunks of 16
    records, and a root attribute that grows), committing each. Returns how many records
    the file holds after the commit that raised OutputError (then the file is closed),
    or ``n``; None when it failed before the datasets were on disk."""
    kept = start if mode == "r+" else None
    try:
        f = RecordFile(path, mode)
    except OutputError:
        return kept
    h = f.h5
    try:
        if mode == "w":
            h.create_dataset("t", shape=(0,), maxshape=(None,), chunks=(16,), dtype="f8")
            h.create_dataset("a", shape=(0, 3, 3), maxshape=(None, 3, 3), chunks=(16, 3, 3),
                             dtype="f8")
            f.commit()
            kept = 0
        for i in range(start, n):
            for name in ("t", "a"):
                h[name].resize(i + 1, axis=0)
            h["t"][i] = i
            h["a"][i] = np.full((3, 3), i * 0.5)
            h.attrs["log"] = "x" * (40 * i)
            f.commit(f"{i} records")
            kept = i + 1
    except OutputError:
        assert f.broken
        with pytest.raises(OutputError):
            f.commit()  # nothing more is written
        f.close()
        return kept
    try:
        f.close()
    except OutputError:  # the close's own writes failed: every record is on disk
        pass
    return n


def check_records(path: Path, n) -> None:
    """``path`` holds records 0 .. n-1 (n None: no dataset, or not even an HDF5 file
    when the very first write failed)."""
    if n is None and path.stat().st_size == 0:
        return
    with h5py.File(path, "r") as h:
        if n is None:
            assert "t" not in h
            return
        assert h["t"].shape == (n,) and h["a"].shape == (n, 3, 3)
        assert np.array_equal(h["t"][()], np.arange(n, dtype=float))
        assert np.array_equal(h["a"][()], np.arange(n)[:, None, None] * 0.5 * np.ones((1, 3, 3)))


def test_record_file_is_readable_up_to_its_last_record_whichever_write_fails(tmp_path, monkeypatch):
    """Fail the disk writes of 20 records, one at a time (the first 24, then every third;
    half written, then ENOSPC, or EIO for every fourth): the file opens with every
    record before, and a reopened file goes on (as a resume does) to the arrays of an
    unbroken one."""
    n = 20
    counter = FailingWrites()
    monkeypatch.setattr(h5_module, "_pwrite_all", counter)
    assert write_records(tmp_path / "clean.h5", n) == n
    check_records(tmp_path / "clean.h5", n)
    total = counter.calls
    assert total >= 2 * n  # an append and in-place writes for every record
    outcomes = set()
    for k in [*range(0, 24), *range(24, total + 1, 3)]:
        for code in (errno.ENOSPC, errno.EIO) if k % 4 == 0 else (errno.ENOSPC,):
            path = tmp_path / f"fail-{k}-{code}.h5"
            monkeypatch.setattr(h5_module, "_pwrite_all", FailingWrites(k, code))
            kept = write_records(path, n)
            monkeypatch.setattr(h5_module, "_pwrite_all", counter)
            check_records(path, kept)
            outcomes.add(kept)
            if kept is not None and kept < n and k % 4 == 0:  # a resume goes on to the same file
                assert write_records(path, n, start=kept, mode="r+") == n
                check_records(path, n)
            path.unlink()
    assert {None, 0, n // 2, n} <= outcomes  # failures before, at, in and after the records


def test_output_error_names_the_file_and_the_os_error():
    err = OutputError("run/observables.h5", OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)),
                      "the file stays readable with its first 3 records")
    assert str(err) == ("cannot write run/observables.h5: No space left on device (ENOSPC); "
                        "the file stays readable with its first 3 records")
    assert err.errno == errno.ENOSPC and err.path == "run/observables.h5"
    assert isinstance(err, TaichiSchoolError)


# --------------------------------------------------------------------------- ulimit -f

def test_file_size_limit_below_the_first_record(workdir, wide_reference):
    """The limit lets the files open but not hold the first record of observables.h5."""
    folder = workdir / "below-first"
    p = run_cli(workdir, "run", "wide.yaml", "--out", folder.name, "--progress", "none",
                fsize=64 * KIB)
    meta = assert_failed_cleanly(p, folder, "observables.h5", "File too large")
    assert meta["records"]["observables"] == 0 and meta["checkpoint"] is None
    assert "t" not in h5_arrays(folder / "observables.h5")
    resume_and_compare(workdir, folder, wide_reference)


def test_file_size_limit_mid_run_in_observables(workdir, dense_reference):
    """The limit cuts observables.h5 where it takes its last chunk, in the middle of the
    run: the file keeps every record before, the resume the rest."""
    ref = dense_reference / "observables.h5"
    chunks = []  # (byte offset, bytes, first record) of every chunk after the first ones
    with h5py.File(ref, "r") as f:
        for ds in f.values():
            if isinstance(ds, h5py.Dataset) and ds.chunks:
                for i in range(ds.id.get_num_chunks()):
                    info = ds.id.get_chunk_info(i)
                    if info.chunk_offset[0] > 0:
                        chunks.append((info.byte_offset, info.size, info.chunk_offset[0]))
    assert chunks, "observables.h5 of the reference takes no chunk after its first record"
    offset, size, first = max(chunks)
    total = meta_of(dense_reference)["records"]["observables"]
    assert 0 < first < total
    folder = workdir / "mid-observables"
    p = run_cli(workdir, "run", "dense.yaml", "--out", folder.name, "--progress", "none",
                fsize=offset + size - 1)
    meta = assert_failed_cleanly(p, folder, "observables.h5", "File too large")
    kept = len(h5_arrays(folder / "observables.h5")["t"])
    assert 0 < kept < total and kept == meta["records"]["observables"]
    assert meta["checkpoint"] is not None
    resume_and_compare(workdir, folder, dense_reference)


def test_file_size_limit_mid_run_in_the_trajectory(workdir, wide_reference):
    """The GSD files are the largest: a limit between the others and them stops the run
    before GSD would write past it (GSD corrupts its index when a write fails there)."""
    sizes = file_sizes(wide_reference)
    gsd_size = min(v for k, v in sizes.items() if k.endswith(".gsd"))
    others = max(v for k, v in sizes.items() if not k.endswith(".gsd"))
    limit = (others + gsd_size) // 2
    assert others + 32 * KIB < limit < gsd_size - 32 * KIB, sizes
    folder = workdir / "mid-trajectory"
    p = run_cli(workdir, "run", "wide.yaml", "--out", folder.name, "--progress", "none",
                fsize=limit)
    meta = assert_failed_cleanly(p, folder, "trajectory-r000.gsd", "File too large")
    total = meta_of(wide_reference)["records"]["trajectory"]
    frames = [len(gsd_chunks(path)) for path in sorted(folder.glob("*.gsd"))]
    assert 0 < meta["records"]["trajectory"] == min(frames) < total, (frames, meta["records"])
    assert meta["checkpoint"] is not None
    resume_and_compare(workdir, folder, wide_reference)


# --------------------------------------------------------------------------- an I/O error

@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd")
def test_io_error_in_the_online_analysis(workdir, wide_reference):
    """EIO on analysis.h5 in the middle of the run (its 60th disk write)."""
    folder = workdir / "eio-analysis"
    p = run_cli(workdir, "run", "wide.yaml", "--out", folder.name, "--progress", "none",
                inject=("analysis.h5", 60))
    meta = assert_failed_cleanly(p, folder, "analysis.h5", "Input/output error")
    assert 0 < meta["records"]["analysis"] < meta_of(wide_reference)["records"]["analysis"]
    resume_and_compare(workdir, folder, wide_reference)


# --------------------------------------------------------------------------- a full filesystem

def test_full_filesystem_mid_run(workdir, wide_reference, tmpfs):
    """A tmpfs that holds everything but half the trajectory: ENOSPC in the middle of the
    run; after the filesystem is made larger the resume completes the files."""
    sizes = file_sizes(wide_reference)
    gsd_total = sum(v for k, v in sizes.items() if k.endswith(".gsd"))
    base = sum(v for k, v in sizes.items() if not k.endswith(".gsd")) + sizes["checkpoint.npz"]
    size = (base + 256 * KIB + gsd_total // 2) // (4 * KIB) * (4 * KIB)
    root = tmpfs(size)
    folder = root / "run"
    p = run_cli(workdir, "run", "wide.yaml", "--out", str(folder), "--progress", "none")
    files = tuple(sizes) + (".checkpoint.npz",)
    meta = assert_failed_cleanly(p, folder, files, "No space left on device")
    assert "writing run.json failed" not in p.stderr
    assert meta["checkpoint"] is not None
    tmpfs(4 * size, remount=True)
    resume_and_compare(workdir, folder, wide_reference)


def fill(path: Path) -> None:
    """Fill the filesystem of ``path`` with ``path``."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT)
    try:
        with pytest.raises(OSError) as exc:
            while True:
                os.write(fd, bytes(4 * KIB))
        assert exc.value.errno == errno.ENOSPC
    finally:
        os.close(fd)


def test_run_json_gets_its_last_word_on_a_full_filesystem(tmpfs):
    """run.json of a running run keeps a reserve beside it; the final write on a full
    disk uses it, and a write that cannot be made names run.json and the OS error."""
    folder = tmpfs(512 * KIB)
    path = folder / "run.json"
    running = {"status": "running", "reason": None, "checkpoint": None, "pad": "x" * 4000}
    write_json_atomic(path, running)
    assert (folder / RUN_JSON_RESERVE).stat().st_size >= 64 * KIB
    fill(folder / "filler")
    failed = dict(running, status="failed", reason="cannot write observables.h5: ...",
                  checkpoint={"file": "checkpoint.npz", "step": 10})
    write_json_atomic(path, failed)
    assert json.loads(path.read_text())["status"] == "failed"
    assert not (folder / RUN_JSON_RESERVE).exists()
    fill(folder / "filler-2")
    with pytest.raises(OutputError) as exc:  # no reserve left: the error names the file
        write_json_atomic(path, dict(failed, reason="y" * 20000))
    assert "run.json" in str(exc.value) and "No space left on device" in str(exc.value)
    assert json.loads(path.read_text()) == failed  # the previous run.json is whole
