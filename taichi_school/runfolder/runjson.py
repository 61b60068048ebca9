"""``run.json`` and ``config.yaml``: read and written atomically.

``run.json`` is what a run records about itself (its fields are set by
:mod:`taichi_school.run.meta`); ``config.yaml`` the resolved config. Every write goes to
a temporary file beside its target, is synced and renamed over it, so a reader sees the
old file or the new one, never half of one.

So that the last word can be written on a full disk, a running run keeps a little
space in reserve beside run.json (:data:`~.names.RUN_JSON_RESERVE`); the final write
(status not ``running``) gives it up when the disk is full, then removes it. A
write that fails raises :class:`~taichi_school.errors.OutputError`, naming the file
and the OS error (the previous file is kept whole).
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import os
from pathlib import Path

from ..errors import OutputError, RunError
from ..files import atomic_write, check_own_file, display_path, open_own_file
from .names import CONFIG_YAML, RUN_JSON, RUN_JSON_RESERVE

#: The least size of the reserve kept beside a running run's run.json [bytes].
RESERVE_BYTES = 64 * 1024
_DISK_FULL = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


def now_iso() -> str:
    """The local time now, to the second, with its UTC offset.

    Returns
    -------
    str
        ISO 8601, e.g. ``"2024-05-01T12:30:00+02:00"``.
    """
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def write_json_atomic(path, obj) -> None:
    """Write ``obj`` as JSON to a temporary file beside ``path``, fsync, then rename it
    over ``path``.

    For a run.json (a dict with ``status``): while the status is ``running`` the
    reserve (:data:`~.names.RUN_JSON_RESERVE`) is kept beside it; a write of another
    status that finds the disk full removes the reserve and tries again, and any such
    write removes it.

    Parameters
    ----------
    path : str or Path
        The file to write.
    obj : object
        Anything :func:`json.dumps` takes (NaN and infinities allowed); written with
        an indent of 2 and a final newline.

    Raises
    ------
    OutputError
        When it cannot be written (naming ``path`` and the OS error); ``path`` is then
        left as it was.
    """
    path = Path(path)
    text = json.dumps(obj, indent=2, allow_nan=True) + "\n"
    status = obj.get("status") if isinstance(obj, dict) and path.name == RUN_JSON else None
    reserve = path.with_name(RUN_JSON_RESERVE) if status is not None else None
    final = status is not None and status != "running"
    try:
        try:
            _write_text_atomic(path, text)
        except OSError as exc:
            if not (final and exc.errno in _DISK_FULL and _remove(reserve)):
                raise
            _write_text_atomic(path, text)  # in the space of the reserve
    except OSError as exc:
        raise OutputError(display_path(path), exc) from None
    if final:
        _remove(reserve)
    elif reserve is not None:
        _keep_reserve(reserve, max(RESERVE_BYTES, 4 * len(text.encode("utf-8"))))


def _remove(path) -> bool:
    """Remove ``path``; whether it was there."""
    try:
        os.unlink(path)
        return True
    except OSError:
        return False


def _keep_reserve(path, size: int) -> None:
    """Make ``path`` a file of at least ``size`` bytes on disk (best effort: on a full
    disk it stays as large as it got; a link or a file of several names there is left
    alone, never written through)."""
    try:
        if os.lstat(path).st_size >= size and check_own_file(path, hard=True):
            return
    except OSError:
        pass
    with contextlib.suppress(OSError):  # a link there is refused (LinkedFileError), not followed
        fd = open_own_file(path, os.O_WRONLY | os.O_CREAT)
        try:
            try:
                os.posix_fallocate(fd, 0, size)
                return
            except AttributeError:  # no posix_fallocate here: write zeros
                pass
            except OSError as exc:
                if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                    return  # the disk is full or the file may not grow: keep what there is
            block = bytes(64 * 1024)
            done = os.fstat(fd).st_size
            while done < size:
                done += os.pwrite(fd, block[:size - done], done)
        finally:
            os.close(fd)


def _write_text_atomic(path, text: str) -> None:
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def write_config_yaml(folder, cfg) -> None:
    """Write ``<folder>/config.yaml``: the resolved config (the same text as run.json's
    ``config_yaml``).

    Parameters
    ----------
    folder : str or Path
        The run folder.
    cfg : Config
        The resolved config; its ``to_yaml()`` is written.

    Raises
    ------
    OutputError
        When it cannot be written (the previous file is kept).
    """
    path = Path(folder) / CONFIG_YAML
    try:
        _write_text_atomic(path, cfg.to_yaml())
    except OSError as exc:
        raise OutputError(display_path(path), exc) from None


def read_run_json(folder) -> dict | None:
    """The run.json of a run folder.

    Parameters
    ----------
    folder : str or Path
        The run folder.

    Returns
    -------
    dict or None
        run.json as a dict, or None when the folder holds none.

    Raises
    ------
    RunError
        When it exists but cannot be read or is not a JSON object (the message names
        the file and says no more: what a user can do about it depends on the command).
    """
    path = Path(folder) / RUN_JSON
    try:
        if not path.is_file():
            return None
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RunError(f"{display_path(path)} cannot be read ({exc})") from None
    if not isinstance(meta, dict):
        raise RunError(f"{display_path(path)} is not a run's record: it holds a JSON "
                       f"{_json_kind(meta)}, not an object")
    return meta


def _json_kind(value) -> str:
    for kind, types in (("null", type(None)), ("true/false value", bool), ("number", (int, float)),
                        ("string", str), ("array", list)):
        if isinstance(value, types):
            return kind
    return type(value).__name__
