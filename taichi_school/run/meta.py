"""``run.json`` and ``config.yaml``: what a run records about itself, written atomically.

``run.json`` holds the resolved config (as a dict and as YAML text), its hash, the
replica seeds and control parameters, versions (taichi-school, Taichi, NumPy, Python),
arch, precision, threads, host, start and end times, wall time, agent-steps per
second, the time spent stepping and in each writer (``timing``), the record count of
every writer, the last checkpoint, and ``status``: ``running``, ``completed``,
``interrupted`` or ``failed`` (with ``reason``), and ``failed_replicas`` (replica index
to reason) for the replicas of a batch that failed while the others went on. ``config``
is the config of the latest session; ``identity`` its physics (the keys ``hash`` is
made of). ``sessions`` lists every invocation (the first one, each ``--resume`` and
each extension to a later t_end; one that died without a word is marked ``killed`` by
the next), each with its ``settings`` (the session keys of
:data:`taichi_school.config.identity.SESSION_KEYS`: name, t_end or steps, arch, threads,
checkpoint interval). The loop writes it at the start, at every checkpoint and at
the end, interruption or failure.

So that the last word can be written on a full disk, a running run keeps a little
space in reserve beside run.json (:data:`RUN_JSON_RESERVE`); the final write
(status not ``running``) gives it up when the disk is full, then removes it. A
write that fails raises :class:`~taichi_school.errors.OutputError`, naming the file
and the OS error (the previous run.json is kept whole).
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import os
import platform
from pathlib import Path

import numpy as np

from ..errors import OutputError, RunError
from ..files import atomic_write, display_path

#: The format of run.json written now: a run's ``hash`` is that of its identity (its
#: physics, :mod:`taichi_school.config.identity`). Format 1 (taichi-school 0.1) hashed the
#: whole config: its runs are read and analysed, not resumed or extended.
RUN_FORMAT = "taichi-school-run-2"
OLD_RUN_FORMATS = ("taichi-school-run-1",)
#: Every run.json format this version reads.
RUN_FORMATS = OLD_RUN_FORMATS + (RUN_FORMAT,)

RUN_JSON = "run.json"
CONFIG_YAML = "config.yaml"
#: The space kept beside run.json while a run goes on (named like the temporary files of
#: :func:`~taichi_school.files.atomic_write`, which a ``--force`` removes when a run
#: killed with SIGKILL left one), and its least size.
RUN_JSON_RESERVE = ".run.json.reserve.tmp"
RESERVE_BYTES = 64 * 1024
_DISK_FULL = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def write_json_atomic(path, obj) -> None:
    """JSON to a temporary file beside ``path``, fsync, then rename over ``path``.

    Raises :class:`~taichi_school.errors.OutputError` (naming ``path`` and the OS
    error) when it cannot be written; ``path`` is then left as it was. For a run.json
    (a dict with ``status``): while the status is ``running`` the reserve
    (:data:`RUN_JSON_RESERVE`) is kept beside it; a write of another status that finds
    the disk full removes the reserve and tries again, and any such write removes it."""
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
    disk it stays as large as it got)."""
    try:
        if os.stat(path).st_size >= size:
            return
    except OSError:
        pass
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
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
    """``config.yaml``: the resolved config (the same text as run.json's ``config_yaml``).
    Raises :class:`~taichi_school.errors.OutputError` when it cannot be written."""
    path = Path(folder) / CONFIG_YAML
    try:
        _write_text_atomic(path, cfg.to_yaml())
    except OSError as exc:
        raise OutputError(display_path(path), exc) from None


def read_run_json(folder) -> dict | None:
    """The run.json of a run folder (a dict), or None when there is none.

    Raises :class:`RunError` when it exists but cannot be read or is not a JSON object
    (the message names the file and says no more: what a user can do about it depends
    on the command)."""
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


def base_meta(cfg, folder, resume_command: str) -> dict:
    """The run.json of a new run, before its first session."""
    from ..engine import backend
    params = cfg.replica_parameters()
    b = cfg.backend
    return {
        "format": RUN_FORMAT,
        "name": cfg.name,
        "hash": cfg.hash8(),
        "identity": cfg.identity(),
        "folder": str(Path(folder).absolute()),
        "status": "running",
        "reason": None,
        "failed_replicas": {},
        "config": cfg.to_dict(),
        "config_yaml": cfg.to_yaml(),
        "seeds": cfg.replica_seeds(),
        "replica_parameters": {k: np.asarray(v).tolist() for k, v in params.items()},
        "n_agents": int(cfg.model.N),
        "n_replicas": int(cfg.n_replicas),
        "dt": float(cfg.integrator.dt),
        "versions": backend.versions(),
        "arch": b.arch,
        "precision": b.precision,
        "threads": b.threads,
        "cpu_count": os.cpu_count(),
        "host": platform.node(),
        "platform": platform.platform(),
        "started": now_iso(),
        "ended": None,
        "wall_time_s": 0.0,
        "agent_steps": 0,
        "agent_steps_per_s": None,
        "files": {},
        "records": {},
        "checkpoint": None,
        "timing": {},
        "sessions": [],
        "resume_command": resume_command,
    }


