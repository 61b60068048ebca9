"""The run folder: its default name, the lock that keeps a second process out, and what a
new run, a ``--resume`` and a ``--force`` find and do there (:func:`plan_run`).

A run folder is the run's alone. A run starts only in a folder that does not exist, is
empty (a ``.lock`` left by a killed run and a sweep job's signac files aside) or holds a
run of this project (a run.json object of format
:data:`~taichi_school.runfolder.RUN_FORMAT`); it refuses every other folder, ``--force``
or not, and changes nothing there. ``--force`` removes only the files the run in the
folder recorded (run.json ``files``, plus :data:`~taichi_school.runfolder.RUN_FILES` and
the temporary files our writes leave beside them when killed), never another file, and
refuses (removing nothing) when the new run would overwrite a file that run did not
record. The lock file is removed when the run ends or is refused.

No write leaves the folder: before anything is written, a run refuses (changing nothing)
a folder where a file it would create, rewrite, replace or remove is a symbolic link or
not a regular file, or where one it appends to in place (the HDF5 files, the GSD
trajectories) is a hard link (:func:`refuse_links`); the lock is opened the same way.
"""
from __future__ import annotations

import contextlib
import errno
import glob
import os
import socket
from pathlib import Path

from ..errors import RunError
from ..files import LinkedFileError, check_own_file, display_path, open_own_file
from ..runfolder import (
    CHECKPOINT,
    LOCK,
    OLD_RUN_FORMATS,
    RUN_FILES,
    RUN_FORMAT,
    RUN_FORMATS,
    RUN_JSON,
    RUN_JSON_RESERVE,
    SIGNAC_PREFIX,
    read_run_json,
)

#: How many file names a refusal lists.
_SHOWN = 5


def default_run_folder(cfg) -> Path:
    """The folder a run goes to when none is given.

    Parameters
    ----------
    cfg : taichi_school.config.RunConfig
        The run.

    Returns
    -------
    pathlib.Path
        ``renders/<config name>-<hash8>``, relative to the current directory.
    """
    return Path("renders") / f"{cfg.name or 'config'}-{cfg.hash8()}"


def _os_reason(exc: OSError) -> str:
    if exc.errno == errno.ENAMETOOLONG:
        longest = max((len(part) for part in Path(exc.filename or "").parts), default=0)
        return (f"a name in the path is too long ({longest} characters; file systems allow "
                "about 255)")
    return exc.strerror or str(exc)


class FolderLock:
    """An exclusive flock on ``<folder>/.lock`` held for the whole run; :meth:`release`
    removes the file (while still holding the lock: a process that opened the file
    before then finds, once it has the lock, that the path no longer names that file,
    and starts over with the path's new file)."""

    def __init__(self, folder: Path):
        self.path = folder / LOCK
        self.handle = None

    def acquire(self) -> None:
        try:
            import fcntl
        except ImportError:  # not POSIX: no protection against two runs in one folder
            return
        where = display_path(self.path.parent)
        while True:
            try:
                # never through a link: a .lock planted as one would have its target rewritten
                handle = open(self.path, "a+", opener=open_own_file)
            except LinkedFileError as exc:
                raise RunError(str(exc)) from None
            except OSError as exc:
                raise RunError(f"cannot write in the run folder {where}: {_os_reason(exc)}") from None
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.seek(0)
                who = handle.read().strip()
                handle.close()
                raise RunError(f"another taichi-school process ({who or 'unknown pid'}) is running in "
                               f"{where}") from None
            try:
                same = os.path.samestat(os.fstat(handle.fileno()), os.stat(self.path))
            except OSError:
                same = False
            if same:
                break
            handle.close()  # the holder before us removed this file: lock the path's new one
        self.handle = handle
        try:
            handle.seek(0)
            handle.truncate()
            handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
            handle.flush()
        except OSError as exc:
            self.release()
            raise RunError(f"cannot write in the run folder {where}: {_os_reason(exc)}") from None

    def release(self) -> None:
        if self.handle is not None:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            self.handle.close()
            self.handle = None


def remove_if_empty(folder: Path, created=None) -> None:
    """Remove ``folder`` if it is empty (or holds only the lock), then those of the
    folders ``created`` (:func:`open_folder`'s list) that are empty."""
    folder = Path(folder)
    with contextlib.suppress(OSError):
        lock = folder / LOCK
        if lock.exists() and [p.name for p in folder.iterdir()] == [LOCK]:
            lock.unlink()
        folder.rmdir()
    for p in reversed(list(created or [])):
        with contextlib.suppress(OSError):
            p.rmdir()


