"""The SLURM executor against a real SLURM (CI brings up a single-node cluster with
``.ci/slurm/up.sh``): a sweep under ``slurm`` equals the same sweep under ``local``, a job
requeued mid-run resumes and its files equal an uninterrupted job's, and the time-limit
warning checkpoints and requeues. Without SLURM these tests skip, saying why; with
``CI=true`` they fail instead."""
from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from taichi_school.sweep.status import sweep_status

BASE = {
    "model": {"N": 30, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
    "box": {"L": [10.0, 10.0, 10.0]},
    "integrator": {"dt": 0.01, "t_end": 0.5},
    "initial": {"kind": "sphere", "radius": 2.0},
    "output": {"observe_every": 0.1, "trajectory_every": 0.25},
}


def _slurm_problem() -> str | None:
    if shutil.which("sbatch") is None or shutil.which("sinfo") is None:
        return "SLURM is not installed here (no sbatch/sinfo); CI brings one up with .ci/slurm/up.sh"
    try:
        p = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"sinfo failed: {exc}"
    states = p.stdout.split()
    if p.returncode != 0 or not any(s.rstrip("*~#") in ("idle", "mix", "alloc") for s in states):
        return f"no SLURM node is up (sinfo: {p.stdout.strip() or p.stderr.strip()})"
    if shutil.which("sacct") is None or subprocess.run(["sacct", "-n", "-X"], capture_output=True,
                                                        timeout=20).returncode != 0:
        return "SLURM accounting (sacct) does not work; submitit needs it"
    return None


@pytest.fixture(scope="module")
def slurm():
    from conftest import require_part
    require_part(_slurm_problem())


def _write(folder: Path, name: str, **changes) -> Path:
    (folder / "base.yaml").write_text(yaml.safe_dump(BASE), encoding="utf-8")
    spec = {"name": name, "base": "base.yaml", "grid": {"N_u": [1, 3], "zeta": [0.1, 1.0]},
            "samples": 2, "replicas_per_job": 2,
            "slurm": {"partition": "debug", "time_min": 5, "cpus_per_task": 1, "mem_gb": 0.5,
                      "signal_delay_s": 60}, **changes}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


def _cli(*args, cwd, timeout=600):
    from conftest import command, subprocess_env
    return subprocess.run(command(*args), cwd=cwd, env=subprocess_env(), capture_output=True, text=True,
                          timeout=timeout)


def _same_files(a: Path, b: Path) -> None:
    from test_identity import _files_equal
    _files_equal(a, b)


def _jobs(folder: Path) -> dict:
    import signac
    return {job.id: Path(job.path) for job in signac.get_project(str(folder))}


def test_slurm_sweep_equals_the_local_one(slurm, tmp_path):
    path = _write(tmp_path, "s")
    p = _cli("sweep", str(path), "--out", "local", "--jobs", "2", "--progress", "log", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    p = _cli("sweep", str(path), "--out", "cluster", "--executor", "slurm", "--wait", cwd=tmp_path)
    assert p.returncode == 0, p.stderr + p.stdout
    assert "submitted 4 job(s)" in p.stderr and "N_u = 1, zeta = 0.1" in p.stdout
    rows = sweep_status(tmp_path / "cluster")
    assert [r.counts["completed"] for r in rows] == [2, 2, 2, 2]
    local, cluster = _jobs(tmp_path / "local"), _jobs(tmp_path / "cluster")
    assert sorted(local) == sorted(cluster)  # the same state points: the same signac ids
    for jid in local:
        _same_files(local[jid], cluster[jid])
        doc = json.loads((cluster[jid] / "signac_job_document.json").read_text())
        assert doc["slurm"]["job_id"]
    for folder in ("local", "cluster"):
        p = _cli("analyze", folder, "--window", "0.2", "0.5", "--out", f"{folder}-an", "--quiet", cwd=tmp_path)
        assert p.returncode == 0, p.stderr
    groups = [(tmp_path / f"{f}-an-groups.csv").read_text().splitlines() for f in ("local", "cluster")]
    assert [line.replace("local/", "cluster/") for line in groups[0]] == groups[1]  # but for the folder
    # a second call submits nothing
    p = _cli("sweep", str(path), "--out", "cluster", "--executor", "slurm", cwd=tmp_path)
    assert p.returncode == 0 and "submitted 0 job(s)" in p.stderr


def _wait_for(predicate, seconds: float, what: str):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


def _running_with_checkpoint(folder: Path):
    found = list(folder.glob("workspace/*/run.json"))
    if not found:
        return None
    try:
        meta = json.loads(found[0].read_text())
    except ValueError:
        return None
    return found[0] if meta.get("status") == "running" and meta.get("checkpoint") else None


def test_a_requeued_job_resumes_and_equals_an_uninterrupted_one(slurm, tmp_path):
    # t_end = 120: about 20 s of stepping, long enough to catch the job running.
    path = _write(tmp_path, "long", grid={}, samples=1, replicas_per_job=1,
                  set={"integrator.t_end": 120.0, "model.N": 60, "output.checkpoint_every": 1})
    p = _cli("sweep", str(path), "--out", "local", "--progress", "log", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    p = _cli("sweep", str(path), "--out", "cluster", "--executor", "slurm", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    run_json = _wait_for(lambda: _running_with_checkpoint(tmp_path / "cluster"), 180, "a running job")
    doc = json.loads((run_json.parent / "signac_job_document.json").read_text())
    jid = doc["slurm"]["job_id"]
    subprocess.run(["scontrol", "requeue", jid], check=True, timeout=30)
    _wait_for(lambda: json.loads(run_json.read_text())["status"] == "interrupted", 60, "the clean stop")
    row = sweep_status(tmp_path / "cluster")[0]  # interrupted until SLURM starts it again
    assert row.counts["interrupted"] + row.counts["running"] == 1 and row.counts["failed"] == 0
    from taichi_school.sweep.slurm import wait_slurm
    wait_slurm([jid], poll_s=2.0)
    meta = json.loads(run_json.read_text())
    assert meta["status"] == "completed", meta.get("reason")
    assert [s["status"] for s in meta["sessions"]] == ["interrupted", "completed"]
    (local,), (cluster,) = _jobs(tmp_path / "local").values(), _jobs(tmp_path / "cluster").values()
    _same_files(local, cluster)
    assert _cli("status", "cluster", cwd=tmp_path).returncode == 0


def test_the_time_limit_warning_checkpoints_and_requeues(slurm, tmp_path):
    """time_min = 1 with the warning 20 s before: SLURM signals between 10 and 40 s into the
    job; the run checkpoints, submitit requeues it, and it completes on a later start. The
    run must outlast the warning: t_end = 480 takes about 75 s on one core of the 2-core
    development machine (t_end = 120 took 21 s once small schools stepped 5x faster)."""
    path = _write(tmp_path, "limit", grid={}, samples=1, replicas_per_job=1,
                  set={"integrator.t_end": 480.0, "model.N": 60, "output.checkpoint_every": 2},
                  slurm={"partition": "debug", "time_min": 1, "cpus_per_task": 1, "mem_gb": 0.5,
                         "signal_delay_s": 20})
    p = _cli("sweep", str(path), "--out", "cluster", "--executor", "slurm", "--wait", cwd=tmp_path,
             timeout=900)
    folder = tmp_path / "cluster"
    (run_json,) = folder.glob("workspace/*/run.json")
    meta = json.loads(run_json.read_text())
    assert p.returncode == 0, (p.stderr, meta.get("reason"), meta.get("sessions"))
    sessions = [s["status"] for s in meta["sessions"]]
    assert sessions[-1] == "completed" and sessions.count("interrupted") >= 1, sessions
    assert meta["t"] == pytest.approx(480.0)


def test_a_cancelled_job_counts_failed_and_the_next_sweep_resumes_it(slurm, tmp_path):
    """``cancel_sweep`` through the SLURM executor: scancel stops the running worker (it
    checkpoints), ``status`` reports the job failed in SLURM's words, and the next sweep
    submits it again and it resumes to completion."""
    from taichi_school.sweep.run import cancel_sweep
    from taichi_school.sweep.slurm import wait_slurm
    path = _write(tmp_path, "cancel", grid={}, samples=1, replicas_per_job=1,
                  set={"integrator.t_end": 120.0, "model.N": 60, "output.checkpoint_every": 1})
    p = _cli("sweep", str(path), "--out", "cluster", "--executor", "slurm", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    run_json = _wait_for(lambda: _running_with_checkpoint(tmp_path / "cluster"), 180, "a running job")
    (signac_id,) = cancel_sweep(tmp_path / "cluster", "slurm")
    assert signac_id == run_json.parent.name
    doc = json.loads((run_json.parent / "signac_job_document.json").read_text())
    wait_slurm([doc["slurm"]["job_id"]], poll_s=2.0)
    row = sweep_status(tmp_path / "cluster")[0]
    assert row.counts["failed"] == 1, row
    assert row.failures[0][-1].startswith("SLURM job ended CANCELLED: ")
    assert cancel_sweep(tmp_path / "cluster", "slurm") == []  # nothing queued is left to cancel
    p = _cli("status", "cluster", cwd=tmp_path)
    assert p.returncode == 1 and "SLURM job ended CANCELLED" in p.stdout
    p = _cli("sweep", str(path), "--out", "cluster", "--executor", "slurm", "--wait", cwd=tmp_path)
    assert p.returncode == 0, p.stderr + p.stdout
    assert "submitted 1 job(s)" in p.stderr
    meta = json.loads(run_json.read_text())
    assert meta["status"] == "completed" and len(meta["sessions"]) == 2, meta["sessions"]
    assert meta["t"] == pytest.approx(120.0)
