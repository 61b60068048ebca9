"""The run loop behind ``taichi-school run``: one config, one folder, nothing lost.

A run advances a :class:`~taichi_school.simulation.Simulation` from its
config to ``integrator.t_end`` and records what it made in one folder
(default ``renders/<name>-<hash8>/`` relative to the current directory,
``hash8`` taken over the canonical JSON of the resolved config):

``run.json``
    The resolved config (as a dict and as YAML text), its hash, the replica
    seeds and control parameters, versions (taichi-school, Taichi, NumPy,
    Python), arch, precision, threads, host, start and end times, wall time,
    agent-steps per second, the time spent stepping and in each writer, and
    ``status``: ``running``, ``completed``, ``interrupted`` or ``failed``
    (with ``reason``). Written atomically at the start, at every checkpoint,
    and at the end, interruption or failure. ``sessions`` lists every
    invocation (the first one and each ``--resume``).
``config.yaml``
    The resolved config (the same as run.json's ``config_yaml``).
``observables.h5``
    :class:`ObservablesWriter`: the measurements of
    :func:`taichi_school.observables.observe` every ``output.observe_every``.
``trajectory.gsd`` (one replica) or ``trajectory-r000.gsd``, ``trajectory-r001.gsd``, ... (R > 1)
    :class:`TrajectoryWriter`: HOOMD-schema frames every ``output.trajectory_every``.
``analysis.h5`` (only when the config's ``analysis`` section switches a measurement on)
    :class:`taichi_school.analysis.online.OnlineAnalysisWriter`: the online MSD
    correlator, density map and swirl weight.
``checkpoint.npz``
    :meth:`Simulation.save_state` plus the number of records every writer had
    written (``records_<writer name>``), written atomically every
    ``output.checkpoint_every`` wall-clock seconds, at the end and on
    interruption; never over a state that failed the sanity check.

Writers on triggers (as in HOOMD-blue): every output is a :class:`Writer`
with a :class:`Periodic` trigger on the step number. The loop advances the
simulation by whole chunks to the next step at which some trigger fires (or
the end, or after about :data:`CHUNK_TARGET_S` seconds of stepping, so that
signals and wall-clock checkpoints are served promptly), then calls the
writers whose trigger fires there. Records are written at steps
``start + k * stride`` (``t = 0, observe_every, 2 observe_every, ...``),
the first one at the start. The movie writer (issue 5) plugs in here: append
a factory ``f(cfg, folder) -> Writer | None`` to :data:`WRITER_FACTORIES`, or
pass ``writers=`` to :func:`run`.

Interruption: the first SIGINT or SIGTERM lets the current chunk finish,
then writes the due records, a checkpoint, flushes and closes every file,
sets status ``interrupted``, prints the command that resumes the run and
exits with 130 (SIGINT) or 143 (SIGTERM). A second signal stops at once
(the last checkpoint is kept). ``--resume`` loads the checkpoint, truncates
every file to the record counts stored in it (records written after it by a
run killed with SIGKILL are dropped, never duplicated) and continues; the
files of a resumed run equal those of an uninterrupted one (bit for bit on
the CPU in float64). Without a checkpoint it starts again from t = 0.

Sanity check: after every chunk the state must be finite with every speed
<= :data:`SPEED_LIMIT` v0; otherwise the run stops, naming replica, agent
and time, with status ``failed``, exit code 1, and the last good checkpoint
kept.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import shlex
import signal
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .atomic import atomic_write

__all__ = [
    "RUN_FORMAT", "OBSERVABLES_FORMAT", "SPEED_LIMIT", "CHUNK_TARGET_S",
    "EXIT_COMPLETED", "EXIT_FAILED", "EXIT_USAGE", "EXIT_SIGINT", "EXIT_SIGTERM",
    "RunError", "RunResult", "Periodic", "Snapshot", "Writer", "ObservablesWriter",
    "TrajectoryWriter", "WRITER_FACTORIES", "default_writers", "default_run_folder",
    "read_run_json", "write_json_atomic", "truncate_gsd", "trajectory_paths", "run",
]

RUN_FORMAT = "taichi-school-run-1"
OBSERVABLES_FORMAT = "taichi-school-observables-1"
#: A speed above SPEED_LIMIT * v0 is far beyond any the model reaches: the run stops.
SPEED_LIMIT = 100.0
#: Longest stretch of stepping between two looks at signals and the wall clock.
CHUNK_TARGET_S = 0.25

EXIT_COMPLETED = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_SIGINT = 128 + signal.SIGINT    # 130
EXIT_SIGTERM = 128 + signal.SIGTERM  # 143

RUN_JSON = "run.json"
CONFIG_YAML = "config.yaml"
CHECKPOINT = "checkpoint.npz"
LOCK = ".lock"
#: Files of a run that ``--force`` removes (besides each writer's own file patterns).
RUN_FILE_PATTERNS = [RUN_JSON, CONFIG_YAML, CHECKPOINT, ".checkpoint-*.npz", "*.tmp"]


class RunError(Exception):
    """A mistake in how a run was asked for (existing folder, nothing to resume,
    another process in the folder ...): one line, exit code 2."""


@dataclass
class RunResult:
    """What :func:`run` did: ``status`` (completed, interrupted, failed), the
    process ``exit_code`` (0, 130/143, 1), the run ``folder`` and a ``message``."""
    status: str
    exit_code: int
    folder: Path
    message: str = ""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def write_json_atomic(path, obj) -> None:
    """JSON to a temporary file beside ``path``, fsync, then rename over ``path``."""
    with atomic_write(path, "w", encoding="utf-8") as handle:
        json.dump(obj, handle, indent=2, allow_nan=True)
        handle.write("\n")


def _write_text_atomic(path, text: str) -> None:
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def read_run_json(folder) -> dict | None:
    """The run.json of a run folder, or None when there is none.

    Raises :class:`RunError` when it exists but cannot be read."""
    path = Path(folder) / RUN_JSON
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RunError(f"{path} cannot be read ({exc}); use --force to start the run over") from None


def default_run_folder(cfg) -> Path:
    """``renders/<config name>-<hash8>`` relative to the current directory."""
    return Path("renders") / f"{cfg.name or 'config'}-{cfg.hash8()}"


def _display_path(path: Path) -> str:
    """``path`` relative to the current directory when it lies below it, else absolute."""
    path = Path(path).absolute()
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


# --------------------------------------------------------------------------- triggers and writers

@dataclass(frozen=True)
class Periodic:
    """Fires at steps ``phase + k * period`` (k = 0, 1, ...), like HOOMD's
    ``hoomd.trigger.Periodic``."""
    period: int
    phase: int = 0

    def __post_init__(self):
        if int(self.period) < 1:
            raise ValueError(f"trigger period must be >= 1 step, got {self.period}")

    def __call__(self, step: int) -> bool:
        return step >= self.phase and (step - self.phase) % self.period == 0

    def next_after(self, step: int) -> int:
        """The first step > ``step`` at which the trigger fires."""
        if step < self.phase:
            return self.phase
        return step + self.period - (step - self.phase) % self.period


@dataclass
class Snapshot:
    """The state at one step, handed to every writer whose trigger fires there.

    ``state`` is :meth:`Simulation.state` (NumPy arrays, (R, N, ...));
    ``time`` is the simulated time (``t = t_origin + (step - step_origin) dt``,
    from integer steps, so a resumed run records the same values).
    ``state["neighbour_count"]`` is |L_i| at the start of the step that led
    here (for the first record: of the initial state itself).
    """
    step: int
    time: float
    state: dict
    cfg: object
    sim: object
    cache: dict = field(default_factory=dict)


class Writer:
    """Base class of everything a run writes on a trigger.

    Subclasses set ``name`` (the checkpoint stores ``records_<name>``),
    ``trigger`` (a :class:`Periodic`) and ``file_patterns`` (globs relative to
    the run folder that ``--force`` removes), and implement:

    - ``open(ctx, resume_count)``: ``resume_count`` None starts new files;
      an int means "continue: keep exactly that many records" (truncate the
      rest) or raise :class:`RunError` if fewer exist;
    - ``write(snap)``: write one record for :class:`Snapshot` ``snap`` and
      increment ``count``;
    - ``flush()`` and ``close(meta)``: ``meta`` is the final run.json dict;
    - optionally ``checkpoint_state() -> dict[str, ndarray]`` and
      ``restore_state(state)``: a writer that accumulates (the online MSD
      correlator, the density map) returns its whole state with the record
      count; the checkpoint stores it as ``state_<name>__<key>``, and a
      resume hands it back to ``restore_state`` before ``open`` (an empty
      dict when the checkpoint holds none).

    ``ctx`` has ``cfg``, ``folder``, ``sim`` and ``meta`` (run.json as a dict).
    A trigger other than :class:`Periodic` needs ``__call__(step) -> bool`` and
    ``next_after(step) -> int`` (a Periodic with phase 0 is moved to the run's
    first step).
    ``seconds`` accumulates the wall time spent in ``write`` (reported in
    run.json ``timing.writers_s``). A movie writer, for example::

        class MovieFrames(Writer):
            name, file_patterns = "movie", ["movie*.mp4", "latest.png"]
            def __init__(self, cfg, folder):
                super().__init__(Periodic(cfg.render_stride))
                ...
            def open(self, ctx, resume_count):   # a movie cannot be truncated:
                ...                             # on resume start the next part
            def write(self, snap):
                ...                             # render snap.state, append the frame
                self.count += 1

        WRITER_FACTORIES.append(
            lambda cfg, folder: MovieFrames(cfg, folder) if cfg.render_stride else None)
    """
    name = "writer"
    file_patterns: list[str] = []

    def __init__(self, trigger: Periodic):
        self.trigger = trigger
        self.count = 0
        self.seconds = 0.0

    def open(self, ctx, resume_count: int | None) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def write(self, snap: Snapshot) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def flush(self) -> None:
        pass

    def close(self, meta: dict | None = None) -> None:
        pass

    def files(self, folder: Path) -> list[Path]:
        """The files of this writer that exist in ``folder``."""
        out = []
        for pattern in self.file_patterns:
            out.extend(sorted(Path(folder).glob(pattern)))
        return out


def _chunk_rows(row_bytes: int) -> int:
    """Records per HDF5 chunk: about 16 KiB, between 16 and 4096."""
    return int(min(4096, max(16, 16384 // max(1, row_bytes))))


class ObservablesWriter(Writer):
    """``observables.h5``: the time series of :func:`taichi_school.observables.observe`.

    Datasets (T records, R replicas), resizable along T, chunked, flushed
    after every record:

    - ``t`` (T,) float64 [tau0] and ``step`` (T,) int64;
    - ``P`` (T, R, 3), ``P_abs`` (T, R), ``M`` (T, R, 3), ``M_abs`` (T, R),
      ``R_o`` (T, R), ``S`` (T, R, 3) (S_1, S_2, S_3), ``axes`` (T, R, 3, 3)
      (``axes[t, r, a]`` = u_a), ``Theta_z`` (T, R), ``centre_of_mass``
      (T, R, 3) (continuous, unwrapped), ``n_clusters`` (T, R),
      ``largest_cluster_fraction`` (T, R), ``attraction_on_fraction`` (T, R),
      ``mean_neighbour_count`` (T, R).

    Each carries ``units``, ``formula`` and ``dims`` attributes. The root
    carries ``format``, ``name``, ``hash``, ``dt``, ``observe_every``,
    ``cluster_link_distance``, ``config`` (canonical JSON) and ``run``
    (run.json as a JSON string, rewritten when the file is closed);
    ``replicas/N_u``, ``replicas/lambda``, ``replicas/zeta`` and
    ``replicas/seed`` are (R,) datasets. The file is opened without HDF5 file
    locking, so it can be read while the run goes on (up to the last flush).
    """
    name = "observables"
    filename = "observables.h5"
    file_patterns = [filename]

    def __init__(self, cfg, folder):
        super().__init__(Periodic(cfg.observe_stride))
        self.cfg = cfg
        self.path = Path(folder) / self.filename
        self.L = np.asarray(cfg.box.L, dtype=np.float64)
        self.link = float(cfg.cluster_link_distance)
        self._file = None
        self.observe_seconds = 0.0

    def _open_file(self, mode):
        import h5py
        try:
            return h5py.File(self.path, mode, locking=False)
        except TypeError:  # h5py without the locking option
            return h5py.File(self.path, mode)

    def open(self, ctx, resume_count):
        if resume_count:
            if not self.path.is_file():
                raise RunError(f"cannot resume: {self.path} is missing but the checkpoint counts "
                               f"{resume_count} records in it; use --force to start over")
            try:
                f = self._open_file("r+")
            except OSError as exc:
                raise RunError(f"cannot resume: {self.path} cannot be opened ({exc}); use --force "
                               "to start over") from None
            have = f["t"].shape[0] if "t" in f else 0
            if have < resume_count:
                f.close()
                raise RunError(f"cannot resume: {self.path} holds {have} records but the checkpoint "
                               f"counts {resume_count}; use --force to start over")
            for name in self._series(f):
                ds = f[name]
                if ds.shape[0] < resume_count:
                    f.close()
                    raise RunError(f"cannot resume: {self.path}: dataset {name} holds {ds.shape[0]} "
                                   f"records, the checkpoint counts {resume_count}; use --force")
                ds.resize(resume_count, axis=0)
            f.flush()
            self._file = f
            self.count = resume_count
        else:
            f = self._open_file("w")
            self._write_root(f, ctx)
            f.flush()
            self._file = f
            self.count = 0

    @staticmethod
    def _series(f):
        import h5py
        return [k for k, v in f.items() if isinstance(v, h5py.Dataset)]

    def _write_root(self, f, ctx):
        cfg = self.cfg
        f.attrs["format"] = OBSERVABLES_FORMAT
        f.attrs["name"] = cfg.name or ""
        f.attrs["hash"] = cfg.hash8()
        f.attrs["dt"] = float(cfg.integrator.dt)
        f.attrs["observe_every"] = float(cfg.output.observe_every)
        f.attrs["cluster_link_distance"] = self.link
        f.attrs["config"] = cfg.canonical_json()
        f.attrs["run"] = json.dumps(ctx.meta)
        f.attrs["units"] = "lengths in r_e, times in tau0, speeds in r_e/tau0"
        write_replica_table(f, cfg)

    def _create(self, values: dict):
        from .observables import OBSERVABLE_METADATA
        f = self._file
        for name, value, meta, dims in [
            ("t", np.float64(0), {"units": "tau0", "formula": "t = t_0 + (step - step_0) dt"}, "t"),
            ("step", np.int64(0), {"units": "1", "formula": "RK4 steps of dt"}, "t"),
        ] + [(k, v, OBSERVABLE_METADATA.get(k, {}), None) for k, v in values.items()]:
            value = np.asarray(value)
            shape = value.shape
            if dims is None:
                dims = "t, replica" + {1: ", component", 2: ", axis, component"}.get(len(shape) - 1, "")
            rows = _chunk_rows(value.nbytes)
            ds = f.create_dataset(name, shape=(0,) + shape, maxshape=(None,) + shape,
                                  chunks=(rows,) + shape, dtype=value.dtype)
            for key, text in meta.items():
                ds.attrs[key] = text
            ds.attrs["dims"] = dims

    def write(self, snap):
        from .observables import observe
        t0 = time.perf_counter()
        st = snap.state
        values = observe(st["positions"], st["velocities"], self.L, self.link,
                         attraction=st["attraction"], neighbour_counts=st["neighbour_count"])
        snap.cache["observables"] = values
        t1 = time.perf_counter()
        f = self._file
        if "t" not in f:
            self._create(values)
        n = self.count
        rows = {"t": np.float64(snap.time), "step": np.int64(snap.step), **values}
        for name, value in rows.items():
            ds = f[name]
            ds.resize(n + 1, axis=0)
            ds[n] = value
        f.flush()
        self.count = n + 1
        self.observe_seconds += t1 - t0
        self.seconds += time.perf_counter() - t0

    def flush(self):
        if self._file is not None:
            self._file.flush()

    def close(self, meta=None):
        if self._file is None:
            return
        try:
            if meta is not None:
                self._file.attrs["run"] = json.dumps(meta)
            self._file.flush()
        finally:
            self._file.close()
            self._file = None


def trajectory_paths(folder, n_replicas: int) -> list[Path]:
    """``trajectory.gsd`` for one replica, ``trajectory-r000.gsd`` ... for R > 1."""
    folder = Path(folder)
    if n_replicas == 1:
        return [folder / "trajectory.gsd"]
    return [folder / f"trajectory-r{r:03d}.gsd" for r in range(n_replicas)]


def truncate_gsd(path, n_frames: int) -> int:
    """Keep the first ``n_frames`` frames of a GSD file (rewritten atomically,
    chunk by chunk, when it holds more). Returns the frames it held before."""
    import gsd.fl
    path = Path(path)
    with gsd.fl.open(str(path), "r") as src:
        have = src.nframes
        if have <= n_frames:
            return have
        tmp = path.with_name(path.name + ".truncate.tmp")
        names = src.find_matching_chunk_names("")
        with gsd.fl.open(str(tmp), "w", application=src.application, schema=src.schema,
                         schema_version=src.schema_version) as dst:
            for frame in range(n_frames):
                for name in names:
                    if src.chunk_exists(frame, name):
                        dst.write_chunk(name, src.read_chunk(frame, name))
                dst.end_frame()
            dst.flush()
    with open(tmp, "rb+") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    return have


class TrajectoryWriter(Writer):
    """HOOMD-schema GSD frames (``gsd.hoomd``), one file per replica (see
    :func:`trajectory_paths`), flushed after every frame. Each frame holds:

    - ``configuration/step``, ``configuration/box`` = (L_x, L_y, L_z, 0, 0, 0),
      ``configuration/dimensions`` = 3;
    - ``particles/N``, ``particles/types`` = ["fish"];
    - ``particles/position`` (float32): positions wrapped into the box and
      shifted to HOOMD's [-L/2, L/2) convention (taichi-school's [0, L) minus L/2);
    - ``particles/velocity`` (float32) and ``particles/image`` (int32), so that
      ``position + image * L`` is the continuous position minus L/2;
    - ``log/particles/attraction`` (float32): Lambda_i;
      ``log/particles/neighbour_count`` (int32): |L_i|;
      ``log/taichi_school/time`` (float64, shape (1,)): t.

    Opens in OVITO and in ``gsd.hoomd.open``.
    """
    name = "trajectory"
    file_patterns = ["trajectory.gsd", "trajectory-r*.gsd", "trajectory*.gsd.truncate.tmp"]

    def __init__(self, cfg, folder):
        super().__init__(Periodic(cfg.trajectory_stride))
        self.cfg = cfg
        self.paths = trajectory_paths(folder, cfg.n_replicas)
        self.L = np.asarray(cfg.box.L, dtype=np.float64)
        self._files = []

    def open(self, ctx, resume_count):
        import gsd.hoomd
        if resume_count:
            for path in self.paths:
                if not path.is_file():
                    raise RunError(f"cannot resume: {path} is missing but the checkpoint counts "
                                   f"{resume_count} frames in it; use --force to start over")
                try:
                    have = truncate_gsd(path, resume_count)
                except (OSError, RuntimeError, ValueError) as exc:
                    raise RunError(f"cannot resume: {path} cannot be read ({exc}); use --force "
                                   "to start over") from None
                if have < resume_count:
                    raise RunError(f"cannot resume: {path} holds {have} frames but the checkpoint "
                                   f"counts {resume_count}; use --force to start over")
            self._files = [gsd.hoomd.open(str(p), "r+") for p in self.paths]
            self.count = resume_count
        else:
            self._files = [gsd.hoomd.open(str(p), "w") for p in self.paths]
            self.count = 0

    def frame(self, snap, r: int):
        """The gsd.hoomd.Frame of replica ``r`` of ``snap``."""
        import gsd.hoomd
        st = snap.state
        L32 = self.L.astype(np.float32)
        half = L32 / np.float32(2)
        pos = (st["wrapped_positions"][r] - self.L / 2).astype(np.float32)
        img = st["images"][r].astype(np.int32).copy()
        hi = pos >= half  # float32 rounding may reach +L/2: fold into the next image
        pos = np.where(hi, pos - L32, pos)
        img = img + hi
        lo = pos < -half
        pos = np.where(lo, pos + L32, pos)
        img = img - lo
        frame = gsd.hoomd.Frame()
        frame.configuration.step = int(snap.step)
        frame.configuration.box = [float(self.L[0]), float(self.L[1]), float(self.L[2]), 0.0, 0.0, 0.0]
        frame.configuration.dimensions = 3
        frame.particles.N = int(pos.shape[0])
        frame.particles.types = ["fish"]
        frame.particles.position = np.ascontiguousarray(pos, dtype=np.float32)
        frame.particles.velocity = np.ascontiguousarray(st["velocities"][r], dtype=np.float32)
        frame.particles.image = np.ascontiguousarray(img, dtype=np.int32)
        frame.log["particles/attraction"] = np.ascontiguousarray(st["attraction"][r], dtype=np.float32)
        frame.log["particles/neighbour_count"] = np.ascontiguousarray(st["neighbour_count"][r],
                                                                      dtype=np.int32)
        frame.log["taichi_school/time"] = np.array([snap.time], dtype=np.float64)
        return frame

    def write(self, snap):
        t0 = time.perf_counter()
        for r, traj in enumerate(self._files):
            traj.append(self.frame(snap, r))
            traj.flush()
        self.count += 1
        self.seconds += time.perf_counter() - t0

    def flush(self):
        for traj in self._files:
            traj.flush()

    def close(self, meta=None):
        files, self._files = self._files, []
        for traj in files:
            try:
                traj.flush()
            finally:
                traj.close()


#: Extra writers: factories ``f(cfg, folder) -> Writer | None`` called by
#: :func:`default_writers` after the observables and trajectory writers (the
#: movie writer of the renderer goes here).
WRITER_FACTORIES: list[Callable] = []


def _online_analysis_writer(cfg, folder):
    """The online measurements of the ``analysis`` config section (None when all are off)."""
    from .analysis.online import online_analysis_writer
    return online_analysis_writer(cfg, folder)


def _movie_writer(cfg, folder):
    """Movie, latest.png and snapshots of the ``render`` config section (None when off)."""
    from .pictures import movie_writer
    return movie_writer(cfg, folder)


WRITER_FACTORIES.extend([_online_analysis_writer, _movie_writer])


def default_writers(cfg, folder) -> list[Writer]:
    """The writers of a run: observables, trajectory (unless
    ``output.trajectory_every`` is null), then those of :data:`WRITER_FACTORIES`."""
    folder = Path(folder)
    writers: list[Writer] = [ObservablesWriter(cfg, folder)]
    if cfg.trajectory_stride is not None:
        writers.append(TrajectoryWriter(cfg, folder))
    for factory in WRITER_FACTORIES:
        w = factory(cfg, folder)
        if w is not None:
            writers.append(w)
    names = [w.name for w in writers]
    if len(set(names)) != len(names):
        raise ValueError(f"writer names must be unique, got {names}")
    return writers


# --------------------------------------------------------------------------- progress

class _Progress:
    """A tqdm bar on a terminal, else a plain log line every ~5 % of the run."""

    def __init__(self, run, mode: str):
        self.run = run
        self.mode = mode
        self.bar = None
        self.t_start = self.run.time_of(self.run.start_step)
        self.duration = (self.run.end_step - self.run.start_step) * self.run.dt
        self.next_log = 0.05
        self.mark = None  # (wall, step) after the first chunk (compile excluded from rates)
        if mode == "bar":
            from tqdm import tqdm
            done = (self.run.sim.step_count - self.run.start_step) * self.run.dt
            self.bar = tqdm(total=round(self.duration, 9), initial=round(done, 9), unit="tau0",
                            file=sys.stderr, dynamic_ncols=True, leave=True,
                            bar_format="{l_bar}{bar}| t={n:.4g}/{total:.4g} [{elapsed}<{remaining}{postfix}]",
                            desc=self.run.cfg.name or "run")
            self.next_log = 2.0

    def rate(self, step: int) -> float | None:
        if self.mark is None:
            return None
        wall = time.perf_counter() - self.mark[0]
        if wall <= 0 or step <= self.mark[1]:
            return None
        return (step - self.mark[1]) * self.run.agents / wall

    def update(self, step: int) -> None:
        if self.mark is None:
            self.mark = (time.perf_counter(), step)
            rate = None
        else:
            rate = self.rate(step)
        done = (step - self.run.start_step) * self.run.dt
        if self.bar is not None:
            if rate is not None:
                self.bar.set_postfix_str(f"{rate:.3g} agent-steps/s", refresh=False)
            if step >= self.run.end_step:
                self.bar.n = self.bar.total
                self.bar.refresh()
            else:
                self.bar.update(round(done - self.bar.n, 9))
            return
        if self.mode != "log" or self.duration <= 0:
            return
        frac = done / self.duration
        if frac + 1e-12 < self.next_log or frac >= 1.0:
            return
        while self.next_log <= frac + 1e-12:
            self.next_log += 0.05
        eta = ""
        if rate:
            left = (self.run.end_step - step) * self.run.agents / rate
            eta = f", ETA {_dt.timedelta(seconds=round(left))}"
        rate_text = f", {rate:.3g} agent-steps/s" if rate else ""
        self.run.log(f"t = {self.run.time_of(step):.6g}/{self.run.time_of(self.run.end_step):.6g} "
                     f"({100 * frac:.0f}%){rate_text}{eta}")

    def write(self, msg: str) -> None:
        if self.bar is not None:
            self.bar.write(msg, file=sys.stderr)
        else:
            print(msg, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# --------------------------------------------------------------------------- the run

class _HardStop(BaseException):
    """A second SIGINT/SIGTERM: stop at once."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


