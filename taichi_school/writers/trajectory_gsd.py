"""``trajectory.gsd``: HOOMD-schema frames (OVITO, VMD, freud read them), the writer.

- :class:`TrajectoryWriter` (the run's ``trajectory`` writer, made by :func:`trajectory_writer`);
- :func:`truncate_gsd` (resume).

The file names (:func:`taichi_school.runfolder.trajectory_paths`) and the one reader
(:class:`taichi_school.runfolder.TrajectoryReader`) are the run-folder format's.
"""
from __future__ import annotations

import errno
import os
import struct
import time
from pathlib import Path

import numpy as np

from ..engine.geometry import relative_positions
from ..errors import OutputError, RunError
from ..files import LinkedFileError, check_own_file, claim_own_file, give_usual_mode
from ..observables import polar_order, rotational_order
from ..runfolder import trajectory_paths
from .base import Periodic, Writer
from .h5 import ignore_sigxfsz

#: One body length in r_e (docs/model.md §3.1: 1 r_e = 1.5 body lengths): the agents'
#: ``particles/diameter``, times ``model.r_e``.
BODY_LENGTH = 2.0 / 3.0


def heading_quaternions(velocities) -> np.ndarray:
    """Unit quaternions q = (w, x, y, z) that rotate e_x onto each heading h = v/|v|.

    The rotation by the angle between e_x and h about e_x x h,
    q = (1 + h_x, 0, -h_z, h_y) / sqrt(2 (1 + h_x)), with 1 + h_x computed as
    (h_y^2 + h_z^2)/(1 - h_x) where h_x < 0 (no cancellation near -e_x). The rotated
    axis is R(q) e_x = (1 - 2 (y^2 + z^2), 2 (x y + w z), 2 (x z - w y)) = h.

    Parameters
    ----------
    velocities : array_like, shape (N, 3)
        [r_e/tau0].

    Returns
    -------
    numpy.ndarray of float64, shape (N, 4)
        q [1]. A heading exactly along -e_x gives (0, 0, 0, 1) (a half turn about e_z);
        an agent with v = 0 (no heading) the identity (1, 0, 0, 0).
    """
    v = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
    speed = np.linalg.norm(v, axis=1)
    moving = speed > 0
    h = np.divide(v, speed[:, None], out=np.zeros_like(v), where=moving[:, None])
    hx, hy, hz = h[:, 0], h[:, 1], h[:, 2]
    side = hy * hy + hz * hz
    back = np.where(hx < 0, 1.0 - hx, 1.0)
    one_plus = np.where(hx < 0, side / back, 1.0 + hx)
    q = np.stack([one_plus, np.zeros_like(hx), -hz, hy], axis=1)
    norm = np.sqrt(np.einsum("ni,ni->n", q, q))
    q = np.divide(q, norm[:, None], out=np.zeros_like(q), where=norm[:, None] > 0)
    q[moving & (norm == 0)] = (0.0, 0.0, 0.0, 1.0)  # exactly -e_x: a half turn about e_z
    q[~moving] = (1.0, 0.0, 0.0, 0.0)
    return q


def truncate_gsd(path, n_frames: int) -> int:
    """Keep the first ``n_frames`` frames of a GSD file (rewritten atomically,
    chunk by chunk, when it holds more).

    The copy goes to ``<name>.truncate.tmp`` (:func:`_truncate_tmp`), created anew (one
    a killed truncation left is removed first), never through a link; the rename then
    replaces ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        The GSD file.
    n_frames : int
        The frames to keep.

    Returns
    -------
    int
        The frames it held before.

    Raises
    ------
    LinkedFileError
        When ``path`` or the temporary name is a link or not a regular file.
    """
    import gsd.fl
    path = Path(path)
    check_own_file(path)
    with gsd.fl.open(str(path), "r") as src:
        have = src.nframes
        if have <= n_frames:
            return have
        tmp = _truncate_tmp(path)
        if check_own_file(tmp):
            os.unlink(tmp)  # a copy a killed truncation left
        claim_own_file(tmp)
        names = src.find_matching_chunk_names("")
        with gsd.fl.open(str(tmp), "w", application=src.application, schema=src.schema,
                         schema_version=src.schema_version) as dst:
            for frame in range(n_frames):
                for name in names:
                    if src.chunk_exists(frame, name):
                        dst.write_chunk(name, src.read_chunk(frame, name))
                dst.end_frame()
            dst.flush()
    give_usual_mode(tmp)  # GSD creates its files 0640
    with open(tmp, "rb+") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    return have


