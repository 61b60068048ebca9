"""File helpers every layer uses: atomic writes (temporary file, fsync, rename), the mode of a
new file (0666 less the umask, whoever creates it), how a path is shown, and the one way a
file of a run folder is opened for writing without following a link
(:func:`check_own_file`, :func:`open_own_file`, :func:`create_own_file`,
:func:`claim_own_file`).

A run writes only plain files of its own folder. A name there that is a symbolic link
(a write would go to the file it points to, maybe another run's), a hard link (a write in
place would change the file under its other names too) or not a regular file (a FIFO
would block, a folder cannot be written) is refused with :class:`LinkedFileError`, never
followed. A file replaced by a rename (:func:`atomic_write`) cannot write through a link,
so a hard link does not matter there; one appended to or truncated in place can.
"""
from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

#: Added to every open of a file to write: never follow a symbolic link (0 where the
#: system has no such flag), and do not hand the descriptor to child processes.
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


class LinkedFileError(OSError):
    """A file that was to be written is a symbolic link, a hard link (where it would be
    written in place) or not a regular file: refused, nothing written to it.

    ``filename`` is the path, ``problem`` what it is (``"a symbolic link (to X)"``,
    ``"a hard link (2 names of one file)"``, ``"a FIFO, not a regular file"``);
    ``strerror`` reads after ``cannot write <path>: `` (as
    :class:`~taichi_school.errors.OutputError` shows an OS error) and ``str()`` is one
    line naming the file.
    """

    def __init__(self, path, problem: str):
        code = errno.ELOOP if problem.startswith("a symbolic link") else (
            errno.EMLINK if problem.startswith("a hard link") else errno.EINVAL)
        super().__init__(code, f"it is {problem}; {_ADVICE}", str(path))
        self.problem = problem

    def __str__(self) -> str:
        return f"{display_path(self.filename)} is {self.problem}; {_ADVICE}"


_ADVICE = ("taichi-school writes only plain files of their own, never through a link or into "
           "a file that has other names: remove it, or put a copy of the file itself there")


def link_problem(path, st: os.stat_result | None = None, *, hard: bool = False) -> str | None:
    """Why ``path`` may not be written by name (see :class:`LinkedFileError`).

    Parameters
    ----------
    path : str or Path
        The file.
    st : os.stat_result, optional
        Its ``os.lstat`` (or the ``os.fstat`` of a descriptor opened without following
        a link); read when not given.
    hard : bool
        Whether the file is written in place, so that a hard link (``st_nlink`` > 1)
        is refused too.

    Returns
    -------
    str or None
        What is wrong (``"a symbolic link (to X)"`` ...), or None when ``path`` is
        absent or a regular file (of one name, with ``hard``).
    """
    if st is None:
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return None
    if stat.S_ISLNK(st.st_mode):
        try:
            target = os.readlink(path)
        except OSError:
            target = "?"
        return f"a symbolic link (to {target})"
    if not stat.S_ISREG(st.st_mode):
        kind = next((name for test, name in _KINDS if test(st.st_mode)), "something")
        return f"{kind}, not a regular file"
    if hard and st.st_nlink > 1:
        return f"a hard link ({st.st_nlink} names of one file)"
    return None


def check_own_file(path, *, hard: bool = False) -> bool:
    """Raise :class:`LinkedFileError` unless ``path`` is absent or a regular file (of
    one name, with ``hard``: for a file written in place); returns whether it exists.

    Raises
    ------
    LinkedFileError
        When :func:`link_problem` finds something wrong.
    """
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    problem = link_problem(path, st, hard=hard)
    if problem is not None:
        raise LinkedFileError(path, problem)
    return True


def open_own_file(path, flags: int, mode: int = 0o666, *, hard: bool = True) -> int:
    """``os.open(path, flags, mode)`` that never follows a link: a descriptor of a
    regular file (of one name, with ``hard``), ``O_NOFOLLOW`` and ``O_CLOEXEC`` added.
    ``O_TRUNC`` in ``flags`` is applied only once the file has passed the checks, so a
    refused file keeps its bytes. Also an ``opener`` for :func:`open`.

    Raises
    ------
    LinkedFileError
        For a symbolic link, a hard link (with ``hard``) or a file that is not regular.
    OSError
        As ``os.open``.
    """
    problem = link_problem(path, hard=hard)  # before the open: a FIFO would block it
    if problem is not None:
        raise LinkedFileError(path, problem)
    try:
        fd = os.open(path, (flags & ~os.O_TRUNC) | _NOFOLLOW | _CLOEXEC, mode)
    except OSError as exc:
        problem = link_problem(path) if exc.errno in (errno.ELOOP, errno.EMLINK) else None
        if problem is not None:  # made a link since the look above
            raise LinkedFileError(path, problem) from None
        raise
    try:
        problem = link_problem(path, os.fstat(fd), hard=hard)
        if problem is not None:
            raise LinkedFileError(path, problem)
        if flags & os.O_TRUNC:
            os.ftruncate(fd, 0)
    except BaseException:
        os.close(fd)
        raise
    return fd


def create_own_file(path, mode: int = 0o666) -> int:
    """Create ``path`` (``O_CREAT | O_EXCL | O_NOFOLLOW``, read and write): never an
    existing file, never through a link. Returns the descriptor.

    Raises
    ------
    LinkedFileError
        When a link (or something that is not a regular file) has the name.
    FileExistsError
        When a regular file has it.
    """
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, mode)
    except FileExistsError:
        check_own_file(path)
        raise


def claim_own_file(path, *, hard: bool = True) -> None:
    """Make ``path`` safe to hand to a library that opens it by name to write it anew
    (GSD, ffmpeg): a regular file of its own that is there already (of one name, with
    ``hard``), or an empty one created now with :func:`create_own_file` (the mode
    0666 less the umask).

    Raises
    ------
    LinkedFileError
        When ``path`` is a link or not a regular file.
    """
    if check_own_file(path, hard=hard):
        return
    try:
        os.close(create_own_file(path))
    except FileExistsError:  # made meanwhile: take it if it is a plain file
        check_own_file(path, hard=hard)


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
    The rename replaces a symbolic link at ``path`` rather than writing through it; the
    temporary file is made by ``mkstemp`` (``O_CREAT | O_EXCL | O_NOFOLLOW``), so it is
    never a name that was there before.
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
