"""The sections of the run config (``model``, ``box``, ``integrator``, ``initial``,
``ensemble``, ``backend``, ``output``, ``render``, ``analysis``): pydantic v2 models,
each frozen and forbidding unknown keys, every field with the description that the
HDF5 attributes, the configuration table and the command-line help show.

:class:`~taichi_school.config.schema.RunConfig` puts them together and checks the
rules that tie sections to each other; its module docstring says how constraints
are declared.
"""

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field,
                      model_serializer, model_validator)

from ..kernels.limits import MAX_INTERACTION_CAPACITY
from ..cameras import DEFAULT_CAMERA, check_run_camera
from . import ensemble
from .ensemble import PerReplica
from .fields import (FilePath, NonNegFloat, NonNegInt, PosFloat, PosInt, Range, Vector3, expected, integer,
                     list_of, note, rule)
from .messages import fail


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
    ``PerReplica`` fields are the ensemble's control parameters (:mod:`.ensemble`). A field's
    ``description`` (meaning, units) is its one text: the configuration table and the HDF5
    attributes read it; docs/model.md's parameter table is held to it by a test."""

    N: PosInt = Field(3000, description="number of agents N")
    N_u: Annotated[PerReplica[integer(ge=1, le=MAX_INTERACTION_CAPACITY)], note("(the compiled maximum)")] = Field(
        3, description="interaction capacity, the most neighbours in L_i, the nearest agents within r_e that agent "
        f"i aligns with and is repelled by (dimensionless, 1..{MAX_INTERACTION_CAPACITY})")
    lambda_: PerReplica[NonNegFloat] = Field(9.0, alias="lambda", description=(
        "attraction strength while on: the value of Lambda_i(t) while agent i's attraction timer is on "
        "(dimensionless)"))
    zeta: PerReplica[NonNegFloat] = Field(0.5, description=(
        "gravity (vertical damping): the coefficient of the gravity term -zeta v_{z,i} e_z, which damps the "
        "vertical velocity only (dimensionless)"))
    r_e: PosFloat = Field(1.0, description="interaction radius r_e, the unit of length (1.5 body lengths) [r_e]")
    r_b: PosFloat = Field(2.0 / 3.0, description="excluded-volume radius r_b, g(r) = r_b/r inside it [r_e]")
    r_a: PosFloat = Field(5.0, description="attraction radius r_a (the shell A_i: r_e < r <= r_a) [r_e]")
    v0: PosFloat = Field(1.0, description="preferred speed v0 [r_e/tau0]")
    v_r: PosFloat = Field(1.0, description="repulsion speed v_r [r_e/tau0]")
    v_a: PosFloat = Field(5.0, description="attraction speed v_a [r_e/tau0]")
    tau: PosFloat = Field(0.1, description="attraction period tau, a whole number of steps dt [tau0]")
    tau0: PosFloat = Field(1.0, description="relaxation time tau0, the unit of time [tau0]")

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

    L: list_of(PosFloat, min_length=3, max_length=3) = Field(default_factory=lambda: [40.0, 40.0, 50.0], description=(
        "periodic box lengths [L_x, L_y, L_z], each >= 3 r_e, min(L)/2 >= r_a [r_e]"))


