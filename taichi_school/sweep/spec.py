"""The sweep file: a base config, a grid of state points, samples per point, how jobs batch.

A sweep file is YAML, validated like a config (unknown keys refused, every problem one
line naming the key)::

    name: demo                     # the data space: renders/sweeps/<name>/ by default
    base: quickstart               # a config file (relative to this file), a shipped name or a mapping
    set:                           # dotted overrides of the base (optional)
      model.N: 60
      integrator.t_end: 10
    grid:                          # the state points: the Cartesian product, in this order
      zeta: [0.1, 1.0]             # a model key may be short (zeta = model.zeta)
      N_u: [1, 3]                  # any key of the run's identity: model.*, box.L,
                                   #   integrator.dt, initial.* (e.g. initial.radius), backend.precision
    samples: 2                     # independent samples (replicas) per state point
    replicas_per_job: 2            # samples one job batches in the same kernel launches
    seed: 0                        # base seed (each point gets its own, each sample its own)
    max_agents_per_job: 2000000    # refuse a job of more agents (memory)
    measure: {window: [2500, 3000], fit_range: [5, 50]}   # how reproduce measures it
    local: {jobs: 2}               # an executor's options: one section per executor, named
    slurm:                         #   after it (see taichi_school.sweep.local and .slurm)
      partition: debug
      time_min: 60
      signal_delay_s: 120
      sbatch: {qos: normal}
    scales:                        # named variants (taichi-school sweep FILE --scale smoke)
      smoke: {set: {model.N: 30}, samples: 1}

Two values of one grid key that are equal are refused (each value is one state point; more
samples of it are ``samples``), and so is a sweep too large to plan, from the lengths of
its lists alone (:func:`check_size`): at most :data:`MAX_JOBS` jobs and
:data:`MAX_SAMPLES` samples in one sweep.

A scale is merged into the file before it is validated: its ``set`` and ``grid`` entries
replace those of the same key, any other key replaces the file's value.

The sections of the executors come from the registry (:mod:`.registry`): each registered
executor with :attr:`~.executor.Executor.Options` has one, validated by that model.
:func:`sweep_spec_model` is :class:`SweepSpec` with them.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, field_validator

from ..config.fields import NonNegFloat, NonNegInt, PosInt, Range, list_of
from ..config.identity import is_identity_key
from ..config.load import SWEEPS_FOLDER, configs_root, read_yaml_file
from ..errors import ConfigError

__all__ = ["SweepSpec", "MeasureOptions", "load_sweep_spec", "sweep_spec_model", "grid_key",
           "list_shipped_sweeps", "shipped_sweep_path", "check_size", "sweep_size",
           "DEFAULT_REPLICAS_PER_JOB", "DEFAULT_MAX_AGENTS_PER_JOB", "MAX_JOBS", "MAX_SAMPLES"]

#: Samples per job when the file does not say: the engine's batch of 8 replicas runs
#: about twice as many agent-steps per second as one (docs/performance.md).
DEFAULT_REPLICAS_PER_JOB = 8
#: The agent budget of one job (R x N), about 1.2 GB of fields in float64.
DEFAULT_MAX_AGENTS_PER_JOB = 2_000_000
#: The most jobs one sweep plans (each is a folder of its own, planned one by one).
MAX_JOBS = 100_000
#: The most samples (state points x samples) one sweep plans.
MAX_SAMPLES = 1_000_000
#: Keys a sweep sets itself in every job, so neither the grid nor ``set`` may.
SWEEP_OWNS = ("ensemble.replicas", "ensemble.first_sample", "ensemble.seed", "ensemble.grid")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MeasureOptions(_Strict):
    """How ``taichi-school reproduce`` measures the sweep: the averaging ``window`` [t_a, t_b]
    (None: the analysis default, the paper's [2500, 3000]), the MSD ``fit_range`` (None:
    [5, 50]) and ``single_since``, the time from which the single-cluster condition of p_m
    is checked (None: every record)."""

    window: Optional[Range] = None
    fit_range: Optional[Range] = None
    single_since: Optional[NonNegFloat] = None


def grid_key(key: str) -> str:
    """The dotted config key of a grid entry: a key without a dot is a model key."""
    return key if "." in key else f"model.{key}"


class SweepSpec(_Strict):
    """A validated sweep file (see the module): the keys every sweep file has.

    :func:`load_sweep_spec` returns an instance of :func:`sweep_spec_model`, its subclass
    that adds, after ``measure``, one section per registered executor (an attribute named
    after it: ``spec.local.jobs``), then ``scales`` and ``folder`` (where the file is:
    relative ``base`` paths are relative to it; not a key of the file).
    """

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
    base: Union[str, dict[str, Any]]
    set: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list_of(Any, min_length=1)] = Field(default_factory=dict)
    samples: PosInt = 1
    replicas_per_job: PosInt = DEFAULT_REPLICAS_PER_JOB
    seed: NonNegInt = 0
    max_agents_per_job: PosInt = DEFAULT_MAX_AGENTS_PER_JOB
    measure: MeasureOptions = Field(default_factory=MeasureOptions)

    @field_validator("grid")
    @classmethod
    def _grid_keys(cls, grid):
        lines, seen = [], {}
        for key in grid:
            full = grid_key(key)
            if full in seen:
                lines.append(f"grid.{key}: the same key as grid.{seen[full]}")
            seen[full] = key
            seen_values: set = set()
            for value in grid[key]:
                text = json.dumps(value, sort_keys=True, default=str)
                if text in seen_values:
                    lines.append(f"grid.{key}: {value!r} is listed twice; each value is one state "
                                 "point, so list it once (more samples of it: samples)")
                    break
                seen_values.add(text)
            if full in SWEEP_OWNS:
                lines.append(f"grid.{key}: set by the sweep itself (use samples and seed)")
            elif not is_identity_key(full):
                lines.append(f"grid.{key}: {full} does not change the physics, so it cannot make a "
                             "state point; the grid takes keys of the run's identity: model.* "
                             "(e.g. zeta, N_u, lambda, N), box.L, integrator.dt, initial.* (e.g. "
                             "initial.radius), backend.precision")
        if lines:
            raise ValueError("\n".join(lines))
        return grid

    @field_validator("set")
    @classmethod
    def _set_keys(cls, values):
        bad = [k for k in values if k in SWEEP_OWNS]
        if bad:
            raise ValueError("\n".join(f"set.{k}: set by the sweep itself (use samples and seed)"
                                       for k in bad))
        return values

    @property
    def grid_keys(self) -> list[str]:
        """The grid's dotted config keys, in file order."""
        return [grid_key(k) for k in self.grid]


