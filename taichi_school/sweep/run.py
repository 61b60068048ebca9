"""Run a sweep: plan it into its data space, then hand the jobs to an executor.

The executor is found by name in the registry (:mod:`.registry`); what it is handed is
every job of the sweep that is neither completed nor running (its run folder says,
:mod:`.jobs`) nor still queued with it (:meth:`~.executor.Executor.states`).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import UsageError
from .cost import benchmark_rate, format_duration
from .jobs import job_state
from .plan import Plan, make_plan
from .space import check_out_folder, open_space
from .registry import DEFAULT_EXECUTOR, get_executor, make_executor
from .spec import load_sweep_spec

__all__ = ["run_sweep", "cancel_sweep", "SweepResult", "default_sweep_folder", "dry_run_table",
           "jobs_to_hand_over"]


def default_sweep_folder(spec) -> Path:
    """The default data space of a sweep.

    Parameters
    ----------
    spec : SweepSpec
        The sweep (its ``name``).

    Returns
    -------
    pathlib.Path
        ``renders/sweeps/<name>``, relative to the current directory.
    """
    return Path("renders") / "sweeps" / spec.name


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Parameters
    ----------
    plan : Plan
        The sweep's jobs in its data space.
    exit_code : int
        0, 1 when a job failed, 128 + the signal's number after SIGINT or SIGTERM.
    submitted : list of str
        The executor's ids of the jobs it queued (SLURM job ids).
    text : str
        The ``--dry-run`` table (empty otherwise).
    finished : bool
        Whether the jobs had ended when it returned (False: left queued with the executor).
    """
    plan: Plan
    exit_code: int = 0
    submitted: list = field(default_factory=list)
    text: str = ""
    finished: bool = True


def dry_run_table(plan: Plan, rate: float | None = None) -> str:
    """The ``--dry-run`` table: the jobs of ``plan``, their agents, agent-steps and state.

    Parameters
    ----------
    plan : Plan
        The sweep's jobs.
    rate : float, optional
        The rate of the time estimate [agent-steps/s]; None: the mean rate of this
        sweep's jobs that ran, else the benchmark's.

    Returns
    -------
    str
        The table, with the total agent-steps and the estimated wall time.
    """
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
              "the benchmark (docs/performance.md: 2 CPU threads, f64)")
    lines.append(f"total {plan.agent_steps:.3g} agent-steps, {todo_steps:.3g} still to run: about "
                 f"{format_duration(todo_steps / used)} for one job at a time at {used:.3g} "
                 f"agent-steps/s ({source}); K jobs at once on K times the cores take 1/K of it")
    return "\n".join(lines)


def _log(message: str) -> None:
    print(f"taichi-school: {message}", file=sys.stderr, flush=True)


def jobs_to_hand_over(plan: Plan, executor, log=None) -> list:
    """The jobs of ``plan`` to hand to ``executor``.

    Parameters
    ----------
    plan : Plan
        The sweep's jobs.
    executor : Executor
        Asked which jobs it still has queued (:meth:`~.executor.Executor.states`).
    log : callable, optional
        ``log(message)`` for a corrupt job (default: ``taichi-school: ...`` on stderr).

    Returns
    -------
    list
        In plan order, the jobs neither completed nor running nor corrupt (its run.json
        cannot be read: ``log`` says so, and the job is left as it is), nor queued with
        the executor (its state ``active``).
    """
    todo = []
    for j in plan.jobs:
        st = job_state(j.path, j.count, j.config.integrator.n_steps)
        if st.state == "corrupt":
            (log or _log)(f"job {j.id[:8]} ({j.label()}) is not run: {st.reason}; restore the file "
                          "or move the job folder out of the workspace (its samples then run again)")
        elif st.state not in ("completed", "running"):
            todo.append(j)
    queue = executor.states([j.job for j in todo])
    return [j for j in todo if not (j.id in queue and queue[j.id].active)]


def run_sweep(file, out=None, *, executor: str = DEFAULT_EXECUTOR, dry_run: bool = False,
              scale: str | None = None, rate: float | None = None, log=None,
              **settings) -> SweepResult:
    """Create or update the data space of a sweep and run every job that is not completed.

    Parameters
    ----------
    file : str, Path or mapping
        A sweep file, a shipped sweep's name (``demo``, ``paper/fig2``) or the file's
        content as a mapping.
    out : str or Path, optional
        The data space (default: ``renders/sweeps/<name>`` in the current directory).
    executor : str, optional
        A registered executor's name (:func:`~.registry.executor_names`).
    dry_run : bool, optional
        Only plan: the returned ``text`` is the table of jobs, agent-steps and the time
        estimate; nothing is written.
    scale : str, optional
        A named scale of the file (its ``scales:`` section).
    rate : float, optional
        The rate [agent-steps/s] of the dry run's estimate (default: measured, else the
        benchmark's).
    log : callable, optional
        ``log(message)`` for the lines of progress (default: ``taichi-school: ...`` on stderr).
    **settings
        The executor's settings by name, as its command-line flags give them
        (``jobs=2, progress="log"`` for the local executor; ``wait=True,
        partition="debug"`` for SLURM's); those of another executor are ignored.

    Returns
    -------
    SweepResult

    Raises
    ------
    UsageError
        For an unknown executor (naming the registered ones) or setting, or one its
        executor refuses; an ``out`` that cannot be a folder; a data space signac cannot
        read or with a corrupt job folder (naming it).
    ConfigError
        For a sweep file that is not valid (every problem a line naming its key), two grid
        entries of one state point, a sweep too large to plan.
    OutputError
        When the data space cannot be written (read-only, full disk ...).
    """
    runner = make_executor(executor, settings)
    spec = load_sweep_spec(file, scale)
    folder = check_out_folder(Path(out) if out is not None else default_sweep_folder(spec))
    plan = make_plan(spec, folder, create=not dry_run, log=log or _log)
    if dry_run:
        return SweepResult(plan, 0, text=dry_run_table(plan, rate))
    done = runner.submit(plan, jobs_to_hand_over(plan, runner, log or _log), log or _log)
    return SweepResult(plan, done.exit_code, list(done.ids), finished=done.finished)


def cancel_sweep(folder, executor: str = DEFAULT_EXECUTOR) -> list:
    """Stop the jobs of the sweep in ``folder`` that ``executor`` runs (each keeps its last
    checkpoint; the next ``sweep`` call resumes them).

    Parameters
    ----------
    folder : str or Path
        The sweep's data space.
    executor : str
        A registered executor's name.

    Returns
    -------
    list of str
        The signac ids of the jobs it asked to stop.

    Raises
    ------
    UsageError
        For an unknown executor, or a folder that is not a sweep's data space.
    """
    cls = get_executor(executor)
    folder = Path(folder)
    if not (folder / ".signac").is_dir():
        raise UsageError(f"{folder}: not a sweep folder (no signac data space: no .signac/ in it)")
    return cls().cancel(list(open_space(folder)))