def session_settings(cfg) -> dict:
    """The session keys of ``cfg`` (:data:`~taichi_school.config.identity.SESSION_KEYS`),
    by dotted key."""
    from ..config.identity import SESSION_KEYS, flatten
    flat = flatten(cfg.to_dict())
    return {k: flat.get(k) for k in SESSION_KEYS}


def begin_session(meta: dict, cfg, *, resume_command: str, files: dict, resumed: bool, step: int,
                  command) -> dict:
    """Mark ``meta`` running for a new session of ``cfg`` and append that session's entry
    (returned): ``config`` becomes this session's, and so do arch, threads and the
    versions; the session records its :func:`session_settings`.

    An earlier session still marked running died without updating run.json: it
    becomes ``killed``."""
    from ..engine import backend
    meta["config"], meta["config_yaml"], meta["name"] = cfg.to_dict(), cfg.to_yaml(), cfg.name
    meta["arch"], meta["threads"] = cfg.backend.arch, cfg.backend.threads
    meta["versions"] = backend.versions()
    meta.setdefault("failed_replicas", {})
    meta["status"], meta["reason"], meta["ended"] = "running", None, None
    meta["resume_command"] = resume_command
    meta["files"] = files
    meta.pop("traceback", None)
    for s in meta.get("sessions", []):
        if s.get("status") == "running":
            s["status"] = "killed"  # that process died without updating run.json
    session = {"started": now_iso(), "ended": None, "status": "running", "resumed": resumed,
               "start_step": step, "end_step": step, "pid": os.getpid(), "host": platform.node(),
               "command": command, "settings": session_settings(cfg),
               "versions": meta["versions"], "wall_time_s": 0.0}
    meta.setdefault("sessions", []).append(session)
    return session


def session_timing(timing: dict, writers) -> dict:
    """This session's ``timing``: the loop's own seconds (``timing``), each writer's
    ``seconds`` (``writers_s``) and the writers' :meth:`~taichi_school.writers.base.Writer.session_timing`
    (summed by key; ``observing_s`` is always there, 0 without an observing writer)."""
    t = dict(timing)
    t["writers_s"] = {w.name: w.seconds for w in writers}
    extra = {"observing_s": 0.0}
    for w in writers:
        for key, value in w.session_timing().items():
            extra[key] = extra.get(key, 0.0) + value
    t.update(extra)
    return t


def update_meta(meta: dict, session: dict, *, step: int, t: float, start_step: int, end_step: int,
                t_end: float, records: dict, checkpoint, wall_time_s: float, timing: dict,
                agents: int, status: str | None = None, reason: str | None = None) -> None:
    """Bring ``meta`` and this ``session``'s entry up to date: where the run is, and
    the totals over every session (wall time, agent-steps, timing)."""
    m, s = meta, session
    s["end_step"] = step
    s["wall_time_s"] = wall_time_s
    s["timing"] = timing
    if status is not None:
        s["status"] = status
        m["status"] = status
        m["reason"] = reason
        if status != "running":
            s["ended"] = m["ended"] = now_iso()
    m["step"] = step
    m["t"] = t
    m["start_step"] = start_step
    m["end_step"] = end_step
    m["t_end"] = t_end
    m["records"] = records
    m["checkpoint"] = checkpoint
    sessions = m["sessions"]
    wall = sum(float(x.get("wall_time_s") or 0.0) for x in sessions)
    steps = sum(max(0, int(x.get("end_step", x["start_step"])) - int(x["start_step"]))
                for x in sessions)
    m["wall_time_s"] = wall
    m["agent_steps"] = steps * agents
    m["agent_steps_per_s"] = steps * agents / wall if wall > 0 else None
    total: dict = {}
    for x in sessions:
        for key, value in (x.get("timing") or {}).items():
            if isinstance(value, dict):
                sub = total.setdefault(key, {})
                for k2, v2 in value.items():
                    sub[k2] = sub.get(k2, 0.0) + v2
            else:
                total[key] = total.get(key, 0.0) + value
    stepping = total.get("stepping_s", 0.0)
    if stepping > 0:
        total["agent_steps_per_s_stepping"] = steps * agents / stepping
        total["observe_over_stepping"] = total.get("observing_s", 0.0) / stepping
    m["timing"] = total


def final_summary(folder, writers=()) -> list[str]:
    """A few lines for the user at the end of a run: each writer's
    :meth:`~taichi_school.writers.base.Writer.summary` (the observables writer's: the
    last recorded observables of the first replicas), and the files the folder holds."""
    folder = Path(folder)
    lines = [line for w in writers for line in w.summary()]
    files = sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if files:
        lines.append("files: " + ", ".join(files))
    return lines
