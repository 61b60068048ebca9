"""What a job folder says about its run: :func:`job_state`.

A job's run folder is read, never locked: its ``run.json`` (status, t, end, agent-steps
per second, failed replicas) and its ``.lock`` (``pid N on HOST``, held by the process
running it). The states:

- ``pending``: no run.json yet (never started, or queued on SLURM);
- ``running``: run.json says running and the lock's process is alive (on this host:
  checked with ``kill(pid, 0)``; on another host the lock file is taken for it);
- ``interrupted``: stopped with a checkpoint (Ctrl-C, SIGTERM, a SLURM time limit), or
  killed without a word (run.json still says running, its process is gone): the next
  ``sweep`` call resumes it;
- ``failed``: the run failed (every replica blew up, a full disk ...), with its reason;
- ``corrupt``: its run.json cannot be read (the reason says why);
- ``completed``: it reached its end. A completed job whose config asks for a later
  end (a sweep extended to a later t_end) is ``pending`` again (it will be extended).

Replicas of a completed job listed in run.json ``failed_replicas`` count as failed
samples.
"""
from __future__ import annotations

import os
import socket
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import RunError
from ..runfolder import LOCK, read_run_json

__all__ = ["JobState", "job_state", "STATES"]

STATES = ("completed", "running", "interrupted", "failed", "pending", "corrupt", "missing")


@dataclass
class JobState:
    """``state`` (one of :data:`STATES`; ``missing``, a job the sweep file implies that the
    workspace lacks, is only ``status``'s), the time ``t`` reached and the run's end ``t_end``,
    ``rate`` (agent-steps per second of its sessions), ``failed_replicas`` (replica index
    to reason), ``reason`` (of a failed or interrupted run) and ``samples`` (its replicas)."""
    state: str
    samples: int
    t: float | None = None
    t_end: float | None = None
    rate: float | None = None
    reason: str | None = None
    failed_replicas: dict = field(default_factory=dict)


def _lock_alive(folder: Path) -> bool:
    try:
        text = (folder / LOCK).read_text(encoding="utf-8", errors="replace").split()
    except OSError:
        return False
    # "pid N on HOST"
    if len(text) >= 4 and text[0] == "pid" and text[1].isdigit():
        if text[3] != socket.gethostname():
            return True  # another machine's process: trust the lock file
        try:
            os.kill(int(text[1]), 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return False


def job_state(folder, samples: int, n_steps: int | None = None) -> JobState:
    """The :class:`JobState` of the run folder ``folder`` of a job of ``samples`` replicas
    whose config runs ``n_steps`` steps (None: the run's own length)."""
    folder = Path(folder)
    try:
        meta = read_run_json(folder)
    except RunError as exc:
        return JobState("corrupt", samples, reason=str(exc))
    if meta is None:
        return JobState("pending", samples)
    status = meta.get("status")
    failed = meta.get("failed_replicas") or {}
    failed = {str(k): str(v) for k, v in failed.items()} if isinstance(failed, dict) else {}
    common = dict(t=meta.get("t"), t_end=meta.get("t_end"), rate=meta.get("agent_steps_per_s"),
                  failed_replicas=failed)
    if status == "running":
        if _lock_alive(folder):
            return JobState("running", samples, **common)
        return JobState("interrupted", samples, reason="killed (its process ended without a word)",
                        **common)
    if status == "completed":
        try:
            length = int(meta.get("end_step", 0)) - int(meta.get("start_step", 0))
        except (TypeError, ValueError):
            return JobState("corrupt", samples, reason="its run.json gives no whole start_step and "
                            "end_step", **common)
        if n_steps is not None and length < n_steps:
            return JobState("pending", samples, reason="to be extended to the later end", **common)
        return JobState("completed", samples, **common)
    if status == "failed":
        return JobState("failed", samples, reason=meta.get("reason"), **common)
    return JobState("interrupted", samples, reason=meta.get("reason"), **common)
