"""File helpers every layer uses: atomic writes (temporary file, fsync, rename), the mode of a
new file (0666 less the umask, whoever creates it) and how a path is shown."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    """The process's umask, read without changing it where the system tells it
    (``/proc/self/status``, Linux): ``os.umask`` can only be read by setting it, and
    a file another thread creates in that moment would get the wrong mode."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def usual_mode() -> int:
    """The mode a new file gets from ``open()``: 0666 less the umask (0644 under the usual 022)."""
    return 0o666 & ~_umask()


def give_usual_mode(path) -> None:
    """Set ``path`` (a file this process created) to :func:`usual_mode`: for files made
    by libraries that pick their own, e.g. GSD's 0640 and ``mkstemp``'s 0600."""
    os.chmod(path, usual_mode())


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb", encoding: str | None = None):
    """Open a temporary file beside ``path`` for writing; on success fsync it and
    rename it over ``path`` (then fsync the folder), on error remove it.

    The file gets the usual permissions (0666 less the umask), not mkstemp's 0600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, usual_mode())
        with os.fdopen(fd, mode, encoding=encoding) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):
        folder = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


def display_path(path) -> str:
    """``path`` relative to the current directory when it lies below it, else absolute."""
    path = Path(path).absolute()
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)
