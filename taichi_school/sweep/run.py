"""Run a sweep: plan it into its data space, then hand the jobs to an executor."""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import UsageError
from .cost import benchmark_rate, format_duration
from .jobs import job_state
from .plan import Plan, make_plan
from .spec import load_sweep_spec

__all__ = ["run_sweep", "SweepResult", "default_sweep_folder", "dry_run_table"]

EXECUTORS = ("local", "slurm")


def default_sweep_folder(spec) -> Path:
    """``renders/sweeps/<name>`` relative to the current directory."""
    return Path("renders") / "sweeps" / spec.name


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the ``plan``, the ``exit_code`` and the SLURM job ids."""
    plan: Plan
    exit_code: int = 0
    submitted: list = field(default_factory=list)
    text: str = ""


def dry_run_table(plan: Plan, rate: float | None = None) -> str:
    """The jobs of ``plan`` with their agents, agent-steps and estimated wall time (at
    ``rate``, else the mean rate of this sweep's jobs that ran, else the benchmark's)."""
    lines = [f"sweep {plan.spec.name}: {len(plan.jobs)} job(s) in {plan.folder}"]
    head = ["job", "state point", "samples", "agents", "agent-steps", "state"]
    rows = []
    rates = []
    todo_steps = 0
    for k, j in enumerate(plan.jobs):
        state = "new"
        if j.job is not None:
            st = job_state(j.path, j.count, j.config.integrator.n_steps)  # one read of run.json
            state = st.state
            if st.rate:
                rates.append(float(st.rate))
        if state not in ("completed",):
            todo_steps += j.agent_steps
        first, last = j.first, j.first + j.count - 1
        rows.append([str(k), j.label().rsplit(" sample", 1)[0], f"{first}-{last}" if last > first else
                     str(first), str(j.agents), f"{j.agent_steps:.3g}", state])
    measured = sum(rates) / len(rates) if rates else None
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in [head] + rows]
    per_job = [benchmark_rate(j.count) for j in plan.jobs] or [benchmark_rate(1)]
    used = rate or measured or sum(per_job) / len(per_job)
    source = ("--rate" if rate else "the mean of this sweep's jobs so far" if measured else
              "the benchmark (README, Performance: 2 CPU threads, f64)")
    lines.append(f"total {plan.agent_steps:.3g} agent-steps, {todo_steps:.3g} still to run: about "
                 f"{format_duration(todo_steps / used)} for one job at a time at {used:.3g} "
                 f"agent-steps/s ({source}); K jobs at once on K times the cores take 1/K of it")
    return "\n".join(lines)


def run_sweep(file, out=None, *, executor: str = "local", jobs: int | None = None, wait: bool = False,
              dry_run: bool = False, scale: str | None = None, progress: str = "auto",
              rate: float | None = None, slurm_options: dict | None = None) -> SweepResult:
    """Create or update the data space of the sweep ``file`` (default folder
    ``renders/sweeps/<name>``) and run every job that is not completed (see
    ``taichi-school sweep --help``). Returns a :class:`SweepResult`."""
    if executor not in EXECUTORS:
        raise UsageError(f"--executor {executor!r}: choose one of {', '.join(EXECUTORS)}")
    spec = load_sweep_spec(file, scale)
    folder = Path(out) if out is not None else default_sweep_folder(spec)
    plan = make_plan(spec, folder, create=not dry_run)
    if dry_run:
        return SweepResult(plan, 0, text=dry_run_table(plan, rate))
    if executor == "local":
        from .local import run_local
        done = run_local(plan, jobs or spec.local.jobs, progress)
        return SweepResult(plan, done.exit_code)
    from .slurm import ACTIVE_STATES, slurm_job_states, submit_slurm, wait_slurm
    known = slurm_job_states([j.job.doc["slurm"]["job_id"] for j in plan.jobs if _has_slurm(j)])
    queued = {j.id for j in plan.jobs if _has_slurm(j) and
              known.get(str(j.job.doc["slurm"]["job_id"]), "").rstrip("+") in ACTIVE_STATES}
    todo = [j for j in plan.jobs
            if job_state(j.path, j.count, j.config.integrator.n_steps).state
            not in ("completed", "running") and j.id not in queued]
    handles = submit_slurm(plan, todo, slurm_options or {}) if todo else []
    ids = [str(h.job_id) for h in handles]
    print(f"taichi-school: submitted {len(ids)} job(s) of sweep {spec.name} to SLURM"
          + (f" (array {ids[0].split('_')[0]})" if ids else "")
          + f"; see taichi-school status {folder}", file=sys.stderr, flush=True)
    result = SweepResult(plan, 0, ids)
    if wait:
        queued = [str(j.job.doc["slurm"]["job_id"]) for j in plan.jobs if _has_slurm(j)]
        wait_slurm(queued, log=lambda m: print(f"taichi-school: {m}", file=sys.stderr, flush=True))
    return result


def _has_slurm(job) -> bool:
    info = job.job.doc().get("slurm") if job.job is not None else None
    return isinstance(info, dict) and bool(info.get("job_id"))
