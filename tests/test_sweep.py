"""Sweeps: the sweep file, the signac data space, the local executor, status, adding
samples, extending, a killed worker's job, failed replicas and the agent budget."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from taichi_school.errors import ConfigError
from taichi_school.sweep.plan import make_plan, point_seed
from taichi_school.sweep.spec import load_sweep_spec
from taichi_school.sweep.status import format_status, sweep_status

BASE = {
    "model": {"N": 30, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
    "box": {"L": [10.0, 10.0, 10.0]},
    "integrator": {"dt": 0.01, "t_end": 0.5},
    "initial": {"kind": "sphere", "radius": 2.0},
    "output": {"observe_every": 0.1, "trajectory_every": None},
}


def sweep_file(folder: Path, **changes) -> Path:
    (folder / "base.yaml").write_text(yaml.safe_dump(BASE), encoding="utf-8")
    spec = {"name": "t", "base": "base.yaml", "grid": {"N_u": [1, 3], "zeta": [0.1, 1.0]},
            "samples": 2, "replicas_per_job": 2, "local": {"jobs": 2}, **changes}
    path = folder / "sweep.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


def run_cli(*args, cwd, timeout=600) -> subprocess.CompletedProcess:
    from conftest import command, subprocess_env
    return subprocess.run(command(*args), cwd=cwd, env=subprocess_env(), capture_output=True,
                          text=True, timeout=timeout)


# --------------------------------------------------------------------------- the file

@pytest.mark.parametrize("change, message", [
    ({"grid": {"backend.threads": [1, 2]}}, "grid.backend.threads: backend.threads does not change the physics"),
    ({"grid": {"ensemble.seed": [1, 2]}}, "grid.ensemble.seed: set by the sweep itself"),
    ({"set": {"ensemble.replicas": 4}}, "set.ensemble.replicas: set by the sweep itself"),
    ({"samples": 0}, "samples = 0:"),
    ({"colour": 1}, "colour: unknown key; allowed keys: name, base"),
    ({"grid": {"zeta": []}}, "grid.zeta:"),
    ({"local": {"jobs": 0}}, "local.jobs = 0:"),
    ({"slurm": {"time_min": 1, "signal_delay_s": 30}},
     "slurm: slurm.signal_delay_s = 30: must leave at least 40 s"),
    ({"slurm": {"qos": "normal"}}, "slurm.qos: unknown key; allowed keys: name, base, set, grid, "
     "samples, replicas_per_job, seed, max_agents_per_job, measure, local, slurm, scales"),
])
def test_sweep_file_errors_name_the_key(tmp_path, change, message):
    with pytest.raises(ConfigError) as err:
        load_sweep_spec(sweep_file(tmp_path, **change))
    assert message in str(err.value)


def test_a_bad_state_point_and_an_unknown_scale_are_named(tmp_path):
    spec = load_sweep_spec(sweep_file(tmp_path, grid={"zeta": [0.1, -1.0]}))
    with pytest.raises(ConfigError, match=r"state point model.zeta = -1.0: model.zeta = -1"):
        make_plan(spec, tmp_path / "out", create=False)
    with pytest.raises(ConfigError, match="no scale 'huge'; the file's scales: smoke"):
        load_sweep_spec(sweep_file(tmp_path, scales={"smoke": {"samples": 1}}), "huge")
    smoke = load_sweep_spec(sweep_file(tmp_path, scales={"smoke": {"samples": 1, "set": {"model.N": 20}}}),
                            "smoke")
    assert smoke.samples == 1 and smoke.set == {"model.N": 20}


def test_a_job_over_the_agent_budget_is_refused_with_the_split(tmp_path):
    spec = load_sweep_spec(sweep_file(tmp_path, samples=8, replicas_per_job=8, max_agents_per_job=100))
    with pytest.raises(ConfigError) as err:
        make_plan(spec, tmp_path / "out", create=False)
    assert "8 samples x N = 30 = 240 agents is over max_agents_per_job = 100" in str(err.value)
    assert "replicas_per_job <= 3" in str(err.value)


def test_plan_blocks_seeds_and_added_samples(tmp_path):
    spec = load_sweep_spec(sweep_file(tmp_path, samples=5, replicas_per_job=2))
    plan = make_plan(spec, tmp_path / "out")
    assert len(plan.jobs) == 4 * 3
    blocks = [(j.first, j.count) for j in plan.jobs if j.point == {"model.N_u": 1, "model.zeta": 0.1}]
    assert blocks == [(0, 2), (2, 2), (4, 1)]
    # the data space keeps the file as validated, its keys in the order they always were
    kept = yaml.safe_load((tmp_path / "out" / ".taichi-school" / "sweep.yaml").read_text())
    assert list(kept) == ["name", "base", "set", "grid", "samples", "replicas_per_job", "seed",
                          "max_agents_per_job", "measure", "local", "slurm", "scales"]
    assert kept["local"] == {"jobs": 2} and kept["slurm"]["time_min"] == 60 and spec.local.jobs == 2
    # a sample's seed depends on the point and its index only, never on the blocking
    one = [j for j in plan.jobs if j.point == {"model.N_u": 1, "model.zeta": 0.1}]
    seeds = [s for j in one for s in j.config.replica_seeds()]
    ps = one[0].config.ensemble.seed
    assert seeds == [int(np.random.SeedSequence([ps, k]).generate_state(1)[0]) for k in range(5)]
    assert ps == point_seed(0, one[0].config.identity())
    other = [j for j in plan.jobs if j.point == {"model.N_u": 1, "model.zeta": 1.0}][0]
    assert other.config.ensemble.seed != ps  # samples at another point are independent
    # the job's signac state point is its identity
    assert dict(one[0].job.statepoint()) == json.loads(json.dumps(one[0].config.identity()))
    # more samples: the jobs there are kept, only the new samples get jobs
    more = make_plan(load_sweep_spec(sweep_file(tmp_path, samples=8, replicas_per_job=4)), tmp_path / "out")
    kept = {j.id for j in plan.jobs}
    assert kept <= {j.id for j in more.jobs}
    new = [(j.first, j.count) for j in more.jobs if j.id not in kept and j.point == one[0].point]
    assert new == [(5, 3)]


# --------------------------------------------------------------------------- the local executor

def test_local_sweep_status_analysis_more_samples_and_extension(tmp_path):
    path = sweep_file(tmp_path)
    p = run_cli("sweep", str(path), "--dry-run", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "4 job(s)" in p.stdout and "still to run" in p.stdout
    t0 = time.monotonic()
    p = run_cli("sweep", str(path), "--jobs", "2", "--progress", "log", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    took = time.monotonic() - t0
    folder = tmp_path / "renders" / "sweeps" / "t"
    assert p.stderr.count("completed in") == 4 and "2 workers" in p.stderr
    rows = sweep_status(folder)
    assert len(rows) == 4 and all(r.counts["completed"] == 2 == r.samples for r in rows)
    assert "N_u = 1, zeta = 0.1" in p.stdout  # the status table follows a local sweep
    import signac
    project = signac.get_project(str(folder))
    assert len(list(project.find_jobs({"model.zeta": 0.1}))) == 2
    # every job folder is a run folder: analyze takes the sweep
    p = run_cli("analyze", str(folder), "--window", "0.2", "0.5", "--out", str(tmp_path / "an"), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    # nothing left: a second call runs nothing
    p = run_cli("sweep", str(path), cwd=tmp_path)
    assert p.returncode == 0 and "completed in" not in p.stderr
    sessions = {j.id: len(json.loads((Path(j.path) / "run.json").read_text())["sessions"])
                for j in project}
    # more samples: only the new ones run
    path = sweep_file(tmp_path, samples=3)
    p = run_cli("sweep", str(path), "--jobs", "2", "--progress", "log", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("completed in") == 4 and "sample 2)" in p.stderr
    for job in signac.get_project(str(folder)):
        n = len(json.loads((Path(job.path) / "run.json").read_text())["sessions"])
        assert n == sessions.get(job.id, 1)
    assert all(r.counts["completed"] == 3 for r in sweep_status(folder))
    # a later end extends every job
    path = sweep_file(tmp_path, samples=3, set={"integrator.t_end": 0.7})
    p = run_cli("sweep", str(path), "--jobs", "2", "--progress", "log", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    for job in signac.get_project(str(folder)):
        meta = json.loads((Path(job.path) / "run.json").read_text())
        assert meta["status"] == "completed" and meta["t"] == pytest.approx(0.7)
    assert took < 400


def test_a_killed_worker_is_rerun_and_status_reports_it(tmp_path):
    path = sweep_file(tmp_path, grid={}, samples=1, replicas_per_job=1,
                      set={"integrator.t_end": 30.0, "output.checkpoint_every": 0.5})
    from conftest import command, subprocess_env
    folder = tmp_path / "renders" / "sweeps" / "t"
    proc = subprocess.Popen(command("sweep", str(path), "--progress", "log"), cwd=tmp_path,
                            env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        run_json = None
        while time.monotonic() < deadline:
            found = list(folder.glob("workspace/*/run.json"))
            if found:
                meta = json.loads(found[0].read_text() or "{}")
                if meta.get("checkpoint") and meta.get("status") == "running":
                    run_json = found[0]
                    break
            time.sleep(0.2)
        assert run_json is not None, "the job never wrote a checkpoint"
        pid = int((run_json.parent / ".lock").read_text().split()[1])
        os.kill(pid, signal.SIGKILL)  # the worker dies without a word
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1  # the sweep reports the job that did not complete
    p = run_cli("status", str(folder), cwd=tmp_path)
    assert p.returncode == 1 and "interrupted" in p.stdout
    row = sweep_status(folder)[0]
    assert row.counts["interrupted"] == 1
    p = run_cli("sweep", str(path), "--progress", "log", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    meta = json.loads(run_json.read_text())
    assert meta["status"] == "completed" and [s["status"] for s in meta["sessions"]] == ["killed", "completed"]


def test_status_counts_failed_replicas_with_their_reason(tmp_path):
    path = sweep_file(tmp_path, grid={"zeta": [0.1]}, samples=2, replicas_per_job=2)
    plan = make_plan(load_sweep_spec(path), tmp_path / "out")
    job = plan.jobs[0]
    meta = {"format": "taichi-school-run-2", "status": "completed", "t": 0.5, "t_end": 0.5,
            "start_step": 0, "end_step": 50, "agent_steps_per_s": 1e5,
            "failed_replicas": {"1": "agent 7, t = 0.3: velocity (nan, 0.0, 0.0) is not finite"}}
    (job.path / "run.json").write_text(json.dumps(meta))
    rows = sweep_status(tmp_path / "out")
    assert rows[0].counts["completed"] == 1 and rows[0].counts["failed"] == 1
    text = format_status(rows)
    assert "failed: zeta = 0.1, sample 1: agent 7, t = 0.3" in text
    p = run_cli("status", str(tmp_path / "nowhere"), cwd=tmp_path)
    assert p.returncode == 2 and "not a sweep folder" in p.stderr
