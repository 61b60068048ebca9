"""One sweep job in its own process: ``python -m taichi_school.sweep.worker JOB_FOLDER``.

Reads the job's run config from its signac document (``config``, see :mod:`.plan`) and
runs it in the job folder (:func:`taichi_school.run.run`): a new run, a resume from the
checkpoint of an interrupted or killed one, the extension of a completed one to a later
end, or nothing when it is completed. ``--threads`` sets ``backend.threads`` for this
session (a session setting: the run's identity and results do not change). SIGINT and
SIGTERM stop it cleanly with a checkpoint (exit 130 / 143), as ``taichi-school run``.
Exit codes: those of ``taichi-school run`` (0 completed, 1 failed, 2 a refusal).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DOCUMENT = "signac_job_document.json"


def run_job(folder, threads: int | None = None, progress: str = "log", signals=None) -> int:
    """Run the job in ``folder``; returns the exit code (see the module)."""
    from ..config import load_config
    from ..errors import TaichiSchoolError
    from ..run.loop import run
    from ..run.meta import read_run_json
    folder = Path(folder)
    try:
        doc = json.loads((folder / DOCUMENT).read_text(encoding="utf-8"))
        overrides = {"backend.threads": threads} if threads else {}
        cfg = load_config(doc["config"], overrides)
        meta = read_run_json(folder)
        resume = meta is not None and meta.get("status") != "completed"
        result = run(cfg, folder, resume=resume, progress=progress, signals=signals,
                     resume_command=f"taichi-school run {folder} --resume")
    except (OSError, ValueError, KeyError) as exc:
        print(f"taichi-school: error: job {folder}: cannot read its document: {exc}", file=sys.stderr)
        return 2
    except TaichiSchoolError as exc:
        print(f"taichi-school: error: job {folder}: {exc}", file=sys.stderr)
        return 2
    return result.exit_code


def main(argv=None) -> int:
    from ..run.signals import EarlyStop, install_early, take_early
    early = install_early()
    parser = argparse.ArgumentParser(prog="python -m taichi_school.sweep.worker")
    parser.add_argument("folder")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--progress", default="log", choices=("auto", "bar", "log", "none"))
    args = parser.parse_args(argv)
    try:
        return run_job(args.folder, args.threads, args.progress, signals=take_early())
    except EarlyStop as exc:  # before the run took its folder: nothing was written
        return 128 + int(exc.signum)
    finally:
        early.restore()


if __name__ == "__main__":
    sys.exit(main())
