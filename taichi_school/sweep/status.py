"""``taichi-school status SWEEP_DIR``: one table, a row per state point.

Per state point: samples completed / running / interrupted / failed / pending / corrupt /
missing (a sample is one replica: a job of 8 samples that completed with one replica
failed counts 7 completed and 1 failed), the time reached (min-max over its jobs), and
the agent-steps per second of its jobs (mean). Below the table, every failed sample with
its reason (replica, agent, time), every corrupt job folder with what is wrong in it, and
the samples that are missing.

A job whose document, state point or run.json cannot be read, or whose state point no
longer gives its id, is ``corrupt``; the samples the data space's copy of the sweep file
holds that no job folder holds are ``missing``. A job's state is its run folder's
(:mod:`.jobs`), and what the executors say of it: every registered executor is asked
(:meth:`~.executor.Executor.states`), and a job that one says ended there without a
result (a SLURM job FAILED, CANCELLED, TIMEOUT ...) before its run did counts as failed,
with the executor's word as the reason, so nothing is waited on forever.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import UsageError
from ..files import display_path
from .jobs import STATES, JobState, job_state
from .plan import document_point, point_label
from .space import STATEPOINT, check_out_folder, open_space, sweep_copy_path

__all__ = ["sweep_status", "format_status", "PointStatus", "StatusRows", "queue_states"]


@dataclass
class PointStatus:
    """One row: the ``point`` and the sample counts by state, t range, mean rate."""
    point: dict
    counts: dict = field(default_factory=lambda: {s: 0 for s in STATES})
    t: list = field(default_factory=list)
    rates: list = field(default_factory=list)
    failures: list = field(default_factory=list)  # (state, sample or block, reason)
    jobs: int = 0

    @property
    def samples(self) -> int:
        return sum(self.counts.values())


def queue_states(jobs: list) -> dict:
    """What the registered executors say of ``jobs`` (signac jobs).

    Parameters
    ----------
    jobs : list of signac.job.Job

    Returns
    -------
    dict
        :class:`~.executor.QueueState` by signac job id, for the jobs an executor knows
        (where two do, the one registered later).
    """
    from .registry import executor_classes
    out: dict = {}
    for cls in executor_classes():
        out.update(cls().states(jobs))
    return out


class StatusRows(list):
    """The rows of the status table (a list of :class:`PointStatus`) and ``notes``: lines
    on what could not be checked (no copy of the sweep file, an executor that did not
    answer)."""

    def __init__(self, rows=(), notes=()):
        super().__init__(rows)
        self.notes = list(notes)


def _expected(folder: Path, records: list, notes: list):
    """The plan of the data space's copy of the sweep file over ``records``, or None."""
    from ..errors import TaichiSchoolError
    from .plan import plan_jobs
    from .spec import load_sweep_spec
    path = sweep_copy_path(folder)
    if path is None:
        notes.append(f"no copy of the sweep file in {display_path(folder)}: jobs it would hold "
                     "that the workspace lacks are not counted")
        return None
    try:
        return plan_jobs(load_sweep_spec(path), folder, records)
    except TaichiSchoolError as exc:
        notes.append(f"{display_path(path)} cannot be planned ({' '.join(str(exc).split())}): jobs it "
                     "would hold that the workspace lacks are not counted")
        return None


def _corrupt_state(reason: str, count: int) -> JobState:
    return JobState("corrupt", count, reason=reason)


