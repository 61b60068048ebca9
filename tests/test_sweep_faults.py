"""Sweep data spaces under faults and concurrency, and a status that tells the truth: a
user's own sweep.yaml in the data space, duplicate state points, huge specs, a full disk and
an empty signac config, two creators and two drivers at once (real processes), corrupt and
missing job folders, a read-only data space, an --out that cannot be a folder. Tiny systems
(N = 40, one thread, ten steps)."""
from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from taichi_school.errors import ConfigError
from taichi_school.sweep.plan import make_plan
from taichi_school.sweep.spec import load_sweep_spec
from taichi_school.sweep.status import sweep_status

BASE = {
    "model": {"N": 40, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
    "box": {"L": [10.0, 10.0, 10.0]},
    "integrator": {"dt": 0.01, "t_end": 0.1},
    "initial": {"kind": "sphere", "radius": 2.0},
    "output": {"observe_every": 0.05, "trajectory_every": None},
    "backend": {"threads": 1},
}
STEPS = 10  # t_end / dt

#: The tool's copy of the sweep file in a data space.
COPY = Path(".taichi-school") / "sweep.yaml"


def sweep_file(folder: Path, **changes) -> Path:
    """A sweep file of two state points, one sample each, with a comment of the user's."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.yaml").write_text(yaml.safe_dump(BASE), encoding="utf-8")
    spec = {"name": "faults", "base": "base.yaml", "grid": {"zeta": [0.1, 1.0]}, "samples": 1,
            "replicas_per_job": 1, **changes}
    path = folder / "sweep.yaml"
    path.write_text("# the user's own notes: kept as they are\n" + yaml.safe_dump(spec), encoding="utf-8")
    return path


def cli(*args, cwd, timeout=120, **popen) -> subprocess.CompletedProcess:
    from conftest import command, subprocess_env
    return subprocess.run(command(*args), cwd=cwd, env=subprocess_env(), capture_output=True,
                          text=True, timeout=timeout, **popen)


def one_line_error(p: subprocess.CompletedProcess, *words: str) -> None:
    """Exit 2 with one ``taichi-school: error:`` line holding ``words``, no traceback."""
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("taichi-school: error: "), p.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])


def planned(tmp_path: Path, **changes):
    """A sweep file and its data space ``out`` with its jobs made (nothing run)."""
    path = sweep_file(tmp_path, **changes)
    plan = make_plan(load_sweep_spec(path), tmp_path / "out")
    return path, tmp_path / "out", plan


def completed(job_folder: Path) -> None:
    """A run.json of a run that reached its end (as a worker leaves it)."""
    meta = {"format": "taichi-school-run-2", "status": "completed", "t": 0.1, "t_end": 0.1,
            "start_step": 0, "end_step": STEPS, "agent_steps_per_s": 1e4, "failed_replicas": {}}
    (job_folder / "run.json").write_text(json.dumps(meta), encoding="utf-8")


def counts(folder: Path) -> dict:
    rows = sweep_status(folder)
    return {s: sum(r.counts[s] for r in rows) for s in rows[0].counts}


def run_json_sessions(folder: Path) -> list:
    return [len(json.loads((j / "run.json").read_text())["sessions"])
            for j in sorted((folder / "workspace").iterdir())]


@contextlib.contextmanager
def mounted(*args: str):
    """Run ``mount ARGS`` (root only) and undo it after; skip where it cannot be done."""
    target = args[-1]
    if os.geteuid() != 0:
        yield False
        return
    done = subprocess.run(["mount", *args], capture_output=True, text=True)
    if done.returncode != 0:
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(["umount", "-l", target], capture_output=True)


# --------------------------------------------------------------------------- the tool's names

def test_a_users_sweep_file_in_the_data_space_is_left_as_it_is(tmp_path):
    space = tmp_path / "X"
    path = sweep_file(space)
    before = path.read_bytes()
    plan = make_plan(load_sweep_spec(path), space)  # what `sweep X/sweep.yaml --out X` plans
    assert path.read_bytes() == before  # the user's comments are there still
    kept = yaml.safe_load((space / COPY).read_text())
    assert kept["grid"] == {"zeta": [0.1, 1.0]} and isinstance(kept["base"], dict)
    assert len(plan.jobs) == 2 and counts(space)["pending"] == 2
    p = cli("sweep", str(path), "--out", str(space), "--dry-run", cwd=tmp_path)
    assert p.returncode == 0 and "2 job(s)" in p.stdout, p.stderr
    assert path.read_bytes() == before


def test_a_data_space_made_before_keeps_its_copy_readable(tmp_path):
    """A data space of an earlier version kept the tool's copy as sweep.yaml at the top: status
    reads it (a removed job is missing), and the next plan does not rewrite it."""
    _, out, plan = planned(tmp_path)
    old = out / "sweep.yaml"
    shutil.move(out / COPY, old)
    before = old.read_bytes()
    shutil.rmtree(plan.jobs[1].path)
    assert counts(out)["missing"] == 1
    make_plan(load_sweep_spec(tmp_path / "sweep.yaml"), out)
    assert old.read_bytes() == before and (out / COPY).is_file()


# --------------------------------------------------------------------------- the spec

def test_duplicate_state_points_are_refused_naming_them(tmp_path):
    with pytest.raises(ConfigError, match=r"grid.zeta: 0.1 is listed twice"):
        load_sweep_spec(sweep_file(tmp_path, grid={"zeta": [0.1, 0.1]}))
    # equal once validated (40 and 40.0 agents): one state point, named both ways
    spec = load_sweep_spec(sweep_file(tmp_path, grid={"N": [40, 40.0]}))
    with pytest.raises(ConfigError, match=r"the state points N = 40 and N = 40.0 are one state point"):
        make_plan(spec, tmp_path / "out", create=False)
    p = cli("sweep", str(sweep_file(tmp_path, grid={"zeta": [0.1, 0.1]})), "--out", "out", "--dry-run",
            cwd=tmp_path)
    one_line_error(p, "grid.zeta: 0.1 is listed twice")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("grid, samples, words", [
    ({"zeta": [round(0.001 * k, 3) for k in range(1000)],
      "lambda": [round(1 + 0.01 * k, 2) for k in range(1000)]}, "1",
     ["grid.zeta (1000 values) x grid.lambda (1000 values) = 1000000 state points", "1000000 jobs",
      "100000"]),
    ({}, "1e9", ["1 state point (no grid) x samples = 1000000000", "replicas_per_job = 8: 125000000 jobs"]),
    ({}, "1000000000\nreplicas_per_job: 1000000000",
     ["samples = 1000000000 = 1000000000 samples, over the 1000000"]),
])
def test_a_huge_sweep_is_refused_before_it_is_expanded(tmp_path, grid, samples, words):
    path = tmp_path / "huge.yaml"
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(BASE), encoding="utf-8")
    path.write_text(f"name: huge\nbase: base.yaml\ngrid: {json.dumps(grid)}\nsamples: {samples}\n",
                    encoding="utf-8")
    t0 = time.monotonic()
    p = cli("sweep", str(path), "--dry-run", cwd=tmp_path, timeout=60)
    assert time.monotonic() - t0 < 30
    one_line_error(p, *words)
    with pytest.raises(ConfigError, match="over the"):
        load_sweep_spec(path)


# --------------------------------------------------------------------------- creation

@contextlib.contextmanager
def full_disk(folder: Path):
    """``folder`` on a file system with no room left (a small tmpfs, filled; as root), else
    with writes refused by a file-size limit of 0 (RLIMIT_FSIZE: EFBIG). Yields the Popen
    keywords that run a command under it and a function that frees the room."""
    import resource
    import signal
    folder.mkdir()
    with mounted("-t", "tmpfs", "-o", "size=256k", "tmpfs", str(folder)) as ok:
        if ok:
            filler = folder / "filler"
            fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
            try:
                while os.write(fd, b"\0" * 4096):
                    pass
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
            finally:
                os.close(fd)
            yield {}, filler.unlink
            return

        def limit():
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (0, 0))
        yield {"preexec_fn": limit}, lambda: None


def test_a_full_disk_while_the_data_space_is_made_leaves_nothing(tmp_path):
    path = sweep_file(tmp_path)
    disk = tmp_path / "disk"
    with full_disk(disk) as (under, free):
        out = disk / "space"
        p = cli("sweep", str(path), "--out", str(out), "--progress", "none", cwd=tmp_path, **under)
        one_line_error(p, "cannot write", str(Path("space") / ".signac"))
        assert not out.exists()  # nothing of a data space is left
        free()
        plan = make_plan(load_sweep_spec(path), out)  # the next call makes it
        assert len(plan.jobs) == 2 and counts(out)["pending"] == 2


def test_an_empty_signac_config_is_written_again_and_another_refused(tmp_path):
    path, out, _ = planned(tmp_path)
    config = out / ".signac" / "config"
    config.write_bytes(b"")  # as an older version left it after a full disk
    p = cli("status", str(out), cwd=tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert "pending" in p.stdout and "was empty" in p.stdout
    assert config.read_text() == "schema_version = 2\n"
    config.write_bytes(b"")
    p = cli("sweep", str(path), "--out", str(out), "--dry-run", cwd=tmp_path)
    assert p.returncode == 0 and "2 job(s)" in p.stdout, p.stderr
    # a config of another signac: refused in one line, never advising an irreversible migration
    config.write_text("schema_version = 1\n")
    for args in (("status", str(out)), ("sweep", str(path), "--out", str(out), "--dry-run")):
        p = cli(*args, cwd=tmp_path)
        one_line_error(p, ".signac/config", "another schema version", "nothing was changed")
        assert "migrate" not in p.stderr
    assert config.read_text() == "schema_version = 1\n"


CREATOR = textwrap.dedent("""
    import sys, time
    from taichi_school.sweep.plan import make_plan
    from taichi_school.sweep.spec import load_sweep_spec
    spec = load_sweep_spec(sys.argv[1])
    start = float(sys.argv[3])
    while time.time() < start:
        time.sleep(0.0005)
    print(len(make_plan(spec, sys.argv[2]).jobs))
""")


def test_creators_at_the_same_moment_make_one_data_space(tmp_path):
    from conftest import subprocess_env
    path = sweep_file(tmp_path, grid={"zeta": [0.1, 0.2, 0.3]})
    for attempt in range(2):
        out = tmp_path / f"out{attempt}"
        start = time.time() + 6
        procs = [subprocess.Popen([sys.executable, "-c", CREATOR, str(path), str(out), str(start)],
                                  env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True) for _ in range(6)]
        results = [(proc.wait(timeout=120), *proc.communicate()) for proc in procs]
        for code, stdout, stderr in results:
            assert code == 0 and stdout.split() == ["3"], stderr
        assert counts(out)["pending"] == 3 and len(list((out / "workspace").iterdir())) == 3


def test_two_sweeps_on_one_data_space_run_each_job_once(tmp_path):
    """Two drivers at once on one data space (made before, as when a sweep is extended): every
    job runs in exactly one worker, and neither driver reports the other's jobs failed."""
    from conftest import command, subprocess_env
    path, out, plan = planned(tmp_path)
    args = command("sweep", str(path), "--out", str(out), "--jobs", "1", "--progress", "log")
    procs = [subprocess.Popen(args, cwd=tmp_path, env=subprocess_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    try:
        results = [(proc.wait(timeout=400), *proc.communicate()) for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
    for code, stdout, stderr in results:
        assert code == 0, stderr
        assert "failed" not in stderr and "Traceback" not in stderr, stderr
        assert "zeta = 1.0" in stdout  # each ends with the status table, all completed
    import re
    ran = [len(re.findall(r"completed in \d+ s", stderr)) for _, _, stderr in results]
    assert sum(ran) == 2, [stderr for _, _, stderr in results]
    assert run_json_sessions(out) == [1, 1]  # one session each: no job ran twice
    assert counts(out)["completed"] == 2


# --------------------------------------------------------------------------- broken job folders

def test_a_corrupt_job_document_is_one_line_and_status_names_it(tmp_path):
    path, out, plan = planned(tmp_path)
    completed(plan.jobs[1].path)
    (plan.jobs[0].path / "signac_job_document.json").write_text("{bad", encoding="utf-8")
    p = cli("status", str(out), cwd=tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert "corrupt: zeta = 0.1, sample 0-0" in p.stdout
    assert "signac_job_document.json cannot be read" in p.stdout
    for extra in (("--dry-run",), ()):
        p = cli("sweep", str(path), "--out", str(out), *extra, cwd=tmp_path)
        one_line_error(p, plan.jobs[0].id, "signac_job_document.json cannot be read",
                       "move the folder out of the workspace")


def test_status_calls_a_tampered_state_point_and_an_unreadable_run_json_corrupt(tmp_path):
    path, out, plan = planned(tmp_path, grid={"zeta": [0.1, 1.0, 2.0]})
    for job in plan.jobs:
        completed(job.path)
    sp = plan.jobs[0].path / "signac_statepoint.json"
    point = json.loads(sp.read_text())
    point["model"]["zeta"] = 0.7
    sp.write_text(json.dumps(point))
    (plan.jobs[1].path / "run.json").write_text("{", encoding="utf-8")
    p = cli("status", str(out), cwd=tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert "corrupt: zeta = 0.1, sample 0-0" in p.stdout and "no longer gives its id" in p.stdout
    assert "corrupt: zeta = 1.0, sample 0-0" in p.stdout and "run.json cannot be read" in p.stdout
    assert counts(out) == {"completed": 1, "running": 0, "interrupted": 0, "failed": 0, "pending": 0,
                           "corrupt": 2, "missing": 0}
    p = cli("sweep", str(path), "--out", str(out), "--dry-run", cwd=tmp_path)
    one_line_error(p, plan.jobs[0].id, "no longer gives its id")


def test_status_counts_the_jobs_the_workspace_lacks_as_missing(tmp_path):
    path, out, plan = planned(tmp_path)
    for job in plan.jobs:
        completed(job.path)
    assert cli("status", str(out), cwd=tmp_path).returncode == 0
    shutil.rmtree(plan.jobs[1].path)  # deleted by hand
    p = cli("status", str(out), cwd=tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert "missing: zeta = 1.0, sample 0-0" in p.stdout
    assert counts(out)["missing"] == 1 and counts(out)["completed"] == 1


def test_status_never_prints_a_traceback(tmp_path):
    _, out, plan = planned(tmp_path, grid={"zeta": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]})
    a, b, c, d, e, f = (job.path for job in plan.jobs)
    (a / "signac_statepoint.json").write_text("[", encoding="utf-8")
    (b / "signac_job_document.json").write_text("[1, 2]", encoding="utf-8")
    (c / "run.json").write_text("[]", encoding="utf-8")
    completed(d)
    meta = json.loads((d / "run.json").read_text())
    meta.update(failed_replicas=["x"], t="late", end_step="many")
    (d / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    doc = json.loads((e / "signac_job_document.json").read_text())
    doc.update(samples="all", point=7, config={"model": {"N": -1}})
    (e / "signac_job_document.json").write_text(json.dumps(doc), encoding="utf-8")
    (f / "signac_statepoint.json").unlink()
    (out / "workspace" / ("0" * 32)).write_text("not a job", encoding="utf-8")
    p = cli("status", str(out), cwd=tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert p.stdout.count("corrupt: ") >= 6, p.stdout


# --------------------------------------------------------------------------- folders

def _writable(folder: Path) -> bool:
    """Whether a file can be made in ``folder`` (False: EROFS)."""
    probe = folder / ".probe"
    try:
        probe.write_text("")
    except OSError as exc:
        assert exc.errno == errno.EROFS
        return False
    probe.unlink()
    return True


@contextlib.contextmanager
def read_only(folder: Path):
    """``folder`` read-only: a read-only bind mount as root (chmod does not stop root), the
    write bits off otherwise; skip where neither can be done."""
    with mounted("--bind", "-o", "ro", str(folder), str(folder)) as ok:
        if ok and _writable(folder):  # an old kernel takes it read-write: remount it
            ok = (subprocess.run(["mount", "-o", "remount,bind,ro", str(folder)],
                                 capture_output=True).returncode == 0 and _writable(folder) is False)
        if ok:
            yield "Read-only file system"
            return
    if os.geteuid() == 0:
        pytest.skip("no read-only bind mount here (mount refused) and chmod does not stop root")
    modes = {}
    for p in [folder, *folder.rglob("*")]:
        if p.is_dir():
            modes[p] = p.stat().st_mode
            p.chmod(modes[p] & ~0o222)
    try:
        yield "Permission denied"
    finally:
        for p, mode in modes.items():
            p.chmod(mode)


def test_a_read_only_data_space_is_one_line_and_status_still_reads_it(tmp_path):
    path, out, _ = planned(tmp_path)
    with read_only(out) as why:
        p = cli("sweep", str(path), "--out", str(out), "--progress", "none", cwd=tmp_path)
        one_line_error(p, "cannot write", why)
        p = cli("status", str(out), cwd=tmp_path)
        assert p.returncode == 1 and "pending" in p.stdout and "Traceback" not in p.stderr, p.stderr
        p = cli("sweep", str(path), "--out", str(out), "--dry-run", cwd=tmp_path)
        assert p.returncode == 0 and "2 job(s)" in p.stdout, p.stderr


@pytest.mark.parametrize("dry", [True, False])
def test_an_out_that_cannot_be_a_folder_is_one_line(tmp_path, dry):
    path = sweep_file(tmp_path)
    (tmp_path / "afile").write_text("mine", encoding="utf-8")
    extra = ["--dry-run"] if dry else ["--progress", "none"]
    p = cli("sweep", str(path), "--out", "afile", *extra, cwd=tmp_path)
    one_line_error(p, "afile: a file, not a folder")
    assert (tmp_path / "afile").read_text() == "mine"
    p = cli("sweep", str(path), "--out", "afile/space", *extra, cwd=tmp_path)
    one_line_error(p, "is a file, not a folder")
    p = cli("sweep", str(path), "--out", "x" * 300, *extra, cwd=tmp_path)
    one_line_error(p, "too long")
    p = cli("status", "x" * 300, cwd=tmp_path)
    one_line_error(p, "too long")
