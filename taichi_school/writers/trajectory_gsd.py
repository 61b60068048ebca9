"""``trajectory.gsd``: HOOMD-schema frames (OVITO, VMD, freud read them), the writer and the one reader.

- :class:`TrajectoryWriter` (the run's ``trajectory`` writer, made by :func:`trajectory_writer`);
- :class:`TrajectoryReader`: frames of one such file (``taichi-school render`` and
  :func:`taichi_school.analysis.rundata.read_trajectory` read through it);
- :func:`trajectory_paths` (the file names) and :func:`truncate_gsd` (resume).
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import RunError, UsageError
from .base import Periodic, Writer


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
    """Write HOOMD-schema GSD frames (``gsd.hoomd``) of every replica to the run folder:
    ``trajectory.gsd`` for one replica, ``trajectory-r000.gsd`` ... for R > 1 (see
    :func:`trajectory_paths`).

    Trigger: :class:`~taichi_school.writers.base.Periodic`, every
    ``output.trajectory_every / dt`` steps from the run's start (no writer when it is
    null). Each file gets T frames of its replica's N agents, flushed after every
    frame; a frame sets (``gsd.hoomd`` stores a chunk only where it differs from its
    default, or in frames after the first from frame 0):

    ==================================  =======  =======  =============================
    frame field                         shape    dtype    units
    ==================================  =======  =======  =============================
    ``configuration/step``              (1,)     uint64   RK4 steps of dt
    ``configuration/box``               (6,)     float32  r_e: (L_x, L_y, L_z, 0, 0, 0)
    ``configuration/dimensions``        (1,)     uint8    3
    ``particles/N``                     (1,)     uint32   N
    ``particles/types``                 -        -        ["fish"]
    ``particles/position``              (N, 3)   float32  r_e, wrapped into [-L/2, L/2)
    ``particles/velocity``              (N, 3)   float32  r_e/tau0
    ``particles/image``                 (N, 3)   int32    boxes
    ``log/particles/attraction``        (N,)     float32  1: Lambda_i (0 or lambda)
    ``log/particles/neighbour_count``   (N,)     int32    agents: |L_i|
    ``log/taichi_school/time``          (1,)     float64  tau0: t
    ==================================  =======  =======  =============================

    Positions follow HOOMD's box [-L/2, L/2) (taichi-school's [0, L) minus L/2), and
    ``position + image * L`` is the continuous position minus L/2. The files open in
    OVITO, VMD, freud and ``gsd.hoomd.open``; :class:`TrajectoryReader` reads them back.

    Resume: every file is cut back to the checkpoint's frame count
    (:func:`truncate_gsd`) and appended to; :class:`~taichi_school.errors.RunError`
    when a file is missing, cannot be read or holds fewer frames.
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

    def output_paths(self):
        return list(self.paths)

    def close(self, meta=None):
        files, self._files = self._files, []
        for traj in files:
            try:
                traj.flush()
            finally:
                traj.close()


def trajectory_writer(cfg, folder):
    """The :class:`TrajectoryWriter` of ``cfg``, or None when ``output.trajectory_every`` is null."""
    if cfg.trajectory_stride is None:
        return None
    return TrajectoryWriter(cfg, folder)


# --------------------------------------------------------------------------- reading

class TrajectoryFrame(NamedTuple):
    """One frame of a trajectory: ``positions`` are continuous (GSD position plus image
    times the box, float64, in HOOMD's convention: add L/2 for taichi-school's [0, L)),
    ``velocities`` float64, ``box`` the frame's (L_x, L_y, L_z)."""
    step: int
    time: float
    positions: np.ndarray
    velocities: np.ndarray
    box: np.ndarray


class TrajectoryReader:
    """The frames of one GSD file written by :class:`TrajectoryWriter` (or any
    HOOMD-schema GSD file)::

        with TrajectoryReader(path) as traj:
            times = traj.times              # (T,) tau0
            last = traj.frame(len(traj) - 1)

    ``times`` come from ``log/taichi_school/time``; a file without them gets
    ``step * dt`` (NaN when ``dt`` is None). Raises
    :class:`~taichi_school.errors.UsageError` when the file cannot be read.
    """

    def __init__(self, path, dt: float | None = None):
        import gsd.hoomd
        self.path = Path(path)
        try:
            self._traj = gsd.hoomd.open(str(path), "r")
        except Exception as exc:  # noqa: BLE001 - any unreadable file
            raise UsageError(f"{path}: cannot be read as a GSD trajectory ({exc})") from None
        f = self._traj.file
        times = []
        for i in range(len(self._traj)):
            if f.chunk_exists(frame=i, name="log/taichi_school/time"):
                times.append(float(f.read_chunk(frame=i, name="log/taichi_school/time")[0]))
            elif dt is None:
                times.append(float("nan"))
            else:
                step = f.read_chunk(frame=i, name="configuration/step") if \
                    f.chunk_exists(frame=i, name="configuration/step") else [i]
                times.append(float(step[0]) * dt)
        self.times = np.asarray(times, dtype=np.float64)

    def __len__(self) -> int:
        return len(self._traj)

    def frame(self, i: int, box=None) -> TrajectoryFrame:
        """Frame ``i``, its positions unwrapped with ``box`` (default: the frame's own
        box, which GSD stores in float32)."""
        frame = self._traj[int(i)]
        L = np.asarray(frame.configuration.box[:3], dtype=np.float64)
        unwrap = L if box is None else np.asarray(box, dtype=np.float64)
        pos = np.asarray(frame.particles.position, dtype=np.float64)
        img = frame.particles.image
        if img is not None and len(img) == len(pos):
            pos = pos + np.asarray(img, dtype=np.float64) * unwrap
        return TrajectoryFrame(int(frame.configuration.step), float(self.times[int(i)]), pos,
                               np.asarray(frame.particles.velocity, dtype=np.float64), L)

    def close(self) -> None:
        self._traj.close()

    def __enter__(self) -> "TrajectoryReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
