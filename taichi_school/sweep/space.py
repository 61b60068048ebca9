"""A sweep's data space on disk: its signac project, the tool's own folder, locks and claims.

A data space is a signac project (``.signac/config`` and ``workspace/<job id>/``) with,
beside it, the tool's own folder ``.taichi-school/``: the sweep file as last used
(``sweep.yaml``, for ``status`` and the next call), the lock (``lock``) and the claims
of the jobs being run (``claims/<job id>``). Beside signac's ``.signac/`` and
``workspace/``, the tool writes nothing else at the top of the folder but
``logs/<job id>.log``, so the folder may hold a user's own files (their ``sweep.yaml``
among them). Data spaces made before kept the tool's copy of the file as
``sweep.yaml`` at the top; it is read where the new copy is absent, never written.

- :func:`space_lock` serialises everything that writes the data space's own files
  (creating it, planning jobs into it): an exclusive ``flock`` on ``.taichi-school/lock``.
- :func:`open_space` opens the project; with ``create`` it makes it, atomically: signac
  writes its config in a temporary folder, which is renamed into place, so a full disk or a
  crash leaves either no ``.signac/`` or a complete one. An empty ``.signac/config`` (left
  by a crash of an older version) is written again; any other config signac cannot read is
  refused in one line.
- :func:`claim_job` is a driver's claim on one job while its worker runs it: an
  exclusive ``flock`` that ends with the driver's process, so two ``sweep`` commands on
  one data space never run one job twice.
"""
from __future__ import annotations

import contextlib
import errno
import os
import shutil
import socket
import stat
import tempfile
import time
from pathlib import Path

from ..errors import OutputError, UsageError
from ..files import display_path

__all__ = ["TOOL_DIR", "SWEEP_COPY", "OLD_SWEEP_COPY", "DOCUMENT", "STATEPOINT", "space_lock",
           "open_space", "claim_job", "claim_holder", "release_claim", "check_out_folder",
           "sweep_copy_path"]

#: The tool's own folder in a data space.
TOOL_DIR = ".taichi-school"
#: The sweep file as last used, inside :data:`TOOL_DIR`.
SWEEP_COPY = "sweep.yaml"
#: Where data spaces made before kept it (read, never written).
OLD_SWEEP_COPY = "sweep.yaml"
#: The signac files of a job folder.
DOCUMENT = "signac_job_document.json"
STATEPOINT = "signac_statepoint.json"
LOCK = "lock"
CLAIMS = "claims"
SIGNAC_DIR = ".signac"
SIGNAC_CONFIG = "config"
WORKSPACE = "workspace"
#: How long a call waits for another's lock on the data space (planning takes seconds).
LOCK_WAIT_S = 300.0
_POLL_S = 0.05


def _unwritable(path, exc: OSError) -> OutputError:
    return OutputError(display_path(path), exc)


def check_out_folder(folder) -> Path:
    """Refuse a data space path that cannot be a folder, before anything is planned.

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    Path

    Raises
    ------
    UsageError
        When it names a file, a name longer than the file system allows, or a path through a
        file.
    """
    folder = Path(folder)
    try:
        st = os.stat(folder)
    except FileNotFoundError:
        return folder
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:
            raise UsageError(f"{display_path(folder)}: a name in it is too long for the file system "
                             "(at most 255 bytes a name): choose a shorter folder for the sweep") from None
        if exc.errno == errno.ENOTDIR:
            raise UsageError(f"{display_path(folder)}: a part of this path is a file, not a folder") from None
        raise UsageError(f"{display_path(folder)}: {exc.strerror or exc}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise UsageError(f"{display_path(folder)}: a file, not a folder; a sweep's data space is a "
                         "folder")
    return folder


def sweep_copy_path(folder) -> Path | None:
    """The tool's copy of the sweep file in the data space ``folder``: the current name,
    else the name of data spaces made before, else None."""
    folder = Path(folder)
    for path in (folder / TOOL_DIR / SWEEP_COPY, folder / OLD_SWEEP_COPY):
        with contextlib.suppress(OSError):
            if path.is_file():
                return path
    return None


def _open_lock_file(path: Path) -> int:
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
    return os.open(path, flags, 0o666)


@contextlib.contextmanager
def space_lock(folder, *, wait_s: float = LOCK_WAIT_S):
    """Hold the data space's lock (see the module); makes ``folder`` and its tool folder.

    Parameters
    ----------
    folder : str or Path
        The data space.
    wait_s : float
        How long to wait for another process's lock [s].

    Raises
    ------
    OutputError
        When the folder or the lock cannot be written (read-only, full disk ...).
    UsageError
        When another process holds the lock for longer than ``wait_s``.
    """
    import fcntl
    folder = check_out_folder(folder)
    tool = folder / TOOL_DIR
    path = tool / LOCK
    deadline = time.monotonic() + wait_s
    while True:
        try:
            tool.mkdir(parents=True, exist_ok=True)  # again after a holder undid its creation
        except OSError as exc:
            raise _unwritable(tool, exc) from None
        try:
            fd = _open_lock_file(path)
        except OSError as exc:
            raise _unwritable(path, exc) from None
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    os.close(fd)
                    raise _unwritable(path, exc) from None
                if time.monotonic() > deadline:
                    os.close(fd)
                    raise UsageError(f"{display_path(folder)}: another taichi-school process has held "
                                     f"the data space's lock ({display_path(path)}) for {wait_s:.0f} s; "
                                     "try again when it has ended") from None
                time.sleep(_POLL_S)
        try:  # a holder before us may have removed the file (an undone creation): lock the new one
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except OSError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield path
    finally:
        os.close(fd)


