"""The Python API of the engine: :class:`Simulation`.

    import taichi_school as ts
    cfg = ts.load_config("configs/quickstart.yaml", overrides={"model.zeta": 0.5})
    sim = ts.Simulation(cfg)      # initialises Taichi once, from cfg.backend
    sim.step(100)                 # 100 RK4 steps of dt, all replicas at once
    st = sim.state()              # numpy arrays, shapes (R, N, 3) / (R, N)

All arrays are NumPy; vectors are (R, N, 3) for R replicas of N agents (an
(N, 3) array given to :meth:`set_state` is used for every replica).
"""
from __future__ import annotations

import collections
import functools
import json
import numbers
from pathlib import Path

import numpy as np

from ..errors import StaleSimulationError
from ..files import atomic_write
from . import backend
from .geometry import wrap_positions
from .grid import (CANDIDATE_CAPACITY, NEIGHBOUR_SKIN, SERIAL_BELOW, STEP_LIST_CAPACITY,  # noqa: F401
                   Grid, make_grid)
from .launches import StepLaunches
from .sanity import (
    NonFiniteStateError,
    check_fields_fit,
    check_state,
    count_nonfinite,
    field_bytes,
)
from .state import SchoolState, replica_field_name
from .statefile import read_state_file

STATE_FORMAT = "taichi-school-state-1"
TERM_NAMES = ("self_propulsion", "alignment", "repulsion", "attraction", "gravity")


def model_constants(model, per_replica, dt: float):
    """The fixed parameters of Eq. (1) and the step, baked into the kernels (``model.<name>``):
    every float of the model section (``cfg.model``, by YAML key) that is not a per-replica
    control parameter (a key of ``per_replica``), in the section's order, then ``dt``.
    Today r_e, r_b, r_a, v0, v_r, v_a, tau, tau0 and dt; a parameter made per-replica
    leaves this tuple by itself (kernels then read it as ``replica.<name>[r]``)."""
    section = model.model_dump(by_alias=True)
    values = {replica_field_name(k): v for k, v in section.items()
              if isinstance(v, float) and k not in per_replica}
    values["dt"] = float(dt)
    return _model_constants_type(tuple(values))(**values)


@functools.lru_cache(maxsize=None)
def _model_constants_type(names: tuple):
    return collections.namedtuple("ModelConstants", names)


#: Steps per replay unit of Simulation.step (see there).
CHUNK_STEPS = 64


