"""Run configuration: one YAML file describes a run, validated with pydantic v2.

Keys use the symbols of Eq. (1) of S. Ito and N. Uchida, "Emergence of a giant
rotating cluster of fish in three dimensions by local interactions", J. Phys.
Soc. Jpn. 91, 064806 (2022), arXiv:2106.05892, and of its gravity extension,
S. Ito and N. Uchida, "Effect of gravitational field on collective motion of
fish" (EPL): ``model.N_u``, ``model.lambda``, ``model.zeta``, ``model.r_e`` ...
Every section forbids unknown keys, and every mistake is reported as one
:class:`ConfigError` whose lines each name the dotted key, the bad value and
what is allowed, e.g.::

    model.N_u = 0: must be an integer >= 1 and <= 16 (the compiled maximum)
    model.foo: unknown key; allowed keys: N, N_u, lambda, zeta, ...

This module imports neither Taichi nor anything that does, so reading and
checking a config is cheap.

Ensembles. ``ensemble.replicas`` copies of the school run side by side, each
with its own seed. The control parameters ``N_u``, ``lambda`` and ``zeta`` may
be given per replica (``model.zeta: [0.1, 0.5]`` with ``ensemble.replicas: 2``)
or as a grid (``ensemble.grid: {zeta: [0.1, 0.5, 1.0]}``); the batch then holds
``replicas * prod(len(grid lists))`` replicas: the Cartesian product of the grid
in the order N_u, lambda, zeta (outermost first), each point repeated
``replicas`` times consecutively. A grid entry replaces the scalar model value
of that parameter. :meth:`RunConfig.replica_parameters` gives the per-replica
values and :meth:`RunConfig.replica_seeds` the per-replica seeds.
"""
from __future__ import annotations

import copy
import hashlib
import importlib.util
import itertools
import json
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
import yaml
from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, ValidationError,
                      model_serializer, model_validator)
from pydantic_core import PydanticCustomError

from .backend import ARCHES, PRECISIONS

try:
    from .kernels.limits import MAX_INTERACTION_CAPACITY
except ImportError:  # a source checkout on PYTHONPATH: kernels/ is not yet mapped into the package
    _spec = importlib.util.spec_from_file_location(
        "_taichi_school_kernel_limits", Path(__file__).resolve().parent.parent / "kernels" / "limits.py")
    _limits = importlib.util.module_from_spec(_spec)
    _spec.loader.exec_module(_limits)
    MAX_INTERACTION_CAPACITY = _limits.MAX_INTERACTION_CAPACITY

__all__ = [
    "ConfigError", "load_config", "list_shipped_configs", "shipped_config_text",
    "RunConfig", "ModelConfig", "BoxConfig", "IntegratorConfig", "InitialConfig",
    "EnsembleConfig", "BackendConfig", "OutputConfig", "RenderConfig", "AnalysisConfig",
    "MAX_INTERACTION_CAPACITY", "DEFAULT_T_END",
]

#: integrator.t_end when neither t_end nor steps is given (the paper's run length).
DEFAULT_T_END = 3000.0
#: Relative tolerance for "t_end (or an output interval) is a whole number of steps".
_STEP_RTOL = 1e-9
#: Control parameters that may vary per replica, as (YAML key, attribute of ModelConfig).
_CONTROL = (("N_u", "N_u"), ("lambda", "lambda_"), ("zeta", "zeta"))
_INITIAL_OPTIONS = {"sphere": ("radius", "centre", "heading", "density"), "random": (), "file": ("path",)}
#: Override keys whose string values are taken as they are (not parsed as YAML).
_STRING_KEYS = {"name", "initial.kind", "initial.path", "backend.arch", "backend.precision"}


# --------------------------------------------------------------------------- errors

class ConfigError(ValueError):
    """A config mistake. ``problems`` holds one line per mistake, each naming the
    dotted key, the bad value and what is allowed; ``source`` the file (or None)."""

    def __init__(self, problems, source: str | None = None):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        self.source = source
        super().__init__(self._format())

    def _format(self) -> str:
        where = f"{self.source}: " if self.source else ""
        if len(self.problems) == 1:
            return where + self.problems[0]
        return (f"{where}{len(self.problems)} problems in the config:\n"
                + "\n".join("  " + p for p in self.problems))


def _fail(lines):
    """Raise pydantic's custom error carrying complete, key-naming message lines."""
    if isinstance(lines, str):
        lines = [lines]
    raise PydanticCustomError("config", "{message}", {"message": "\n".join(lines)})