def sweep_status(folder) -> StatusRows:
    """The rows of the status table of the sweep (signac data space) in ``folder``.

    Every job folder counts: completed, running ... as its run folder says (:mod:`.jobs`),
    ``corrupt`` (with the reason) where its document, state point or run.json cannot be
    read or its state point no longer gives its id, and ``missing`` for the samples the
    data space's copy of the sweep file holds that no job folder does.

    Parameters
    ----------
    folder : str or Path
        The data space.

    Returns
    -------
    StatusRows

    Raises
    ------
    UsageError
        When ``folder`` is not a sweep's data space, or signac cannot read it (one line).
    """
    from signac.job import calc_id

    from ..config.identity import identity
    from .plan import read_jobs
    folder = check_out_folder(folder)
    if not (folder / ".signac").is_dir():
        raise UsageError(f"{folder}: not a sweep folder (no signac data space: no .signac/ in it); "
                         "make one with taichi-school sweep FILE")
    notes: list[str] = []
    project = open_space(folder, log=notes.append)
    try:
        records = read_jobs(project)
    except OSError as exc:
        raise UsageError(f"{display_path(folder)}: its workspace cannot be read "
                         f"({exc.strerror or exc})") from None
    plan = _expected(folder, records, notes)
    planned = {}  # the id a planned job has (or will have) -> the job
    for j in (plan.jobs if plan is not None else []):
        planned[j.id if j.job is not None else calc_id(json.loads(json.dumps(identity(j.config))))] = j
    queue = _queue_states([r.job for r in records if r.reason is None and r.doc is not None], notes)
    rows: dict[str, PointStatus] = {}
    seen = set()
    for r in records:
        seen.add(r.id)
        where = planned.get(r.id)
        point = document_point(r.doc) if r.doc is not None else None
        samples = (r.doc or {}).get("samples")
        if where is not None:
            point, first, count = where.point, where.first, where.count
        elif point is not None and _is_block(samples):
            first, count = int(samples[0]), int(samples[1])
        elif r.reason is not None or r.doc:
            point, first, count = {"job": r.id[:8]}, 0, _replicas(r.path)
            if r.reason is None and r.problem is None:
                r.problem = "its document gives no state point and samples of the sweep"
        else:
            continue  # a job folder with no document: no sweep's job
        if r.reason is not None:
            st = _corrupt_state(r.reason, count)
        elif r.problem is not None and where is None:
            st = _corrupt_state(r.problem, count)
        elif r.problem is not None:
            st = JobState("pending", count, reason=r.problem)  # the next sweep call writes it
        else:
            st = job_state(r.path, count, int(r.cfg.integrator.n_steps))
        q = queue.get(r.id)
        if q is not None and q.ended and st.state == "pending":
            st.state, st.reason = "failed", f"{q.label} ended {q.state} before the run started"
        elif q is not None and q.ended and st.state == "interrupted":
            st.state, st.reason = "failed", f"{q.label} ended {q.state}: {st.reason or 'interrupted'}"
        _add(rows, point, first, count, st, r.path)
    for jid, j in planned.items():
        if jid not in seen:
            _add(rows, j.point, j.first, j.count,
                 JobState("missing", j.count, reason="no job folder in the workspace (removed?); the "
                          "next sweep call runs them again"), None)
    return StatusRows([rows[k] for k in sorted(rows, key=lambda k: _sort_key(rows[k].point))], notes)


def _is_block(samples) -> bool:
    return (isinstance(samples, list) and len(samples) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) for x in samples))


def _replicas(path: Path) -> int:
    """The replicas a job's state point says it holds (1 when it cannot be read)."""
    try:
        n = json.loads((path / STATEPOINT).read_text(encoding="utf-8"))["ensemble"]["replicas"]
        return n if isinstance(n, int) and n > 0 else 1
    except (OSError, ValueError, KeyError, TypeError):
        return 1


def _number(x):
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def _add(rows: dict, point: dict, first: int, count: int, st: JobState, path) -> None:
    row = rows.setdefault(json.dumps(point, sort_keys=True, default=str), PointStatus(point))
    row.jobs += 1
    t, rate = _number(st.t), _number(st.rate)
    if t is not None:
        row.t.append(t)
    if rate:
        row.rates.append(rate)
    block = f"{first}-{first + count - 1}"
    if st.state == "completed":
        bad = {}
        for k, v in st.failed_replicas.items():
            if str(k).isdigit() and int(k) < count:
                bad[int(k)] = v
        row.counts["completed"] += count - len(bad)
        row.counts["failed"] += len(bad)
        row.failures += [("failed", first + r, why) for r, why in sorted(bad.items())]
        return
    row.counts[st.state] += count
    if st.state == "failed":
        row.failures.append(("failed", block, st.reason or "failed"))
    elif st.state == "corrupt":
        where = f" ({display_path(path)})" if path is not None else ""
        row.failures.append(("corrupt", f"{block}{where}", st.reason))
    elif st.state == "missing":
        row.failures.append(("missing", block, st.reason))


def _queue_states(jobs: list, notes: list) -> dict:
    try:
        return queue_states(jobs)
    except Exception as exc:  # noqa: BLE001 - an executor that cannot answer: status goes on
        notes.append(f"an executor could not say how its jobs stand ({type(exc).__name__}: "
                     f"{' '.join(str(exc).split())[:200]})")
        return {}


def _sort_key(point: dict):
    return [(k, json.dumps(v, default=str)) for k, v in point.items()]


def format_status(rows: list[PointStatus]) -> str:
    """The status table as text; below it the failed, corrupt and missing samples with their
    reasons, then the notes of ``rows`` (a :class:`StatusRows`)."""
    head = ["state point", "samples", *STATES, "t", "agent-steps/s"]
    body = []
    for row in rows:
        t = "-" if not row.t else (f"{min(row.t):.6g}" if min(row.t) == max(row.t)
                                   else f"{min(row.t):.6g}-{max(row.t):.6g}")
        rate = f"{sum(row.rates) / len(row.rates):.3g}" if row.rates else "-"
        body.append([point_label(row.point), str(row.samples),
                     *(str(row.counts[s]) for s in STATES), t, rate])
    total = {s: sum(r.counts[s] for r in rows) for s in STATES}
    body.append(["all", str(sum(total.values())), *(str(total[s]) for s in STATES), "", ""])
    widths = [max(len(r[k]) for r in [head] + body) for k in range(len(head))]
    lines = ["  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(r, widths)))
             for r in [head] + body]
    for row in rows:
        for state, sample, why in row.failures:
            lines.append(f"{state}: {point_label(row.point)}, sample {sample}: {why}")
    lines += [f"note: {note}" for note in getattr(rows, "notes", ())]
    return "\n".join(lines)