def sweep_size(spec: SweepSpec) -> tuple[int, int, int]:
    """The state points, samples and jobs of ``spec``, from the lengths of its grid's lists
    (nothing is expanded).

    Returns
    -------
    tuple of int
        (points, samples, jobs): the product of the grid's lengths, that times ``samples``,
        and that times the blocks of ``replicas_per_job`` one point's samples make.
    """
    points = math.prod(len(values) for values in spec.grid.values())
    blocks = -(-spec.samples // spec.replicas_per_job)
    return points, points * spec.samples, points * blocks


def check_size(spec: SweepSpec) -> None:
    """Refuse a sweep of more than :data:`MAX_JOBS` jobs or :data:`MAX_SAMPLES` samples,
    before anything is expanded.

    Raises
    ------
    ConfigError
        Naming the grid's keys with their lengths, ``samples`` and ``replicas_per_job``.
    """
    points, samples, jobs = sweep_size(spec)
    if jobs <= MAX_JOBS and samples <= MAX_SAMPLES:
        return
    grid = " x ".join(f"grid.{k} ({len(v)} values)" for k, v in spec.grid.items())
    what = f"{grid} = {points} state points" if spec.grid else "1 state point (no grid)"
    what += f" x samples = {spec.samples}"
    if jobs > MAX_JOBS:
        raise ConfigError(f"{what}, in jobs of replicas_per_job = {spec.replicas_per_job}: {jobs} jobs, "
                          f"over the {MAX_JOBS} one sweep may hold; use fewer values or samples, more "
                          "replicas_per_job, or split it into sweeps of their own names")
    raise ConfigError(f"{what} = {samples} samples, over the {MAX_SAMPLES} one sweep may hold; use "
                      "fewer values or samples, or split it into sweeps of their own names")


def _last_fields() -> dict:
    """The keys after the executors' sections (the data space's copy of the file, written
    from the model, keeps this order)."""
    return {"scales": (dict[str, dict[str, Any]], Field(default_factory=dict)),
            "folder": (Optional[str], Field(default=None, exclude=True))}


@lru_cache(maxsize=None)
def _spec_model(executors: tuple) -> type:
    sections, last = {}, _last_fields()
    for cls in executors:
        if cls.Options is None:
            continue
        if cls.name in SweepSpec.model_fields or cls.name in last:
            raise ValueError(f"executor {cls.name!r}: its name is a key of every sweep file, so it "
                             "cannot name the executor's section")
        sections[cls.name] = (cls.Options, Field(default_factory=cls.Options))
    return create_model("SweepSpec", __base__=SweepSpec, **sections, **last)


def sweep_spec_model() -> type:
    """The model of a sweep file: :class:`SweepSpec` with a section for each registered
    executor that has options (in the registry's order), then ``scales`` and ``folder``.

    Returns
    -------
    type
        A subclass of :class:`SweepSpec` (the same class while the registry is unchanged).
    """
    from .registry import executor_classes
    return _spec_model(executor_classes())


def shipped_sweep_path(name: str):
    """The shipped sweep file ``sweeps/<name>.yaml`` (``name`` with or without the
    ``sweeps/`` prefix and ``.yaml``), or None."""
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    stem = stem.removeprefix(SWEEPS_FOLDER + "/")
    if stem not in list_shipped_sweeps():
        return None
    node = configs_root() / SWEEPS_FOLDER
    parts = stem.split("/")
    for part in parts[:-1]:
        node = node / part
    return node / (parts[-1] + ".yaml")


def list_shipped_sweeps() -> list[str]:
    """Names of the sweep files shipped in the package (``demo``, ``paper/fig2`` ...)."""
    names = []
    root = configs_root() / SWEEPS_FOLDER

    def walk(node, prefix):
        for child in node.iterdir():
            if child.is_dir() and not child.name.startswith(("_", ".")):
                walk(child, prefix + child.name + "/")
            elif child.name.endswith(".yaml"):
                names.append(prefix + child.name[: -len(".yaml")])
    if root.is_dir():
        walk(root, "")
    return sorted(names)


def _problems(exc: ValidationError, model: type, prefix: str = "") -> list[str]:
    lines = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        for i, part in enumerate(msg.split("\n")):
            if part.startswith(("grid.", "set.")):
                lines.append(f"{prefix}{part}")
            elif err["type"] == "extra_forbidden":
                lines.append(f"{prefix}{where}: unknown key; allowed keys: "
                             f"{', '.join(k for k in model.model_fields if k != 'folder')}")
                break
            elif "input" in err and not isinstance(err["input"], (dict, list)):
                lines.append(f"{prefix}{where} = {err['input']!r}: {part[:1].lower()}{part[1:]}")
            else:
                lines.append(f"{prefix}{where}: {part}")
    return lines


def _merge_scale(data: dict, scale: str | None, source: str) -> dict:
    scales = data.get("scales") or {}
    if scale is None:
        return data
    if not isinstance(scales, Mapping) or scale not in scales:
        names = ", ".join(sorted(scales)) if isinstance(scales, Mapping) and scales else "none"
        raise ConfigError(f"{source}: no scale {scale!r}; the file's scales: {names}")
    extra = scales[scale]
    if not isinstance(extra, Mapping):
        raise ConfigError(f"scales.{scale}: must be a mapping of sweep keys")
    out = dict(data)
    for key, value in extra.items():
        if key in ("set", "grid") and isinstance(value, Mapping):
            out[key] = {**(data.get(key) or {}), **value}
        elif key == "scales":
            raise ConfigError(f"scales.{scale}.scales: a scale cannot hold scales")
        else:
            out[key] = value
    return out


def load_sweep_spec(source, scale: str | None = None) -> SweepSpec:
    """The :class:`SweepSpec` of a sweep file path (or a mapping), with the named
    ``scale`` merged in. Raises :class:`~taichi_school.errors.ConfigError` listing
    every problem, each naming its key."""
    if isinstance(source, Mapping):
        data, folder, name = dict(source), None, "the sweep"
    else:
        path = Path(source).expanduser()
        if not path.is_file():
            shipped = shipped_sweep_path(str(source))
            if shipped is None:
                raise ConfigError(f"{source}: no such sweep file (and no shipped sweep of that name; "
                                  f"shipped sweeps: {', '.join(list_shipped_sweeps()) or 'none'})")
            path = Path(str(shipped))
        data, folder, name = read_yaml_file(path), str(path.parent), str(source)
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: a sweep file is a mapping of keys (name, base, grid, "
                              "samples, ...)")
    data = _merge_scale(dict(data), scale, name)
    model = sweep_spec_model()
    try:
        spec = model(**data, folder=folder)
    except ValidationError as exc:
        raise ConfigError("\n".join(_problems(exc, model))) from None
    check_size(spec)
    return spec
