"""The project's exception types: every mistake a user can make, as one line.

Library code raises these; only :mod:`taichi_school.cli` turns them into
``taichi-school: error: ...`` lines (exit code 2). This module imports nothing
from taichi_school, so every other module may import it.
"""
from __future__ import annotations

import errno as _errno

__all__ = ["TaichiSchoolError", "UsageError", "RunError", "StaleSimulationError", "ConfigError", "OutputError"]


class TaichiSchoolError(Exception):
    """Base of every user-facing mistake: its message is one line (or a few, each
    naming what is wrong), printed by the CLI without a traceback."""


class UsageError(TaichiSchoolError):
    """A mistake in how a command or function was asked for: a missing file, a
    bad option value, a folder that is not a run."""


class RunError(UsageError):
    """A mistake in how a run was asked for (existing folder, nothing to resume,
    another process in the folder ...): one line, exit code 2."""


class StaleSimulationError(UsageError, RuntimeError):
    """A Simulation was used after Taichi was initialised again for another one with
    other backend settings (arch, precision or threads), which freed its fields."""


class ConfigError(TaichiSchoolError, ValueError):
    """A config mistake: one line per mistake, each naming the dotted key, the bad value
    and what is allowed.

    Parameters
    ----------
    problems : str or iterable of str
        The mistakes, one line each (kept as the list ``problems``).
    source : str or None, optional
        The file the config came from (kept as ``source``), named at the start of the
        message.
    """

    def __init__(self, problems, source: str | None = None):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        self.source = source
        super().__init__(self._format())

    def _format(self) -> str:
        where = f"{self.source}: " if self.source else ""
        if len(self.problems) == 1:
            return where + self.problems[0]
        return (f"{where}{len(self.problems)} problems in the config:\n"
                + "\n".join("  " + p for p in self.problems))


class OutputError(TaichiSchoolError):
    """A file of a run could not be written: the disk is full (ENOSPC), the file is
    larger than allowed (EFBIG, ``ulimit -f``), an I/O error (EIO) ... The message
    names the file and the OS error (and, with ``note``, what the file still holds);
    ``path`` and ``error`` (the :class:`OSError`) are kept. The run loop records it
    as status ``failed`` with this message as the reason."""

    def __init__(self, path, error: OSError, note: str | None = None):
        self.path = str(path)
        self.error = error
        code = _errno.errorcode.get(error.errno or 0)
        what = error.strerror or str(error) or type(error).__name__
        msg = f"cannot write {self.path}: {what}" + (f" ({code})" if code else "")
        super().__init__(msg + (f"; {note}" if note else ""))

    @property
    def errno(self) -> int | None:
        return self.error.errno
