"""The run config's schema: :class:`RunConfig` and its sections, pydantic v2 models.

Keys use the symbols of Eq. (1) of S. Ito and N. Uchida, "Emergence of a giant
rotating cluster of fish in three dimensions by local interactions", J. Phys.
Soc. Jpn. 91, 064806 (2022), arXiv:2106.05892, and of its gravity extension,
S. Ito and N. Uchida, "Effect of gravitational field on collective motion of
fish" (EPL): ``model.N_u``, ``model.lambda``, ``model.zeta``, ``model.r_e`` ...

Constraints are declared the pydantic way (``Field(gt=0)``, list lengths,
``Literal`` choices, ``Optional``); :mod:`.messages` words them. Validators
remain only for what pydantic cannot declare: rules that tie fields together
(``r_b <= r_e < r_a``, ``tau`` and intervals whole multiples of ``dt``, the box and
the initial sphere, per-replica lists and the grid), a few rules on one value
(a heading not all zero, ``low < high``, a run name) and the state file of
``initial.kind: file``. Every section forbids unknown keys and is frozen. The
value types (YAML numbers, lists, single-value rules) are those of :mod:`.fields`.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

import numpy as np
import yaml
from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError,
                      model_serializer, model_validator)

from ..errors import ConfigError
from ..kernels.limits import MAX_INTERACTION_CAPACITY
from ..render.presets import DEFAULT_CAMERA, check_run_camera
from . import ensemble
from . import identity as run_identity
from .ensemble import PerReplica
from .fields import (FilePath, NonNegFloat, NonNegInt, PosFloat, PosInt, Range, RunName, Vector3,
                     attraction_period_problems, expected, integer, list_of, note, rule, state_file_problems)
from .messages import fail, format_value, problem_lines

__all__ = ["RunConfig", "ModelConfig", "BoxConfig", "IntegratorConfig", "InitialConfig", "EnsembleConfig",
           "BackendConfig", "OutputConfig", "RenderConfig", "AnalysisConfig", "ARCHES", "PRECISIONS",
           "MAX_INTERACTION_CAPACITY", "DEFAULT_T_END", "INITIAL_OPTIONS"]

#: integrator.t_end when neither t_end nor steps is given (the paper's run length).
DEFAULT_T_END = 3000.0
#: Relative tolerance for "t_end (or an output interval) is a whole number of steps".
STEP_RTOL = 1e-9
#: Taichi backends and float precisions (the same as :mod:`taichi_school.engine.backend`'s).
Arch = Literal["cpu", "cuda", "vulkan", "metal"]
Precision = Literal["f64", "f32"]
ARCHES, PRECISIONS = Arch.__args__, Precision.__args__
#: The options of each initial.kind.
INITIAL_OPTIONS = {"sphere": ("radius", "centre", "heading", "density"), "random": (), "file": ("path",)}


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --------------------------------------------------------------------------- sections

class ModelConfig(_Section):
    """Parameters of Eq. (1) (lengths in r_e, time in tau0); defaults are the paper's.
    ``PerReplica`` fields are the ensemble's control parameters (:mod:`.ensemble`)."""

    N: PosInt = 3000
    N_u: Annotated[PerReplica[integer(ge=1, le=MAX_INTERACTION_CAPACITY)], note("(the compiled maximum)")] = 3
    lambda_: PerReplica[NonNegFloat] = Field(9.0, alias="lambda")
    zeta: PerReplica[NonNegFloat] = 0.5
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
            fail(lines)
        return self


class BoxConfig(_Section):
    """Periodic box lengths (L_x, L_y, L_z)."""

    L: list_of(PosFloat, min_length=3, max_length=3) = Field(default_factory=lambda: [40.0, 40.0, 50.0])