class IntegratorConfig(_Section):
    """Classical RK4 with step ``dt``, for ``t_end`` time units or ``steps`` steps
    (at most one of them; neither means t_end = 3000)."""

    dt: PosFloat = Field(0.005, description="RK4 time step dt [tau0]")
    t_end: Optional[PosFloat] = Field(
        None, description=f"run length (default {DEFAULT_T_END:g} when steps is not given) [tau0]")
    steps: Optional[NonNegInt] = Field(None, description="run length in RK4 steps (instead of t_end)")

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
    """Initial condition (docs/model.md §4); a state file (``file``) may also carry each agent's
    attraction and timer. ``path`` is used as given (relative to the current directory)."""

    kind: Literal["sphere", "random", "file"] = Field("sphere", description=(
        "sphere (uniform in a ball, all along heading), random (uniform in the box) or file"))
    radius: Optional[PosFloat] = Field(
        None, description="sphere radius (default: the radius that holds N at initial.density) [r_e]")
    centre: Optional[Vector3] = Field(None, description="sphere centre (default: the box centre) [r_e]")
    heading: Annotated[Vector3, rule("all_zero", any), note(", not all zero")] = Field(
        default_factory=lambda: [1.0, 0.0, 0.0],
        description="direction of every agent's initial velocity (speed v0), sphere only")
    density: PosFloat = Field(1.0, description="agents per r_e^3 when radius is not given [1/r_e^3]")
    path: FilePath = Field(None, description=(
        "kind file: an .npz state file (positions, velocities; e.g. a checkpoint.npz)"))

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
        """Radius of the initial sphere.

        Parameters
        ----------
        N : int
            The number of agents.
        r_e : float, optional
            The interaction radius, the unit of length.

        Returns
        -------
        float
            ``radius``, or when that is None the radius that holds N agents at ``density``
            agents per r_e^3, ``(3 N / (4 pi density))**(1/3) * r_e``, in r_e.
        """
        if self.radius is not None:
            return float(self.radius)
        return float((3.0 * N / (4.0 * math.pi * self.density)) ** (1.0 / 3.0) * r_e)

    def sphere_centre(self, L) -> list[float]:
        """Centre of the initial sphere.

        Parameters
        ----------
        L : sequence of float
            The box lengths (L_x, L_y, L_z), in r_e.

        Returns
        -------
        list of float
            ``centre``, or the box centre ``L/2``: 3 values, in r_e.
        """
        return list(self.centre) if self.centre is not None else [float(x) / 2.0 for x in L]

    def heading_unit(self) -> list[float]:
        """The initial heading of a sphere.

        Returns
        -------
        list of float
            ``heading`` normalised to unit length: 3 values.
        """
        norm = math.sqrt(sum(x * x for x in self.heading))
        return [x / norm for x in self.heading]


class EnsembleConfig(_Section):
    """Replicas, seeds and the grid of control parameters (:mod:`.ensemble`); ``first_sample``
    is left out of the config's dict at 0."""

    replicas: PosInt = Field(1, description="replicas per grid point, run side by side in the same kernel launches")
    seed: NonNegInt = Field(0, description="base seed: replica r uses SeedSequence([seed, first_sample + r])")
    grid: ensemble.grid_field_type(ModelConfig) = Field(None, description=(
        "control parameters to grid over ({zeta: [...], N_u: [...], lambda: [...]}); Cartesian product x replicas"))
    first_sample: NonNegInt = Field(0, description="sample index of replica 0 (a sweep job holding samples 8-15 has 8)")

    @model_serializer(mode="wrap")
    def _omit_first_sample(self, handler):
        data = handler(self)
        if isinstance(data, dict) and self.first_sample == 0:
            data.pop("first_sample", None)
        return data


class BackendConfig(_Section):
    """Taichi backend: ``arch``, ``precision`` (f64 default) and CPU ``threads``."""

    arch: Arch = Field("cpu", description="cpu, cuda, vulkan or metal (the same kernels on each)")
    precision: Precision = Field("f64", description="f64 (default) or f32")
    threads: Optional[PosInt] = Field(None, description="CPU threads (default: Taichi's choice)")


class OutputConfig(_Section):
    """What ``taichi-school run`` records, and how often."""

    observe_every: PosFloat = Field(1.0, description="time between two observables.h5 records [tau0]")
    trajectory_every: Optional[PosFloat] = Field(
        10.0, description="time between two trajectory GSD frames (null: no trajectory) [tau0]")
    checkpoint_every: PosFloat = Field(300.0, description="wall-clock time between two checkpoints [s]")
    cluster_link_distance: Optional[PosFloat] = Field(
        None, description="link distance of the cluster count (default: model.r_a) [r_e]")


