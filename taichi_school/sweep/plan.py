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
(the grid values as ``[dotted key, value]`` pairs: signac keys may not hold dots), ``samples`` ([first, count]) and ``config`` (the
run config the job runs, as a dict).
"""
from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import load_config, with_overrides
from ..config.identity import flatten, identity
from ..errors import ConfigError
from .spec import SweepSpec

__all__ = ["Job", "Plan", "make_plan", "point_seed", "open_project", "SWEEP_FILE"]

#: The sweep file as last used, kept in the data space (for ``status`` and a later call).
SWEEP_FILE = "sweep.yaml"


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


def open_project(folder: Path):
    """The signac project (data space) in ``folder``, created when missing."""
    import signac
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    try:
        return signac.get_project(str(folder), search=False)
    except LookupError:
        return signac.init_project(str(folder))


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


def make_plan(spec: SweepSpec, folder, *, create: bool = True) -> Plan:
    """The jobs of ``spec`` in the data space ``folder``: the jobs there that hold samples
    below ``spec.samples`` of a state point of the grid, and new jobs for the samples no
    job holds. ``create``: write them into the data space (signac jobs with their
    documents, and the sweep file); otherwise only plan (``--dry-run``).

    Raises :class:`ConfigError` for a state point whose config is not valid (naming the
    point) and for a job over ``max_agents_per_job``."""
    folder = Path(folder)
    plan = Plan(spec, folder)
    project = open_project(folder) if create or (folder / ".signac").is_dir() else None
    held: dict[str, list] = {}
    if project is not None:
        for job in project:
            cfg_dict = job.doc().get("config")
            if not isinstance(cfg_dict, dict):
                continue
            try:
                cfg = load_config(cfg_dict)
            except ConfigError:
                continue
            held.setdefault(_coverage_key(cfg), []).append((job, cfg))
    points = _points(spec)
    for point in points:
        base = _point_config(spec, point)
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
    order = {json.dumps(p, sort_keys=True): k for k, p in enumerate(points)}
    plan.jobs.sort(key=lambda j: (order[json.dumps(j.point, sort_keys=True)], j.first))
    too_big = [j for j in plan.jobs if j.agents > spec.max_agents_per_job]
    if too_big:
        j = too_big[0]
        fit = max(1, spec.max_agents_per_job // int(j.config.model.N))
        raise ConfigError(f"replicas_per_job = {spec.replicas_per_job}: a job of {j.count} samples x "
                          f"N = {j.config.model.N} = {j.agents} agents is over max_agents_per_job = "
                          f"{spec.max_agents_per_job}; split it: replicas_per_job <= {fit} (or raise "
                          "max_agents_per_job if the machine's memory allows)")
    if create:
        _write(plan, project)
    return plan


def _write(plan: Plan, project) -> None:
    from ..files import atomic_write
    for j in plan.jobs:
        if j.job is None:
            j.job = project.open_job(identity(j.config))
            j.job.init()
        doc = {"sweep": plan.spec.name, "point": [[k, v] for k, v in j.point.items()],
               "samples": [j.first, j.count],
               "config": j.config.to_dict()}
        if {k: j.job.doc().get(k) for k in doc} != doc:
            j.job.doc.update(doc)

    import yaml
    data = plan.spec.model_dump(mode="json", exclude={"folder"})
    data["base"] = load_config(_base_source(plan.spec)).to_dict()  # the file stands on its own
    text = yaml.safe_dump(data, sort_keys=False)
    with atomic_write(plan.folder / SWEEP_FILE, "w", encoding="utf-8") as handle:
        handle.write(text)


def point_label(point: dict) -> str:
    """``zeta = 0.1, N_u = 1`` (model keys short)."""
    return ", ".join(f"{k.removeprefix('model.')} = {v}" for k, v in point.items()) or "(one point)"


def varying_keys(state_points: list[dict]) -> list[str]:
    """The dotted identity keys whose values differ between ``state_points``."""
    flat = [flatten(sp) for sp in state_points]
    keys = sorted({k for f in flat for k in f})
    return [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flat}) > 1]


def document_point(doc) -> dict | None:
    """The grid point of a job document (see the module), or None."""
    pairs = doc.get("point")
    if not isinstance(pairs, list) or not all(isinstance(p, list) and len(p) == 2 for p in pairs):
        return None
    return {str(k): v for k, v in pairs}