def _fmt(value: Any, limit: int = 80) -> str:
    """A short rendering of a user value for messages (YAML-like, strings quoted)."""
    if isinstance(value, str):
        text = repr(value)
    elif isinstance(value, bool) or value is None:
        text = {True: "true", False: "false", None: "null"}[value]
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(_fmt(v, limit) for v in value) + "]"
    elif isinstance(value, Mapping):
        text = "{" + ", ".join(f"{k}: {_fmt(v, limit)}" for k, v in value.items()) + "}"
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _dotted(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _section_class(loc) -> type[BaseModel] | None:
    """The model class that holds the key at ``loc`` (its last part)."""
    cls: type[BaseModel] = RunConfig
    for part in loc[:-1]:
        field = _fields_by_key(cls).get(part)
        if field is None:
            return None
        sub = _model_in(field.annotation)
        if sub is None:
            return None
        cls = sub
    return cls


def _model_in(annotation) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _fields_by_key(cls: type[BaseModel]) -> dict:
    return {(f.alias or name): f for name, f in cls.model_fields.items()}


def _allowed_keys(cls: type[BaseModel]) -> str:
    return ", ".join(_fields_by_key(cls))


def _problems(exc: ValidationError) -> list[str]:
    """One message line per pydantic error."""
    lines: list[str] = []
    for err in exc.errors():
        loc, kind, value = err["loc"], err["type"], err.get("input")
        key = _dotted(loc)
        ctx = err.get("ctx") or {}
        if kind == "value_error" and isinstance(ctx.get("error"), ConfigError):
            # RunConfig.__init__ (called by pydantic inside model_validate) already converted it
            lines.extend(ctx["error"].problems)
            continue
        if kind == "config":
            lines.extend(str(ctx["message"]).split("\n"))
            continue
        if kind == "extra_forbidden":
            cls = _section_class(loc)
            allowed = f"; allowed keys: {_allowed_keys(cls)}" if cls is not None else ""
            lines.append(f"{key}: unknown key{allowed}")
            continue
        if kind == "value_error":
            msg = str(ctx.get("error", err["msg"]))
        elif kind in ("model_type", "model_attributes_type", "dict_type"):
            msg = "must be a mapping of keys to values (a section)"
        elif kind == "literal_error":
            msg = f"must be one of {ctx.get('expected')}"
        elif kind == "string_type":
            msg = "must be a string"
        elif kind == "missing":
            msg = "is required"
        else:
            msg = err["msg"]
        lines.append(f"{key} = {_fmt(value)}: {msg}" if key else f"{_fmt(value)}: {msg}")
    return lines


# --------------------------------------------------------------------------- field types

def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _bounds_text(gt=None, ge=None, le=None, note="") -> str:
    parts = []
    if gt is not None:
        parts.append(f"> {gt:g}")
    if ge is not None:
        parts.append(f">= {ge:g}")
    if le is not None:
        parts.append(f"<= {le:g}")
    return (" " + " and ".join(parts) if parts else "") + (f" {note}" if note else "")


def _in_bounds(x, gt=None, ge=None, le=None) -> bool:
    return ((gt is None or x > gt) and (ge is None or x >= ge) and (le is None or x <= le))


def _as_int(v, ge=None, le=None):
    """int, or an integral float (``3e3``); None when v is not an integer in bounds."""
    if not _is_number(v):
        return None
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v) or not float(v).is_integer():
            return None
    v = int(v)
    return v if _in_bounds(v, ge=ge, le=le) else None


def _as_float(v, gt=None, ge=None, le=None):
    if not _is_number(v):
        return None
    v = float(v)
    return v if math.isfinite(v) and _in_bounds(v, gt=gt, ge=ge, le=le) else None


def _int_check(ge=None, le=None, note="", optional=False):
    what = "an integer" + _bounds_text(ge=ge, le=le, note=note) + (" or null" if optional else "")

    def check(v):
        if v is None and optional:
            return None
        out = _as_int(v, ge, le)
        if out is None:
            raise ValueError(f"must be {what}")
        return out
    return check


def _float_check(gt=None, ge=None, le=None, optional=False):
    what = "a number" + _bounds_text(gt=gt, ge=ge, le=le) + (" or null" if optional else "")

    def check(v):
        if v is None and optional:
            return None
        out = _as_float(v, gt, ge, le)
        if out is None:
            raise ValueError(f"must be {what}")
        return out
    return check


def _scalar_or_list(scalar_check, what):
    """A control parameter: one value for all replicas, or a non-empty list (one per replica)."""
    def check(v):
        if isinstance(v, (list, tuple)):
            if not v:
                raise ValueError(f"must be {what} or a non-empty list of them (one per replica)")
            try:
                return [scalar_check(x) for x in v]
            except ValueError:
                raise ValueError(f"must be {what} or a list of them (one per replica)") from None
        try:
            return scalar_check(v)
        except ValueError:
            raise ValueError(f"must be {what} or a list of them (one per replica)") from None
    return check


def _vector_check(n, *, element="number", positive=False, integer=False, nonzero=False,
                  optional=False, ge=None):
    what = f"a list of {n} {element}s" + (" > 0" if positive else "") + (
        f" >= {ge}" if ge is not None else "") + (", not all zero" if nonzero else "") + (
        " or null" if optional else "")

    def check(v):
        if v is None and optional:
            return None
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ValueError(f"must be {what}")
        if integer:
            out = [_as_int(x, ge=1 if positive else ge) for x in v]
        else:
            out = [_as_float(x, gt=0 if positive else None) for x in v]
        if any(x is None for x in out) or (nonzero and not any(out)):
            raise ValueError(f"must be {what}")
        return out
    return check


def _choice_check(choices):
    allowed = ", ".join(repr(c) for c in choices)

    def check(v):
        if v not in choices or not isinstance(v, str):
            raise ValueError(f"must be one of {allowed}")
        return v
    return check


def _float_list_check(ge=None):
    what = "a list of numbers" + _bounds_text(ge=ge)

    def check(v):
        if not isinstance(v, (list, tuple)):
            raise ValueError(f"must be {what}")
        out = [_as_float(x, ge=ge) for x in v]
        if any(x is None for x in out):
            raise ValueError(f"must be {what}")
        return out
    return check


def _name_check(v):
    if v is None:
        return None
    if not isinstance(v, str) or not v.strip() or v in (".", "..") or "/" in v or "\\" in v:
        raise ValueError("must be a non-empty string without '/' or '\\' (it names the run folder)")
    return v


def _path_check(v):
    if v is None:
        return None
    if isinstance(v, os.PathLike):
        v = os.fspath(v)
    if not isinstance(v, str) or not v:
        raise ValueError("must be a path (a string) or null")
    return v