class _Blowup(Exception):
    def __init__(self, message):
        super().__init__(message)


@dataclass
class _Context:
    cfg: object
    folder: Path
    sim: object
    meta: dict


class _Lock:
    """An exclusive flock on ``<folder>/.lock`` held for the whole run."""

    def __init__(self, folder: Path):
        self.path = folder / LOCK
        self.handle = None

    def acquire(self) -> None:
        try:
            import fcntl
        except ImportError:  # not POSIX: no protection against two runs in one folder
            return
        self.handle = open(self.path, "a+")
        try:
            fcntl.flock(self.handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.handle.seek(0)
            who = self.handle.read().strip()
            self.handle.close()
            self.handle = None
            raise RunError(f"another taichi-school process ({who or 'unknown pid'}) is running in "
                           f"{_display_path(self.path.parent)}") from None
        self.handle.seek(0)
        self.handle.truncate()
        self.handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        self.handle.flush()

    def release(self) -> None:
        if self.handle is not None:
            self.handle.close()
            self.handle = None


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def check_state(state: dict, v0: float, limit: float = SPEED_LIMIT):
    """None if every replica's state is finite with speeds <= ``limit * v0``,
    else ``(replica, agent, description)`` of the first offending agent."""
    v = state["velocities"]
    bad_v = ~np.all(np.isfinite(v), axis=-1)
    bad_x = ~np.all(np.isfinite(state["wrapped_positions"]), axis=-1)
    bad_a = ~(np.isfinite(state["attraction"]) & np.isfinite(state["timer"]))
    bad = bad_v | bad_x | bad_a
    if np.any(bad):
        r, i = (int(k) for k in np.argwhere(bad)[0])
        if bad_v[r, i]:
            what = f"velocity {tuple(float(x) for x in v[r, i])} is not finite"
        elif bad_x[r, i]:
            what = f"position {tuple(float(x) for x in state['wrapped_positions'][r, i])} is not finite"
        else:
            what = (f"attraction {float(state['attraction'][r, i])} / timer "
                    f"{float(state['timer'][r, i])} is not finite")
        return r, i, what
    speed = np.sqrt(np.sum(np.asarray(v, dtype=np.float64) ** 2, axis=-1))
    fast = speed > limit * v0
    if np.any(fast):
        r, i = (int(k) for k in np.argwhere(fast)[0])
        return r, i, f"speed {float(speed[r, i]):.6g} exceeds {limit:g} v0 = {limit * v0:g}"
    return None


class _Run:
    def __init__(self, cfg, folder: Path, *, resume: bool, force: bool, writers, progress: str,
                 resume_command: str | None, command: list[str] | None):
        self.cfg = cfg
        self.folder = Path(folder)
        self.resume = resume
        self.force = force
        self.writers = writers
        self.progress_mode = progress
        self.resume_command = resume_command or (
            f"taichi-school run {shlex.quote(_display_path(self.folder))} --resume")
        self.command = command
        self.dt = float(cfg.integrator.dt)
        self.agents = int(cfg.model.N) * int(cfg.n_replicas)
        self.sim = None
        self.lock = _Lock(self.folder)
        self.stop_signal = None
        self._closing = False
        self._old_handlers = {}
        self.progress = None
        self.meta: dict = {}
        self.session: dict = {}
        self.timing = {"stepping_s": 0.0, "checking_s": 0.0, "checkpoint_s": 0.0}
        self.last_checkpoint = None  # dict describing it
        self.start_step = 0
        self.end_step = 0

    # ------------------------------------------------------------ helpers
    def log(self, msg: str) -> None:
        line = f"taichi-school: {msg}"
        if self.progress is not None:
            self.progress.write(line)
        else:
            print(line, file=sys.stderr, flush=True)

    def time_of(self, step: int) -> float:
        """Simulated time at ``step``, from integer steps (see Simulation.time_at)."""
        return float(self.sim.time_at(step))

    # ------------------------------------------------------------ folder decisions
    def prepare(self):
        """Check the folder and take its lock. Returns the checkpoint to resume from, None
        (start at t = 0) or "completed" (a --resume of a finished run)."""
        folder = self.folder
        where = _display_path(folder)
        if folder.exists() and not folder.is_dir():
            raise RunError(f"{where} exists and is not a folder")
        created = not folder.exists()
        folder.mkdir(parents=True, exist_ok=True)
        self._created_folder = created
        self.lock.acquire()
        prior = read_run_json(folder) if not self.force else None
        ours = [p for w in self.writers for p in w.files(folder)] + \
            [folder / n for n in (RUN_JSON, CHECKPOINT) if (folder / n).exists()]
        if self.force:
            self._remove_outputs()
            return None
        if prior is None:
            if self.resume:
                raise RunError(f"nothing to resume in {where} (no run.json); run without --resume "
                               "to start the run")
            if ours:
                raise RunError(f"{where} holds output files ({', '.join(p.name for p in ours)}) but no "
                               "run.json; use --force to overwrite them or --out to choose another folder")
            return None
        status = prior.get("status", "unknown")
        if prior.get("hash") != self.cfg.hash8():
            raise RunError(f"{where} holds a run of another config (hash {prior.get('hash')}, this "
                           f"config {self.cfg.hash8()}); use --force to overwrite it or --out to "
                           "choose another folder")
        if not self.resume:
            if status == "completed":
                raise RunError(f"a completed run of this config is already in {where}; use --force "
                               "to run it again or --out to choose another folder")
            raise RunError(f"an unfinished run of this config (status {status}, t = "
                           f"{prior.get('t', '?')}) is in {where}; use --resume to continue it or "
                           "--force to start over")
        if status == "completed":
            return "completed"
        self.meta = prior
        ckpt = folder / CHECKPOINT
        return ckpt if ckpt.is_file() else None

    def _remove_outputs(self) -> None:
        paths = set()
        for pattern in RUN_FILE_PATTERNS:
            paths.update(self.folder.glob(pattern))
        for w in self.writers:
            paths.update(w.files(self.folder))
        for p in sorted(paths):
            if p.is_file():
                p.unlink()

    # ------------------------------------------------------------ metadata
    def _base_meta(self) -> dict:
        cfg = self.cfg
        from . import backend
        params = cfg.replica_parameters()
        b = cfg.backend
        return {
            "format": RUN_FORMAT,
            "name": cfg.name,
            "hash": cfg.hash8(),
            "folder": str(self.folder.absolute()),
            "status": "running",
            "reason": None,
            "config": cfg.to_dict(),
            "config_yaml": cfg.to_yaml(),
            "seeds": cfg.replica_seeds(),
            "replica_parameters": {k: np.asarray(v).tolist() for k, v in params.items()},
            "n_agents": int(cfg.model.N),
            "n_replicas": int(cfg.n_replicas),
            "dt": self.dt,
            "versions": backend.versions(),
            "arch": b.arch,
            "precision": b.precision,
            "threads": b.threads,
            "cpu_count": os.cpu_count(),
            "host": platform.node(),
            "platform": platform.platform(),
            "started": _now(),
            "ended": None,
            "wall_time_s": 0.0,
            "agent_steps": 0,
            "agent_steps_per_s": None,
            "files": {},
            "records": {},
            "checkpoint": None,
            "timing": {},
            "sessions": [],
            "resume_command": self.resume_command,
        }

    def _update_meta(self, status: str | None = None, reason: str | None = None) -> None:
        m, s = self.meta, self.session
        step = self.sim.step_count
        s["end_step"] = step
        s["wall_time_s"] = time.perf_counter() - self._wall0
        s["timing"] = self._timing()
        if status is not None:
            s["status"] = status
            m["status"] = status
            m["reason"] = reason
            if status != "running":
                s["ended"] = m["ended"] = _now()
        m["step"] = step
        m["t"] = self.time_of(step)
        m["start_step"] = self.start_step
        m["end_step"] = self.end_step
        m["t_end"] = self.time_of(self.end_step)
        m["records"] = {w.name: w.count for w in self.writers}
        m["checkpoint"] = self.last_checkpoint
        sessions = m["sessions"]
        wall = sum(float(x.get("wall_time_s") or 0.0) for x in sessions)
        steps = sum(max(0, int(x.get("end_step", x["start_step"])) - int(x["start_step"]))
                    for x in sessions)
        m["wall_time_s"] = wall
        m["agent_steps"] = steps * self.agents
        m["agent_steps_per_s"] = steps * self.agents / wall if wall > 0 else None
        total: dict = {}
        for x in sessions:
            for key, value in (x.get("timing") or {}).items():
                if isinstance(value, dict):
                    sub = total.setdefault(key, {})
                    for k2, v2 in value.items():
                        sub[k2] = sub.get(k2, 0.0) + v2
                else:
                    total[key] = total.get(key, 0.0) + value
        stepping = total.get("stepping_s", 0.0)
        if stepping > 0:
            total["agent_steps_per_s_stepping"] = steps * self.agents / stepping
            total["observe_over_stepping"] = total.get("observing_s", 0.0) / stepping
        m["timing"] = total

    def _timing(self) -> dict:
        t = dict(self.timing)
        t["writers_s"] = {w.name: w.seconds for w in self.writers}
        obs = [w for w in self.writers if isinstance(w, ObservablesWriter)]
        t["observing_s"] = sum(w.observe_seconds for w in obs)
        return t

    def _write_meta(self) -> None:
        write_json_atomic(self.folder / RUN_JSON, self.meta)

    # ------------------------------------------------------------ checkpoints
    def checkpoint(self) -> None:
        t0 = time.perf_counter()
        sim = self.sim
        payload = {}
        payload["run_format"] = np.array(RUN_FORMAT)
        payload["run_start_step"] = np.array(self.start_step, dtype=np.int64)
        payload["run_end_step"] = np.array(self.end_step, dtype=np.int64)
        for w in self.writers:
            payload[f"records_{w.name}"] = np.array(w.count, dtype=np.int64)
            if hasattr(w, "checkpoint_state"):  # accumulator state that must survive a resume
                for key, value in w.checkpoint_state().items():
                    payload[f"state_{w.name}__{key}"] = np.asarray(value)
        sim.save_state(self.folder / CHECKPOINT, extra=payload)
        step = sim.step_count
        self.last_checkpoint = {"file": CHECKPOINT, "step": step, "t": self.time_of(step),
                                "written": _now(),
                                "records": {w.name: w.count for w in self.writers}}
        self._last_ckpt_wall = time.monotonic()
        self.timing["checkpoint_s"] += time.perf_counter() - t0
        self._update_meta()
        self._write_meta()

    def _load_checkpoint(self, path: Path) -> dict:
        from .simulation import Simulation
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except Exception as exc:  # noqa: BLE001
            raise RunError(f"cannot resume: {path} cannot be read ({exc}); use --force to start "
                           "over") from None
        stored = str(data.get("config", ""))
        if stored and stored != self.cfg.canonical_json():
            raise RunError(f"cannot resume: {path} was written for another config; use --force to "
                           "start over")
        counts = {}
        for w in self.writers:
            key = f"records_{w.name}"
            if key not in data:
                raise RunError(f"cannot resume: {path} has no record count for writer {w.name!r}; "
                               "use --force to start over")
            counts[w.name] = int(data[key])
        for w in self.writers:
            if hasattr(w, "restore_state"):
                prefix = f"state_{w.name}__"
                w.restore_state({k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)})
        if "run_start_step" not in data or "run_end_step" not in data:
            raise RunError(f"cannot resume: {path} is not a run checkpoint; use --force to start over")
        self.sim = Simulation.from_state(path, self.cfg)
        self.start_step = int(data["run_start_step"])
        self.end_step = int(data["run_end_step"])
        step = self.sim.step_count
        self.last_checkpoint = {"file": CHECKPOINT, "step": step, "t": self.time_of(step),
                                "written": None, "records": counts}
        return counts

    # ------------------------------------------------------------ signals
    def _install_signals(self):
        self._old_handlers = {}
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, frame):
            if self._closing:  # already writing the last files: let that finish
                self.log(f"{_signal_name(signum)} received: already stopping, closing the files")
                return
            if self.stop_signal is None:
                self.stop_signal = signum
                self.log(f"{_signal_name(signum)} received: finishing the current steps, then a "
                         "checkpoint (send it again to stop at once)")
            else:
                raise _HardStop(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old_handlers[sig] = signal.signal(sig, handler)
            except (ValueError, OSError):
                pass

    def _restore_signals(self):
        for sig, old in self._old_handlers.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):
                pass
        self._old_handlers = {}

    # ------------------------------------------------------------ main
    def execute(self) -> RunResult:
        from .simulation import Simulation
        where = _display_path(self.folder)
        self.opened = []
        try:
            plan = self.prepare()
            if plan == "completed":
                return RunResult("completed", EXIT_COMPLETED, self.folder,
                                 f"the run in {where} is already completed; nothing to resume")
            counts = None
            fresh_meta = not self.meta
            try:
                if isinstance(plan, Path):
                    counts = self._load_checkpoint(plan)
                else:
                    self.sim = Simulation(self.cfg)
                    self.start_step = self.sim.step_count
                    self.end_step = self.start_step + int(self.cfg.integrator.n_steps)
            except RunError:
                raise
            except (ValueError, RuntimeError, OSError) as exc:
                raise RunError(f"cannot start the run: {exc}") from None
            for w in self.writers:  # records at start + k * period
                if isinstance(w.trigger, Periodic) and w.trigger.phase == 0:
                    w.trigger = Periodic(w.trigger.period, self.start_step)
            if fresh_meta:
                self.meta = self._base_meta()
            m = self.meta
            m["status"], m["reason"], m["ended"] = "running", None, None
            m["resume_command"] = self.resume_command
            m["files"] = {"run": RUN_JSON, "config": CONFIG_YAML, "checkpoint": CHECKPOINT,
                          **{w.name: [self._relative(p) for p in self._writer_paths(w)]
                             for w in self.writers}}
            m.pop("traceback", None)
            for s in m.get("sessions", []):
                if s.get("status") == "running":
                    s["status"] = "killed"  # that process died without updating run.json
            self._wall0 = time.perf_counter()
            self.session = {"started": _now(), "ended": None, "status": "running",
                            "resumed": counts is not None or not fresh_meta,
                            "start_step": self.sim.step_count, "end_step": self.sim.step_count,
                            "pid": os.getpid(), "host": platform.node(),
                            "command": self.command, "wall_time_s": 0.0}
            m.setdefault("sessions", []).append(self.session)
            self._update_meta("running")
            ctx = _Context(self.cfg, self.folder, self.sim, m)
            try:
                for w in self.writers:
                    w.open(ctx, None if counts is None else counts[w.name])
                    self.opened.append(w)
            except BaseException:
                m["sessions"].pop()
                self._close_writers(None)
                raise
            _write_text_atomic(self.folder / CONFIG_YAML, self.cfg.to_yaml())
            self._write_meta()
            return self._run_loop(fresh_start=counts is None)
        finally:
            self.lock.release()

    def _relative(self, p: Path) -> str:
        try:
            return str(Path(p).relative_to(self.folder))
        except ValueError:
            return str(p)

    @staticmethod
    def _writer_paths(w) -> list[Path]:
        if hasattr(w, "paths"):
            return list(w.paths)
        if hasattr(w, "path"):
            return [w.path]
        return []

    def _close_writers(self, meta) -> None:
        opened, self.opened = self.opened, []
        for w in opened:
            try:
                w.close(meta)
            except Exception as exc:  # noqa: BLE001
                self.log(f"closing the {w.name} writer failed: {exc}")

    def _fire(self, snap: Snapshot) -> None:
        for w in self.writers:
            if w.trigger(snap.step):
                w.write(snap)

    def _state(self) -> dict:
        t0 = time.perf_counter()
        st = self.sim.state()
        self.timing["state_transfer_s"] = self.timing.get("state_transfer_s", 0.0) + \
            time.perf_counter() - t0
        return st

    def _check(self, state: dict, step: int) -> None:
        t0 = time.perf_counter()
        bad = check_state(state, float(self.cfg.model.v0))
        self.timing["checking_s"] += time.perf_counter() - t0
        if bad is not None:
            r, i, what = bad
            t = self.time_of(step)
            good = self.time_of(self._good_step)
            ck = self.last_checkpoint
            kept = (f"the last good checkpoint (t = {ck['t']:.6g}) is kept" if ck
                    else "there is no checkpoint")
            raise _Blowup(f"replica {r}, agent {i}, t = {t:.6g}: {what} (the state was good at "
                          f"t = {good:.6g}; {kept})")
        self._good_step = step

    def _run_loop(self, fresh_start: bool) -> RunResult:
        import taichi as ti
        sim, cfg = self.sim, self.cfg
        status, reason, exit_code = "running", None, EXIT_COMPLETED
        self._good_step = sim.step_count
        self._last_ckpt_wall = time.monotonic()
        ckpt_every = float(cfg.output.checkpoint_every)
        self._install_signals()
        try:
            try:
                if self.progress_mode == "auto":
                    mode = "bar" if sys.stderr.isatty() else "log"
                else:
                    mode = self.progress_mode
                self.progress = _Progress(self, mode)
                verb = "running" if fresh_start else "resuming"
                self.log(f"{verb} {cfg.name} ({cfg.model.N} agents x {cfg.n_replicas} replica"
                         f"{'s' if cfg.n_replicas != 1 else ''}, t = {self.time_of(sim.step_count):.6g}"
                         f" -> {self.time_of(self.end_step):.6g}) in {_display_path(self.folder)}")
                step = sim.step_count
                end = self.end_step
                pending = None
                if fresh_start:
                    st = self._state()
                    self._check(st, step)
                    if any(w.trigger(step) for w in self.writers):
                        snap = Snapshot(step, self.time_of(step), st, cfg, sim)
                        if step < end:
                            pending = snap  # |L_i| of this state is known after the first step
                        else:
                            snap.state["neighbour_count"] = sim.neighbour_lists()[1]
                            self._fire(snap)
                cap = 1
                while step < end and self.stop_signal is None:
                    target = min([end, step + cap] + [w.trigger.next_after(step) for w in self.writers])
                    if pending is not None:
                        target = step + 1
                    t0 = time.perf_counter()
                    sim.step(target - step)
                    ti.sync()
                    elapsed = time.perf_counter() - t0
                    self.timing["stepping_s"] += elapsed
                    per_step = elapsed / (target - step)
                    step = target
                    grow = max(4 * cap, 4)
                    cap = int(min(max(1.0, CHUNK_TARGET_S / per_step), grow)) if per_step > 0 else grow
                    st = self._state()
                    self._check(st, step)
                    if pending is not None:
                        pending.state["neighbour_count"] = st["neighbour_count"]
                        self._fire(pending)
                        pending = None
                    self._fire(Snapshot(step, self.time_of(step), st, cfg, sim))
                    self.progress.update(step)
                    if time.monotonic() - self._last_ckpt_wall >= ckpt_every and step < end:
                        self.checkpoint()
                if step >= end:
                    status = "completed"
                else:
                    status, exit_code = "interrupted", 128 + int(self.stop_signal)
                    reason = f"{_signal_name(self.stop_signal)} at t = {self.time_of(step):.6g}"
                for w in self.opened:
                    w.flush()
                self.checkpoint()
            except _Blowup as exc:
                status, reason, exit_code = "failed", str(exc), EXIT_FAILED
            except _HardStop as exc:
                status, exit_code = "interrupted", 128 + int(exc.signum)
                ck = self.last_checkpoint
                reason = (f"second {_signal_name(exc.signum)}: stopped at once without a new "
                          "checkpoint; a resume continues from "
                          + (f"t = {ck['t']:.6g}" if ck else "t = 0"))
            except KeyboardInterrupt:
                status, exit_code = "interrupted", EXIT_SIGINT
                reason = "KeyboardInterrupt: stopped without a new checkpoint"
            except Exception as exc:  # noqa: BLE001 - recorded, then reported as one line
                status, exit_code = "failed", EXIT_FAILED
                reason = f"{type(exc).__name__}: {exc}"
                self.meta["traceback"] = traceback.format_exc()
        finally:
            self._closing = True
            try:
                if self.progress is not None:
                    self.progress.close()
                self.progress = None
                if status == "running":  # an exception we did not expect left the loop
                    status, reason, exit_code = "failed", "unexpected stop", EXIT_FAILED
                self._update_meta(status, reason)
                self._close_writers(self.meta)
                try:
                    self._write_meta()
                except Exception as exc:  # noqa: BLE001
                    self.log(f"writing {RUN_JSON} failed: {exc}")
            finally:
                self._restore_signals()
        where = _display_path(self.folder)
        if status == "completed":
            m = self.meta
            rate = m.get("agent_steps_per_s")
            msg = (f"completed {cfg.name} in {where} (t = {m['t']:.6g}, "
                   f"{m['wall_time_s']:.1f} s" + (f", {rate:.3g} agent-steps/s" if rate else "") + ")"
                   + "".join(f"\n    {line}" for line in final_summary(self.folder)))
        elif status == "interrupted":
            msg = f"interrupted ({reason}); resume with:\n    {self.resume_command}"
        else:
            msg = f"run failed: {reason}; see {_display_path(self.folder / RUN_JSON)}"
        return RunResult(status, exit_code, self.folder, msg)