class Simulation:
    """R replicas of N agents of Ito & Uchida's model, advanced by RK4 on Taichi.

    Parameters come from a validated :class:`~taichi_school.config.RunConfig`;
    replica r uses entry r of every array of ``cfg.replica_parameters()`` (today
    N_u, lambda, zeta), kept as :attr:`replica_parameters`.
    Unless ``initialise=False``, the state starts from ``cfg.initial``.

    Before Taichi is initialised and any field allocated, the bytes of the fields for
    R x N agents (:attr:`field_bytes`) are checked against the machine's memory and
    Taichi's int32 indexing: :class:`~taichi_school.engine.sanity.FieldsTooLargeError`
    (a ConfigError and a MemoryError, naming the estimate) when they will not fit.
    """

    def __init__(self, cfg, initialise: bool = True):
        from ..kernels import (
            step as step_kernels,  # imported here: no Taichi work at package import
        )
        self._kernels = step_kernels
        self.cfg = cfg
        b = cfg.backend
        m = cfg.model
        self.n_agents = int(m.N)
        params = {k: np.array(v) for k, v in cfg.replica_parameters().items()}
        for values in params.values():
            values.flags.writeable = False
        #: The per-replica control parameters this batch runs with (name -> (R,) array,
        #: read-only): ``cfg.replica_parameters()``, computed once.
        self.replica_parameters = params
        self.n_replicas = int(cfg.n_replicas)
        self.box = np.asarray(cfg.box.L, dtype=np.float64)
        self.dt = float(cfg.integrator.dt)
        serial = b.arch == "cpu" and (b.threads == 1 or self.n_replicas * self.n_agents < SERIAL_BELOW)
        self.grid = make_grid(tuple(self.box), m.r_e, m.r_a, self.n_agents)._replace(cpu=b.arch == "cpu",
                                                                                      serial=serial)
        self.capacity = int(np.max(params["N_u"]))
        #: Bytes of the Taichi fields (engine.sanity.field_bytes), checked before any is allocated.
        self.field_bytes = field_bytes(self.n_replicas, self.n_agents, self.grid.n_cells,
                                       self.grid.n[0], self.capacity, CANDIDATE_CAPACITY,
                                       b.precision, len(params), STEP_LIST_CAPACITY)
        check_fields_fit(self.field_bytes, self.n_replicas, self.n_agents, b.arch)
        backend.init_taichi(b.arch, b.precision, b.threads)
        self._taichi_generation = backend.generation()
        self.real_numpy = backend.numpy_real(b.precision)
        self.model = model_constants(m, params, self.dt)
        # One Taichi field per control parameter (state.replica_fields); kernels read replica.<name>[r].
        self._fields = SchoolState(self.n_replicas, self.n_agents, self.grid.n_cells,
                                   self.grid.n[0], self.capacity, CANDIDATE_CAPACITY,
                                   backend.real_dtype(b.precision), params, STEP_LIST_CAPACITY)
        school = self._school
        self._launches = StepLaunches(
            step_kernels.bind_stage_kernels(school.fields, school.work, school.cells, school.candidates,
                                            school.replica, self.grid, self.model, self.capacity),
            b.arch, b.threads, self.n_replicas, self.n_agents)
        self.step_count = 0
        #: What :meth:`step` does without ``check``: True (check the state); the run loop
        #: sets False, as it checks every stretch itself (speed included).
        self.check_steps = True
        #: (step, replica) pairs that outran the Verlet skin and ran in exact mode.
        self.exact_steps_taken = 0
        self._time_origin = 0.0
        self._step_origin = 0
        if initialise and cfg.initial.kind != "file":
            from .initial import initial_state
            start = initial_state(cfg)
            self.set_state(start["positions"], start["velocities"])
        elif initialise:
            self.load_state(cfg.initial.path)
        else:
            self.set_state(np.zeros((self.n_agents, 3)), np.zeros((self.n_agents, 3)))

    # ------------------------------------------------------------------ state
    @property
    def parallel_over(self) -> str:
        """How steps without exact replicas spread over the threads: ``"replicas"`` (CPU:
        each replica's whole steps on one thread) or ``"agents"`` (a launch per RK4 stage,
        the only way on GPUs); see :mod:`engine.launches <taichi_school.engine.launches>`.
        Both give the same bits; it may be set between steps (a ValueError names the
        allowed values)."""
        return self._launches.way

    @parallel_over.setter
    def parallel_over(self, value: str) -> None:
        self._launches.way = value

    def _per_replica(self, name: str, value, trailing: tuple) -> np.ndarray:
        """``value`` broadcast to (R, N) + trailing, with a clear error otherwise."""
        R, N = self.n_replicas, self.n_agents
        a = np.asarray(value)
        if a.shape == (N,) + trailing:
            a = np.broadcast_to(a, (R, N) + trailing)
        if a.shape != (R, N) + trailing:
            want = " or ".join(str(s) for s in [(N,) + trailing, (R, N) + trailing])
            raise ValueError(f"{name} has shape {a.shape}; expected {want}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or infinite values")
        return np.ascontiguousarray(a)

    def set_state(self, positions, velocities, attraction=None, timer=None, time: float = 0.0,
                  step: int = 0, images=None):
        """Set the state of every replica from NumPy arrays.

        ``positions``/``velocities``: (N, 3) or (R, N, 3); positions anywhere
        (they are wrapped into the box and the image counters set, unless
        ``images`` is given, then ``positions`` must already lie in [0, L)).
        ``attraction`` (Lambda_i) and ``timer``: (N,) or (R, N), default 0.
        """
        R, N = self.n_replicas, self.n_agents
        positions = self._per_replica("positions", positions, (3,)).astype(np.float64)
        velocities = self._per_replica("velocities", velocities, (3,))
        attraction = self._per_replica("attraction", np.zeros((R, N)) if attraction is None
                                       else attraction, ())
        timer = self._per_replica("timer", np.zeros((R, N)) if timer is None else timer, ())
        if images is None:
            wrapped, images = wrap_positions(positions, self.box)
        else:
            wrapped = positions
            images = self._per_replica("images", images, (3,)).astype(np.int32)
        fields = self._school.fields
        fields.positions.from_numpy(wrapped.astype(self.real_numpy))
        fields.velocities.from_numpy(velocities.astype(self.real_numpy))
        fields.attraction.from_numpy(attraction.astype(self.real_numpy))
        fields.timer.from_numpy(timer.astype(self.real_numpy))
        fields.images.from_numpy(np.ascontiguousarray(images, dtype=np.int32))
        self._kernels.load_stage_buffer(fields, self._school.work)
        self._school.replica.rebuild.fill(1)
        self._school.replica.frozen.fill(0)
        self.frozen = np.zeros(R, dtype=bool)
        self._time_origin = float(time)
        self._step_origin = int(step)
        self.step_count = int(step)
        self._finite_step = int(step)  # the last step whose state was found finite

    @property
    def time(self) -> float:
        """Simulated time after the last step, in tau0 (see :meth:`time_at`)."""
        return self.time_at(self.step_count)

    def time_at(self, step: int) -> float:
        """t = t_origin + (step - step_origin) dt: computed from integer steps, so a
        resumed run reports exactly the times an uninterrupted one does."""
        return self._time_origin + (int(step) - self._step_origin) * self.dt

    def state(self) -> dict:
        """The state as NumPy arrays (see :mod:`taichi_school.engine.state` for shapes).

        ``positions`` are continuous (unwrapped); ``wrapped_positions`` lie in
        [0, L); ``neighbour_count`` is |L_i| at the start of the last step.
        """
        f = self._school.fields
        wrapped = f.positions.to_numpy().astype(np.float64)
        images = f.images.to_numpy()
        return {
            "positions": wrapped + images * self.box,
            "wrapped_positions": wrapped,
            "velocities": f.velocities.to_numpy(),
            "attraction": f.attraction.to_numpy(),
            "timer": f.timer.to_numpy(),
            "images": images,
            "neighbour_count": self._school.work.neighbour_count.to_numpy(),
            "frozen": self.frozen.copy(),
            "time": self.time,
            "step": self.step_count,
        }

    def freeze_replicas(self, replicas) -> None:
        """Hold ``replicas`` (indices) where they are from now on: the stepping kernels
        skip them, so a replica whose state blew up cannot touch the others (each
        replica's result never depends on the others). Their NaN and infinite values
        become 0 (a position 0 lies in the box), so that binning them stays safe; the
        other replicas' state is left bit for bit as it is. ``state()["frozen"]`` says
        which replicas are held; it is saved and loaded with the state; :meth:`set_state`
        releases them all."""
        replicas = sorted({int(r) for r in replicas})
        if not replicas:
            return
        if replicas[0] < 0 or replicas[-1] >= self.n_replicas:
            raise ValueError(f"freeze_replicas: replica indices must lie in [0, {self.n_replicas})")
        f = self._school.fields
        for field in (f.positions, f.velocities, f.attraction, f.timer):
            values = field.to_numpy()
            values[replicas] = np.nan_to_num(values[replicas], nan=0.0, posinf=0.0, neginf=0.0)
            field.from_numpy(values)
        self._kernels.load_stage_buffer(f, self._school.work)
        self.frozen[replicas] = True
        self._school.replica.frozen.from_numpy(self.frozen.astype(np.int32))

    # ------------------------------------------------------------- dynamics
    @property
    def _school(self) -> SchoolState:
        """This batch's fields; refuses once Taichi was initialised again (which freed them)."""
        if backend.generation() != self._taichi_generation:
            settings = backend.current()
            raise StaleSimulationError(
                "this Simulation can no longer run: Taichi was initialised again for another "
                f"Simulation with other backend settings (now arch {settings.arch}, precision "
                f"{settings.precision}, threads {settings.threads}), which freed this one's "
                "fields; make this Simulation again (Simulation(cfg) or Simulation.from_state), "
                "or give every Simulation of a process the same backend.arch, precision and "
                "threads")
        return self._fields

    def step(self, n: int = 1, check: bool | None = None):
        """Advance every replica by ``n`` RK4 steps of dt, with the attraction timer rule.

        ``n``: a non-negative integer (``0`` does nothing); a bool, a float, a string
        or anything else is a TypeError, a negative number a ValueError.

        Steps run in chunks of up to CHUNK_STEPS. After a chunk the kernels
        report, per replica, the first step in which an agent moved skin/4 or
        more within the step (the Verlet lists were then not valid); the chunk
        is replayed from a copy with that step in exact mode for that replica,
        until no step is left unreported. A step's mode depends only on the
        state, so results do not depend on how ``n`` is split into calls, and
        each replica's result does not depend on the others in the batch.

        ``check`` (default :attr:`check_steps`, True): after every chunk the positions,
        velocities, Lambda_i and timers are checked; a NaN or an infinity raises
        :class:`~taichi_school.engine.sanity.NonFiniteStateError` naming the replica,
        the agent and the time, and the call stops there (the state and ``step_count``
        are those at the end of that chunk). The check is one kernel that counts the
        non-finite agents on the device (``engine.sanity.count_nonfinite``; only when it
        finds one is the state copied back, to name it with ``check_state``), once per
        chunk. Measured at N = 3000 on 2 CPU cores (f64): 0.05 ms, 0.5 % of one step;
        a loop of ``step(1)`` ran 3 % slower with it (copying the state back for the
        check instead: 13 %), a long call 64 times less. Being under ~5 % of a step, it
        runs after every chunk, not only at the end of the call, so a long call stops
        within CHUNK_STEPS steps of the blow-up. ``taichi-school run`` steps with
        ``check_steps = False``: its loop checks every stretch itself, speed included.
        """
        check = self.check_steps if check is None else check
        remaining = _step_count(n)
        while remaining > 0:
            chunk = min(remaining, CHUNK_STEPS)
            self._advance_chunk(chunk)
            remaining -= chunk
            if check:
                self._check_finite()

    def _check_finite(self) -> None:
        """Raise NonFiniteStateError when the state is not finite (see :meth:`step`)."""
        f = self._school.fields
        bad = None
        if count_nonfinite(f, self.cfg.backend.precision):  # cheap; the host copy names the agent
            state = {"velocities": f.velocities.to_numpy(), "wrapped_positions": f.positions.to_numpy(),
                     "attraction": f.attraction.to_numpy(), "timer": f.timer.to_numpy()}
            bad = check_state(state, float(self.cfg.model.v0), limit=None)
        if bad is None:
            self._finite_step = self.step_count
            return
        r, i, what = bad
        t = self.time
        raise NonFiniteStateError(
            f"Simulation.step: replica {r}, agent {i}, t = {t:.6g} (step {self.step_count}): "
            f"{what} (last found finite at t = {self.time_at(self._finite_step):.6g})",
            r, i, t, self.step_count)

    def _advance_chunk(self, steps: int):
        school, kernels = self._school, self._kernels
        replica = school.replica
        never = np.iinfo(np.int32).max
        exact_steps: dict[int, set] = {}
        if self.grid.skin <= 0:
            exact_steps = {k: set(range(self.n_replicas)) for k in range(steps)}
        kernels.copy_state(school.fields, school.backup)
        while True:
            replica.violation.fill(never)
            self._launches.run(replica, steps, exact_steps)
            violation = replica.violation.to_numpy()
            late = [(int(k), r) for r, k in enumerate(violation) if k != never]
            if not late:
                break
            for k, r in late:
                exact_steps.setdefault(k, set()).add(r)
            self.exact_steps_taken += len(late)
            kernels.copy_state(school.backup, school.fields)
            kernels.load_stage_buffer(school.fields, school.work)
        self.step_count += steps

    def _diagnose(self):
        school = self._school
        self._kernels.diagnose(school.fields, school.work, school.cells, school.replica,
                               self.grid, self.model, self.capacity, school.diagnostics)
        return school.diagnostics

    def acceleration_terms(self) -> dict:
        """Each term of Eq. (1) divided by tau0, (R, N, 3) each, for the current state and Lambda_i."""
        terms = self._diagnose().terms.to_numpy()
        return {name: terms[k] for k, name in enumerate(TERM_NAMES)}

    def acceleration(self) -> np.ndarray:
        """dv/dt of Eq. (1), (R, N, 3), for the current state and Lambda_i (no timer change)."""
        return sum(self.acceleration_terms().values())

    def neighbour_lists(self):
        """(L_i indices (R, N, K) sorted by distance then index, -1 padded; |L_i| (R, N)).

        K is the largest N_u in the batch.
        """
        d = self._diagnose()
        return d.neighbour_index.to_numpy(), d.neighbour_count.to_numpy()

    def attraction_shell_sizes(self) -> np.ndarray:
        """|A_i| = #{j : r_e < |r_ij| <= r_a}, shape (R, N)."""
        return self._diagnose().shell_size.to_numpy()

    # --------------------------------------------------------------- files
    def save_state(self, path, extra: dict | None = None):
        """Write the full state to an .npz file atomically (temp file, fsync, rename).

        ``extra`` arrays (e.g. a run's record counters) are stored beside it.
        """
        st = self.state()
        path = Path(path)
        payload = {
            "format": np.array(STATE_FORMAT),
            "positions": st["positions"],
            "wrapped_positions": st["wrapped_positions"],
            "images": st["images"],
            "velocities": st["velocities"],
            "attraction": st["attraction"],
            "timer": st["timer"],
            "neighbour_count": st["neighbour_count"],
            "time": np.array(self.time),
            "time_origin": np.array(self._time_origin),
            "step_origin": np.array(self._step_origin),
            "step": np.array(self.step_count),
            "frozen": self.frozen.copy(),
            "box": self.box,
            "precision": np.array(self.cfg.backend.precision),
            "config": np.array(self.cfg.canonical_json()),
            "versions": np.array(json.dumps(backend.versions())),
        }
        clash = set(extra or ()) & set(payload)
        if clash:
            raise ValueError(f"save_state: extra keys {sorted(clash)} would replace state arrays")
        payload.update(extra or {})
        write_npz_atomic(path, payload)

    def load_state(self, path):
        """Load a state file written by :meth:`save_state` (or any .npz with positions, velocities)."""
        with read_state_file(path) as data:
            if "wrapped_positions" in data and "images" in data:
                self.set_state(data["wrapped_positions"], data["velocities"], data["attraction"],
                               data["timer"], images=data["images"],
                               time=float(data["time_origin"]), step=int(data["step_origin"]))
                self.step_count = self._finite_step = int(data["step"])
                if "frozen" in data and np.shape(data["frozen"]) == (self.n_replicas,) and \
                        np.any(data["frozen"]):
                    self.freeze_replicas(np.flatnonzero(np.asarray(data["frozen"])))
            else:
                self.set_state(data["positions"], data["velocities"],
                               data["attraction"] if "attraction" in data else None,
                               data["timer"] if "timer" in data else None,
                               time=float(data["time"]) if "time" in data else 0.0,
                               step=int(data["step"]) if "step" in data else 0)

    @classmethod
    def from_state(cls, path, cfg) -> "Simulation":
        """A Simulation for ``cfg`` continuing from the state file ``path``."""
        sim = cls(cfg, initialise=False)
        sim.load_state(path)
        return sim


def _step_count(n) -> int:
    """``n`` of :meth:`Simulation.step` as an int, or TypeError / ValueError naming it."""
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, numbers.Integral):
        raise TypeError(f"Simulation.step(n): n must be a non-negative integer number of steps, "
                        f"not {n!r} ({type(n).__name__})")
    if n < 0:
        raise ValueError(f"Simulation.step(n): n = {int(n)} is negative; give a number of steps >= 0")
    return int(n)


def write_npz_atomic(path, arrays: dict):
    """np.savez to a temporary file beside ``path``, fsync, then rename over ``path``."""
    with atomic_write(path, "wb") as handle:
        np.savez(handle, **arrays)