def open_folder(folder: Path) -> list[Path]:
    """Create the run folder and its missing parents; returns those created, outermost
    first (empty when the folder existed, so the result is true when it was created).

    Raises :class:`RunError` when it cannot (not a folder, no permission, a name too
    long ...), after removing what it created."""
    folder = Path(folder)
    where = display_path(folder)
    created: list[Path] = []
    try:
        if folder.exists() and not folder.is_dir():
            raise RunError(f"{where} exists and is not a folder")
        missing = []
        p = folder
        while not p.exists():
            missing.append(p)
            if p.parent == p:
                break
            p = p.parent
        for p in reversed(missing):
            try:
                p.mkdir()
            except FileExistsError:
                if not p.is_dir():
                    raise
                continue  # made by someone else meanwhile: not ours to remove
            created.append(p)
    except OSError as exc:
        remove_if_empty(folder, created)
        raise RunError(f"cannot create the run folder {where}: {_os_reason(exc)}") from None
    except RunError:
        remove_if_empty(folder, created)
        raise
    return created


# --------------------------------------------------------------------------- what is whose

def _names(paths) -> str:
    names = sorted(str(p) for p in paths)
    more = f" and {len(names) - _SHOWN} more" if len(names) > _SHOWN else ""
    return ", ".join(names[:_SHOWN]) + more


def _inside(folder: Path, name) -> Path | None:
    """``folder / name`` for a relative ``name`` that stays inside ``folder``, else None."""
    if not isinstance(name, str) or not name or "\0" in name:
        return None
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts or rel.parts in ((), (".",)):
        return None
    path = folder / rel
    try:
        parent = path.parent.resolve()
        top = folder.resolve()
    except OSError:
        return None
    if parent != top and top not in parent.parents:
        return None
    return path


def recorded_files(folder: Path, meta: dict) -> set[Path]:
    """The files the run of ``meta`` (its run.json) wrote in ``folder``:
    :data:`~taichi_school.runfolder.RUN_FILES` and every name of run.json ``files`` (a
    name or a list of names per writer) that stays inside the folder; whether they exist
    or not."""
    folder = Path(folder)
    paths = {folder / n for n in RUN_FILES}
    files = meta.get("files")
    for value in (files.values() if isinstance(files, dict) else ()):
        for name in (value if isinstance(value, list) else [value]):
            p = _inside(folder, name)
            if p is not None and not p.name.startswith(SIGNAC_PREFIX):
                paths.add(p)
    return paths


def _leftovers(path: Path) -> list[Path]:
    """Temporary files our writes of ``path`` leave beside it when killed:
    ``.<name>.*.tmp`` (:func:`~taichi_school.files.atomic_write`) and
    ``<name>.truncate.tmp`` (the GSD truncation of a resume)."""
    name = glob.escape(path.name)
    return sorted(path.parent.glob(f".{name}.*.tmp")) + sorted(path.parent.glob(f"{name}.truncate.tmp"))


def _is_file(p: Path) -> bool:
    return p.is_symlink() or p.is_file()


def _relative(folder: Path, p) -> Path | None:
    """``p`` as ``folder / <relative path>`` when it lies in ``folder``, else None."""
    p = Path(p)
    for a, b in ((p, folder), (p.absolute(), folder.absolute())):
        try:
            return folder / a.relative_to(b)
        except ValueError:
            pass
    return None


def foreign_entries(folder: Path) -> list[str]:
    """What ``folder`` holds besides the lock and a sweep job's signac files (names, sorted)."""
    return sorted(p.name for p in Path(folder).iterdir()
                  if p.name != LOCK and not p.name.startswith(SIGNAC_PREFIX))