class IntegratorConfig(_Section):
    """Classical RK4 with step ``dt``, for ``t_end`` time units or ``steps`` steps
    (at most one of them; neither means t_end = 3000)."""

    dt: PosFloat = 0.005
    t_end: Optional[PosFloat] = None
    steps: Optional[NonNegInt] = None

    @model_validator(mode="before")
    @classmethod
    def _default_length(cls, data):
        if isinstance(data, Mapping) and data.get("t_end") is None and data.get("steps") is None:
            data = {**data, "t_end": DEFAULT_T_END}
        return data

    @model_validator(mode="after")
    def _one_length(self):
        if self.t_end is not None and self.steps is not None:
            fail(f"integrator.t_end = {self.t_end:g} and integrator.steps = {self.steps} are both set: "
                 "give only one of them")
        if self.t_end is not None:
            n = self.t_end / self.dt
            if abs(n - round(n)) > STEP_RTOL * max(1.0, n) or round(n) < 1:
                fail(f"integrator.t_end = {self.t_end:g}: must be a whole number (>= 1) of steps of "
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

    kind: Literal["sphere", "random", "file"] = "sphere"
    radius: Optional[PosFloat] = None
    centre: Optional[Vector3] = None
    heading: Annotated[Vector3, rule("all_zero", any), note(", not all zero")] = Field(
        default_factory=lambda: [1.0, 0.0, 0.0])
    density: PosFloat = 1.0
    path: FilePath = None

    @model_validator(mode="before")
    @classmethod
    def _options_of_kind(cls, data):
        if not isinstance(data, Mapping):
            return data
        kind = data.get("kind", "sphere")
        if not isinstance(kind, str) or kind not in INITIAL_OPTIONS:
            return data
        lines = []
        for other, options in INITIAL_OPTIONS.items():
            for opt in options:
                if other != kind and data.get(opt) is not None:
                    lines.append(f"initial.{opt}: only used with initial.kind = {other!r} "
                                 f"(here initial.kind = {kind!r}); remove it")
        if lines:
            fail(lines)
        return data

    @model_validator(mode="after")
    def _file(self):
        if self.kind == "file":
            if self.path is None:
                fail("initial.path: required when initial.kind = 'file' (an .npz file with a "
                     "'positions' array)")
            if not Path(self.path).expanduser().is_file():
                fail(f"initial.path = {self.path!r}: no such file")
        return self

    @model_serializer(mode="wrap")
    def _only_this_kind(self, handler):
        data = handler(self)
        keep = ("kind",) + INITIAL_OPTIONS[self.kind]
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


class EnsembleConfig(_Section):
    """``replicas`` per grid point, the base ``seed``, an optional ``grid`` of
    control parameters (any of the keys N_u, lambda, zeta, each a non-empty list) and
    ``first_sample``, the sample index of replica 0 (a sweep job holding samples 8-15
    of its state point has ``first_sample: 8``; left out of the config's dict at 0)."""

    replicas: PosInt = 1
    seed: NonNegInt = 0
    grid: ensemble.grid_field_type(ModelConfig) = None
    first_sample: NonNegInt = 0

    @model_serializer(mode="wrap")
    def _omit_first_sample(self, handler):
        data = handler(self)
        if isinstance(data, dict) and self.first_sample == 0:
            data.pop("first_sample", None)
        return data


class BackendConfig(_Section):
    """Taichi backend: ``arch``, ``precision`` (f64 default) and CPU ``threads``."""

    arch: Arch = "cpu"
    precision: Precision = "f64"
    threads: Optional[PosInt] = None


class OutputConfig(_Section):
    """What ``taichi-school run`` records: observables every ``observe_every`` and
    trajectory frames every ``trajectory_every`` time units (None: no trajectory),
    a checkpoint every ``checkpoint_every`` wall-clock seconds, clusters linked
    within ``cluster_link_distance`` (None: model.r_a)."""

    observe_every: PosFloat = 1.0
    trajectory_every: Optional[PosFloat] = 10.0
    checkpoint_every: PosFloat = 300.0
    cluster_link_distance: Optional[PosFloat] = None


class RenderConfig(_Section):
    """Pictures and movies: a frame every ``every`` time units (None: no movie),
    ``size`` [width, height] pixels, ``fps``, encoder ``quality`` 1..10 and
    single snapshots at ``snapshot_times``; ``replicas``: which replicas are drawn
    ("first": replica 0 only, the default; "all"; or a list of indices), see
    :mod:`taichi_school.render` for the file names; ``camera``: the view of the
    movie and the stills, a preset name or a mapping such as ``{preset: top,
    distance: 30}`` (:mod:`taichi_school.render.presets`)."""

    every: Optional[PosFloat] = None
    size: Annotated[list_of(integer(gt=0), min_length=2, max_length=2),
                    rule("odd_size", lambda v: v[0] % 2 == 0 and v[1] % 2 == 0),
                    note(", both even (an H.264 movie in yuv420p cannot have an odd side), e.g. [640, 360]")
                    ] = Field(default_factory=lambda: [1280, 720])
    fps: PosInt = 30
    quality: integer(ge=1, le=10) = 7
    snapshot_times: list_of(NonNegFloat) = Field(default_factory=list)
    replicas: Annotated[Union[Literal["first", "all"], list_of(NonNegInt, min_length=1)],
                        AfterValidator(lambda v: v if isinstance(v, str) else sorted(set(v))),
                        expected("'first', 'all' or a non-empty list of replica indices (integers >= 0)")
                        ] = "first"
    camera: Annotated[Union[str, dict], BeforeValidator(check_run_camera)] = DEFAULT_CAMERA


class AnalysisConfig(_Section):
    """Measurements made during the run (:mod:`taichi_school.writers.analysis_h5`), into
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
    msd_every: Optional[PosFloat] = None
    msd_levels: Optional[PosInt] = None
    msd_per_level: Annotated[integer(ge=4, multiple_of=2), note(
        "(values kept per level of the multiple-tau correlator, block factor 2)")] = 16
    density_every: Optional[PosFloat] = None
    density_bins: Annotated[Union[PosInt, list_of(PosInt, min_length=2, max_length=2)],
                            AfterValidator(lambda v: [v, v] if isinstance(v, int) else v),
                            note("([n_x, n_z])")] = Field(default_factory=lambda: [60, 60])
    density_x_range: Range = Field(default_factory=lambda: [-15.0, 15.0])
    density_z_range: Range = Field(default_factory=lambda: [-15.0, 15.0])
    swirl_every: Optional[PosFloat] = None

    @property
    def enabled(self) -> bool:
        """Whether any online measurement is switched on."""
        return any(x is not None for x in (self.msd_every, self.density_every, self.swirl_every))


# --------------------------------------------------------------------------- the whole run

def _multiple_of_dt(x: float, dt: float) -> bool:
    k = x / dt
    return round(k) >= 1 and abs(k - round(k)) <= STEP_RTOL * max(1.0, k)


class RunConfig(_Section):
    """A whole run. Build it with :func:`~taichi_school.config.load_config`; it is
    immutable (:func:`~taichi_school.config.with_overrides` gives a changed copy)."""

    name: RunName = None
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
        # likewise render.replicas and render.camera (added later) at their defaults
        if isinstance(data, dict) and isinstance(data.get("render"), dict):
            if self.render.replicas == "first":
                data["render"].pop("replicas", None)
            if self.render.camera == DEFAULT_CAMERA:
                data["render"].pop("camera", None)
        return data

    def __init__(self, **data):
        try:
            super().__init__(**data)
        except ValidationError as exc:
            raise ConfigError(problem_lines(exc, data, type(self))) from None

    @classmethod
    def model_validate(cls, obj, *args, **kwargs):
        try:
            return super().model_validate(obj, *args, **kwargs)
        except ValidationError as exc:
            raise ConfigError(problem_lines(exc, obj, cls)) from None

    # ---------------------------------------------------------------- cross-section checks
    @model_validator(mode="after")
    def _consistent(self):
        lines: list[str] = []
        m, L, dt = self.model, self.box.L, self.integrator.dt
        Ls = format_value(L)
        if any(x < 3.0 * m.r_e for x in L):
            lines.append(f"box.L = {Ls}: must hold at least 3 cells of size model.r_e = {m.r_e:g} "
                         f"along every axis (each length >= {3.0 * m.r_e:g})")
        if m.r_a > min(L) / 2.0:
            lines.append(f"box.L = {Ls}: min(box.L)/2 = {min(L) / 2.0:g} must be >= model.r_a = "
                         f"{m.r_a:g} (minimum-image convention)")
        lines.extend(ensemble.per_replica_problems(m, self.ensemble))
        lines.extend(attraction_period_problems(m.tau, dt, STEP_RTOL))

        ini = self.initial
        if ini.kind == "sphere":
            radius = ini.sphere_radius(m.N, m.r_e)
            if 2.0 * radius > min(L):
                how = "initial.radius" if ini.radius is not None else \
                    f"the sphere for model.N = {m.N} at initial.density = {ini.density:g}"
                lines.append(f"{how}: radius {radius:.4g} does not fit in box.L = {Ls} "
                             f"(needs 2 * radius <= min(box.L) = {min(L):g})")
        elif ini.kind == "file" and not lines:
            lines.extend(state_file_problems(ini.path, m.N, self.n_replicas))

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
            lines.append(f"render.replicas = {format_value(reps)}: replica indices must be < the number of "
                         f"replicas ({self.n_replicas})")
        duration = self.integrator.duration
        late = [t for t in self.render.snapshot_times if t > duration * (1 + STEP_RTOL)]
        if late:
            lines.append(f"render.snapshot_times = {format_value(self.render.snapshot_times)}: times must "
                         f"lie in [0, {duration:g}] (the run's length)")
        if lines:
            fail(lines)
        return self

    # ---------------------------------------------------------------- ensembles (see .ensemble)
    @property
    def n_replicas(self) -> int:
        """Total replicas in the batch: ``ensemble.replicas * prod(len(grid lists))``."""
        return ensemble.n_replicas(self.ensemble)

    def replica_parameters(self) -> dict[str, np.ndarray]:
        """Control parameters of every replica, arrays of shape (n_replicas,), by key in
        the order of :func:`~.ensemble.control_parameters`: ``"N_u"`` int32, ``"lambda"``
        and ``"zeta"`` float64. Replica r belongs to grid point ``r // ensemble.replicas``
        (Cartesian product in that order, outermost first) and takes entry
        ``r % ensemble.replicas`` of a per-replica list."""
        return ensemble.replica_parameters(self.model, self.ensemble)

    def replica_seeds(self) -> list[int]:
        """One 32-bit seed per replica: replica r uses
        ``int(np.random.SeedSequence([ensemble.seed, ensemble.first_sample + r]).generate_state(1)[0])``,
        so a replica's seed depends only on the base seed and its sample index (e.g.
        ``np.random.default_rng(seeds[r])`` draws its random initial state)."""
        return ensemble.replica_seeds(self.ensemble.seed, self.n_replicas, self.ensemble.first_sample)

    # ---------------------------------------------------------------- output helpers
    def _stride(self, t: float | None) -> int | None:
        return None if t is None else int(round(t / self.integrator.dt))

    @property
    def observe_stride(self) -> int:
        """Steps between two observable records (``output.observe_every / dt``)."""
        return self._stride(self.output.observe_every)

    @property
    def trajectory_stride(self) -> int | None:
        """Steps between two trajectory frames, or None when no trajectory is written."""
        return self._stride(self.output.trajectory_every)

    @property
    def render_stride(self) -> int | None:
        """Steps between two movie frames, or None when no movie is made."""
        return self._stride(self.render.every)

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
        return self._stride(getattr(self.analysis, key))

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

    def identity(self) -> dict:
        """The run's identity: the keys that change the physics (:mod:`.identity`)."""
        return run_identity.identity(self)

    def hash8(self) -> str:
        """8 hex digits of the SHA-256 of :meth:`identity` (not name, threads, arch, t_end ...)."""
        return run_identity.identity_hash(self)

    def to_yaml(self) -> str:
        """The resolved config as YAML (sections in their usual order)."""
        return yaml.dump(self.to_dict(), Dumper=_FlowListDumper, sort_keys=False, allow_unicode=True)


class _FlowListDumper(yaml.SafeDumper):
    """Block-style sections with short flow-style lists (``L: [40.0, 40.0, 50.0]``)."""


_FlowListDumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True))