def _truncate_tmp(path: Path) -> Path:
    """The temporary copy :func:`truncate_gsd` makes of ``path``."""
    return path.with_name(path.name + ".truncate.tmp")


def gsd_frames(path) -> int:
    """The frames the GSD file ``path`` holds (opened to read only)."""
    import gsd.fl
    with gsd.fl.open(str(path), "r") as f:
        return int(f.nframes)


# --------------------------------------------------------------------------- room for a frame
#
# GSD (gsd.fl, C) cannot take a failed write everywhere: when growing its chunk index
# fails it goes on writing index entries over the old index, and the file is corrupt.
# So before a frame is handed to GSD, the writer checks that the file may grow by
# everything the frame can take (its data, its index entries, and when the index is
# nearly full the doubled index GSD writes at the end): under the file-size limit
# (``ulimit -f``) and within the free space of the filesystem. When it may not, the
# frame is not written and the run stops with the file whole.

#: Bytes beyond a frame's data that a flush may write (index entries, a grown name list).
GSD_FRAME_MARGIN = 64 * 1024
#: At most this many chunks per frame (index entries) are counted on.
GSD_MAX_CHUNKS = 64
_INDEX_ENTRY = 32  # bytes of a gsd_index_entry


def _gsd_index(fd: int) -> tuple[int, int]:
    """(entries allocated, entries used) of the chunk index of the GSD file ``fd``, from
    its header and a bisection of the index (entries are written in order, unused ones
    are zero)."""
    head = os.pread(fd, 24, 0)
    if len(head) < 24:
        return 0, 0
    _, location, allocated = struct.unpack("<QQQ", head)
    lo, hi = 0, int(allocated)  # the first unused entry lies in [lo, hi]
    while lo < hi:
        mid = (lo + hi) // 2
        raw = os.pread(fd, 8, location + mid * _INDEX_ENTRY + 16)  # its location field
        if len(raw) == 8 and struct.unpack("<q", raw)[0] != 0:
            lo = mid + 1
        else:
            hi = mid
    return int(allocated), lo


def _frame_bytes(frame) -> int:
    """The bytes of every array of a gsd.hoomd.Frame."""
    total = 0
    for part in (frame.configuration, frame.particles):
        for value in vars(part).values():
            if isinstance(value, np.ndarray):
                total += value.nbytes
    for value in frame.log.values():
        total += np.asarray(value).nbytes
    return total


def no_room_for(fd: int, data_bytes: int) -> OSError | None:
    """Why the GSD file ``fd`` may not grow by a frame of ``data_bytes`` (see above):
    an OSError EFBIG (over the file-size limit) or ENOSPC (not enough free space), or
    None when it may."""
    try:
        import resource
    except ImportError:  # not POSIX: no file-size limit to look at
        resource = None
    allocated, used = _gsd_index(fd)
    need = data_bytes + GSD_FRAME_MARGIN
    if used + GSD_MAX_CHUNKS > allocated:  # this flush may double the index, at the end
        need += 2 * max(allocated, GSD_MAX_CHUNKS) * _INDEX_ENTRY
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0] if resource is not None else -1
    if soft >= 0 and soft != resource.RLIM_INFINITY and os.fstat(fd).st_size + need > soft:
        return OSError(errno.EFBIG, os.strerror(errno.EFBIG))
    if not hasattr(os, "fstatvfs"):
        return None
    st = os.fstatvfs(fd)
    free = (st.f_bfree if hasattr(os, "geteuid") and os.geteuid() == 0 else st.f_bavail) * st.f_frsize
    if st.f_blocks and need > free:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return None