def clear_run(folder: Path, meta: dict, writers) -> None:
    """``--force``: remove the files the run of ``meta`` recorded (:func:`recorded_files`
    and their temporary leftovers) and nothing else. Refuses, removing nothing, when a
    file the new run (``writers``) writes exists but was not recorded: it is not the
    run's to overwrite."""
    folder = Path(folder)
    where = display_path(folder)
    recorded = recorded_files(folder, meta)
    new = {folder / n for n in RUN_FILES}
    for w in writers:
        for p in w.output_paths():
            q = _relative(folder, p)
            if q is not None:
                new.add(q)
    clash = sorted(p.relative_to(folder) for p in new - recorded if _is_file(p))
    if clash:
        raise RunError(f"{where} holds {_names(clash)}, which this run would overwrite but the "
                       f"run in {where} did not record (its run.json 'files'); move "
                       f"{'it' if len(clash) == 1 else 'them'} away or choose another folder "
                       "with --out")
    doomed = set()
    for p in recorded:
        if _is_file(p):
            doomed.add(p)
        doomed.update(q for q in _leftovers(p) if _is_file(q))
    for p in sorted(doomed):
        try:
            p.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise RunError(f"--force cannot remove {display_path(p)}: {_os_reason(exc)}") from None


def read_own_run(folder: Path) -> dict | None:
    """The run.json of the run in ``folder``, None when there is none; :class:`RunError`
    when there is one that is not a run of this project (unreadable, not an object, not
    of format :data:`~taichi_school.runfolder.RUN_FORMAT`): no run may then use the folder."""
    advice = ("it does not say which files here are a run's, so no run can use this folder "
              "(--force neither): choose another folder with --out")
    try:
        meta = read_run_json(folder)
    except RunError as exc:
        raise RunError(f"{exc}; {advice}") from None
    if meta is not None and meta.get("format") not in RUN_FORMATS:
        raise RunError(f"{display_path(Path(folder) / RUN_JSON)} is not a taichi-school run's "
                       f"(format {meta.get('format')!r}, expected {RUN_FORMAT!r}); {advice}")
    return meta


def _identity_differences(prior: dict, cfg) -> str:
    """The identity keys in which ``cfg`` differs from the run of ``prior`` (its run.json)."""
    from ..config.identity import flatten, identity
    stored = prior.get("config")
    if not isinstance(stored, dict):
        return "its run.json holds no config"
    old, new = flatten(identity(stored)), flatten(identity(cfg))
    keys = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    return ", ".join(f"{k} = {new.get(k)!r} here, {old.get(k)!r} there" for k in keys[:_SHOWN]) + (
        f" and {len(keys) - _SHOWN} more" if len(keys) > _SHOWN else "")


def _recorded_config(prior: dict):
    """The config the run of ``prior`` recorded, validated (so keys it leaves at their
    defaults compare as defaults); as stored when this version cannot read it."""
    from ..config import load_config
    from ..errors import ConfigError
    stored = prior.get("config")
    if not isinstance(stored, dict):
        return {}
    try:
        return load_config(stored)
    except ConfigError:
        return stored


def _end_step(prior: dict, cfg) -> int:
    """The end step a session of ``cfg`` gives the run of ``prior``."""
    return int(prior.get("start_step", 0)) + int(cfg.integrator.n_steps)


def _own(folder: Path, paths) -> set[Path]:
    """Those of ``paths`` that lie in ``folder``, as ``folder / <relative path>``."""
    return {q for q in (_relative(folder, p) for p in paths) if q is not None}


def refuse_links(folder: Path, writers, prior: dict | None, *, force: bool) -> None:
    """Refuse, before anything is written, a folder where a run of ``writers`` would
    write through a link.

    Looked at: run.json, config.yaml, the checkpoint and the reserve beside run.json,
    every file the writers may write this session (``planned_paths()``), every file the
    run of ``prior`` (its run.json) recorded, and the temporary files our writes leave
    beside them when killed. Each must be absent or a regular file (not a symbolic link,
    a folder, a FIFO ...). Unless ``force`` (which removes the recorded files before the
    run writes), those a writer writes in place (``appended_paths()``) must also have one
    name: a hard link would carry the appended records to the file's other names.

    Parameters
    ----------
    folder : Path
        The run folder.
    writers : list of Writer
        The writers of the new session.
    prior : dict or None
        The run.json of the run in the folder (None: none, or not read yet).
    force : bool
        Whether the run starts over (``--force``).

    Raises
    ------
    RunError
        Naming the first such file (in name order) and what it is.
    """
    folder = Path(folder)
    paths = {folder / n for n in RUN_FILES + (RUN_JSON_RESERVE,)}
    for w in writers:
        paths |= _own(folder, w.planned_paths())
    if prior is not None:
        paths |= recorded_files(folder, prior)
    in_place = set() if force else {p for w in writers for p in _own(folder, w.appended_paths())}
    paths |= {q for p in list(paths) for q in _leftovers(p)}
    for p in sorted(paths):
        try:
            check_own_file(p, hard=p in in_place)
        except LinkedFileError as exc:
            raise RunError(str(exc)) from None


