"""``checkpoint.npz``: the full state plus each writer's record count and accumulator state.

A checkpoint is a state file of :meth:`Simulation.save_state` (read back through
:func:`taichi_school.engine.statefile.read_state_file`) with, beside the state arrays:

- ``run_format``, ``run_start_step``, ``run_end_step``: the run it belongs to;
- for every writer, in the run's order: ``records_<name>`` (the records it had written)
  and ``state_<name>__<key>`` for each array of its ``checkpoint_state()``.

It is written atomically, so a run killed at any moment, or a write that fails (disk
full, file too large: :class:`~taichi_school.errors.OutputError` naming the file),
leaves the previous one whole. A resume truncates every writer's files to the stored
record counts. A replica whose state in the checkpoint is not finite (not one the run
held already) is held from the resume on, as a replica that blows up during a run is,
while the others go on (:attr:`Resume.held`); a checkpoint with no finite replica left
is refused.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config.identity import identity_json
from ..engine.sanity import check_replicas
from ..engine.statefile import HELD_KEY, read_state_file
from ..errors import OutputError, RunError, UsageError
from ..runfolder import CHECKPOINT, RUN_FORMAT, now_iso


def save_checkpoint(folder, sim, writers, start_step: int, end_step: int) -> dict:
    """Write ``<folder>/checkpoint.npz``; returns its run.json ``checkpoint`` entry.

    Raises :class:`~taichi_school.errors.OutputError` when the file cannot be written
    (the previous checkpoint is kept), or a writer's when ``checkpoint_state`` fails."""
    payload = {}
    payload["run_format"] = np.array(RUN_FORMAT)
    payload["run_start_step"] = np.array(start_step, dtype=np.int64)
    payload["run_end_step"] = np.array(end_step, dtype=np.int64)
    for w in writers:
        payload[f"records_{w.name}"] = np.array(w.count, dtype=np.int64)
        for key, value in w.checkpoint_state().items():  # accumulator state for a resume
            payload[f"state_{w.name}__{key}"] = np.asarray(value)
    path = Path(folder) / CHECKPOINT
    try:
        sim.save_state(path, extra=payload)
    except OSError as exc:
        raise OutputError(path, exc, "the previous checkpoint is kept") from None
    step = sim.step_count
    return {"file": CHECKPOINT, "step": step, "t": float(sim.time_at(step)), "written": now_iso(),
            "records": {w.name: w.count for w in writers}}


@dataclass
class Resume:
    """What :func:`load_checkpoint` found: the simulation at the checkpoint, the run's
    start step and this session's end step (the config's ``integrator.n_steps`` after the
    start), every writer's record count, the run.json ``checkpoint`` entry and ``held``:
    {replica index: reason} of the replicas held because their state in the checkpoint is
    not finite (for run.json's ``failed_replicas``)."""
    sim: object
    start_step: int
    end_step: int
    counts: dict
    entry: dict
    held: dict = field(default_factory=dict)


def load_checkpoint(path, cfg, writers) -> Resume:
    """Read the checkpoint ``path`` of a run of ``cfg``: check it, hand every writer
    its stored state (:meth:`~taichi_school.writers.base.Writer.restore_state`) and
    make the :class:`Simulation` that continues from it (a replica not finite in it held:
    :func:`hold_nonfinite`, :attr:`Resume.held`).

    Raises :class:`RunError` when it cannot be read, belongs to another run or holds no
    replica with a finite state."""
    from ..engine.simulation import Simulation
    path = Path(path)
    try:
        data = read_state_file(path)
    except UsageError as exc:
        raise RunError(f"cannot resume: {path} cannot be read ({exc.__cause__ or exc}); use "
                       "--force to start over") from None
    stored = str(data.get("config", ""))
    if stored and _identity_of(stored) != identity_json(cfg):
        raise RunError(f"cannot resume: {path} was written for other physics (another identity, "
                       "see taichi_school.config.identity); use --force to start over")
    counts = {}
    for w in writers:
        key = f"records_{w.name}"
        if key not in data:
            raise RunError(f"cannot resume: {path} has no record count for writer {w.name!r}; "
                           "use --force to start over")
        counts[w.name] = int(data[key])
    for w in writers:
        prefix = f"state_{w.name}__"
        w.restore_state({k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)})
    if "run_start_step" not in data or "run_end_step" not in data:
        raise RunError(f"cannot resume: {path} is not a run checkpoint; use --force to start over")
    held = hold_nonfinite(data, path)
    sim = Simulation.from_state(data, cfg)
    step = sim.step_count
    entry = {"file": CHECKPOINT, "step": step, "t": float(sim.time_at(step)), "written": None,
             "records": counts}
    start = int(data["run_start_step"])
    # The end is this session's: a later integrator.t_end extends the run.
    return Resume(sim, start, start + int(cfg.integrator.n_steps), counts, entry, held)


#: The per-agent arrays of a checkpoint that a held replica's values are cleared in.
_AGENT_ARRAYS = ("positions", "wrapped_positions", "velocities", "attraction", "timer")


def hold_nonfinite(data: dict, path) -> dict:
    """Mark the replicas of a checkpoint's arrays whose state is not finite as held.

    Parameters
    ----------
    data : dict
        The checkpoint's arrays (:func:`~taichi_school.engine.statefile.read_state_file`):
        ``velocities``, ``wrapped_positions`` (R, N, 3), ``attraction``, ``timer`` (R, N) and
        the held replicas under ``HELD_KEY`` (R,), not checked. Changed in place: a
        non-finite replica's values become 0, as ``Simulation.hold_replicas`` makes them,
        and its ``HELD_KEY`` entry True.
    path : path-like
        The checkpoint, for the messages.

    Returns
    -------
    dict
        {replica index: reason} of the replicas newly held ({} when every one is finite).

    Raises
    ------
    RunError
        When no replica of the checkpoint is left with a finite state (naming them).
    """
    need = ("velocities", "wrapped_positions", "attraction", "timer")
    if any(key not in data for key in need) or np.ndim(data["velocities"]) != 3:
        return {}  # not a checkpoint of this layout: the engine's own checks read it
    R = np.shape(data["velocities"])[0]
    held_before = np.asarray(data.get(HELD_KEY, np.zeros(R, dtype=bool)), dtype=bool)
    held_before = held_before if held_before.shape == (R,) else np.zeros(R, dtype=bool)
    bad = check_replicas({**{k: data[k] for k in need}, "held": held_before}, 0.0, limit=None)
    if not bad:
        return {}
    t = float(data["time"]) if "time" in data else float("nan")
    held = {r: f"its state in {CHECKPOINT} (t = {t:.6g}) is not finite: agent {i}: {what}"
            for r, i, what in bad}
    if len(bad) + int(held_before.sum()) >= R:
        which = ", ".join(f"replica {r}: agent {i}: {what}" for r, i, what in bad)
        raise RunError(f"cannot resume: {path} holds no replica with a finite state (t = {t:.6g}; "
                       f"{which}); use --force to start over")
    rows = [r for r, _, _ in bad]
    for key in _AGENT_ARRAYS:
        if key in data:
            values = np.array(data[key])
            values[rows] = np.nan_to_num(values[rows], nan=0.0, posinf=0.0, neginf=0.0)
            data[key] = values
    held_now = held_before.copy()
    held_now[rows] = True
    data[HELD_KEY] = held_now
    return held


def _identity_of(canonical: str) -> str | None:
    try:
        return identity_json(json.loads(canonical))
    except ValueError:
        return None
