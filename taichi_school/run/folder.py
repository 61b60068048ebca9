"""The run folder: its default name, the lock that keeps a second process out, paths for display."""
from __future__ import annotations

import os
import socket
from pathlib import Path

from ..errors import RunError
from ..files import display_path

LOCK = ".lock"


def default_run_folder(cfg) -> Path:
    """``renders/<config name>-<hash8>`` relative to the current directory."""
    return Path("renders") / f"{cfg.name or 'config'}-{cfg.hash8()}"


class _Lock:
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


def _remove_if_empty(folder: Path) -> None:
    try:
        lock = folder / LOCK
        if lock.exists() and [p.name for p in folder.iterdir()] == [LOCK]:
            lock.unlink()
        folder.rmdir()
    except OSError:
        pass
