"""The embedded executor: the jobs of a sweep in K worker processes on this machine.

Every job handed over goes to a worker (``taichi-school sweep-job JOB_FOLDER --threads T``,
its own process group), at most ``jobs`` at a time (``--jobs``, else the sweep file's
``local: {jobs: K}``, else one per core; at most one per job to run); the machine's cores
are split between them (``T = max(1, cores // jobs)``). One thread per job is the default
because Taichi's CPU loops scale sub-linearly: on 2 cores two one-thread jobs run 1.3-1.4x
the agent-steps per second of one two-thread job (docs/performance.md). A worker's output
goes to ``logs/<job id>.log`` in the sweep folder. Progress (``--progress``): one line per
job that ends, or a tqdm bar on a terminal.

The first Ctrl-C (SIGINT) or SIGTERM is passed on to every worker as SIGTERM: each
writes its checkpoint and stops; the command waits for them and exits 130 / 143. A
second signal is passed on too (the workers then stop at once, keeping their last
checkpoint). Run the same ``sweep`` command again to go on: interrupted and killed
jobs resume from their checkpoints. :meth:`LocalExecutor.cancel` stops the workers of
given jobs from another process the same way (SIGTERM).

Several ``sweep`` commands may run on one data space at once: a command claims each job
before its worker starts (:func:`~.space.claim_job`, held until the worker has ended), so
exactly one worker runs each job. A job another command (or any process) runs is waited
for, not reported failed: once it has ended, completed or failed there, it is said so; if
it stopped before its end, this command takes it over and resumes it. The command ends
when every job of its sweep has.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from ..config.fields import PosInt
from ..errors import UsageError
from .executor import Argument, Executor, ExecutorOptions, Submission
from .space import claim_holder, claim_job, release_claim

__all__ = ["LocalExecutor", "LocalOptions", "run_workers", "LocalResult", "LOGS", "usable_cores"]

LOGS = "logs"
POLL_S = 0.2
#: How often a job another process runs is looked at again [s].
RETRY_S = 1.0
PROGRESS = ("auto", "bar", "log", "none")


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask; the CPU count off Linux)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class LocalOptions(ExecutorOptions):
    """The sweep file's ``local:`` section: ``jobs`` worker processes (default: one per
    core, at most one per job to run, the cores split between them; on 2 cores two jobs of
    one thread each run 1.3-1.4x the agent-steps per second of one job of two threads)."""

    jobs: Optional[PosInt] = None


class LocalExecutor(Executor):
    """``--executor local``: the jobs in worker processes on this machine (see the module).

    Settings: ``jobs`` (``--jobs K``: workers at once, over the file's ``local.jobs``) and
    ``progress`` (``--progress``: ``auto``, ``bar``, ``log`` or ``none``).
    """

    name = "local"
    help = "worker processes on this machine"
    Options = LocalOptions
    arguments = (
        Argument("--jobs", type=int, metavar="K",
                 help="jobs run at once (default: the sweep file's local.jobs, else one per core); "
                      "the cores are split between them"),
        Argument("--progress", choices=PROGRESS, default="auto",
                 help="progress display of the workers (default: auto)"),
    )

    def check(self) -> None:
        jobs = self.settings["jobs"]
        if jobs is not None and jobs < 1:
            raise UsageError(f"--jobs {jobs}: must be >= 1")

    def submit(self, plan, jobs: list, log) -> Submission:
        """Run ``jobs`` in worker processes and wait for them (see :class:`Executor`).

        Returns
        -------
        Submission
            Exit code 0 when every job ran to completion, 1 when one failed, 130/143 after
            a signal; no ids; finished. The jobs of ``plan`` that another process runs are
            waited for too (see the module).
        """
        from .jobs import job_state
        handed = {j.id for j in jobs}
        elsewhere = [j for j in plan.jobs if j.id not in handed
                     and job_state(j.path, j.count, j.config.integrator.n_steps).state == "running"]
        done = run_workers(plan, jobs, self.options(plan.spec).jobs, self.settings["progress"],
                           log=log, elsewhere=elsewhere)
        return Submission(done.exit_code)

    def cancel(self, jobs: list) -> list:
        """Send SIGTERM to the worker of each of ``jobs`` that runs on this machine (found by
        its run folder's lock; the worker checkpoints and stops, exit 143). A sweep command
        that started it goes on with the jobs it has not started: Ctrl-C stops that.

        Parameters
        ----------
        jobs : list of signac.job.Job

        Returns
        -------
        list of str
            The signac ids of the jobs whose worker was sent SIGTERM.
        """
        stopped = []
        for job in jobs:
            pid = _worker_pid(Path(job.path))
            if pid is None:
                continue
            try:
                os.kill(pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                continue
            stopped.append(job.id)
        return stopped


def _worker_pid(folder: Path) -> int | None:
    """The pid of the ``sweep-job`` process that holds the lock of the run folder ``folder``
    on this machine, or None (no lock, another machine's, or a pid now another process's)."""
    from ..runfolder import LOCK
    try:
        words = (folder / LOCK).read_text(encoding="utf-8", errors="replace").split()
    except OSError:
        return None
    # "pid N on HOST"
    if len(words) < 4 or words[0] != "pid" or not words[1].isdigit() or words[3] != socket.gethostname():
        return None
    try:  # a stale lock's pid may have been reused: the process must be this job's worker
        argv = Path(f"/proc/{words[1]}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    if b"sweep-job" not in argv or not any(a.rstrip(b"/").endswith(folder.name.encode()) for a in argv):
        return None
    return int(words[1])


@dataclass
class LocalResult:
    """What :func:`run_workers` did: job ids by outcome (``elsewhere``: those another process
    ran to their end) and the exit code."""
    ran: list = field(default_factory=list)
    elsewhere: list = field(default_factory=list)
    completed: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    interrupted: list = field(default_factory=list)
    exit_code: int = 0


def _printer(bar, log):
    """``say(message)``: a ``taichi-school:`` line above the tqdm ``bar``, else ``log``
    (default: on stderr)."""
    if bar is not None:
        return lambda msg: bar.write(f"taichi-school: {msg}", file=sys.stderr)
    return log or (lambda msg: print(f"taichi-school: {msg}", file=sys.stderr, flush=True))


def _plural(n: int, word: str) -> str:
    return f"{word}{'s' if n != 1 else ''}"


def run_workers(plan, todo: list, jobs: int | None = None, progress: str = "auto",
                threads: int | None = None, log=None, elsewhere=()) -> LocalResult:
    """Run the jobs ``todo`` of ``plan`` in worker processes and wait for them.

    Parameters
    ----------
    plan : Plan
        The sweep (its ``folder`` gets ``logs/``; ``spec.name`` names it).
    todo : list of Job
        The jobs to run, in the order to start them.
    jobs : int, optional
        Workers at once (None: one per usable core); never more than ``len(todo)``.
    progress : {"auto", "bar", "log", "none"}
        A tqdm bar (``bar``, or ``auto`` on a terminal) or lines.
    threads : int, optional
        Threads per worker (None: the usable cores split between the workers).
    log : callable, optional
        ``log(message)`` for the lines (default: ``taichi-school: ...`` on stderr).
    elsewhere : list of Job
        Jobs of ``plan`` that another process runs: waited for, and taken over if they
        stop before their end.

    Returns
    -------
    LocalResult
        Exit code 0 when every job ran to completion, 1 when one failed (here or in
        another process), 128 + the signal's number after SIGINT or SIGTERM.

    Raises
    ------
    OutputError
        When the logs or the claims cannot be written in the data space.
    """
    from ..errors import OutputError
    from ..files import display_path
    elsewhere = list(elsewhere)
    if not todo and not elsewhere:
        return LocalResult()
    jobs = max(1, min(int(jobs or usable_cores()), len(todo) + len(elsewhere)))
    threads = threads or max(1, usable_cores() // jobs)
    logs = Path(plan.folder) / LOGS
    try:
        logs.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(display_path(logs), exc) from None
    bar = None
    if progress == "bar" or (progress == "auto" and sys.stderr.isatty()):
        from tqdm import tqdm
        bar = tqdm(total=len(todo) + len(elsewhere), unit="job", file=sys.stderr, dynamic_ncols=True)
    say = _printer(bar, log)
    if todo:
        say(f"running {len(todo)} {_plural(len(todo), 'job')} of sweep {plan.spec.name} in {jobs} "
            f"{_plural(jobs, 'worker')} ({threads} {_plural(threads, 'thread')} each); logs in {logs}")
    if elsewhere:
        say(f"{len(elsewhere)} {_plural(len(elsewhere), 'job')} of sweep {plan.spec.name} another process "
            "runs: waiting for them (taken over if they stop before their end)")
    pool = _Pool(Path(plan.folder), logs, threads, say, bar)
    old = {s: signal.signal(s, pool.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        pool.run(list(todo) + elsewhere, jobs)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if bar is not None:
            bar.close()
    result = pool.result
    if pool.signals:
        result.exit_code = 128 + int(pool.signals[0])
    elif result.failed or pool.failed_elsewhere:
        result.exit_code = 1
    return result


def _signature(folder: Path):
    """What says whether a job's run.json changed (another process ran it): its stat."""
    try:
        st = os.stat(folder / "run.json")
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


class _Pool:
    """The worker processes of one call of :func:`run_workers` and what became of their jobs."""

    def __init__(self, folder: Path, logs: Path, threads: int, say, bar):
        self.folder, self.logs, self.threads, self.say, self.bar = folder, logs, threads, say, bar
        self.running: dict = {}  # job id -> (process, job, log file, start time, claim)
        self.signals: list[int] = []
        self.result = LocalResult()
        self.failed_elsewhere: list = []
        self.noted: set = set()  # ids of the jobs said to run elsewhere

    def on_signal(self, signum, frame) -> None:
        self.signals.append(signum)
        for proc, *_ in self.running.values():
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass

    def run(self, queue: list, width: int) -> None:
        """Run the jobs of ``queue``, ``width`` at a time, until every one has ended here or
        elsewhere (none is started after a signal, and none is waited for)."""
        items = [[job, _signature(job.path), 0.0] for job in queue]  # job, run.json then, next try
        while items or self.running:
            if self.signals:
                items.clear()
            now = time.monotonic()
            for item in list(items):
                if len(self.running) >= width:
                    break
                if item[2] > now:
                    continue
                if self._try(item[0], item[1]):
                    item[2] = now + RETRY_S
                else:
                    items.remove(item)
            time.sleep(POLL_S)
            for jid, (proc, job, log, t0, claim) in list(self.running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                log.close()
                del self.running[jid]
                try:
                    again = self._ended(job, rc, time.monotonic() - t0)
                finally:
                    release_claim(claim)
                if again:
                    items.append([job, _signature(job.path), time.monotonic() + RETRY_S])

    def _waits(self, job, who: str) -> bool:
        if job.id not in self.noted:
            self.noted.add(job.id)
            self.say(f"job {job.id[:8]} ({job.label()}) runs in another process ({who}): waiting for it")
        return True

    def _try(self, job, before) -> bool:
        """Start ``job`` unless another process runs it (True: look again later) or ran it to
        its end (said so; False)."""
        from .jobs import job_state
        claim = claim_job(self.folder, job.id)
        if claim is None:
            return self._waits(job, f"a sweep command, {claim_holder(self.folder, job.id) or 'pid unknown'}")
        st = job_state(job.path, job.count, job.config.integrator.n_steps)
        changed = _signature(job.path) != before
        if st.state == "running":
            release_claim(claim)
            return self._waits(job, _lock_text(job.path) or "its run folder's lock")
        if st.state == "completed" or (changed and st.state in ("failed", "corrupt")):
            release_claim(claim)
            self.result.elsewhere.append(job.id)
            if st.state == "completed":
                self.say(f"job {job.id[:8]} ({job.label()}) completed in another process")
            else:
                self.failed_elsewhere.append(job.id)
                self.say(f"job {job.id[:8]} ({job.label()}) {st.state} in another process: "
                         f"{st.reason or 'no reason given'}")
            if self.bar is not None:
                self.bar.update(1)
            return False
        try:
            self._start(job, claim)
        except BaseException:
            release_claim(claim)
            raise
        return False

    def _start(self, job, claim) -> None:
        from ..errors import OutputError
        from ..files import display_path
        from .worker import worker_command
        path = self.logs / f"{job.id}.log"
        try:
            log = open(path, "ab")
        except OSError as exc:
            raise OutputError(display_path(path), exc) from None
        proc = subprocess.Popen(worker_command(job.path, self.threads), stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        self.running[job.id] = (proc, job, log, time.monotonic(), claim)
        self.result.ran.append(job.id)

    def _ended(self, job, rc: int, took: float) -> bool:
        """Record and say how the worker of ``job`` ended (exit code ``rc`` after ``took`` s);
        True when it found another process running the job (to be waited for)."""
        from .jobs import job_state
        jid = job.id
        state = job_state(job.path, job.count, job.config.integrator.n_steps)
        if rc == 0 and state.state == "completed":
            self.result.completed.append(jid)
            extra = f", {len(state.failed_replicas)} replica(s) failed" if state.failed_replicas else ""
            self.say(f"job {jid[:8]} ({job.label()}) completed in {took:.0f} s{extra}")
        elif rc in (130, 143) or self.signals:
            self.result.interrupted.append(jid)
            self.say(f"job {jid[:8]} ({job.label()}) interrupted at t = {state.t}")
        elif state.state == "running" and not self.signals:  # its run folder's lock is another's
            self.result.ran.remove(jid)
            return self._waits(job, _lock_text(job.path) or "its run folder's lock")
        else:
            self.result.failed.append(jid)
            why = state.reason or f"exit code {rc}"
            self.say(f"job {jid[:8]} ({job.label()}) failed: {why}; see {self.logs / (jid + '.log')}")
        if self.bar is not None:
            self.bar.update(1)
        return False


def _lock_text(folder: Path) -> str:
    """What a run folder's lock says (``pid N on HOST``), or ``""``."""
    from ..runfolder import LOCK
    try:
        return (folder / LOCK).read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return ""