def write_replica_table(h5, cfg):
    """The ``replicas`` group of an HDF5 file: N_u, lambda, zeta and seed, each (R,)."""
    g = h5.create_group("replicas")
    params = cfg.replica_parameters()
    for key in ("N_u", "lambda", "zeta"):
        g.create_dataset(key, data=np.asarray(params[key]))
    g.create_dataset("seed", data=np.asarray(cfg.replica_seeds(), dtype=np.uint32))
    g.attrs["description"] = ("control parameters and seed of every replica r (the R axis of "
                              "every time series)")
    return g


def final_summary(folder, max_replicas: int = 4) -> list[str]:
    """A few lines for the user at the end of a run: the last recorded observables of
    the first replicas, and the files the run folder holds."""
    folder = Path(folder)
    lines = []
    path = folder / ObservablesWriter.filename
    try:
        import h5py
        with h5py.File(path, "r", locking=False) as h5:
            if len(h5["t"]):
                t = float(h5["t"][-1])
                for r in range(min(h5["P_abs"].shape[1], max_replicas)):
                    lines.append(f"replica {r} at t = {t:.6g}: P = {h5['P_abs'][-1, r]:.3f}, "
                                 f"M = {h5['M_abs'][-1, r]:.3f}, R_o = {h5['R_o'][-1, r]:.2f}, "
                                 f"Theta_z = {h5['Theta_z'][-1, r]:+.3f}, "
                                 f"clusters = {int(h5['n_clusters'][-1, r])}")
    except (OSError, KeyError, ImportError):
        pass
    files = sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if files:
        lines.append("files: " + ", ".join(files))
    return lines


