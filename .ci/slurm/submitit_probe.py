"""Probe submitit against the local SLURM cluster started by .ci/slurm/up.sh.

    /work/venv/bin/python .ci/slurm/submitit_probe.py [array|timeout|requeue|all] [--folder DIR]

Must be run with the interpreter the jobs should use: submitit launches jobs
with ``sys.executable`` of the submitting process (``SlurmExecutor(python=...)``
overrides it).  sbatch exports the submitting environment (--export=ALL) and
the submitting working directory.

Checks:
  array   - executor.batch() submits 3 jobs as one array; job.result(), job.state
  timeout - Checkpointable whose __call__ runs a child process; slurm sends
            USR2 `signal_delay_s` before the time limit, submitit calls
            checkpoint(), which SIGTERMs the child (child writes a checkpoint
            file), returns DelayedSubmission(self) -> requeued -> resumes.
  requeue - same callable; `scontrol requeue <jobid>` while running.  SLURM
            sends SIGTERM to every process of the job (submitit "bypasses" it,
            checkpoint() is NOT called); the child checkpoints on SIGTERM and
            the requeued job resumes from the checkpoint file.
Exits 0 if every selected check passed.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import submitit

# --------------------------------------------------------------------------- child
# A stand-in for a long simulation run in a subprocess: counts steps, resumes
# from ckpt, logs every signal it gets.  USR2 (submitit's preemption/timeout
# signal, which slurm's `--signal` delivers to *every* process of the step,
# this child included) is logged and ignored -- its default action would kill
# the child before checkpoint() gets to run.
CHILD = textwrap.dedent(
    r"""
    import os, signal, sys, time
    work, total, dt = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    ckpt = os.path.join(work, "ckpt")
    events = os.path.join(work, "events.log")
    def log(msg):
        with open(events, "a") as f:
            f.write(f"{time.time():.3f} child pid={os.getpid()} {msg}\n")
    step = int(open(ckpt).read()) if os.path.exists(ckpt) else 0
    log(f"start step={step} restart={os.environ.get('SLURM_RESTART_COUNT', '0')}")
    def on_term(signum, frame):
        with open(ckpt + ".tmp", "w") as f:
            f.write(str(step))
        os.replace(ckpt + ".tmp", ckpt)
        log(f"got {signal.Signals(signum).name}: wrote checkpoint step={step}, exit 143")
        os._exit(143)
    def on_other(signum, frame):
        log(f"got {signal.Signals(signum).name} (ignored)")
    signal.signal(signal.SIGTERM, on_term)
    for s in (signal.SIGUSR1, signal.SIGUSR2, signal.SIGCONT, signal.SIGHUP, signal.SIGINT):
        signal.signal(s, on_other)
    while step < total:
        time.sleep(dt)
        step += 1
        with open(os.path.join(work, "progress"), "w") as f:
            f.write(str(step))
    log(f"finished step={step}")
    """
)


def _events(work: Path, msg: str) -> None:
    with open(work / "events.log", "a") as f:
        f.write(f"{time.time():.3f} parent pid={os.getpid()} {msg}\n")


def _gone(pid: int) -> bool:
    """True once pid has exited (zombie or reaped).  Does not touch Popen's
    waitpid lock, so it is safe inside a signal handler that interrupted
    Popen.poll()/wait() in the main thread."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


class Sim(submitit.helpers.Checkpointable):
    def __init__(self, work: str, total: int, dt: float = 1.0) -> None:
        self.work, self.total, self.dt = work, total, dt
        self.child: subprocess.Popen | None = None
        self.checkpointing = False

    def __getstate__(self):  # Popen is not picklable
        d = dict(self.__dict__)
        d["child"], d["checkpointing"] = None, False
        return d

    def __call__(self) -> int:
        work = Path(self.work)
        _events(work, f"__call__ restart={os.environ.get('SLURM_RESTART_COUNT', '0')} "
                      f"python={sys.executable} cwd={os.getcwd()}")
        self.child = subprocess.Popen([sys.executable, "-c", CHILD, self.work, str(self.total), str(self.dt)])
        while self.child.poll() is None:  # poll loop, never a blocking wait (see _gone)
            time.sleep(0.2)
        rc = self.child.returncode
        _events(work, f"child exited rc={rc}")
        if rc != 0:
            # Child was stopped by slurm's SIGTERM (scontrol requeue / scancel /
            # preemption), not by checkpoint().  Returning or raising would write
            # submitit's result pickle and the client would treat the job as
            # finished; exit without it so the requeued run resumes instead.
            _events(work, f"parent exiting {143} without result")
            os._exit(143)
        return int((work / "progress").read_text())

    def checkpoint(self, *args, **kwargs) -> submitit.helpers.DelayedSubmission:
        work = Path(self.work)
        _events(work, "checkpoint() called")
        if self.child is not None and self.child.returncode is None:
            os.kill(self.child.pid, signal.SIGTERM)
            end = time.time() + 25
            while not _gone(self.child.pid) and time.time() < end:
                time.sleep(0.1)
            _events(work, f"checkpoint(): child gone={_gone(self.child.pid)} ckpt={(work / 'ckpt').read_text() if (work / 'ckpt').exists() else None}")
        return submitit.helpers.DelayedSubmission(self, *args, **kwargs)


def square(x: int) -> int:
    return x * x


