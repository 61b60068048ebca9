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
    local: {jobs: 2}               # the local executor's worker processes (default: 1)
    slurm:                         # the SLURM executor (submitit job arrays)
      partition: debug
      time_min: 60
      cpus_per_task: 2
      mem_gb: 4
      account: null
      array_parallelism: 64
      signal_delay_s: 120          # the checkpoint-and-requeue warning before the time limit
      sbatch: {qos: normal}        # any other sbatch option
    scales:                        # named variants (taichi-school sweep FILE --scale smoke)
      smoke: {set: {model.N: 30}, samples: 1}

A scale is merged into the file before it is validated: its ``set`` and ``grid`` entries
replace those of the same key, any other key replaces the file's value.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..config.fields import NonNegFloat, NonNegInt, PosFloat, PosInt, Range, list_of
from ..config.identity import is_identity_key
from ..config.load import SWEEPS_FOLDER, configs_root, read_yaml_file
from ..errors import ConfigError

__all__ = ["SweepSpec", "SlurmOptions", "LocalOptions", "MeasureOptions", "load_sweep_spec", "grid_key",
           "list_shipped_sweeps", "shipped_sweep_path",
           "DEFAULT_REPLICAS_PER_JOB", "DEFAULT_MAX_AGENTS_PER_JOB"]

#: Samples per job when the file does not say: the engine's batch of 8 replicas runs
#: about twice as many agent-steps per second as one (README, Performance).
DEFAULT_REPLICAS_PER_JOB = 8
#: The agent budget of one job (R x N), about 1.2 GB of fields in float64.
DEFAULT_MAX_AGENTS_PER_JOB = 2_000_000
#: Keys a sweep sets itself in every job, so neither the grid nor ``set`` may.
SWEEP_OWNS = ("ensemble.replicas", "ensemble.first_sample", "ensemble.seed", "ensemble.grid")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SlurmOptions(_Strict):
    """Options of ``--executor slurm`` (passed to submitit's ``update_parameters``)."""

    partition: Optional[str] = None
    time_min: PosInt = 60
    cpus_per_task: PosInt = 2
    mem_gb: PosFloat = 4.0
    account: Optional[str] = None
    array_parallelism: PosInt = 256
    signal_delay_s: PosInt = 120
    sbatch: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _signal_in_time(self):
        # slurmctld looks at signal times every 30 s: the warning may come 30 s early
        if self.time_min * 60 - self.signal_delay_s < 40:
            raise ValueError(f"slurm.signal_delay_s = {self.signal_delay_s}: must leave at least 40 s "
                             f"of slurm.time_min = {self.time_min} min (time_min * 60 - "
                             "signal_delay_s >= 40; SLURM sends the warning up to 30 s early)")
        return self


class MeasureOptions(_Strict):
    """How ``taichi-school reproduce`` measures the sweep: the averaging ``window`` [t_a, t_b]
    (None: the analysis default, the paper's [2500, 3000]), the MSD ``fit_range`` (None:
    [5, 50]) and ``single_since``, the time from which the single-cluster condition of p_m
    is checked (None: every record)."""

    window: Optional[Range] = None
    fit_range: Optional[Range] = None
    single_since: Optional[NonNegFloat] = None


class LocalOptions(_Strict):
    """Options of ``--executor local``: ``jobs`` worker processes (default: one per core,
    at most one per job to run, the cores split between them; on 2 cores two jobs of one
    thread each run 1.3-1.4x the agent-steps per second of one job of two threads)."""

    jobs: Optional[PosInt] = None


def grid_key(key: str) -> str:
    """The dotted config key of a grid entry: a key without a dot is a model key."""
    return key if "." in key else f"model.{key}"


class SweepSpec(_Strict):
    """A validated sweep file (see the module)."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
    base: Union[str, dict[str, Any]]
    set: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list_of(Any, min_length=1)] = Field(default_factory=dict)
    samples: PosInt = 1
    replicas_per_job: PosInt = DEFAULT_REPLICAS_PER_JOB
    seed: NonNegInt = 0
    max_agents_per_job: PosInt = DEFAULT_MAX_AGENTS_PER_JOB
    measure: MeasureOptions = Field(default_factory=MeasureOptions)
    local: LocalOptions = Field(default_factory=LocalOptions)
    slurm: SlurmOptions = Field(default_factory=SlurmOptions)
    scales: dict[str, dict[str, Any]] = Field(default_factory=dict)
    #: Where the file is (relative ``base`` paths are relative to it); not a key of the file.
    folder: Optional[str] = Field(default=None, exclude=True)

    @field_validator("grid")
    @classmethod
    def _grid_keys(cls, grid):
        lines, seen = [], {}
        for key in grid:
            full = grid_key(key)
            if full in seen:
                lines.append(f"grid.{key}: the same key as grid.{seen[full]}")
            seen[full] = key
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


def _problems(exc: ValidationError, prefix: str = "") -> list[str]:
    lines = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        for i, part in enumerate(msg.split("\n")):
            if part.startswith(("grid.", "set.")):
                lines.append(f"{prefix}{part}")
            elif err["type"] == "extra_forbidden":
                lines.append(f"{prefix}{where}: unknown key; allowed keys: "
                             f"{', '.join(k for k in SweepSpec.model_fields if k != 'folder')}")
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
    try:
        return SweepSpec(**data, folder=folder)
    except ValidationError as exc:
        raise ConfigError("\n".join(_problems(exc))) from None
