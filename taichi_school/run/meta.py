"""What a run records about itself in ``run.json``: the fields and how each session updates them.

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

The file's name, its format ids and its atomic read and write (with the reserve that
lets the last word be written on a full disk) are the run-folder format's:
:mod:`taichi_school.runfolder`.
"""
from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np

from ..runfolder import RUN_FORMAT, now_iso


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
