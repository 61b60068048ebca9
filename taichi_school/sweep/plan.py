"""From a sweep file to jobs in a signac data space.

- A **state point** is one entry of the grid's Cartesian product applied to the base
  config (``base`` + ``set`` + the point's keys). Each point gets its own seed,
  :func:`point_seed` (the sweep's ``seed`` mixed with the point's physics), so samples
  at different points are independent; sample k of a point uses the replica seed
  ``SeedSequence([point seed, k])`` (:meth:`RunConfig.replica_seeds` with
  ``ensemble.first_sample``), whichever job holds it.
- A **job** is one block of consecutive samples of one point: a run config with
  ``ensemble.replicas`` = the block's size and ``ensemble.first_sample`` = its first
  sample. Its signac state point is the run's identity
  (:func:`taichi_school.config.identity.identity`), so ``signac find model.zeta 0.1``
  finds it, and its folder ``workspace/<signac id>/`` is an ordinary run folder.
- Adding samples later keeps every job there is: only the samples no job holds get new
  jobs (blocks of ``replicas_per_job``). Changing a session setting of the base (e.g. a
  later ``integrator.t_end``) keeps the jobs too, which then extend their runs.

The job document (``signac_job_document.json``) holds ``sweep`` (the name), ``point``
(the grid values as ``[dotted key, value]`` pairs: signac keys may not hold dots),
``samples`` ([first, count]) and ``config`` (the run config the job runs, as a dict).

A job folder whose document or state point cannot be read, or whose state point no
longer gives its id (edited by hand), is corrupt (:func:`read_job`): a sweep refuses
to plan over it (one line naming the folder), ``status`` lists it with the reason. Two
grid entries that give one state point are refused, and so is a sweep too large to plan
(:func:`~.spec.check_size`, before anything is expanded). Writing into the data space
happens under its lock (:mod:`.space`), so two ``sweep`` calls plan one after the other.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import load_config, with_overrides
from ..config.identity import identity
from ..errors import ConfigError, OutputError, UsageError
from ..files import display_path
from .space import DOCUMENT, STATEPOINT, SWEEP_COPY, TOOL_DIR, check_out_folder, open_space, space_lock
from .spec import SweepSpec, check_size

__all__ = ["Job", "Plan", "JobRecord", "make_plan", "plan_jobs", "point_configs", "read_job",
           "read_jobs", "point_seed", "open_project", "point_label", "document_point"]


@dataclass
class Job:
    """One job: ``point`` (grid values by dotted key), its ``first`` sample and ``count``
    samples, the run ``config`` and, once in the data space, its signac ``job``."""
    point: dict
    first: int
    count: int
    config: object
    job: object = None
    existing: bool = False

    @property
    def path(self) -> Path:
        return Path(self.job.path)

    @property
    def id(self) -> str:
        return self.job.id

    @property
    def agents(self) -> int:
        return int(self.config.model.N) * self.count

    @property
    def agent_steps(self) -> int:
        return self.agents * int(self.config.integrator.n_steps)

    def label(self) -> str:
        """``zeta=0.1 N_u=1 samples 0-7``."""
        keys = " ".join(f"{k.removeprefix('model.')}={v}" for k, v in self.point.items())
        last = self.first + self.count - 1
        return f"{keys} samples {self.first}-{last}" if self.count > 1 else f"{keys} sample {self.first}"


@dataclass
class Plan:
    """Every job of a sweep, in grid order then sample order."""
    spec: SweepSpec
    folder: Path
    jobs: list = field(default_factory=list)

    @property
    def agent_steps(self) -> int:
        return sum(j.agent_steps for j in self.jobs)


@dataclass
class JobRecord:
    """What one job folder of the data space holds.

    Attributes
    ----------
    job : signac.job.Job
    doc : dict or None
        Its document ({} when it has none yet; None when it cannot be read).
    cfg : RunConfig or None
        The run config of its document, when that is valid.
    reason : str or None
        Why the folder is corrupt (its document or state point cannot be read, or the
        state point no longer gives its id); None when it is not.
    problem : str or None
        Why a readable document gives no config (none yet, or one not valid here).
    """
    job: object
    doc: dict | None
    cfg: object = None
    reason: str | None = None
    problem: str | None = None

    @property
    def id(self) -> str:
        return self.job.id

    @property
    def path(self) -> Path:
        return Path(self.job.path)


def point_seed(seed: int, physics: dict) -> int:
    """The seed of one state point: ``SeedSequence([seed, h])`` with h the first 8 hex
    digits of the SHA-256 of the point's identity without its ``ensemble`` section, so it
    depends on the sweep's seed and the point's physics only."""
    physics = {k: v for k, v in physics.items() if k != "ensemble"}
    text = json.dumps(physics, sort_keys=True, separators=(",", ":"))
    h = int(hashlib.sha256(text.encode("utf-8")).hexdigest()[:8], 16)
    return int(np.random.SeedSequence([seed, h]).generate_state(1)[0])


def _base_source(spec: SweepSpec):
    base = spec.base
    if isinstance(base, str) and spec.folder is not None:
        candidate = Path(spec.folder) / base
        if candidate.is_file():
            return str(candidate)
    return base


def _points(spec: SweepSpec) -> list[dict]:
    keys = spec.grid_keys
    return [dict(zip(keys, values)) for values in itertools.product(*spec.grid.values())] or [{}]


def _point_config(spec: SweepSpec, point: dict):
    """The config of one state point with one sample (ensemble.replicas = 1, its seed)."""
    where = ", ".join(f"{k} = {v!r}" for k, v in point.items()) or "the base"
    overrides = {**spec.set, **point, "ensemble.replicas": 1, "ensemble.seed": 0}
    try:
        cfg = load_config(_base_source(spec), overrides)
    except ConfigError as exc:
        raise ConfigError([f"state point {where}: {line}" for line in exc.problems]) from None
    m = cfg.to_dict()
    lists = [k for k, v in m["model"].items() if isinstance(v, list)]
    if lists or cfg.ensemble.grid:
        what = ", ".join([f"model.{k}" for k in lists] + (["ensemble.grid"] if cfg.ensemble.grid else []))
        raise ConfigError(f"base: {what} gives several replicas their own values; a sweep makes "
                          "its state points with its own grid: move them there")
    name = f"{spec.name}"
    return with_overrides(cfg, {"name": name, "ensemble.seed": point_seed(spec.seed, identity(cfg))})


def point_configs(spec: SweepSpec) -> list[tuple[dict, object]]:
    """Every state point of ``spec`` with its config (one sample), in grid order.

    Raises
    ------
    ConfigError
        For a sweep too large to plan, a state point whose config is not valid (naming
        it), and two grid entries that make one state point (naming both).
    """
    check_size(spec)
    out, seen = [], {}
    for point in _points(spec):
        cfg = _point_config(spec, point)
        key = _coverage_key(cfg)
        if key in seen:
            raise ConfigError(f"grid: the state points {point_label(seen[key])} and {point_label(point)} "
                              "are one state point (their configs are equal); list it once")
        seen[key] = point
        out.append((point, cfg))
    return out


def open_project(folder: Path):
    """The signac project (data space) in ``folder``, created when missing (under the
    data space's lock, atomically: see :mod:`.space`)."""
    folder = check_out_folder(folder)
    made = not os.path.lexists(folder)
    with space_lock(folder) as lock:
        return open_space(folder, create=True, lock=lock, made_folder=made)


def _coverage_key(cfg) -> str:
    ident = identity(cfg)
    ens = dict(ident["ensemble"])
    ens.pop("replicas", None)
    ens.pop("first_sample", None)
    return json.dumps({**ident, "ensemble": ens}, sort_keys=True)


def _blocks(indices: list[int], size: int) -> list[tuple[int, int]]:
    """Runs of consecutive ``indices`` cut into blocks of at most ``size``: (first, count)."""
    out = []
    for _, run in itertools.groupby(enumerate(indices), key=lambda x: x[1] - x[0]):
        run = [i for _, i in run]
        for k in range(0, len(run), size):
            chunk = run[k:k + size]
            out.append((chunk[0], len(chunk)))
    return out


def _read_json(path: Path):
    return json.loads(path.read_text(encoding="utf-8"))


def read_job(job) -> JobRecord:
    """What the folder of the signac job ``job`` holds (:class:`JobRecord`); never raises
    for what is in the folder. The files are read as they are (nothing is written)."""
    from signac.job import calc_id
    path = Path(job.path)
    reason = None
    try:
        sp = _read_json(path / STATEPOINT)
        if not isinstance(sp, dict) or calc_id(sp) != job.id:
            reason = (f"its state point ({STATEPOINT}) no longer gives its id {job.id} (edited by "
                      "hand?)")
    except (OSError, ValueError, TypeError) as exc:
        reason = f"its {STATEPOINT} cannot be read ({exc})"
    try:
        doc = _read_json(path / DOCUMENT)
    except FileNotFoundError:
        doc = {}
    except (OSError, ValueError) as exc:
        return JobRecord(job, None, reason=reason or f"its {DOCUMENT} cannot be read ({exc})")
    if not isinstance(doc, dict):
        return JobRecord(job, None, reason=reason or f"its {DOCUMENT} is not a JSON object")
    if not isinstance(doc.get("config"), dict):
        return JobRecord(job, doc, reason=reason, problem=f"its {DOCUMENT} holds no run config")
    try:
        cfg = load_config(doc["config"])
    except ConfigError as exc:
        return JobRecord(job, doc, reason=reason,
                         problem=f"the run config of its {DOCUMENT} is not valid here ({exc.problems[0]})")
    return JobRecord(job, doc, cfg, reason)


def read_jobs(project) -> list[JobRecord]:
    """:func:`read_job` of every job folder of ``project`` (None: no project, no jobs)."""
    return [] if project is None else [read_job(job) for job in project]


def _refuse_corrupt(records: list[JobRecord]) -> None:
    bad = [r for r in records if r.reason is not None]
    if not bad:
        return
    more = (f" (and {len(bad) - 1} more job folder(s) so; taichi-school status lists them)"
            if len(bad) > 1 else "")
    raise UsageError(f"job folder {display_path(bad[0].path)}: {bad[0].reason}{more}; restore the file, "
                     "or move the folder out of the workspace (its samples then run again)")


def plan_jobs(spec: SweepSpec, folder, records: list[JobRecord], points=None) -> Plan:
    """The jobs of ``spec`` given the job folders ``records`` of its data space: those that
    hold samples below ``spec.samples`` of a state point of the grid, and new jobs (no
    signac job yet) for the samples no job holds. Corrupt records hold no samples.

    Parameters
    ----------
    spec : SweepSpec
    folder : str or Path
        The data space.
    records : list of JobRecord
        Its job folders (:func:`read_jobs`).
    points : list, optional
        :func:`point_configs` of ``spec``, when already made.

    Returns
    -------
    Plan

    Raises
    ------
    ConfigError
        As :func:`point_configs`, and for a job over ``max_agents_per_job``.
    """
    plan = Plan(spec, Path(folder))
    points = point_configs(spec) if points is None else points
    widest = min(spec.replicas_per_job, spec.samples)
    for point, base in points:  # before any job is made: the samples of a job are few
        if int(base.model.N) * widest > spec.max_agents_per_job:
            raise _too_big(spec, int(base.model.N), widest)
    held: dict[str, list] = {}
    for r in records:
        if r.reason is None and r.cfg is not None:
            held.setdefault(_coverage_key(r.cfg), []).append((r.job, r.cfg))
    for point, base in points:
        key = _coverage_key(base)
        taken = set()
        for job, cfg in sorted(held.get(key, []), key=lambda jc: jc[1].ensemble.first_sample):
            first, count = cfg.ensemble.first_sample, cfg.ensemble.replicas
            if first >= spec.samples:
                continue
            # the job keeps its samples; its session settings follow the sweep file
            current = with_overrides(base, {"ensemble.replicas": count, "ensemble.first_sample": first})
            plan.jobs.append(Job(point, first, count, current, job, existing=True))
            taken.update(range(first, first + count))
        missing = [k for k in range(spec.samples) if k not in taken]
        for first, count in _blocks(missing, spec.replicas_per_job):
            cfg = with_overrides(base, {"ensemble.replicas": count, "ensemble.first_sample": first})
            plan.jobs.append(Job(point, first, count, cfg))
    order = {json.dumps(p, sort_keys=True): k for k, (p, _) in enumerate(points)}
    plan.jobs.sort(key=lambda j: (order[json.dumps(j.point, sort_keys=True)], j.first))
    too_big = [j for j in plan.jobs if j.agents > spec.max_agents_per_job]
    if too_big:
        raise _too_big(spec, int(too_big[0].config.model.N), too_big[0].count)
    return plan


def _too_big(spec: SweepSpec, N: int, count: int) -> ConfigError:
    fit = max(1, spec.max_agents_per_job // N)
    return ConfigError(f"replicas_per_job = {spec.replicas_per_job}: a job of {count} samples x "
                       f"N = {N} = {count * N} agents is over max_agents_per_job = "
                       f"{spec.max_agents_per_job}; split it: replicas_per_job <= {fit} (or raise "
                       "max_agents_per_job if the machine's memory allows)")


def make_plan(spec: SweepSpec, folder, *, create: bool = True, log=None) -> Plan:
    """The jobs of ``spec`` in the data space ``folder`` (:func:`plan_jobs`). ``create``:
    write them into the data space (made when missing; signac jobs with their documents,
    and the tool's copy of the sweep file), under its lock; otherwise only plan
    (``--dry-run``: nothing is written, but for an empty signac config written again).

    Parameters
    ----------
    spec : SweepSpec
    folder : str or Path
        The data space.
    create : bool
    log : callable, optional
        ``log(message)`` for a repair of the data space.

    Returns
    -------
    Plan

    Raises
    ------
    ConfigError
        As :func:`plan_jobs` (before anything is written).
    UsageError
        For a folder that cannot be a data space, a signac config signac cannot read, or a
        corrupt job folder (naming it).
    OutputError
        When the data space cannot be written (full disk, read-only ...).
    """
    points = point_configs(spec)
    folder = check_out_folder(folder)
    if not create:
        project = open_space(folder, log=log)
        records = read_jobs(project)
        _refuse_corrupt(records)
        return plan_jobs(spec, folder, records, points)
    made = not os.path.lexists(folder)
    with space_lock(folder) as lock:
        project = open_space(folder, create=True, lock=lock, log=log, made_folder=made)
        records = read_jobs(project)
        _refuse_corrupt(records)
        plan = plan_jobs(spec, folder, records, points)
        _write(plan, project)
    return plan


def _write(plan: Plan, project) -> None:
    from ..files import atomic_write
    where = plan.folder / "workspace"
    try:
        for j in plan.jobs:
            if j.job is None:
                j.job = project.open_job(identity(j.config))
                where = j.path
                j.job.init()
            where = j.path / DOCUMENT
            doc = {"sweep": plan.spec.name, "point": [[k, v] for k, v in j.point.items()],
                   "samples": [j.first, j.count],
                   "config": j.config.to_dict()}
            if {k: j.job.doc().get(k) for k in doc} != doc:
                j.job.doc.update(doc)
        import yaml
        data = plan.spec.model_dump(mode="json", exclude={"folder"})
        data["base"] = load_config(_base_source(plan.spec)).to_dict()  # the file stands on its own
        text = yaml.safe_dump(data, sort_keys=False)
        where = plan.folder / TOOL_DIR / SWEEP_COPY
        with atomic_write(where, "w", encoding="utf-8") as handle:
            handle.write(text)
    except OSError as exc:
        raise OutputError(display_path(where), exc) from None


def point_label(point: dict) -> str:
    """``zeta = 0.1, N_u = 1`` (model keys short)."""
    return ", ".join(f"{k.removeprefix('model.')} = {v}" for k, v in point.items()) or "(one point)"


def document_point(doc) -> dict | None:
    """The grid point of a job document (see the module), or None."""
    if not isinstance(doc, dict):
        return None
    pairs = doc.get("point")
    if not isinstance(pairs, list) or not all(isinstance(p, list) and len(p) == 2 for p in pairs):
        return None
    return {str(k): v for k, v in pairs}
