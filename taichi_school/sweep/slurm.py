"""The SLURM executor: a sweep's jobs as one SLURM job array, through submitit.

Each array task runs :class:`SweepTask`, which starts the job's worker
(``taichi-school sweep-job JOB_FOLDER --threads CPUS``) as a child process
and waits for it. Jobs are checkpointable:

- at the time-limit warning (submitit asks SLURM for SIGUSR2 ``signal_delay_s`` before
  the limit; SLURM sends it up to 30 s early, so keep ``time_min * 60 - signal_delay_s``
  at 40 s or more) submitit calls :meth:`SweepTask.checkpoint`, which sends the worker
  SIGTERM (it writes its checkpoint and exits 143; it ignores the SIGUSR2 itself) and
  hands submitit the same task again; submitit requeues the job, and the requeued task
  resumes the run from its checkpoint, bit for bit;
- on preemption or ``scontrol requeue`` SLURM sends SIGTERM to the job's processes
  (submitit's own process ignores it): the worker checkpoints and exits 143, the task
  exits without a result, and SLURM starts the job again; it resumes.

A job that dies without a result (killed, node failure, out of memory ...) is found by
``taichi-school status`` through ``sacct`` (:func:`slurm_job_states`) and reported
failed; the next ``sweep`` call submits it again, and it resumes from its last checkpoint.

Options (the sweep file's ``slurm:`` section, :class:`SlurmOptions`; the flags
``--partition``, ``--time-min``, ``--cpus-per-task``, ``--mem-gb`` and ``--account``
override it): partition, time_min, cpus_per_task, mem_gb, account, array_parallelism,
signal_delay_s and any other sbatch option (``sbatch: {qos: normal}``). ``--wait`` blocks
until every job of the sweep has ended. submitit's logs are in ``slurm/`` of the sweep
folder. submitit is imported only when jobs are submitted or checkpointed.
"""
from __future__ import annotations

import shutil
import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Optional

from pydantic import Field, model_validator

from ..config.fields import PosFloat, PosInt
from ..errors import UsageError
from .executor import Argument, Executor, ExecutorOptions, QueueState, Submission

__all__ = ["SlurmExecutor", "SlurmOptions", "SweepTask", "submit_slurm", "slurm_job_id",
           "slurm_job_states", "wait_slurm", "SLURM_LOGS", "ACTIVE_STATES", "ENDED_STATES"]

SLURM_LOGS = "slurm"
#: SLURM states in which a job will still run (or is running).
ACTIVE_STATES = ("PENDING", "RUNNING", "REQUEUED", "RESIZING", "SUSPENDED", "CONFIGURING",
                 "COMPLETING", "REQUEUE_HOLD", "REQUEUE_FED", "SIGNALING", "STAGE_OUT")
#: SLURM states after which a job will not run again by itself (``status`` counts a job
#: that ended so before its run did as failed).
ENDED_STATES = ("FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "BOOT_FAIL",
                "DEADLINE", "PREEMPTED")
#: How long a checkpoint request waits for the worker's clean stop.
STOP_WAIT_S = 60.0
#: The key of a job's signac document that holds its SLURM job id, and the name of the
#: executor.
NAME = "slurm"


class SlurmOptions(ExecutorOptions):
    """The sweep file's ``slurm:`` section (passed to submitit's ``update_parameters``):
    ``partition``, ``time_min`` (the job's time limit [min]), ``cpus_per_task`` (also the
    worker's threads), ``mem_gb``, ``account``, ``array_parallelism`` (array tasks at once),
    ``signal_delay_s`` (the checkpoint-and-requeue warning before the time limit [s]) and
    ``sbatch`` (any other sbatch option, e.g. ``{qos: normal}``)."""

    partition: Optional[str] = None
    time_min: PosInt = 60
    cpus_per_task: PosInt = 2
    mem_gb: PosFloat = 4.0
    account: Optional[str] = None
    array_parallelism: PosInt = 256
    signal_delay_s: PosInt = 120
    sbatch: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _signal_in_time(self):
        # slurmctld looks at signal times every 30 s: the warning may come 30 s early
        if self.time_min * 60 - self.signal_delay_s < 40:
            raise ValueError(f"slurm.signal_delay_s = {self.signal_delay_s}: must leave at least 40 s "
                             f"of slurm.time_min = {self.time_min} min (time_min * 60 - "
                             "signal_delay_s >= 40; SLURM sends the warning up to 30 s early)")
        return self


def _submitit():
    try:
        import submitit
    except ImportError:
        raise UsageError("--executor slurm needs submitit: pip install submitit") from None
    return submitit


def _ignore_usr2() -> None:
    # SLURM's --signal reaches every process of the step: the worker ignores SIGUSR2 (an
    # ignored signal stays ignored across exec) and stops on the SIGTERM of checkpoint().
    signal.signal(signal.SIGUSR2, signal.SIG_IGN)