def _signac_error(folder: Path, exc: Exception) -> UsageError:
    config = display_path(folder / SIGNAC_DIR / SIGNAC_CONFIG)
    name = type(exc).__name__
    if name == "IncompatibleSchemaVersion":
        import signac
        return UsageError(f"{config}: a signac project of another schema version than signac "
                          f"{signac.__version__} reads, not a data space this version of taichi-school "
                          "made; left as it is (nothing was changed)")
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else name
    return UsageError(f"{config}: signac cannot read this data space ({first[:200]}); nothing was "
                      "changed")


def _config_state(folder: Path) -> str:
    """``absent`` (no .signac/), ``empty`` (.signac/ with an empty or no config) or ``present``."""
    config = folder / SIGNAC_DIR / SIGNAC_CONFIG
    if not os.path.lexists(folder / SIGNAC_DIR):
        return "absent"
    if not (folder / SIGNAC_DIR).is_dir():
        return "present"  # a file of that name: signac's error says so
    try:
        text = config.read_bytes()
    except FileNotFoundError:
        return "empty"
    except OSError:
        return "present"
    return "empty" if not text.strip() else "present"


def _fsync_folder(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _create(folder: Path, state: str, log) -> None:
    """Make (``absent``) or write again (``empty``) the signac config; under the lock."""
    import signac
    made_workspace = False
    tmp = None
    try:
        # signac writes its config in a folder of its own, renamed into place once whole
        tmp = Path(tempfile.mkdtemp(prefix=".new-project-", dir=folder / TOOL_DIR))
        signac.init_project(str(tmp))
        if not (folder / WORKSPACE).is_dir():
            (folder / WORKSPACE).mkdir()
            made_workspace = True
        if state == "absent":
            os.rename(tmp / SIGNAC_DIR, folder / SIGNAC_DIR)
        else:
            os.replace(tmp / SIGNAC_DIR / SIGNAC_CONFIG, folder / SIGNAC_DIR / SIGNAC_CONFIG)
            if log is not None:
                log(f"{display_path(folder / SIGNAC_DIR / SIGNAC_CONFIG)} was empty (a crash while "
                    "it was written?): written again")
        _fsync_folder(folder / SIGNAC_DIR)
        _fsync_folder(folder)
    except OSError as exc:
        if made_workspace:
            with contextlib.suppress(OSError):
                (folder / WORKSPACE).rmdir()
        raise _unwritable(folder / SIGNAC_DIR / SIGNAC_CONFIG, exc) from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _undo(folder: Path, made_folder: bool, lock: Path) -> None:
    """After a creation that failed: remove the tool's folder (and ``folder``, when this call
    made it) where they hold nothing else, so the call leaves nothing behind."""
    with contextlib.suppress(OSError):
        (folder / TOOL_DIR / CLAIMS).rmdir()
    with contextlib.suppress(OSError):
        os.unlink(lock)  # still held: a waiting process sees the path changed and starts over
    with contextlib.suppress(OSError):
        (folder / TOOL_DIR).rmdir()
    if made_folder:
        with contextlib.suppress(OSError):
            folder.rmdir()


def open_space(folder, *, create: bool = False, lock: Path | None = None, log=None,
               made_folder: bool = False):
    """The signac project of the data space ``folder``.

    Parameters
    ----------
    folder : str or Path
        The data space.
    create : bool
        Make the project when there is none (the caller holds :func:`space_lock`, whose
        path is ``lock``). Without it, a folder with no project gives None.
    lock : Path, optional
        The lock file held (to undo a creation that failed).
    log : callable, optional
        ``log(message)`` for a repair.
    made_folder : bool
        Whether the caller made ``folder`` (a failed creation then removes it again).

    Returns
    -------
    signac.Project or None

    Raises
    ------
    UsageError
        For a config signac cannot read (one line; nothing is changed).
    OutputError
        When the project cannot be written (full disk, read-only ...).
    """
    import signac
    folder = Path(folder)
    state = _config_state(folder)
    if state == "absent" and not create:
        return None
    if state != "present":
        if not create:
            with space_lock(folder) as held:  # a repair writes: one process at a time
                return open_space(folder, create=True, lock=held, log=log)
        try:
            _create(folder, _config_state(folder), log)
        except OutputError:
            if state == "absent" and lock is not None:
                _undo(folder, made_folder, lock)
            raise
    try:
        return signac.get_project(str(folder), search=False)
    except Exception as exc:  # noqa: BLE001 - signac's own errors: one line, never its advice
        raise _signac_error(folder, exc) from None


def _claim_path(folder, job_id: str) -> Path:
    return Path(folder) / TOOL_DIR / CLAIMS / job_id


def claim_job(folder, job_id: str) -> int | None:
    """Claim the job ``job_id`` of the data space ``folder`` for this process.

    Parameters
    ----------
    folder : str or Path
        The data space.
    job_id : str
        The signac id of the job.

    Returns
    -------
    int or None
        The claim (a file descriptor holding the ``flock``; :func:`release_claim` ends it, and
        so does the end of this process), or None when another process holds it.

    Raises
    ------
    OutputError
        When the claim's file cannot be written.
    """
    import fcntl
    path = _claim_path(folder, job_id)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = _open_lock_file(path)
    except OSError as exc:
        raise _unwritable(path, exc) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    with contextlib.suppress(OSError):
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
    return fd


def claim_holder(folder, job_id: str) -> str:
    """Who holds the claim of ``job_id`` (``pid N on HOST``), as its file says; ``""``."""
    try:
        return _claim_path(folder, job_id).read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return ""


def release_claim(fd: int | None) -> None:
    """End a claim :func:`claim_job` gave (None: nothing)."""
    if fd is not None:
        with contextlib.suppress(OSError):
            os.close(fd)