def plan_run(folder: Path, cfg, writers, *, resume: bool, force: bool):
    """Decide what a run of ``cfg`` does in ``folder`` (whose lock the caller holds).

    Returns ``(plan, prior)``: ``plan`` is the checkpoint to resume from, None (start
    at t = 0) or "completed" (a ``--resume`` of a finished run); ``prior`` is the
    run.json to continue (a resume, or the extension of a completed run to a later
    ``integrator.t_end``) or None. The run in the folder must have the same identity
    (physics) and recording settings (:mod:`taichi_school.config.identity`); threads,
    arch, checkpoint interval and the end may differ. ``force`` removes the files of the run in
    the folder first (:func:`clear_run`). Raises :class:`RunError`, having changed
    nothing, for every other case (a folder that is not empty and holds no run of this
    project, another config's run, an unfinished run without ``--resume``, a completed
    one without ``--force`` ...), a file of the run being a link among them
    (:func:`refuse_links`)."""
    where = display_path(folder)
    refuse_links(folder, writers, None, force=force)  # run.json too, before it is read
    prior = read_own_run(folder)
    if prior is not None:
        refuse_links(folder, writers, prior, force=force)
    if prior is None:
        if resume:
            raise RunError(f"nothing to resume in {where} (no run.json); run without --resume "
                           "to start the run")
        others = foreign_entries(folder)
        if others:
            raise RunError(f"{where} is not empty ({_names(others)}) and holds no run.json, so it "
                           "is not a taichi-school run folder; a run writes only into an empty "
                           "folder or its own (--force removes only files a run recorded in "
                           "its run.json): choose another folder with --out")
        return None, None
    if force:
        clear_run(folder, prior, writers)
        return None, None
    status = prior.get("status", "unknown")
    if prior.get("format") in OLD_RUN_FORMATS:
        raise RunError(f"{where} holds a run made by an older taichi-school (run format "
                       f"{prior.get('format')!r}, whose hash covered the whole config, not only its "
                       "physics): it can be analysed and rendered, but not resumed or extended; "
                       "use --force to run it again there or --out to choose another folder")
    if prior.get("hash") != cfg.hash8():
        raise RunError(f"{where} holds a run of other physics (hash {prior.get('hash')}, this "
                       f"config {cfg.hash8()}: {_identity_differences(prior, cfg)}); use --force "
                       "to overwrite it or --out to choose another folder")
    from ..config.identity import recording_changes
    changes = recording_changes(_recorded_config(prior), cfg)
    if changes:
        raise RunError(f"the run in {where} recorded its files with other settings: "
                       f"{'; '.join(changes)}; a run continues only with the settings it "
                       "recorded with (remove those --set), or use --force to start over or "
                       "--out to choose another folder")
    end = _end_step(prior, cfg)
    done = int(prior.get("end_step", end))
    t_end = cfg.integrator.duration
    if status == "completed":
        if end < done:
            raise RunError(f"the run in {where} is completed at t = {prior.get('t', '?')}; "
                           f"integrator.t_end = {t_end:g} would end it earlier, and a run is never "
                           "shortened; use --force to run it again or --out to choose another folder")
        if end == done:
            if resume:
                return "completed", None
            raise RunError(f"a completed run of this config is already in {where}; use --force "
                           "to run it again or --out to choose another folder (to continue it "
                           "further, give a later end, e.g. --set integrator.t_end="
                           f"{2 * t_end:g})")
        ckpt = folder / CHECKPOINT
        if not ckpt.is_file():
            raise RunError(f"the completed run in {where} has no {CHECKPOINT} to continue from; "
                           "use --force to run it again to the new end")
        return ckpt, prior  # an extension to the later end
    if not resume:
        raise RunError(f"an unfinished run of this config (status {status}, t = "
                       f"{prior.get('t', '?')}) is in {where}; use --resume to continue it or "
                       "--force to start over")
    if end < int(prior.get("step", 0)):
        raise RunError(f"the run in {where} is at t = {prior.get('t', '?')}, past "
                       f"integrator.t_end = {t_end:g}; give a later end, or use --force to start over")
    ckpt = folder / CHECKPOINT
    return (ckpt if ckpt.is_file() else None), prior
