"""The embedded executor: the jobs of a sweep in K worker processes on this machine.

Every job that is not completed and not running (:mod:`.jobs`) goes to a worker
(``taichi-school sweep-job JOB_FOLDER --threads T``, its own process group), at most ``jobs``
at a time (default: one per core, at most one per job to run); the machine's cores are
split between them (``T = max(1, cores // jobs)``). One thread per job is the default
because Taichi's CPU loops scale sub-linearly: on 2 cores two one-thread jobs run
1.3-1.4x the agent-steps per second of one two-thread job (README, Performance). A worker's output goes to ``logs/<job id>.log`` in the
sweep folder. Progress: one line per job that ends (or a tqdm bar on a terminal).

The first Ctrl-C (SIGINT) or SIGTERM is passed on to every worker as SIGTERM: each
writes its checkpoint and stops; the command waits for them and exits 130 / 143. A
second signal is passed on too (the workers then stop at once, keeping their last
checkpoint). Run the same ``sweep`` command again to go on: interrupted and killed
jobs resume from their checkpoints.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .jobs import job_state
from .worker import worker_command

__all__ = ["run_local", "LocalResult", "LOGS", "usable_cores"]

LOGS = "logs"
POLL_S = 0.2


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@dataclass
class LocalResult:
    """What :func:`run_local` did: job ids by outcome and the exit code."""
    ran: list = field(default_factory=list)
    completed: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    interrupted: list = field(default_factory=list)
    exit_code: int = 0


def _log(msg: str, bar=None) -> None:
    line = f"taichi-school: {msg}"
    if bar is not None:
        bar.write(line, file=sys.stderr)
    else:
        print(line, file=sys.stderr, flush=True)


def run_local(plan, jobs: int | None = None, progress: str = "auto",
              threads: int | None = None) -> LocalResult:
    """Run every job of ``plan`` (:class:`~.plan.Plan`) that is not completed or running,
    in at most ``jobs`` worker processes (None: one per usable core); returns a
    :class:`LocalResult` (exit code 0 when every job ran to completion, 1 when one failed,
    130/143 after a signal)."""
    todo = [j for j in plan.jobs
            if job_state(j.path, j.count, j.config.integrator.n_steps).state
            not in ("completed", "running")]
    result = LocalResult()
    if not todo:
        return result
    jobs = max(1, min(int(jobs or usable_cores()), len(todo)))
    threads = threads or max(1, usable_cores() // jobs)
    logs = Path(plan.folder) / LOGS
    logs.mkdir(parents=True, exist_ok=True)
    bar = None
    if progress == "bar" or (progress == "auto" and sys.stderr.isatty()):
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="job", file=sys.stderr, dynamic_ncols=True)
    _log(f"running {len(todo)} job{'s' if len(todo) != 1 else ''} of sweep {plan.spec.name} in "
         f"{jobs} worker{'s' if jobs != 1 else ''} ({threads} thread{'s' if threads != 1 else ''} "
         f"each); logs in {logs}", bar)
    running: dict = {}
    signals: list[int] = []

    def on_signal(signum, frame):
        signals.append(signum)
        for proc, *_ in running.values():
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    queue = list(todo)
    try:
        while queue or running:
            while queue and len(running) < jobs and not signals:
                job = queue.pop(0)
                log = open(logs / f"{job.id}.log", "ab")
                cmd = worker_command(job.path, threads)
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                        start_new_session=True)
                running[job.id] = (proc, job, log, time.monotonic())
                result.ran.append(job.id)
            if signals and queue:
                queue.clear()
            time.sleep(POLL_S)
            for jid, (proc, job, log, t0) in list(running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                log.close()
                del running[jid]
                took = time.monotonic() - t0
                state = job_state(job.path, job.count, job.config.integrator.n_steps)
                if rc == 0 and state.state == "completed":
                    result.completed.append(jid)
                    extra = f", {len(state.failed_replicas)} replica(s) failed" if state.failed_replicas else ""
                    _log(f"job {jid[:8]} ({job.label()}) completed in {took:.0f} s{extra}", bar)
                elif rc in (130, 143) or signals:
                    result.interrupted.append(jid)
                    _log(f"job {jid[:8]} ({job.label()}) interrupted at t = {state.t}", bar)
                else:
                    result.failed.append(jid)
                    why = state.reason or f"exit code {rc}"
                    _log(f"job {jid[:8]} ({job.label()}) failed: {why}; see {logs / (jid + '.log')}",
                         bar)
                if bar is not None:
                    bar.update(1)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if bar is not None:
            bar.close()
    if signals:
        result.exit_code = 128 + int(signals[0])
    elif result.failed:
        result.exit_code = 1
    return result
