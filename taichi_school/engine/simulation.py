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

import json
import numbers
from pathlib import Path

import numpy as np

from ..errors import StaleSimulationError
from ..files import atomic_write
from . import backend
from .diagnostics import TERM_NAMES, Diagnostics  # noqa: F401 (TERM_NAMES: the API's)
from .geometry import wrap_positions
from .grid import (CANDIDATE_CAPACITY, NEIGHBOUR_SKIN, SERIAL_BELOW, STEP_LIST_CAPACITY,  # noqa: F401
                   Grid, make_grid)
from .launches import StepLaunches
from .model import model_constants
from .sanity import (
    NonFiniteStateError,
    check_fields_fit,
    check_state,
    count_nonfinite,
    field_bytes,
)
from .state import SchoolState
from .statefile import HELD_KEY, StateArrays, read_state_file

STATE_FORMAT = "taichi-school-state-1"


#: Steps per replay unit of Simulation.step (see there).
CHUNK_STEPS = 64


class Simulation(Diagnostics):
    """R replicas of N agents of Ito & Uchida's model, advanced by RK4 on Taichi.

    Replica r uses entry r of every array of ``cfg.replica_parameters()`` (the control
    parameters N_u, lambda, zeta), kept as :attr:`replica_parameters`. Lengths are in r_e, times in
    tau0; host arrays are NumPy, vectors (R, N, 3).

    Parameters
    ----------
    cfg : taichi_school.config.RunConfig
        A validated configuration; ``cfg.backend`` initialises Taichi (once per process
        for the same settings).
    initialise : bool, optional
        Start from ``cfg.initial`` (default); False leaves every agent at rest at the
        origin, for :meth:`set_state` or :meth:`load_state` to fill.

    Raises
    ------
    taichi_school.engine.sanity.FieldsTooLargeError
        (a ConfigError and a MemoryError) before Taichi is initialised, when the fields
        for R x N agents (:attr:`field_bytes`) do not fit the machine's memory or Taichi's
        int32 indexing.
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
        """How steps without exact replicas spread over the threads.

        ``"replicas"`` (CPU: each replica's whole steps on one thread) or ``"agents"`` (a
        launch per RK4 stage, the only way on GPUs); see :mod:`engine.launches
        <taichi_school.engine.launches>`. Both give the same bits. It may be set between
        steps; another value raises a ValueError naming the allowed ones.
        """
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
        """Set the state of every replica; every held replica is released.

        An array of the shape of one replica is used for every replica.

        Parameters
        ----------
        positions : array_like
            (N, 3) or (R, N, 3), in r_e, anywhere: they are wrapped into the box and the
            image counters set, unless ``images`` is given (then they must lie in [0, L)).
        velocities : array_like
            (N, 3) or (R, N, 3), in r_e/tau0.
        attraction, timer : array_like, optional
            (N,) or (R, N): Lambda_i and the time left in its period (tau0); default 0.
        time : float, optional
            The simulated time of this state, in tau0.
        step : int, optional
            Its step count (:attr:`step_count`).
        images : array_like, optional
            (N, 3) or (R, N, 3) int periodic image counters of wrapped ``positions``.

        Raises
        ------
        ValueError
            An array of another shape, or with NaN or infinite values.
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
        self._school.replica.held.fill(0)
        self._held = np.zeros(R, dtype=bool)
        self._time_origin = float(time)
        self._step_origin = int(step)
        self.step_count = int(step)
        self._finite_step = int(step)  # the last step whose state was found finite

    @property
    def time(self) -> float:
        """The simulated time after the last step, in tau0 (see :meth:`time_at`)."""
        return self.time_at(self.step_count)

    def time_at(self, step: int) -> float:
        """The simulated time at a step, computed from integer steps.

        A resumed run so reports exactly the times an uninterrupted one does.

        Parameters
        ----------
        step : int
            A step count (:attr:`step_count`).

        Returns
        -------
        float
            t_origin + (step - step_origin) dt, in tau0.
        """
        return self._time_origin + (int(step) - self._step_origin) * self.dt

    def state(self) -> dict:
        """The state, copied to NumPy (see :mod:`taichi_school.engine.state`).

        Returns
        -------
        dict
            ``positions`` (R, N, 3) continuous (unwrapped) and ``wrapped_positions`` in
            [0, L), r_e; ``velocities`` (R, N, 3), r_e/tau0; ``attraction`` (R, N),
            Lambda_i; ``timer`` (R, N), tau0; ``images`` (R, N, 3) int; ``neighbour_count``
            (R, N), |L_i| at the start of the last step; ``held`` (R,) bool, the held
            replicas; ``time`` (tau0) and ``step``.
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
            "held": self._held.copy(),
            "time": self.time,
            "step": self.step_count,
        }

    def hold_replicas(self, replicas) -> None:
        """Hold ``replicas`` where they are from now on: the stepping kernels skip them.

        A replica whose state blew up so cannot touch the others (each replica's result
        never depends on the others). Its NaN and infinite values become 0 (a position 0
        lies in the box), so that binning it stays safe; the other replicas' state is left
        bit for bit as it is. ``state()["held"]`` says which replicas are held; it is
        saved and loaded with the state; :meth:`set_state` releases them all.

        Parameters
        ----------
        replicas : iterable of int
            Replica indices, in [0, R).

        Raises
        ------
        ValueError
            An index outside [0, R).
        """
        replicas = sorted({int(r) for r in replicas})
        if not replicas:
            return
        if replicas[0] < 0 or replicas[-1] >= self.n_replicas:
            raise ValueError(f"hold_replicas: replica indices must lie in [0, {self.n_replicas})")
        f = self._school.fields
        for field in (f.positions, f.velocities, f.attraction, f.timer):
            values = field.to_numpy()
            values[replicas] = np.nan_to_num(values[replicas], nan=0.0, posinf=0.0, neginf=0.0)
            field.from_numpy(values)
        self._kernels.load_stage_buffer(f, self._school.work)
        self._held[replicas] = True
        self._school.replica.held.from_numpy(self._held.astype(np.int32))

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

        Steps run in chunks of up to :data:`CHUNK_STEPS`. After a chunk the kernels
        report, per replica, the first step in which an agent moved skin/4 or more within
        the step (the Verlet lists were then not valid); the chunk is replayed from a copy
        with that step in exact mode for that replica, until no step is left unreported.
        A step's mode depends only on the state, so results do not depend on how ``n`` is
        split into calls, and each replica's result does not depend on the others.

        Parameters
        ----------
        n : int, optional
            Steps, >= 0 (0 does nothing).
        check : bool, optional
            After every chunk, check that positions, velocities, Lambda_i and timers are
            finite (default :attr:`check_steps`, True): one kernel counts the non-finite
            agents on the device, and only when it finds one is the state copied back to
            name it. Checking every chunk, not only at the end, stops a long call within
            CHUNK_STEPS steps of a blow-up. ``taichi-school run`` passes False: its loop
            checks every stretch itself, speed included.

        Raises
        ------
        TypeError
            ``n`` is not an integer (a bool, a float, a string...).
        ValueError
            ``n`` is negative.
        taichi_school.engine.sanity.NonFiniteStateError
            A NaN or an infinity, naming the replica, the agent and the time; the state
            and :attr:`step_count` are those at the end of that chunk.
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

    # --------------------------------------------------------------- files
    def save_state(self, path, extra: dict | None = None):
        """Write the full state to an .npz file atomically (temporary file, fsync, rename).

        Parameters
        ----------
        path : str or os.PathLike
            The file to write.
        extra : dict, optional
            Arrays stored beside the state (e.g. a run's record counters).

        Raises
        ------
        ValueError
            A key of ``extra`` would replace a state array.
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
            HELD_KEY: self._held.copy(),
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
        """Load a state file written by :meth:`save_state` (or any .npz with positions and
        velocities); the held replicas it names are held again.

        Parameters
        ----------
        path : str, os.PathLike or StateArrays
            The .npz file, or its arrays as :func:`.statefile.read_state_file` read them.
        """
        with (path if isinstance(path, StateArrays) else read_state_file(path)) as data:
            if "wrapped_positions" in data and "images" in data:
                self.set_state(data["wrapped_positions"], data["velocities"], data["attraction"],
                               data["timer"], images=data["images"],
                               time=float(data["time_origin"]), step=int(data["step_origin"]))
                self.step_count = self._finite_step = int(data["step"])
                if HELD_KEY in data and np.shape(data[HELD_KEY]) == (self.n_replicas,) and \
                        np.any(data[HELD_KEY]):
                    self.hold_replicas(np.flatnonzero(np.asarray(data[HELD_KEY])))
            else:
                self.set_state(data["positions"], data["velocities"],
                               data["attraction"] if "attraction" in data else None,
                               data["timer"] if "timer" in data else None,
                               time=float(data["time"]) if "time" in data else 0.0,
                               step=int(data["step"]) if "step" in data else 0)

    @classmethod
    def from_state(cls, path, cfg) -> "Simulation":
        """A Simulation for ``cfg`` continuing from the state file ``path``.

        Parameters
        ----------
        path : str, os.PathLike or StateArrays
            A state file (:meth:`save_state`), or its arrays (see :meth:`load_state`).
        cfg : taichi_school.config.RunConfig
            The configuration to continue with.

        Returns
        -------
        Simulation
        """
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
    """``np.savez`` to a temporary file beside ``path``, fsync, then rename over ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        The file to write.
    arrays : dict
        Name -> array.
    """
    with atomic_write(path, "wb") as handle:
        np.savez(handle, **arrays)
