"""Executors behind one interface: the registry refuses unknown and duplicate names, a new
executor defined here runs a sweep and ``status`` through the command line with no other
edit, the local executor's cancel stops only its own worker, and submitit is imported only
when the SLURM executor is used."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Optional

import pytest
import yaml

from taichi_school.errors import ConfigError, UsageError
from taichi_school.sweep.executor import Argument, Executor, ExecutorOptions, QueueState, Submission
from taichi_school.sweep.registry import (
    executor_names,
    get_executor,
    make_executor,
    register_executor,
    unregister_executor,
)

BASE = {
    "model": {"N": 40, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
    "box": {"L": [10.0, 10.0, 10.0]},
    "integrator": {"dt": 0.01, "t_end": 0.2},
    "initial": {"kind": "sphere", "radius": 2.0},
    "output": {"observe_every": 0.1, "trajectory_every": None},
}


def sweep_file(folder: Path, **changes) -> Path:
    (folder / "base.yaml").write_text(yaml.safe_dump(BASE), encoding="utf-8")
    spec = {"name": "ex", "base": "base.yaml", "grid": {"zeta": [0.1, 1.0]}, "samples": 1,
            "replicas_per_job": 1, **changes}
    path = folder / "sweep.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- the registry

def test_an_unknown_executor_is_refused_naming_the_registered_ones(tmp_path):
    with pytest.raises(UsageError, match=r"--executor 'pbs': choose one of local, slurm$"):
        get_executor("pbs")
    from taichi_school.sweep import run_sweep
    with pytest.raises(UsageError, match="choose one of local, slurm"):
        run_sweep(sweep_file(tmp_path), tmp_path / "out", executor="pbs")
    assert not (tmp_path / "out").exists()
    from taichi_school.cli.app import main
    with pytest.raises(SystemExit) as exit_:
        main(["sweep", str(sweep_file(tmp_path)), "--executor", "pbs"])
    assert exit_.value.code == 2


def test_duplicate_and_bad_registrations_are_refused():
    class Again(Executor):
        name = "local"
    with pytest.raises(ValueError, match="an executor named 'local' is registered already"):
        register_executor(Again)
    assert get_executor("local").__name__ == "LocalExecutor"

    class Shouting(Executor):
        name = "PBS"
    with pytest.raises(ValueError, match="lower-case letters"):
        register_executor(Shouting)

    class Clash(Executor):
        name = "clash"
        arguments = (Argument("--jobs", dest="workers", type=int),)
    with pytest.raises(ValueError, match="--jobs sets 'workers', but local's --jobs sets 'jobs'"):
        register_executor(Clash)

    class Reserved(Executor):
        name = "reserved"
        arguments = (Argument("--dry-run", action="store_true"),)
    with pytest.raises(ValueError, match="dry_run are the sweep command's own"):
        register_executor(Reserved)
    with pytest.raises(TypeError):
        register_executor(dict)
    assert executor_names() == ("local", "slurm")
    with pytest.raises(UsageError, match="choose one of local, slurm"):
        unregister_executor("clash")


def test_settings_are_checked_by_their_executor():
    with pytest.raises(UsageError, match=r"^--jobs 0: must be >= 1$"):
        make_executor("local", {"jobs": 0})
    with pytest.raises(UsageError, match="no executor setting colour; the settings: local: jobs, progress; "
                                         "slurm: wait, partition"):
        make_executor("local", {"colour": 1})
    local = make_executor("local", {"jobs": 2, "wait": True, "partition": "debug"})  # slurm's: left out
    assert local.settings == {"jobs": 2, "progress": "auto"}
    slurm = make_executor("slurm", {"jobs": 2, "time_min": 5})
    assert slurm.settings["wait"] is False and slurm.settings["time_min"] == 5


# --------------------------------------------------------------------------- a new executor

class InlineOptions(ExecutorOptions):
    threads: int = 1
    hold: Optional[int] = None


class Inline(Executor):
    """Each job in this process, one after the other, through the worker's function; the
    last ``hold`` jobs are not run but recorded as LOST (as a scheduler would lose them),
    so that ``status`` has something of this executor's to report."""

    name = "inline"
    help = "each job in this process, one after the other"
    Options = InlineOptions
    arguments = (Argument("--hold", type=int, metavar="N", help="jobs to lose"),)

    def submit(self, plan, jobs, log):
        from taichi_school.sweep.worker import run_job
        options = self.options(plan.spec)
        hold = options.hold or 0
        run, lost = jobs[:len(jobs) - hold], jobs[len(jobs) - hold:]
        codes = []
        for job in run:
            job.job.doc[self.name] = {"state": "RAN"}
            codes.append(run_job(job.path, threads=options.threads, progress="none"))
            log(f"inline: job {job.id[:8]} ended with exit code {codes[-1]}")
        for job in lost:
            job.job.doc[self.name] = {"state": "LOST"}
        return Submission(max(codes, default=0), [job.id for job in run])

    def states(self, jobs):
        out = {}
        for job in jobs:
            info = job.doc().get(self.name)
            if isinstance(info, dict):
                out[job.id] = QueueState(info["state"], ended=info["state"] == "LOST", label="inline job")
        return out


