"""One sweep job in its own process: ``taichi-school sweep-job JOB_FOLDER``.

The executors start it (:mod:`.local`, :mod:`.slurm`); it is a hidden command of the
command line (:mod:`taichi_school.cli.sweep`), which prints its errors. :func:`run_job`
reads the job's run config from its signac document (``config``, see :mod:`.plan`) and
runs it in the job folder (:func:`taichi_school.run.run`): a new run, a resume from the
checkpoint of an interrupted or killed one, the extension of a completed one to a later
end, or nothing when it is completed. ``threads`` sets ``backend.threads`` for this
session (a session setting: the run's identity and results do not change). SIGINT and
SIGTERM stop it cleanly with a checkpoint (exit 130 / 143), as ``taichi-school run``.
Exit codes: those of ``taichi-school run`` (0 completed, 1 failed, 2 a refusal).
"""
from __future__ import annotations

import json
import shlex
import sys
from pathlib import Path

from ..errors import UsageError
from .space import DOCUMENT

__all__ = ["run_job", "worker_command", "DOCUMENT"]


def worker_command(folder, threads: int) -> list[str]:
    """The command line that runs the job in ``folder`` on ``threads`` threads."""
    return [sys.executable, "-m", "taichi_school", "sweep-job", str(folder), "--threads", str(threads),
            "--progress", "log"]


def run_job(folder, threads: int | None = None, progress: str = "log", signals=None) -> int:
    """Run the job in ``folder``; returns the exit code (see the module). Raises
    :class:`UsageError` when its document cannot be read, the run's own errors otherwise."""
    from ..config import load_config
    from ..run.loop import run
    from ..runfolder import read_run_json
    folder = Path(folder)
    try:
        doc = json.loads((folder / DOCUMENT).read_text(encoding="utf-8"))
        config = doc["config"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"job {folder}: cannot read its {DOCUMENT} ({exc}); is it a sweep's job "
                         "folder?") from None
    cfg = load_config(config, {"backend.threads": threads} if threads else {})
    meta = read_run_json(folder)
    resume = meta is not None and meta.get("status") != "completed"
    result = run(cfg, folder, resume=resume, progress=progress, signals=signals,
                 resume_command=f"taichi-school run {shlex.quote(str(folder))} --resume")
    return result.exit_code