PosFloat = Annotated[float, BeforeValidator(_float_check(gt=0))]
NonNegFloat = Annotated[float, BeforeValidator(_float_check(ge=0))]
OptPosFloat = Annotated[Optional[float], BeforeValidator(_float_check(gt=0, optional=True))]
PosInt = Annotated[int, BeforeValidator(_int_check(ge=1))]
NonNegInt = Annotated[int, BeforeValidator(_int_check(ge=0))]
OptPosInt = Annotated[Optional[int], BeforeValidator(_int_check(ge=1, optional=True))]
OptNonNegInt = Annotated[Optional[int], BeforeValidator(_int_check(ge=0, optional=True))]
_NU_WHAT = f"an integer >= 1 and <= {MAX_INTERACTION_CAPACITY} (the compiled maximum)"
_nu_scalar = _int_check(ge=1, le=MAX_INTERACTION_CAPACITY, note="(the compiled maximum)")
NuValue = Annotated[Union[int, list[int]], BeforeValidator(_scalar_or_list(_nu_scalar, _NU_WHAT))]
ControlFloat = Annotated[Union[float, list[float]],
                         BeforeValidator(_scalar_or_list(_float_check(ge=0), "a number >= 0"))]
Vec3Pos = Annotated[list[float], BeforeValidator(_vector_check(3, positive=True))]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- sections

class ModelConfig(_Section):
    """Parameters of Eq. (1) (lengths in r_e, time in tau0); defaults are the paper's."""

    N: PosInt = 3000
    N_u: NuValue = 3
    lambda_: ControlFloat = Field(9.0, alias="lambda")
    zeta: ControlFloat = 0.5
    r_e: PosFloat = 1.0
    r_b: PosFloat = 2.0 / 3.0
    r_a: PosFloat = 5.0
    v0: PosFloat = 1.0
    v_r: PosFloat = 1.0
    v_a: PosFloat = 5.0
    tau: PosFloat = 0.1
    tau0: PosFloat = 1.0

    @model_validator(mode="after")
    def _lengths(self):
        lines = []
        if self.r_b > self.r_e:
            lines.append(f"model.r_b = {self.r_b:g} must be <= model.r_e = {self.r_e:g}")
        if self.r_e >= self.r_a:
            lines.append(f"model.r_e = {self.r_e:g} must be < model.r_a = {self.r_a:g}")
        if lines:
            _fail(lines)
        return self


class BoxConfig(_Section):
    """Periodic box lengths (L_x, L_y, L_z)."""

    L: Vec3Pos = Field(default_factory=lambda: [40.0, 40.0, 50.0])


class IntegratorConfig(_Section):
    """Classical RK4 with step ``dt``, for ``t_end`` time units or ``steps`` steps
    (at most one of them; neither means t_end = 3000)."""

    dt: PosFloat = 0.005
    t_end: OptPosFloat = None
    steps: OptNonNegInt = None

    @model_validator(mode="before")
    @classmethod
    def _default_length(cls, data):
        if isinstance(data, Mapping) and data.get("t_end") is None and data.get("steps") is None:
            data = {**data, "t_end": DEFAULT_T_END}
        return data

    @model_validator(mode="after")
    def _one_length(self):
        if self.t_end is not None and self.steps is not None:
            _fail(f"integrator.t_end = {self.t_end:g} and integrator.steps = {self.steps} are both set: "
                  "give only one of them")
        if self.t_end is not None:
            n = self.t_end / self.dt
            if abs(n - round(n)) > _STEP_RTOL * max(1.0, n) or round(n) < 1:
                _fail(f"integrator.t_end = {self.t_end:g}: must be a whole number (>= 1) of steps of "
                      f"integrator.dt = {self.dt:g} (t_end/dt = {n:.10g})")
        return self

    @property
    def n_steps(self) -> int:
        """Number of RK4 steps of the run: ``steps``, or ``round(t_end/dt)``."""
        return self.steps if self.steps is not None else int(round(self.t_end / self.dt))

    @property
    def duration(self) -> float:
        """Simulated time of the run, ``n_steps * dt``."""
        return self.n_steps * self.dt


