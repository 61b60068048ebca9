"""The run folder: its default name, the lock that keeps a second process out, and what a
new run, a ``--resume`` and a ``--force`` find and do there (:func:`plan_run`)."""
from __future__ import annotations

import os
import socket
from pathlib import Path

from ..errors import RunError
from ..files import display_path
from .checkpoint import CHECKPOINT
from .meta import CONFIG_YAML, RUN_JSON, read_run_json

LOCK = ".lock"
#: Files of a run that ``--force`` removes (besides each writer's own file patterns).
RUN_FILE_PATTERNS = [RUN_JSON, CONFIG_YAML, CHECKPOINT, ".checkpoint-*.npz", "*.tmp"]


def default_run_folder(cfg) -> Path:
    """``renders/<config name>-<hash8>`` relative to the current directory."""
    return Path("renders") / f"{cfg.name or 'config'}-{cfg.hash8()}"


class FolderLock:
    """An exclusive flock on ``<folder>/.lock`` held for the whole run."""

    def __init__(self, folder: Path):
        self.path = folder / LOCK
        self.handle = None

    def acquire(self) -> None:
        try:
            import fcntl
        except ImportError:  # not POSIX: no protection against two runs in one folder
            return
        self.handle = open(self.path, "a+")
        try:
            fcntl.flock(self.handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.handle.seek(0)
            who = self.handle.read().strip()
            self.handle.close()
            self.handle = None
            raise RunError(f"another taichi-school process ({who or 'unknown pid'}) is running in "
                           f"{display_path(self.path.parent)}") from None
        self.handle.seek(0)
        self.handle.truncate()
        self.handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        self.handle.flush()

    def release(self) -> None:
        if self.handle is not None:
            self.handle.close()
            self.handle = None


def remove_if_empty(folder: Path) -> None:
    try:
        lock = folder / LOCK
        if lock.exists() and [p.name for p in folder.iterdir()] == [LOCK]:
            lock.unlink()
        folder.rmdir()
    except OSError:
        pass


def open_folder(folder: Path) -> bool:
    """Create the run folder when it does not exist; returns whether it was created."""
    if folder.exists() and not folder.is_dir():
        raise RunError(f"{display_path(folder)} exists and is not a folder")
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    return created


def remove_run_files(folder: Path, writers) -> None:
    """``--force``: remove the files of a run (:data:`RUN_FILE_PATTERNS` and every
    writer's ``file_patterns``) and nothing else."""
    paths = set()
    for pattern in RUN_FILE_PATTERNS:
        paths.update(folder.glob(pattern))
    for w in writers:
        paths.update(w.files(folder))
    for p in sorted(paths):
        if p.is_file():
            p.unlink()


def plan_run(folder: Path, cfg, writers, *, resume: bool, force: bool):
    """Decide what a run of ``cfg`` does in ``folder`` (whose lock the caller holds).

    Returns ``(plan, prior)``: ``plan`` is the checkpoint to resume from, None (start
    at t = 0) or "completed" (a ``--resume`` of a finished run); ``prior`` is the
    run.json to continue (a resume) or None. ``force`` removes the run's files first.
    Raises :class:`RunError` for every other case (another config's run, an
    unfinished run without ``--resume``, a completed one without ``--force`` ...)."""
    where = display_path(folder)
    if force:
        remove_run_files(folder, writers)
        return None, None
    prior = read_run_json(folder)
    ours = [p for w in writers for p in w.files(folder)] + \
        [folder / n for n in (RUN_JSON, CHECKPOINT) if (folder / n).exists()]
    if prior is None:
        if resume:
            raise RunError(f"nothing to resume in {where} (no run.json); run without --resume "
                           "to start the run")
        if ours:
            raise RunError(f"{where} holds output files ({', '.join(p.name for p in ours)}) but no "
                           "run.json; use --force to overwrite them or --out to choose another folder")
        return None, None
    status = prior.get("status", "unknown")
    if prior.get("hash") != cfg.hash8():
        raise RunError(f"{where} holds a run of another config (hash {prior.get('hash')}, this "
                       f"config {cfg.hash8()}); use --force to overwrite it or --out to "
                       "choose another folder")
    if not resume:
        if status == "completed":
            raise RunError(f"a completed run of this config is already in {where}; use --force "
                           "to run it again or --out to choose another folder")
        raise RunError(f"an unfinished run of this config (status {status}, t = "
                       f"{prior.get('t', '?')}) is in {where}; use --resume to continue it or "
                       "--force to start over")
    if status == "completed":
        return "completed", None
    ckpt = folder / CHECKPOINT
    return (ckpt if ckpt.is_file() else None), prior