class RenderConfig(_Section):
    """Pictures and movies (file names: :mod:`taichi_school.render`; the camera presets:
    :mod:`taichi_school.cameras`)."""

    every: Optional[PosFloat] = Field(None, description="time between two movie frames (null: no movie) [tau0]")
    size: Annotated[list_of(integer(gt=0), min_length=2, max_length=2),
                    rule("odd_size", lambda v: v[0] % 2 == 0 and v[1] % 2 == 0),
                    note(", both even (an H.264 movie in yuv420p cannot have an odd side), e.g. [640, 360]")
                    ] = Field(default_factory=lambda: [1280, 720],
                              description="[width, height] of movie and stills, both even [pixels]")
    fps: PosInt = Field(30, description="movie frames per second [1/s]")
    quality: integer(ge=1, le=10) = Field(7, description="encoder quality 1..10")
    snapshot_times: list_of(NonNegFloat) = Field(
        default_factory=list, description="times of extra stills snapshot-t<time>.png [tau0]")
    replicas: Annotated[Union[Literal["first", "all"], list_of(NonNegInt, min_length=1)],
                        AfterValidator(lambda v: v if isinstance(v, str) else sorted(set(v))),
                        expected("'first', 'all' or a non-empty list of replica indices (integers >= 0)")
                        ] = Field("first", description="replicas drawn: first, all or a list of indices")
    camera: Annotated[Union[str, dict], BeforeValidator(check_run_camera)] = Field(DEFAULT_CAMERA, description=(
        "view: a preset name (default, top, side, front ...) or {preset: top, distance: 30}"))


class AnalysisConfig(_Section):
    """Measurements made during the run (:mod:`taichi_school.writers.analysis_h5`), into the run
    folder's ``analysis.h5``, each off (None) by default. The MSD correlator (lags from ``msd_every``
    up to the run length) and the density map take samples from t >= ``start`` only (e.g. 2500 for
    the paper's origins t0 >= 2500); the swirl series (rotating-cylinder theory) is recorded throughout.

    A section equal to these defaults is left out of :meth:`RunConfig.to_dict` (and so of
    the hash), so configs that do not use it keep their run folders.
    """

    start: NonNegFloat = Field(0.0, description="the MSD and density measurements take samples from t >= start [tau0]")
    msd_every: Optional[PosFloat] = Field(None, description=(
        "time between two samples of c_z (cluster-relative heights) for the vertical MSD (null: off) [tau0]"))
    msd_levels: Optional[PosInt] = Field(
        None, description="levels of the multiple-tau correlator (null: as many as the run needs)")
    msd_per_level: Annotated[integer(ge=4, multiple_of=2), note(
        "(values kept per level of the multiple-tau correlator, block factor 2)")] = Field(
        16, description="values per correlator level (even, >= 4)")
    density_every: Optional[PosFloat] = Field(
        None, description="time between two snapshots of the density map f(x_P, z) (null: off) [tau0]")
    density_bins: Annotated[Union[PosInt, list_of(PosInt, min_length=2, max_length=2)],
                            AfterValidator(lambda v: [v, v] if isinstance(v, int) else v),
                            note("([n_x, n_z])")] = Field(default_factory=lambda: [60, 60],
                                                          description="bins of the density map, [n_x, n_z] or one n")
    density_x_range: Range = Field(default_factory=lambda: [-15.0, 15.0],
                                   description="x_P range of the density map, about the centre of mass [r_e]")
    density_z_range: Range = Field(default_factory=lambda: [-15.0, 15.0],
                                   description="z range of the density map, about the centre of mass [r_e]")
    swirl_every: Optional[PosFloat] = Field(None, description=(
        "time between two records of the mean swirl weight w = abs(v_phi)/sqrt(v_r^2 + v_phi^2) (null: off) [tau0]"))

    @property
    def enabled(self) -> bool:
        """Whether any online measurement is switched on."""
        return any(x is not None for x in (self.msd_every, self.density_every, self.swirl_every))