def _exited(pid: int) -> bool:
    """Whether process ``pid`` has exited (a zombie or gone), without reaping it: the
    signal handler must not wait() while ``__call__`` may hold Popen's lock."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return True


class SweepTask:
    """The callable of one SLURM array task: run one job's worker (see the module)."""

    def __init__(self, folder: str, threads: int):
        self.folder = str(folder)
        self.threads = int(threads)
        self._proc = None
        self._checkpointing = False

    def __getstate__(self):
        return {"folder": self.folder, "threads": self.threads}

    def __setstate__(self, state):
        self.__init__(state["folder"], state["threads"])

    def __call__(self) -> int:
        import os

        from .worker import worker_command
        self._proc = subprocess.Popen(worker_command(self.folder, self.threads), preexec_fn=_ignore_usr2)
        while (rc := self._proc.poll()) is None:
            time.sleep(0.5)
        if rc in (130, 143):
            # Stopped by a signal with its checkpoint written: SLURM requeues the job (time
            # limit via checkpoint(), preemption, scontrol requeue). Returning would make
            # submitit record a result and the job look finished.
            while self._checkpointing:
                time.sleep(1.0)  # submitit's handler requeues and exits this process
            os._exit(rc)
        if rc != 0:
            raise RuntimeError(f"the run in {self.folder} ended with exit code {rc}; see its run.json")
        return rc

    def checkpoint(self, *args, **kwargs):
        """submitit's hook at the time-limit warning (SIGUSR2): stop the worker cleanly
        (it writes its checkpoint) and give submitit this task to requeue."""
        submitit = _submitit()
        self._checkpointing = True
        proc = self._proc
        if proc is not None and not _exited(proc.pid):
            proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + STOP_WAIT_S
            while not _exited(proc.pid) and time.monotonic() < deadline:
                time.sleep(0.2)
            if not _exited(proc.pid):
                proc.kill()  # its last checkpoint is kept
        return submitit.helpers.DelayedSubmission(SweepTask(self.folder, self.threads))


def _executor(folder: Path, sweep_name: str, o: SlurmOptions):
    """submitit's executor for the sweep ``sweep_name`` in the data space ``folder``, with the
    options ``o``."""
    submitit = _submitit()
    if shutil.which("sbatch") is None:
        raise UsageError("--executor slurm: no sbatch on this machine's PATH (SLURM is not "
                         "installed here); use --executor local, or run on the cluster's login node")
    executor = submitit.SlurmExecutor(folder=str(folder / SLURM_LOGS / "%j"), max_num_timeout=1000)
    params = dict(time=int(o.time_min), cpus_per_task=int(o.cpus_per_task),
                  mem=f"{int(round(o.mem_gb * 1024))}M", array_parallelism=int(o.array_parallelism),
                  signal_delay_s=int(o.signal_delay_s), job_name=f"taichi-school-{sweep_name}",
                  additional_parameters=dict(o.sbatch))
    if o.partition:
        params["partition"] = o.partition
    if o.account:
        params["account"] = o.account
    executor.update_parameters(**params)
    return executor


def submit_slurm(plan, todo: list, options: SlurmOptions) -> list:
    """Submit jobs as one SLURM job array.

    Parameters
    ----------
    plan : Plan
        The sweep (its ``folder`` gets ``slurm/``, submitit's logs).
    todo : list of Job
        The jobs to submit, one array task each.
    options : SlurmOptions
        The sweep file's ``slurm:`` section with the command line's flags over it.

    Returns
    -------
    list of submitit.Job
        One per job of ``todo``; each job's SLURM id (``123_4``) is recorded in its signac
        document, ``slurm: {job_id, submitted, logs}``.
    """
    from ..runfolder import now_iso
    executor = _executor(Path(plan.folder), plan.spec.name, options)
    with executor.batch():
        handles = [executor.submit(SweepTask(str(j.path), options.cpus_per_task)) for j in todo]
    for job, handle in zip(todo, handles):
        job.job.doc[NAME] = {"job_id": str(handle.job_id), "submitted": now_iso(),
                             "logs": str(Path(plan.folder) / SLURM_LOGS / str(handle.job_id))}
    return handles


def slurm_job_id(job) -> str | None:
    """The SLURM job id recorded in the document of the signac job ``job``, or None."""
    info = job.doc().get(NAME)
    return str(info["job_id"]) if isinstance(info, dict) and info.get("job_id") else None


def _expand(jid: str) -> list[str]:
    """``123_[0-2,5%4]`` to ``["123_0", "123_1", "123_2", "123_5"]``; others as they are."""
    base, _, rest = jid.partition("_[")
    if not rest:
        return [jid]
    out = []
    for part in rest.rstrip("]").split("%")[0].split(","):
        a, _, b = part.partition("-")
        if a.isdigit() and (not b or b.isdigit()):
            out += [f"{base}_{k}" for k in range(int(a), int(b or a) + 1)]
    return out


def _query(cmd: list[str], wanted: set, out: dict) -> None:
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return
    for line in p.stdout.splitlines():
        jid, _, state = line.strip().partition("|")
        for one in _expand(jid):
            if one in wanted and one not in out:
                out[one] = state.split()[0] if state.strip() else ""