def run(cfg, out=None, *, resume: bool = False, force: bool = False, writers=None,
        progress: str = "auto", resume_command: str | None = None,
        command: list[str] | None = None, log_result: bool = True) -> RunResult:
    """Run ``cfg`` (a :class:`~taichi_school.config.RunConfig`) into ``out``
    (default :func:`default_run_folder`).

    ``resume``: continue the run in ``out`` from its checkpoint; ``force``:
    remove a previous run's files first. ``writers``: the list of
    :class:`Writer` (default :func:`default_writers`). ``progress``: "auto"
    (a tqdm bar when stderr is a terminal, else log lines), "bar", "log" or
    "none". ``resume_command`` is the command printed on interruption
    (default ``taichi-school run <folder> --resume``).

    Returns a :class:`RunResult`; raises :class:`RunError` for a mistake in
    how the run was asked for (nothing is changed then).
    """
    if resume and force:
        raise RunError("--resume and --force exclude each other: --resume continues the run in the "
                       "folder, --force starts it over")
    folder = Path(out) if out is not None else default_run_folder(cfg)
    if writers is None:
        writers = default_writers(cfg, folder)
    job = _Run(cfg, folder, resume=resume, force=force, writers=writers, progress=progress,
               resume_command=resume_command, command=command)
    try:
        result = job.execute()
    except RunError:
        if getattr(job, "_created_folder", False):
            _remove_if_empty(folder)
        raise
    if log_result and result.message:
        print(f"taichi-school: {result.message}", file=sys.stderr, flush=True)
    return result


def _remove_if_empty(folder: Path) -> None:
    try:
        lock = folder / LOCK
        if lock.exists() and [p.name for p in folder.iterdir()] == [LOCK]:
            lock.unlink()
        folder.rmdir()
    except OSError:
        pass