class InitialConfig(_Section):
    """Initial condition (docs/model.md §4): ``sphere`` (uniform in a ball, all moving along
    ``heading`` at speed v0), ``random`` (uniform in the box, random directions) or
    ``file`` (positions and velocities, optionally attraction and timer, from an .npz
    state file such as a ``checkpoint.npz``).

    ``path`` is used as given: a relative path is relative to the current directory.
    """

    kind: Annotated[Literal["sphere", "random", "file"],
                    BeforeValidator(_choice_check(("sphere", "random", "file")))] = "sphere"
    radius: OptPosFloat = None
    centre: Annotated[Optional[list[float]], BeforeValidator(_vector_check(3, optional=True))] = None
    heading: Annotated[list[float], BeforeValidator(_vector_check(3, nonzero=True))] = Field(
        default_factory=lambda: [1.0, 0.0, 0.0])
    density: PosFloat = 1.0
    path: Annotated[Optional[str], BeforeValidator(_path_check)] = None

    @model_validator(mode="before")
    @classmethod
    def _options_of_kind(cls, data):
        if not isinstance(data, Mapping):
            return data
        kind = data.get("kind", "sphere")
        if kind not in _INITIAL_OPTIONS:
            return data
        lines = []
        for other, options in _INITIAL_OPTIONS.items():
            for opt in options:
                if other != kind and data.get(opt) is not None:
                    lines.append(f"initial.{opt}: only used with initial.kind = {other!r} "
                                 f"(here initial.kind = {kind!r}); remove it")
        if lines:
            _fail(lines)
        return data

    @model_validator(mode="after")
    def _file(self):
        if self.kind == "file":
            if self.path is None:
                _fail("initial.path: required when initial.kind = 'file' (an .npz file with a "
                      "'positions' array)")
            if not Path(self.path).expanduser().is_file():
                _fail(f"initial.path = {self.path!r}: no such file")
        return self

    @model_serializer(mode="wrap")
    def _only_this_kind(self, handler):
        data = handler(self)
        keep = ("kind",) + _INITIAL_OPTIONS[self.kind]
        return {k: v for k, v in data.items() if k in keep}

    def sphere_radius(self, N: int, r_e: float = 1.0) -> float:
        """Radius of the initial sphere: ``radius``, or when that is None the radius
        that holds N agents at ``density`` agents per r_e^3,
        ``(3 N / (4 pi density))**(1/3) * r_e``."""
        if self.radius is not None:
            return float(self.radius)
        return float((3.0 * N / (4.0 * math.pi * self.density)) ** (1.0 / 3.0) * r_e)

    def sphere_centre(self, L) -> list[float]:
        """Centre of the initial sphere: ``centre``, or the box centre ``L/2``."""
        return list(self.centre) if self.centre is not None else [float(x) / 2.0 for x in L]

    def heading_unit(self) -> list[float]:
        """``heading`` normalised to unit length."""
        norm = math.sqrt(sum(x * x for x in self.heading))
        return [x / norm for x in self.heading]


def _grid_check(v):
    if v is None:
        return None
    allowed = ", ".join(k for k, _ in _CONTROL)
    if not isinstance(v, Mapping):
        _fail(f"ensemble.grid = {_fmt(v)}: must be a mapping with any of the keys {allowed}, "
              "each a non-empty list of values")
    lines, out = [], {}
    for key in v:
        if key not in dict(_CONTROL):
            lines.append(f"ensemble.grid.{key}: unknown key; allowed keys: {allowed}")
    for key, _ in _CONTROL:
        if key not in v:
            continue
        values = v[key]
        if key == "N_u":
            what, conv = f"integers >= 1 and <= {MAX_INTERACTION_CAPACITY}", \
                lambda x: _as_int(x, ge=1, le=MAX_INTERACTION_CAPACITY)
        else:
            what, conv = "numbers >= 0", lambda x: _as_float(x, ge=0)
        items = [conv(x) for x in values] if isinstance(values, (list, tuple)) else [None]
        if not items or any(x is None for x in items):
            lines.append(f"ensemble.grid.{key} = {_fmt(values)}: must be a non-empty list of {what}")
        else:
            out[key] = items
    if lines:
        _fail(lines)
    return out or None


class EnsembleConfig(_Section):
    """``replicas`` per grid point, the base ``seed`` and an optional ``grid`` of
    control parameters (keys N_u, lambda, zeta, each a non-empty list)."""

    replicas: PosInt = 1
    seed: NonNegInt = 0
    grid: Annotated[Optional[dict[str, list[Union[int, float]]]], BeforeValidator(_grid_check)] = None


class BackendConfig(_Section):
    """Taichi backend: ``arch``, ``precision`` (f64 default) and CPU ``threads``."""

    arch: Annotated[Literal["cpu", "cuda", "vulkan", "metal"], BeforeValidator(_choice_check(ARCHES))] = "cpu"
    precision: Annotated[Literal["f64", "f32"], BeforeValidator(_choice_check(PRECISIONS))] = "f64"
    threads: OptPosInt = None


class OutputConfig(_Section):
    """What ``taichi-school run`` records: observables every ``observe_every`` and
    trajectory frames every ``trajectory_every`` time units (None: no trajectory),
    a checkpoint every ``checkpoint_every`` wall-clock seconds, clusters linked
    within ``cluster_link_distance`` (None: model.r_a)."""

    observe_every: PosFloat = 1.0
    trajectory_every: OptPosFloat = 10.0
    checkpoint_every: PosFloat = 300.0
    cluster_link_distance: OptPosFloat = None


def _render_replicas_check(v):
    what = "'first', 'all' or a non-empty list of replica indices (integers >= 0)"
    if isinstance(v, str):
        if v in ("first", "all"):
            return v
        raise ValueError(f"must be {what}")
    if isinstance(v, (list, tuple)) and v:
        out = [_as_int(x, ge=0) for x in v]
        if all(x is not None for x in out):
            return sorted(set(out))
    raise ValueError(f"must be {what}")


class RenderConfig(_Section):
    """Pictures and movies: a frame every ``every`` time units (None: no movie),
    ``size`` [width, height] pixels, ``fps``, encoder ``quality`` 1..10 and
    single snapshots at ``snapshot_times``; ``replicas``: which replicas are drawn
    ("first": replica 0 only, the default; "all"; or a list of indices), see
    :mod:`taichi_school.pictures` for the file names."""

    every: OptPosFloat = None
    size: Annotated[list[int], BeforeValidator(_vector_check(2, element="integer", integer=True,
                                                             positive=True))] = Field(
        default_factory=lambda: [1280, 720])
    fps: PosInt = 30
    quality: Annotated[int, BeforeValidator(_int_check(ge=1, le=10))] = 7
    snapshot_times: Annotated[list[float], BeforeValidator(_float_list_check(ge=0))] = Field(
        default_factory=list)
    replicas: Annotated[Union[Literal["first", "all"], list[int]],
                        BeforeValidator(_render_replicas_check)] = "first"