def slurm_job_states(job_ids) -> dict:
    """SLURM's state of each job id (``"123_4"`` for array tasks) from ``sacct`` (and
    ``squeue`` for those accounting does not know yet); ids SLURM does not know are left
    out."""
    ids = {str(x) for x in job_ids}
    if not ids:
        return {}
    bases = ",".join(sorted({i.split("_")[0] for i in ids}))
    out: dict = {}
    if shutil.which("squeue"):  # squeue first: a requeued job's live state
        _query(["squeue", "-h", "-r", "-o", "%i|%T", "-j", bases], ids, out)
    if shutil.which("sacct"):
        _query(["sacct", "-n", "-P", "-X", "-o", "JobID,State", "-j", bases], ids, out)
    return out


def wait_slurm(job_ids, poll_s: float = 5.0, log=None) -> dict:
    """Wait until none of ``job_ids`` is in an :data:`ACTIVE_STATES` state; returns the
    final states. A job SLURM no longer reports counts as ended."""
    ids = [str(x) for x in job_ids]
    last = None
    while True:
        states = slurm_job_states(ids)
        active = [i for i in ids if states.get(i, "").rstrip("+") in ACTIVE_STATES]
        if log is not None and len(active) != last:
            log(f"{len(active)} of {len(ids)} SLURM job(s) still queued or running")
            last = len(active)
        if not active:
            return states
        time.sleep(poll_s)


class SlurmExecutor(Executor):
    """``--executor slurm``: the jobs as one SLURM job array (see the module).

    Settings: ``wait`` (``--wait``: block until every job of the sweep has ended) and the
    keys of :class:`SlurmOptions` that have a flag (``partition``, ``time_min``,
    ``cpus_per_task``, ``mem_gb``, ``account``), over the sweep file's values.
    """

    name = NAME
    help = "a SLURM job array"
    Options = SlurmOptions
    arguments = (
        Argument("--wait", action="store_true",
                 help="block until every job has ended (sweep then prints the status table, "
                      "reproduce draws the figure)"),
        Argument("--partition", help="the partition to submit to"),
        Argument("--time-min", type=int, metavar="MIN", help="each job's time limit [min]"),
        Argument("--cpus-per-task", type=int, metavar="N", help="cores per job (its worker's threads)"),
        Argument("--mem-gb", type=float, metavar="GB", help="memory per job [GB]"),
        Argument("--account", help="the account to charge"),
    )

    def submit(self, plan, jobs: list, log) -> Submission:
        """Submit ``jobs`` as one job array (none: nothing is submitted, and submitit is not
        imported) and, with ``wait``, wait until every job of ``plan`` SLURM was given has
        ended (see :class:`Executor`).

        Returns
        -------
        Submission
            Exit code 0, the SLURM job ids (``123_4``), finished only with ``wait``.
        """
        handles = submit_slurm(plan, jobs, self.options(plan.spec)) if jobs else []
        ids = [str(h.job_id) for h in handles]
        log(f"submitted {len(ids)} job(s) of sweep {plan.spec.name} to SLURM"
            + (f" (array {ids[0].split('_')[0]})" if ids else "")
            + f"; see taichi-school status {plan.folder}")
        if self.settings["wait"]:
            queued = [slurm_job_id(j.job) for j in plan.jobs if j.job is not None]
            wait_slurm([q for q in queued if q], log=log)
        return Submission(0, ids, finished=bool(self.settings["wait"]))

    def states(self, jobs: list) -> dict:
        """SLURM's state of each of ``jobs`` submitted to it (one ``squeue`` and one ``sacct``
        call; see :func:`slurm_job_states`).

        Returns
        -------
        dict
            :class:`QueueState` by signac job id: ``active`` in :data:`ACTIVE_STATES`,
            ``ended`` in :data:`ENDED_STATES`; jobs SLURM does not know are left out.
        """
        ids = {}
        for job in jobs:
            jid = slurm_job_id(job)
            if jid:
                ids[jid] = job.id
        if not ids:
            return {}
        known = slurm_job_states(list(ids))
        return {ids[k]: QueueState(v, active=v.rstrip("+") in ACTIVE_STATES, ended=v in ENDED_STATES,
                                   label="SLURM job")
                for k, v in known.items() if k in ids}

    def cancel(self, jobs: list) -> list:
        """``scancel`` the SLURM jobs of ``jobs`` that are still queued or running (a running
        worker gets SIGTERM from SLURM: it checkpoints and stops, and the job ends
        CANCELLED; ``status`` then counts it failed until the next ``sweep`` call submits
        it again).

        Returns
        -------
        list of str
            The signac ids of the jobs it cancelled.
        """
        states = self.states(jobs)
        active = {job.id: slurm_job_id(job) for job in jobs if job.id in states and states[job.id].active}
        if not active:
            return []
        if shutil.which("scancel") is None:
            raise UsageError("no scancel on this machine's PATH: cancel on the cluster's login node")
        p = subprocess.run(["scancel", *active.values()], capture_output=True, text=True, timeout=60)
        if p.returncode != 0:
            raise UsageError(f"scancel {' '.join(active.values())}: {p.stderr.strip() or p.returncode}")
        return list(active)