# --------------------------------------------------------------------------- checks
def sacct(job_id: str) -> str:
    return subprocess.run(["sacct", "-j", job_id, "-D", "--format=JobID,State,ExitCode,Start,End,Elapsed"],
                          capture_output=True, text=True).stdout


def make_executor(folder: Path, **params) -> submitit.AutoExecutor:
    ex = submitit.AutoExecutor(folder=folder / "%j")
    assert ex.cluster == "slurm", f"AutoExecutor picked {ex.cluster!r}, not slurm (srun on PATH?)"
    ex.update_parameters(slurm_partition="debug", cpus_per_task=1, mem_gb=0.5, **params)
    return ex


def check_array(folder: Path) -> bool:
    ex = make_executor(folder, timeout_min=5, slurm_array_parallelism=2, name="probe-array")
    t0 = time.time()
    with ex.batch():
        jobs = [ex.submit(square, i) for i in range(3)]
    print("array job ids:", [j.job_id for j in jobs])
    print("states right after submit:", [j.state for j in jobs])
    res = [j.result() for j in jobs]
    print(f"results {res} in {time.time() - t0:.1f}s")
    time.sleep(2)
    print("states after result:", [j.state for j in jobs])
    print("logs:", jobs[0].paths.stdout, jobs[0].paths.stderr)
    print(sacct(jobs[0].job_id.split("_")[0]))
    return res == [0, 1, 4]


def _wait_progress(work: Path, n: int, timeout: float) -> None:
    end = time.time() + timeout
    while time.time() < end:
        p = work / "progress"
        if p.exists() and p.read_text().strip() and int(p.read_text()) >= n:
            return
        time.sleep(0.2)
    raise TimeoutError(f"progress < {n} after {timeout}s")


def check_timeout(folder: Path) -> bool:
    work = folder / "timeout_work"
    work.mkdir(parents=True, exist_ok=True)
    # 2 min limit, --signal=USR2@60.  slurmctld checks every 30 s and sends the
    # signal at the first check where  now + 30 s >= end - 60 s, i.e. after
    # 30..60 s of run time -- well before the 120 s kill.
    ex = make_executor(folder, timeout_min=2, slurm_signal_delay_s=60, name="probe-timeout")
    t0 = time.time()
    job = ex.submit(Sim(str(work), total=70, dt=1.0))
    print("timeout job:", job.job_id)
    res = job.result()
    state = job.watcher.get_state(job.job_id, mode="force")
    print(f"timeout job result={res} after {time.time() - t0:.1f}s; state={state} (cached job.state={job.state})")
    ev = (work / "events.log").read_text()
    print(ev)
    print(sacct(job.job_id))
    print("stderr log tail:\n" + "\n".join(job.stderr().splitlines()[-25:]))
    resumed = "restart=1" in ev and "start step=0 restart=1" not in ev
    return res == 70 and resumed and "checkpoint() called" in ev


def check_requeue(folder: Path) -> bool:
    work = folder / "requeue_work"
    work.mkdir(parents=True, exist_ok=True)
    ex = make_executor(folder, timeout_min=10, name="probe-requeue")
    t0 = time.time()
    job = ex.submit(Sim(str(work), total=30, dt=0.5))
    print("requeue job:", job.job_id)
    _wait_progress(work, 8, 120)
    tq = time.time()
    subprocess.run(["scontrol", "requeue", job.job_id], check=True)
    print(f"scontrol requeue at t={tq - t0:.1f}s; state now {job.watcher.get_state(job.job_id, mode='force')}")
    # wait for the second start of the child
    end = time.time() + 180
    while time.time() < end:
        ev = (work / "events.log").read_text()
        if ev.count("child pid=") and ev.count(" start step=") >= 2:
            break
        time.sleep(0.2)
    print(f"running again {time.time() - tq:.1f}s after requeue")
    print(subprocess.run(["scontrol", "show", "job", job.job_id], capture_output=True, text=True).stdout)
    res = job.result()
    state = job.watcher.get_state(job.job_id, mode="force")
    print(f"requeue job result={res} after {time.time() - t0:.1f}s; state={state} (cached job.state={job.state})")
    ev = (work / "events.log").read_text()
    print(ev)
    print(sacct(job.job_id))
    print("stderr log tail:\n" + "\n".join(job.stderr().splitlines()[-25:]))
    resumed = "restart=1" in ev and "start step=0 restart=1" not in ev  # resumed from ckpt
    return res == 30 and resumed and "checkpoint() called" not in ev


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", nargs="?", default="all", choices=["array", "timeout", "requeue", "all"])
    ap.add_argument("--folder", default=f"/tmp/submitit_probe/{int(time.time())}")
    a = ap.parse_args()
    folder = Path(a.folder)
    folder.mkdir(parents=True, exist_ok=True)
    print("submitit", submitit.__version__, "python", sys.executable, "folder", folder)
    checks = {"array": check_array, "timeout": check_timeout, "requeue": check_requeue}
    todo = list(checks) if a.what == "all" else [a.what]
    ok = {}
    for name in todo:
        print(f"===== {name}")
        t = time.time()
        try:
            ok[name] = checks[name](folder)
        except Exception as e:  # report and go on
            print(f"{name} raised {type(e).__name__}: {e}")
            ok[name] = False
        print(f"===== {name}: {'PASS' if ok[name] else 'FAIL'} ({time.time() - t:.1f}s)")
    print("summary:", ok)
    return 0 if all(ok.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