def _bins_check(v):
    what = "an integer >= 1 or a list of 2 integers >= 1 ([n_x, n_z])"
    if isinstance(v, (list, tuple)):
        out = [_as_int(x, ge=1) for x in v]
        if len(out) != 2 or any(x is None for x in out):
            raise ValueError(f"must be {what}")
        return out
    out = _as_int(v, ge=1)
    if out is None:
        raise ValueError(f"must be {what}")
    return [out, out]


def _range_check(v):
    what = "a list [low, high] of 2 numbers with low < high"
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"must be {what}")
    out = [_as_float(x) for x in v]
    if any(x is None for x in out) or not out[0] < out[1]:
        raise ValueError(f"must be {what}")
    return out


def _per_level_check(v):
    out = _as_int(v, ge=4)
    if out is None or out % 2:
        raise ValueError("must be an even integer >= 4 (values kept per level of the multiple-tau "
                         "correlator, block factor 2)")
    return out


class AnalysisConfig(_Section):
    """Measurements made during the run (:mod:`taichi_school.analysis.online`), into
    ``analysis.h5`` of the run folder; every one is off (None) by default.

    - ``msd_every``: time between two samples of c_z (cluster-relative heights) fed to the
      multiple-tau correlator of the vertical MSD (a multiple of integrator.dt; lags from
      ``msd_every`` up to the run length); ``msd_per_level`` values per level (even, >= 4)
      and ``msd_levels`` levels (None: as many as the run needs).
    - ``density_every``: time between two snapshots added to the cross-section density map
      f(x_P, z) on ``density_bins`` ([n_x, n_z] or one n for both) over ``density_x_range``
      and ``density_z_range`` (r_e, relative to the centre of mass).
    - ``swirl_every``: time between two records of the agents' mean swirl weight
      w = |v_phi|/sqrt(v_r^2 + v_phi^2) about the vortex axis (rotating-cylinder theory).
    - ``start``: the MSD correlator and the density map take samples from t >= start only
      (e.g. 2500 for the paper's origins t0 >= 2500); the swirl series is recorded throughout.

    A section equal to these defaults is left out of :meth:`RunConfig.to_dict` (and so of
    the hash), so configs that do not use it keep their run folders.
    """

    start: NonNegFloat = 0.0
    msd_every: OptPosFloat = None
    msd_levels: OptPosInt = None
    msd_per_level: Annotated[int, BeforeValidator(_per_level_check)] = 16
    density_every: OptPosFloat = None
    density_bins: Annotated[list[int], BeforeValidator(_bins_check)] = Field(
        default_factory=lambda: [60, 60])
    density_x_range: Annotated[list[float], BeforeValidator(_range_check)] = Field(
        default_factory=lambda: [-15.0, 15.0])
    density_z_range: Annotated[list[float], BeforeValidator(_range_check)] = Field(
        default_factory=lambda: [-15.0, 15.0])
    swirl_every: OptPosFloat = None

    @property
    def enabled(self) -> bool:
        """Whether any online measurement is switched on."""
        return any(x is not None for x in (self.msd_every, self.density_every, self.swirl_every))


def _multiple_of_dt(x: float, dt: float) -> bool:
    k = x / dt
    return round(k) >= 1 and abs(k - round(k)) <= _STEP_RTOL * max(1.0, k)