class TrajectoryWriter(Writer):
    """Write HOOMD-schema GSD frames (``gsd.hoomd``) of every replica to the run folder:
    ``trajectory.gsd`` for one replica, ``trajectory-r000.gsd`` ... for R > 1 (see
    :func:`~taichi_school.runfolder.trajectory_paths`).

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
    ``particles/orientation``           (N, 4)   float32  1: (w, x, y, z), e_x -> v/|v|
    ``particles/diameter``              (N,)     float32  r_e: one body length, 2/3 r_e
    ``log/particles/attraction``        (N,)     float32  1: Lambda_i (0 or lambda)
    ``log/particles/neighbour_count``   (N,)     int32    agents: |L_i|
    ``log/taichi_school/time``          (1,)     float64  tau0: t
    ``log/taichi_school/P``, ``M``      (3,)     float64  1: polar, rotational order vector
    ``log/taichi_school/P_abs``, ...    (1,)     float64  1: |P|, |M| (``M_abs``)
    ==================================  =======  =======  =============================

    ``orientation`` is the unit quaternion that rotates the x axis onto the agent's
    heading (:func:`heading_quaternions`), so OVITO and freud draw and read headings;
    ``diameter`` is :data:`BODY_LENGTH` times ``model.r_e``. P and M are those of
    ``observables.h5`` (:func:`taichi_school.observables.polar_order`,
    :func:`~taichi_school.observables.rotational_order`) at the frame's step.

    Positions follow HOOMD's box [-L/2, L/2) (taichi-school's [0, L) minus L/2), and
    ``position + image * L`` is the continuous position minus L/2. The files open in
    OVITO, VMD, freud and ``gsd.hoomd.open``;
    :class:`~taichi_school.runfolder.TrajectoryReader` reads them back.

    Resume: every file is cut back to the checkpoint's frame count
    (:func:`truncate_gsd`) and appended to; :class:`~taichi_school.errors.RunError`
    when a file is missing, cannot be read or holds fewer frames.

    Write errors: a frame goes to GSD only when the file has room for it
    (:func:`no_room_for`), so a full disk or the file-size limit stops the run with
    every earlier frame readable; :meth:`write` raises
    :class:`~taichi_school.errors.OutputError` naming the file, the OS error and the
    frames it keeps (also when GSD itself reports a failed write), and nothing more
    is written to the files.

    Parameters
    ----------
    cfg : RunConfig
        The run's config (``output.trajectory_every``, the box, ``model.r_e``, R).
    folder : str or os.PathLike
        The run folder.
    """
    name = "trajectory"

    def __init__(self, cfg, folder):
        super().__init__(Periodic(cfg.trajectory_stride))
        self.cfg = cfg
        self.paths = trajectory_paths(folder, cfg.n_replicas)
        self.L = np.asarray(cfg.box.L, dtype=np.float64)
        self.diameter = np.float32(BODY_LENGTH * float(cfg.model.r_e))
        self._files = []
        self._fds = []  # read-only, to look at each file's size and index
        self.error: OutputError | None = None

    def _check_for_resume(self, path: Path, resume_count: int) -> None:
        """RunError unless ``path`` is a plain file of one name holding at least
        ``resume_count`` frames (reading only)."""
        try:
            there = check_own_file(path, hard=True)  # appended to in place
        except LinkedFileError as exc:
            raise RunError(f"cannot resume: {exc}") from None
        if not there:
            raise RunError(f"cannot resume: {path} is missing but the checkpoint counts "
                           f"{resume_count} frames in it; use --force to start over")
        try:
            have = gsd_frames(path)
        except (OSError, RuntimeError, ValueError) as exc:
            raise RunError(f"cannot resume: {path} cannot be read ({exc}); use --force "
                           "to start over") from None
        if have < resume_count:
            raise RunError(f"cannot resume: {path} holds {have} frames but the checkpoint "
                           f"counts {resume_count}; use --force to start over")

    def prepare(self, ctx, resume_count):
        """On a resume: check, reading only, every file (:meth:`_check_for_resume`)."""
        if resume_count:
            for path in self.paths:
                self._check_for_resume(path, resume_count)

    def open(self, ctx, resume_count):
        """Create the files, or cut them back to ``resume_count`` frames and append.

        Raises :class:`~taichi_school.errors.RunError` when a file to resume cannot be,
        :class:`~taichi_school.errors.OutputError` when a new one cannot be made.
        """
        import gsd.hoomd
        ignore_sigxfsz()
        self.error = None
        if resume_count:
            for path in self.paths:
                self._check_for_resume(path, resume_count)
                try:
                    truncate_gsd(path, resume_count)
                except LinkedFileError as exc:
                    raise RunError(f"cannot resume: {exc}") from None
                except (OSError, RuntimeError, ValueError) as exc:
                    raise RunError(f"cannot resume: {path} cannot be read ({exc}); use --force "
                                   "to start over") from None
            self._files = [gsd.hoomd.open(str(p), "r+") for p in self.paths]
            self.count = resume_count
        else:
            self._files = []
            for p in self.paths:
                try:
                    claim_own_file(p)  # GSD opens by name: make the name a plain file of ours
                except OSError as exc:
                    self.close()
                    raise OutputError(p, exc) from None
                self._files.append(gsd.hoomd.open(str(p), "w"))
                give_usual_mode(p)  # GSD creates its files 0640, whatever the umask
            self.count = 0
        self._fds = [os.open(p, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0)) for p in self.paths]

    ORDER = ("P", "M", "P_abs", "M_abs")

    def order(self, snap) -> dict[str, np.ndarray]:
        """The order parameters of ``snap``: the observables writer's, when it recorded
        this snapshot, else computed as it does (from the same positions and velocities).

        Parameters
        ----------
        snap : Snapshot

        Returns
        -------
        dict of str to numpy.ndarray
            "P", "M" (R, 3) and "P_abs", "M_abs" (R,) [1].
        """
        cached = snap.cache.get("observables") if isinstance(snap.cache, dict) else None
        if cached is not None and all(k in cached for k in self.ORDER):
            return {k: np.asarray(cached[k], dtype=np.float64) for k in self.ORDER}
        st = snap.state
        v = np.asarray(st["velocities"], dtype=np.float64)
        c = relative_positions(np.asarray(st["positions"], dtype=np.float64), self.L)
        P, M = polar_order(v), rotational_order(c, v)
        return {"P": P, "M": M, "P_abs": np.linalg.norm(P, axis=-1),
                "M_abs": np.linalg.norm(M, axis=-1)}

    def frame(self, snap, r: int, order=None):
        """The gsd.hoomd.Frame of replica ``r`` of ``snap``.

        Parameters
        ----------
        snap : Snapshot
        r : int
            The replica.
        order : dict, optional
            :meth:`order`'s result (computed when None).

        Returns
        -------
        gsd.hoomd.Frame
        """
        import gsd.hoomd
        order = self.order(snap) if order is None else order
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
        frame.particles.orientation = heading_quaternions(st["velocities"][r]).astype(np.float32)
        frame.particles.diameter = np.full(pos.shape[0], self.diameter, dtype=np.float32)
        frame.log["particles/attraction"] = np.ascontiguousarray(st["attraction"][r], dtype=np.float32)
        frame.log["particles/neighbour_count"] = np.ascontiguousarray(st["neighbour_count"][r],
                                                                      dtype=np.int32)
        frame.log["taichi_school/time"] = np.array([snap.time], dtype=np.float64)
        for key in self.ORDER:  # (3,) vectors, (1,) magnitudes
            value = np.asarray(order[key], dtype=np.float64)
            frame.log[f"taichi_school/{key}"] = np.ascontiguousarray(value.reshape(value.shape[0], -1)[r])
        return frame

    def write(self, snap):
        """Append one frame of ``snap`` to each file; OutputError when one cannot take it."""
        t0 = time.perf_counter()
        if self.error is not None:  # a write failed: nothing more goes to the files
            raise self.error
        order = self.order(snap)
        for r, traj in enumerate(self._files):
            frame = self.frame(snap, r, order)
            short = no_room_for(self._fds[r], _frame_bytes(frame))
            if short is not None:
                self._fail(self.paths[r], short)
            try:
                traj.append(frame)
                traj.flush()
            except (OSError, RuntimeError) as exc:
                self._fail(self.paths[r], exc)
        self.count += 1
        self.seconds += time.perf_counter() - t0

    def _fail(self, path, exc) -> None:
        if not isinstance(exc, OSError):
            exc = OSError(errno.EIO, str(exc))
        n = self.count
        self.error = OutputError(path, exc, f"the file stays readable with its first {n} frame"
                                 f"{'s' if n != 1 else ''}" if n else
                                 "the file stays readable, with no frame")
        raise self.error

    def flush(self):
        if self.error is not None:
            raise self.error
        for path, traj in zip(self.paths, self._files):
            try:
                traj.flush()
            except (OSError, RuntimeError) as exc:
                self._fail(path, exc)

    def output_paths(self):
        return list(self.paths)

    def planned_paths(self):
        """The trajectories and the temporary copies a resume's truncation makes."""
        return list(self.paths) + [_truncate_tmp(p) for p in self.paths]

    def appended_paths(self):
        return list(self.paths)

    def close(self, meta=None):
        """Close every file (after a failed write too: GSD then writes nothing it had
        not already taken); raises :class:`~taichi_school.errors.OutputError` when a
        close fails and no write had."""
        files, self._files = self._files, []
        fds, self._fds = self._fds, []
        for fd in fds:
            os.close(fd)
        first = None
        for path, traj in zip(self.paths, files):
            try:
                traj.close()
            except (OSError, RuntimeError) as exc:
                if first is None and self.error is None:
                    first = (path, exc)
        if first is not None:
            self._fail(*first)


def trajectory_writer(cfg, folder):
    """The trajectory writer of a run.

    Parameters
    ----------
    cfg : RunConfig
    folder : str or os.PathLike
        The run folder.

    Returns
    -------
    TrajectoryWriter or None
        None when ``output.trajectory_every`` is null.
    """
    if cfg.trajectory_stride is None:
        return None
    return TrajectoryWriter(cfg, folder)
