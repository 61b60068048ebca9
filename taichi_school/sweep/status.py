"""``taichi-school status SWEEP_DIR``: one table, a row per state point.

Per state point: samples completed / running / interrupted / failed / pending (a sample
is one replica: a job of 8 samples that completed with one replica failed counts 7
completed and 1 failed), the time reached (min-max over its jobs), and the agent-steps
per second of its jobs (mean). Below the table, every failed sample with its reason
(replica, agent, time). Jobs submitted to SLURM that ended there without a result
(FAILED, CANCELLED, TIMEOUT, NODE_FAIL, OUT_OF_MEMORY, BOOT_FAIL, DEADLINE) count as
failed with SLURM's state as the reason, so nothing is waited on forever.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import UsageError
from .jobs import STATES, job_state
from .plan import document_point, point_label

__all__ = ["sweep_status", "format_status", "PointStatus", "SLURM_DEAD"]

#: SLURM job states after which a job will not run again by itself.
SLURM_DEAD = ("FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "OUT_OF_MEMORY", "BOOT_FAIL",
              "DEADLINE", "PREEMPTED")


@dataclass
class PointStatus:
    """One row: the ``point`` and the sample counts by state, t range, mean rate."""
    point: dict
    counts: dict = field(default_factory=lambda: {s: 0 for s in STATES})
    t: list = field(default_factory=list)
    rates: list = field(default_factory=list)
    failures: list = field(default_factory=list)  # (sample, reason)
    jobs: int = 0

    @property
    def samples(self) -> int:
        return sum(self.counts.values())


def _slurm_states(project) -> dict:
    """SLURM state by signac job id for jobs submitted to SLURM (one sacct call)."""
    ids = {}
    for job in project:
        info = job.doc().get("slurm")
        if isinstance(info, dict) and info.get("job_id"):
            ids[str(info["job_id"])] = job.id
    if not ids:
        return {}
    from .slurm import slurm_job_states
    states = slurm_job_states(list(ids))
    return {ids[k]: v for k, v in states.items() if k in ids}


def sweep_status(folder) -> list[PointStatus]:
    """The rows of the status table of the sweep (signac data space) in ``folder``."""
    import signac
    folder = Path(folder)
    if not (folder / ".signac").is_dir():
        raise UsageError(f"{folder}: not a sweep folder (no signac data space: no .signac/ in it); "
                         "make one with taichi-school sweep FILE")
    project = signac.get_project(str(folder), search=False)
    slurm = _slurm_states(project)
    rows: dict[str, PointStatus] = {}
    for job in project:
        doc = job.doc()
        point, samples, cfg = document_point(doc), doc.get("samples"), doc.get("config")
        if not isinstance(point, dict) or not isinstance(samples, list) or not isinstance(cfg, dict):
            continue
        first, count = int(samples[0]), int(samples[1])
        n_steps = _n_steps(cfg)
        st = job_state(job.path, count, n_steps)
        dead = slurm.get(job.id)
        if st.state == "pending" and dead in SLURM_DEAD:
            st.state, st.reason = "failed", f"SLURM job ended {dead} before the run started"
        elif st.state == "interrupted" and dead in SLURM_DEAD:
            st.state, st.reason = "failed", f"SLURM job ended {dead}: {st.reason or 'interrupted'}"
        row = rows.setdefault(json.dumps(point, sort_keys=True), PointStatus(point))
        row.jobs += 1
        if st.t is not None:
            row.t.append(float(st.t))
        if st.rate:
            row.rates.append(float(st.rate))
        if st.state == "completed":
            bad = {int(k): v for k, v in st.failed_replicas.items()}
            row.counts["completed"] += count - len(bad)
            row.counts["failed"] += len(bad)
            row.failures += [(first + r, why) for r, why in sorted(bad.items())]
        else:
            row.counts[st.state] += count
            if st.state == "failed":
                row.failures += [(f"{first}-{first + count - 1}", st.reason or "failed")]
    return [rows[k] for k in sorted(rows, key=lambda k: _sort_key(rows[k].point))]


def _n_steps(cfg: dict) -> int | None:
    try:
        from ..config import load_config
        return int(load_config(cfg).integrator.n_steps)
    except Exception:  # noqa: BLE001 - a config this version cannot read: its own length
        return None


def _sort_key(point: dict):
    return [(k, json.dumps(v)) for k, v in point.items()]


def format_status(rows: list[PointStatus]) -> str:
    """The status table as text (and the failed samples below it)."""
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
        for sample, why in row.failures:
            lines.append(f"failed: {point_label(row.point)}, sample {sample}: {why}")
    return "\n".join(lines)