class RunConfig(_Section):
    """A whole run. Build it with :func:`load_config`; it is immutable (use
    :meth:`with_overrides` for a changed copy)."""

    name: Annotated[Optional[str], BeforeValidator(_name_check)] = None
    model: ModelConfig = Field(default_factory=ModelConfig)
    box: BoxConfig = Field(default_factory=BoxConfig)
    integrator: IntegratorConfig = Field(default_factory=IntegratorConfig)
    initial: InitialConfig = Field(default_factory=InitialConfig)
    ensemble: EnsembleConfig = Field(default_factory=EnsembleConfig)
    backend: BackendConfig = Field(default_factory=BackendConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    render: RenderConfig = Field(default_factory=RenderConfig)
    analysis: AnalysisConfig = Field(default_factory=AnalysisConfig)

    @model_serializer(mode="wrap")
    def _omit_default_analysis(self, handler):
        # The analysis section (added after the first runs) is written only when it differs
        # from its defaults, so the canonical JSON and hash of other configs are unchanged.
        data = handler(self)
        if isinstance(data, dict) and self.analysis == AnalysisConfig():
            data.pop("analysis", None)
        # likewise render.replicas (added later) at its default
        if isinstance(data, dict) and isinstance(data.get("render"), dict) \
                and self.render.replicas == "first":
            data["render"].pop("replicas", None)
        return data

    def __init__(self, **data):
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise ConfigError(_problems(exc)) from None

    @classmethod
    def model_validate(cls, obj, *args, **kwargs):
        try:
            return super().model_validate(obj, *args, **kwargs)
        except ValidationError as exc:
            raise ConfigError(_problems(exc)) from None

    # ---------------------------------------------------------------- cross-section checks
    @model_validator(mode="after")
    def _consistent(self):
        lines: list[str] = []
        m, L, dt = self.model, self.box.L, self.integrator.dt
        Ls = _fmt(L)
        if any(x < 3.0 * m.r_e for x in L):
            lines.append(f"box.L = {Ls}: must hold at least 3 cells of size model.r_e = {m.r_e:g} "
                         f"along every axis (each length >= {3.0 * m.r_e:g})")
        if m.r_a > min(L) / 2.0:
            lines.append(f"box.L = {Ls}: min(box.L)/2 = {min(L) / 2.0:g} must be >= model.r_a = "
                         f"{m.r_a:g} (minimum-image convention)")

        grid = self.ensemble.grid or {}
        R = self.ensemble.replicas
        for key, attr in _CONTROL:
            value = getattr(m, attr)
            if isinstance(value, list):
                if key in grid:
                    lines.append(f"model.{key} = {_fmt(value)}: a per-replica list cannot be combined "
                                 f"with ensemble.grid.{key}; give one or the other")
                elif len(value) != R:
                    lines.append(f"model.{key} = {_fmt(value)}: a per-replica list needs one value per "
                                 f"replica (ensemble.replicas = {R}), got {len(value)}")

        ini = self.initial
        if ini.kind == "sphere":
            radius = ini.sphere_radius(m.N, m.r_e)
            if 2.0 * radius > min(L):
                how = "initial.radius" if ini.radius is not None else \
                    f"the sphere for model.N = {m.N} at initial.density = {ini.density:g}"
                lines.append(f"{how}: radius {radius:.4g} does not fit in box.L = {Ls} "
                             f"(needs 2 * radius <= min(box.L) = {min(L):g})")
        elif ini.kind == "file" and not lines:
            lines.extend(self._check_state_file())

        out = self.output
        for key, value in (("output.observe_every", out.observe_every),
                           ("output.trajectory_every", out.trajectory_every),
                           ("render.every", self.render.every),
                           ("analysis.msd_every", self.analysis.msd_every),
                           ("analysis.density_every", self.analysis.density_every),
                           ("analysis.swirl_every", self.analysis.swirl_every)):
            if value is not None and not _multiple_of_dt(value, dt):
                lines.append(f"{key} = {value:g}: must be a positive multiple of integrator.dt = {dt:g}")
        reps = self.render.replicas
        if isinstance(reps, list) and max(reps) >= self.n_replicas:
            lines.append(f"render.replicas = {_fmt(reps)}: replica indices must be < the number of "
                         f"replicas ({self.n_replicas})")
        duration = self.integrator.duration
        late = [t for t in self.render.snapshot_times if t > duration * (1 + _STEP_RTOL)]
        if late:
            lines.append(f"render.snapshot_times = {_fmt(self.render.snapshot_times)}: times must lie in "
                         f"[0, {duration:g}] (the run's length)")
        if lines:
            _fail(lines)
        return self

    def _check_state_file(self) -> list[str]:
        path, N, R = self.initial.path, self.model.N, self.n_replicas
        want = f"({N}, 3) or ({R}, {N}, 3) (model.N = {N}, {R} replica{'s' if R != 1 else ''})"
        try:
            data = np.load(Path(path).expanduser(), allow_pickle=False)
        except Exception as exc:  # noqa: BLE001 - any unreadable file is a config mistake
            return [f"initial.path = {path!r}: cannot be read as an .npz file ({exc})"]
        if not isinstance(data, np.lib.npyio.NpzFile):
            return [f"initial.path = {path!r}: must be an .npz file with a 'positions' array"]
        with data:
            if "positions" not in data.files:
                return [f"initial.path = {path!r}: has no 'positions' array (it holds: "
                        f"{', '.join(data.files) or 'nothing'})"]
            if "velocities" not in data.files:
                return [f"initial.path = {path!r}: has no 'velocities' array (a state file needs "
                        f"positions and velocities; it holds: {', '.join(data.files)})"]
            lines = []
            for key in ("positions", "velocities"):
                shape = tuple(data[key].shape)
                if shape not in ((N, 3), (R, N, 3)):
                    lines.append(f"initial.path = {path!r}: its {key} array has shape {shape}, "
                                 f"the config needs {want}")
            return lines

    # ---------------------------------------------------------------- ensembles
    @property
    def n_replicas(self) -> int:
        """Total replicas in the batch: ``ensemble.replicas * prod(len(grid lists))``."""
        n = self.ensemble.replicas
        for values in (self.ensemble.grid or {}).values():
            n *= len(values)
        return n

    def replica_parameters(self) -> dict[str, np.ndarray]:
        """Control parameters of every replica, arrays of shape (n_replicas,):
        ``"N_u"`` int32, ``"lambda"`` and ``"zeta"`` float64. Replica r belongs to
        grid point ``r // ensemble.replicas`` (Cartesian product in the order
        N_u, lambda, zeta, outermost first) and takes entry ``r % ensemble.replicas``
        of a per-replica list."""
        grid = self.ensemble.grid or {}
        R = self.ensemble.replicas
        axes = [grid.get(key, [None]) for key, _ in _CONTROL]
        out: dict[str, list] = {key: [] for key, _ in _CONTROL}
        for point in itertools.product(*axes):
            for k in range(R):
                for (key, attr), g in zip(_CONTROL, point):
                    if g is None:
                        v = getattr(self.model, attr)
                        g = v[k] if isinstance(v, list) else v
                    out[key].append(g)
        return {"N_u": np.asarray(out["N_u"], dtype=np.int32),
                "lambda": np.asarray(out["lambda"], dtype=np.float64),
                "zeta": np.asarray(out["zeta"], dtype=np.float64)}

    def replica_seeds(self) -> list[int]:
        """One 32-bit seed per replica: replica r uses
        ``int(np.random.SeedSequence([ensemble.seed, r]).generate_state(1)[0])``,
        so a replica's seed depends only on the base seed and its index r (e.g.
        ``np.random.default_rng(seeds[r])`` draws its random initial state)."""
        s = self.ensemble.seed
        return [int(np.random.SeedSequence([s, r]).generate_state(1)[0]) for r in range(self.n_replicas)]

    # ---------------------------------------------------------------- output helpers
    @property
    def observe_stride(self) -> int:
        """Steps between two observable records (``output.observe_every / dt``)."""
        return int(round(self.output.observe_every / self.integrator.dt))

    @property
    def trajectory_stride(self) -> int | None:
        """Steps between two trajectory frames, or None when no trajectory is written."""
        t = self.output.trajectory_every
        return None if t is None else int(round(t / self.integrator.dt))

    @property
    def render_stride(self) -> int | None:
        """Steps between two movie frames, or None when no movie is made."""
        t = self.render.every
        return None if t is None else int(round(t / self.integrator.dt))

    @property
    def render_replicas(self) -> list[int]:
        """The replicas that pictures are made of (``render.replicas`` as indices)."""
        reps = self.render.replicas
        if reps == "first":
            return [0]
        if reps == "all":
            return list(range(self.n_replicas))
        return list(reps)

    def analysis_stride(self, key: str) -> int | None:
        """Steps between two online samples of ``analysis.<key>`` ("msd_every",
        "density_every" or "swirl_every"), or None when it is off."""
        t = getattr(self.analysis, key)
        return None if t is None else int(round(t / self.integrator.dt))

    @property
    def cluster_link_distance(self) -> float:
        """Link distance for cluster counting: ``output.cluster_link_distance`` or model.r_a."""
        d = self.output.cluster_link_distance
        return self.model.r_a if d is None else d

    # ---------------------------------------------------------------- serialisation
    def to_dict(self) -> dict:
        """Plain dict by YAML key (``lambda``, not ``lambda_``); ``load_config`` of it
        gives an equal config."""
        return self.model_dump(by_alias=True, mode="json")

    def canonical_json(self) -> str:
        """The resolved config as JSON with sorted keys and no whitespace."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                          allow_nan=False)

    def hash8(self) -> str:
        """First 8 hex digits of the SHA-256 of :meth:`canonical_json` (name included)."""
        return hashlib.sha256(self.canonical_json().encode("utf-8")).hexdigest()[:8]

    def to_yaml(self) -> str:
        """The resolved config as YAML (sections in their usual order)."""
        return yaml.dump(self.to_dict(), Dumper=_Dumper, sort_keys=False, allow_unicode=True)

    def with_overrides(self, overrides: Mapping[str, Any]) -> "RunConfig":
        """A validated copy with dotted-key overrides applied (see :func:`load_config`)."""
        return load_config(self.to_dict(), overrides)


# --------------------------------------------------------------------------- YAML

class _Loader(yaml.SafeLoader):
    """yaml.SafeLoader that reads ``1e-4`` as a float (YAML 1.2; PyYAML's 1.1 rules
    need a dot) and refuses duplicate keys."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+
                   |[-+]?\.[0-9_]+[eE][-+]?[0-9]+)$""", re.X),
    list("-+0123456789."))


def _construct_mapping(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _yaml_load(text: str, source: str | None = None):
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ConfigError(f"not valid YAML: {exc}".replace("\n", " "), source) from None


class _Dumper(yaml.SafeDumper):
    """Block-style sections with short flow-style lists (``L: [40.0, 40.0, 50.0]``)."""


_Dumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True))


# --------------------------------------------------------------------------- shipped configs

def _configs_root():
    """The shipped configs: package ``taichi_school.configs`` (installed), or the
    top-level ``configs/`` folder of a source checkout."""
    import importlib.resources as resources
    try:
        return resources.files("taichi_school.configs")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "configs"


def list_shipped_configs() -> list[str]:
    """Names of the configs shipped in the package, e.g. ``["paper/nu1_lambda9_zeta0.1",
    ..., "quickstart"]``; each is accepted by :func:`load_config` in place of a path."""
    names = []

    def walk(node, prefix):
        for child in node.iterdir():
            if child.is_dir():
                if not child.name.startswith(("_", ".")):
                    walk(child, prefix + child.name + "/")
            elif child.name.endswith(".yaml"):
                names.append(prefix + child.name[: -len(".yaml")])
    root = _configs_root()
    if root.is_dir():
        walk(root, "")
    return sorted(names)


def _shipped_node(name: str):
    stem = name[: -len(".yaml")] if name.endswith(".yaml") else name
    if stem not in list_shipped_configs():
        return None
    return _join_yaml(stem)


def _join_yaml(stem: str):
    node = _configs_root()
    parts = stem.split("/")
    for part in parts[:-1]:
        node = node / part
    return node / (parts[-1] + ".yaml")


def shipped_config_text(name: str) -> str:
    """The YAML text of a shipped config (``"quickstart"``, ``"paper/..."``)."""
    node = _shipped_node(name)
    if node is None:
        raise ConfigError(f"no shipped config named {name!r}; shipped configs: "
                          + ", ".join(list_shipped_configs()))
    return node.read_text(encoding="utf-8")


# --------------------------------------------------------------------------- loading

def _read_source(source) -> tuple[dict, str, str | None]:
    """(data, default name, source label) for a path, shipped name or mapping."""
    if isinstance(source, RunConfig):
        return source.to_dict(), source.name or "config", None
    if isinstance(source, Mapping):
        return copy.deepcopy(dict(source)), "config", None
    if not isinstance(source, (str, os.PathLike)):
        raise ConfigError(f"config source {source!r}: must be a path to a YAML file, the name of a "
                          "shipped config or a dict")
    path = Path(source).expanduser()
    if path.is_file():
        label, stem = str(source), path.stem
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read {label}: {exc}") from None
    else:
        node = _shipped_node(os.fspath(source))
        if node is None:
            raise ConfigError(f"no such config file: {os.fspath(source)!r} (and no shipped config of that "
                              f"name); shipped configs: {', '.join(list_shipped_configs())}")
        label = f"shipped config {os.fspath(source)!r}"
        stem = Path(node.name).stem
        text = node.read_text(encoding="utf-8")
    data = _yaml_load(text, label)
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"the file must hold a mapping of sections (model, box, ...), not {_fmt(data)}",
                          label)
    return dict(data), stem, label


def _override_target(parts: list[str]) -> str | None:
    """None if the dotted key names a config key, else the error text."""
    cls: type[BaseModel] | None = RunConfig
    for i, part in enumerate(parts):
        where = ".".join(parts[:i])
        if cls is None:
            if where == "ensemble.grid" and i == len(parts) - 1:
                if part in dict(_CONTROL):
                    return None
                return f"unknown key; allowed keys: {', '.join(k for k, _ in _CONTROL)}"
            return f"{where} is a value, not a section"
        fields = _fields_by_key(cls)
        if part not in fields:
            return f"unknown key; allowed keys{' in ' + where if where else ''}: {', '.join(fields)}"
        cls = _model_in(fields[part].annotation)
    return None


def _parse_override_value(key: str, value):
    if isinstance(value, str) and key not in _STRING_KEYS:
        try:
            return yaml.load(value, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
        except yaml.YAMLError as exc:
            raise ConfigError(f"override {key} = {value!r}: not a valid YAML value "
                              f"({str(exc).splitlines()[0]})") from None
    return value


def _flatten_into(out: dict, key: str, value) -> None:
    """A mapping given for a whole section merges into it key by key."""
    cls: type[BaseModel] | None = RunConfig
    for part in key.split("."):
        field = _fields_by_key(cls).get(part) if cls is not None else None
        cls = _model_in(field.annotation) if field is not None else None
    if cls is not None and isinstance(value, Mapping):
        fields = _fields_by_key(cls)
        for sub, v in value.items():
            if sub not in fields:
                raise ConfigError(f"override {key}.{sub}: unknown key; allowed keys in {key}: "
                                  f"{', '.join(fields)}")
            _flatten_into(out, f"{key}.{sub}", v)
    else:
        out[key] = value


def _apply_overrides(data: dict, overrides: Mapping[str, Any]) -> dict:
    lines = []
    parsed = {}
    for key, value in overrides.items():
        if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
            lines.append(f"override {key!r}: must be a dotted key such as 'model.zeta'")
            continue
        problem = _override_target(key.split("."))
        if problem:
            lines.append(f"override {key}: {problem}")
            continue
        _flatten_into(parsed, key, _parse_override_value(key, value))
    if lines:
        raise ConfigError(lines)

    # An override replaces whatever in the base sets the same quantity:
    # integrator.steps drops a base t_end (and vice versa), initial.kind drops the
    # base's options of another kind, model.<X> drops a base ensemble.grid.<X>.
    def base_section(name):
        sec = data.get(name)
        return sec if isinstance(sec, dict) else None

    integ = base_section("integrator")
    for mine, other in (("steps", "t_end"), ("t_end", "steps")):
        if integ is not None and parsed.get(f"integrator.{mine}") is not None \
                and f"integrator.{other}" not in parsed:
            integ.pop(other, None)
    init = base_section("initial")
    if init is not None and "initial.kind" in parsed and parsed["initial.kind"] in _INITIAL_OPTIONS:
        keep = _INITIAL_OPTIONS[parsed["initial.kind"]]
        for opt in [o for opts in _INITIAL_OPTIONS.values() for o in opts]:
            if opt not in keep and f"initial.{opt}" not in parsed:
                init.pop(opt, None)
    ens = base_section("ensemble")
    if ens is not None and isinstance(ens.get("grid"), dict):
        for key, _ in _CONTROL:
            if f"model.{key}" in parsed and f"ensemble.grid.{key}" not in parsed:
                ens["grid"].pop(key, None)

    for key, value in parsed.items():
        parts = key.split(".")
        node = data
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
    return data


def load_config(source, overrides: Mapping[str, Any] | None = None) -> RunConfig:
    """Read, override and validate a run config.

    ``source``: a path to a YAML file (str or Path), the name of a shipped config
    (``"quickstart"``, ``"paper/nu3_lambda9_zeta0.5"``, with or without ``.yaml``,
    see :func:`list_shipped_configs`), a dict of sections, or a RunConfig. An
    existing file wins over a shipped name. ``name`` defaults to the file stem
    (``"config"`` for a dict).

    ``overrides``: dotted keys to values, e.g. ``{"model.zeta": 0.5, "box.L": [40, 40, 50]}``;
    a string value is parsed as YAML (``"0.5"`` -> 0.5, ``"[1,2]"`` -> [1, 2]), as
    from the command line's ``--set key=value``. An override replaces whatever in
    the base sets the same quantity: ``integrator.steps`` drops the base's
    ``t_end`` (and vice versa), ``initial.kind`` drops options of the base's
    other kind, ``model.zeta`` drops a base ``ensemble.grid.zeta`` (same for
    N_u, lambda).

    Raises :class:`ConfigError` for every mistake, one line each.
    """
    data, default_name, label = _read_source(source)
    if overrides:
        data = _apply_overrides(data, overrides)
    if data.get("name") is None:
        data["name"] = default_name
    try:
        return RunConfig.model_validate(data)
    except ConfigError as exc:
        raise ConfigError(exc.problems, label) from None