@pytest.fixture
def inline():
    register_executor(Inline)
    try:
        yield Inline
    finally:
        unregister_executor(Inline.name)


def test_a_new_executor_runs_a_sweep_and_status_with_no_other_edit(inline, tmp_path, capsys, monkeypatch):
    from taichi_school.cli.app import main
    from taichi_school.sweep.spec import load_sweep_spec
    from taichi_school.sweep.status import sweep_status
    monkeypatch.chdir(tmp_path)
    path = sweep_file(tmp_path, inline={"threads": 1, "hold": 1})
    # the sweep file has its section, validated by its Options; the command line its flags
    assert load_sweep_spec(path).inline.hold == 1
    with pytest.raises(ConfigError, match="inline.colour: unknown key"):
        load_sweep_spec(sweep_file(tmp_path, inline={"colour": 1}))
    sweep_file(tmp_path, inline={"threads": 1, "hold": 1})
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = capsys.readouterr().out
    assert "{local,slurm,inline}" in text and "inline executor" in text and "--hold N" in text
    # one job runs, the other is "lost": status reports it failed, in the executor's words
    assert main(["sweep", str(path), "--executor", "inline", "--out", "out"]) == 1
    out = capsys.readouterr()
    assert "inline: job" in out.err and "ended with exit code 0" in out.err
    rows = sweep_status(tmp_path / "out")
    assert [r.counts["completed"] for r in rows] == [1, 0] and rows[1].counts["failed"] == 1
    assert main(["status", "out"]) == 1
    out = capsys.readouterr().out
    assert "failed: zeta = 1.0, sample 0-0: inline job ended LOST before the run started" in out
    # --hold 0 on the command line over the file's hold: the lost job runs; all completed
    assert main(["sweep", str(path), "--executor", "inline", "--out", "out", "--hold", "0"]) == 0
    out = capsys.readouterr()
    assert out.err.count("ended with exit code 0") == 1  # the completed job is not handed over again
    assert "zeta = 1.0" in out.out and main(["status", "out"]) == 0
    for job_folder in (tmp_path / "out" / "workspace").iterdir():
        meta = json.loads((job_folder / "run.json").read_text())
        assert meta["status"] == "completed" and meta["t"] == pytest.approx(0.2)
    # the data space's copy of the file has the section, after the others
    kept = yaml.safe_load((tmp_path / "out" / ".taichi-school" / "sweep.yaml").read_text())
    assert list(kept)[-4:] == ["local", "slurm", "inline", "scales"]


# --------------------------------------------------------------------------- cancel

def test_local_cancel_stops_the_worker_holding_the_lock_and_nothing_else(tmp_path):
    from taichi_school.sweep.plan import make_plan
    from taichi_school.sweep.run import cancel_sweep
    from taichi_school.sweep.spec import load_sweep_spec
    plan = make_plan(load_sweep_spec(sweep_file(tmp_path)), tmp_path / "out")
    (worker_job, other_job) = plan.jobs
    sleep = "import time; time.sleep(120)"
    # a process with a worker's command line (sweep-job JOB_FOLDER) holds one lock; a process
    # that is no worker of that job (a stale lock's reused pid) holds the other
    worker = subprocess.Popen([sys.executable, "-c", sleep, "sweep-job", str(worker_job.path)])
    stranger = subprocess.Popen([sys.executable, "-c", sleep, "sweep-job", str(tmp_path)])
    try:
        for job, proc in ((worker_job, worker), (other_job, stranger)):
            (job.path / ".lock").write_text(f"pid {proc.pid} on {socket.gethostname()}\n")
        assert cancel_sweep(tmp_path / "out", "local") == [worker_job.id]
        assert worker.wait(timeout=30) == -15
        time.sleep(0.5)
        assert stranger.poll() is None
    finally:
        for proc in (worker, stranger):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    with pytest.raises(UsageError, match="not a sweep folder"):
        cancel_sweep(tmp_path / "nowhere")


# --------------------------------------------------------------------------- submitit

def test_submitit_is_imported_only_for_the_slurm_executor(tmp_path):
    """The command line, a local sweep and its status leave submitit unimported."""
    path = sweep_file(tmp_path, grid={})
    script = textwrap.dedent(f"""
        import contextlib, io, sys
        from taichi_school.cli.app import main
        with contextlib.redirect_stdout(io.StringIO()):
            assert main(["sweep", {str(path)!r}, "--out", "out", "--jobs", "1", "--progress", "none"]) == 0
            assert main(["status", "out"]) == 0
            try:
                main(["sweep", "--help"])
            except SystemExit:
                pass
        print("submitit" in sys.modules)
    """)
    from conftest import subprocess_env
    p = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=subprocess_env(),
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False"], p.stdout
    meta = json.loads(next((tmp_path / "out" / "workspace").glob("*/run.json")).read_text())
    assert meta["status"] == "completed"
    # and the SLURM executor imports it where it needs it
    from taichi_school.sweep import slurm
    assert slurm._submitit() is sys.modules["submitit"]
