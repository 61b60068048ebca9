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

import numpy as np
import yaml
from pydantic import Field, ValidationError, model_serializer, model_validator

from ..errors import ConfigError
from ..kernels.limits import MAX_INTERACTION_CAPACITY
from ..cameras import DEFAULT_CAMERA
from . import ensemble
from . import identity as run_identity
from .fields import RunName, attraction_period_problems, state_file_problems
from .messages import fail, format_value, problem_lines

__all__ = ["RunConfig", "ModelConfig", "BoxConfig", "IntegratorConfig", "InitialConfig", "EnsembleConfig",
           "BackendConfig", "OutputConfig", "RenderConfig", "AnalysisConfig", "ARCHES", "PRECISIONS",
           "MAX_INTERACTION_CAPACITY", "DEFAULT_T_END", "INITIAL_OPTIONS"]

# The sections live in .sections; they are re-exported here, the schema's one entry point.
from .sections import (AnalysisConfig, ARCHES, BackendConfig, BoxConfig, DEFAULT_T_END,  # noqa: F401
                       EnsembleConfig, INITIAL_OPTIONS, InitialConfig, IntegratorConfig, ModelConfig,
                       OutputConfig, PRECISIONS, RenderConfig, STEP_RTOL, _Section)


# --------------------------------------------------------------------------- the whole run

def _multiple_of_dt(x: float, dt: float) -> bool:
    k = x / dt
    return round(k) >= 1 and abs(k - round(k)) <= STEP_RTOL * max(1.0, k)


class RunConfig(_Section):
    """A whole run. Build it with :func:`~taichi_school.config.load_config`; it is
    immutable (:func:`~taichi_school.config.with_overrides` gives a changed copy).

    Raises
    ------
    ConfigError
        Built from keyword sections: every mistake, one line each (:mod:`.messages`).
    """

    name: RunName = Field(None, description=(
        "the run's name (folder renders/<name>-<hash8>/); default: the config file's stem"))
    model: ModelConfig = Field(default_factory=ModelConfig, description="the parameters of Eq. (1)")
    box: BoxConfig = Field(default_factory=BoxConfig, description="the periodic box")
    integrator: IntegratorConfig = Field(default_factory=IntegratorConfig, description="time step and run length")
    initial: InitialConfig = Field(default_factory=InitialConfig, description="the initial condition")
    ensemble: EnsembleConfig = Field(default_factory=EnsembleConfig, description="replicas, seeds and the grid")
    backend: BackendConfig = Field(default_factory=BackendConfig, description="where the kernels run")
    output: OutputConfig = Field(default_factory=OutputConfig, description="what the run records")
    render: RenderConfig = Field(default_factory=RenderConfig, description="pictures and movies")
    analysis: AnalysisConfig = Field(default_factory=AnalysisConfig, description="online measurements")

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
        """A config from a dict of sections (pydantic's ``model_validate``).

        Parameters
        ----------
        obj : mapping or RunConfig
            The sections by YAML key (``lambda``, not ``lambda_``).
        *args, **kwargs
            As for :meth:`pydantic.BaseModel.model_validate`.

        Returns
        -------
        RunConfig

        Raises
        ------
        ConfigError
            Every mistake, one line each (:mod:`.messages`).
        """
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
        """Control parameters of every replica.

        Replica r belongs to grid point ``r // ensemble.replicas`` (Cartesian product in the
        order of the parameters, outermost first) and takes entry ``r % ensemble.replicas``
        of a per-replica list.

        Returns
        -------
        dict of str to numpy.ndarray
            Arrays of shape (n_replicas,), by key in the order of
            :func:`~.ensemble.control_parameters`: ``"N_u"`` int32, ``"lambda"`` and
            ``"zeta"`` float64 (dimensionless).
        """
        return ensemble.replica_parameters(self.model, self.ensemble)

    def replica_seeds(self) -> list[int]:
        """One 32-bit seed per replica.

        Returns
        -------
        list of int
            n_replicas seeds: replica r uses
            ``int(np.random.SeedSequence([ensemble.seed, ensemble.first_sample + r]).generate_state(1)[0])``,
            so a replica's seed depends only on the base seed and its sample index (e.g.
            ``np.random.default_rng(seeds[r])`` draws its random initial state).
        """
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
        """Steps between two online samples of a measurement.

        Parameters
        ----------
        key : {"msd_every", "density_every", "swirl_every"}
            The interval's key in the ``analysis`` section.

        Returns
        -------
        int or None
            ``analysis.<key> / dt`` in RK4 steps, or None when it is off.
        """
        return self._stride(getattr(self.analysis, key))

    @property
    def cluster_link_distance(self) -> float:
        """Link distance for cluster counting: ``output.cluster_link_distance`` or model.r_a."""
        d = self.output.cluster_link_distance
        return self.model.r_a if d is None else d

    # ---------------------------------------------------------------- serialisation
    def to_dict(self) -> dict:
        """The config as plain data.

        Returns
        -------
        dict
            The sections by YAML key (``lambda``, not ``lambda_``), JSON types;
            ``load_config`` of it gives an equal config.
        """
        return self.model_dump(by_alias=True, mode="json")

    def canonical_json(self) -> str:
        """The resolved config as JSON.

        Returns
        -------
        str
            :meth:`to_dict` with sorted keys, no whitespace, ASCII only.
        """
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                          allow_nan=False)

    def identity(self) -> dict:
        """The run's identity: the keys that change the physics (:mod:`.identity`).

        Returns
        -------
        dict
            A nested dict with the :data:`~.identity.IDENTITY` keys at their config paths,
            e.g. ``{"model": {...}, "integrator": {"dt": 0.005}, ...}``: the state point of
            a sweep job.
        """
        return run_identity.identity(self)

    def hash8(self) -> str:
        """The run's hash, the ``<hash8>`` of its folder name.

        Returns
        -------
        str
            8 hex digits of the SHA-256 of :meth:`identity` (not name, threads, arch, t_end ...).
        """
        return run_identity.identity_hash(self)

    def to_yaml(self) -> str:
        """The resolved config as YAML.

        Returns
        -------
        str
            :meth:`to_dict` as YAML, sections in their usual order, short lists in flow style.
        """
        return yaml.dump(self.to_dict(), Dumper=_FlowListDumper, sort_keys=False, allow_unicode=True)


class _FlowListDumper(yaml.SafeDumper):
    """Block-style sections with short flow-style lists (``L: [40.0, 40.0, 50.0]``)."""


_FlowListDumper.add_representer(
    list, lambda dumper, data: dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True))
