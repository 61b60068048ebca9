"""The one reader of a run folder's GSD trajectories (HOOMD schema).

The files are written by :class:`taichi_school.writers.trajectory_gsd.TrajectoryWriter`
and named by :func:`~.names.trajectory_paths`; ``taichi-school render`` and
:func:`taichi_school.analysis.rundata.read_trajectory` read them through
:class:`TrajectoryReader`.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..errors import UsageError


class TrajectoryFrame(NamedTuple):
    """One frame of a trajectory.

    Attributes
    ----------
    step : int
        The frame's step (RK4 steps of dt).
    time : float
        Its time [tau0].
    positions : numpy.ndarray
        (N, 3) float64 [r_e], continuous: the GSD position plus image times the box, in
        HOOMD's convention (add L/2 for taichi-school's [0, L)).
    velocities : numpy.ndarray
        (N, 3) float64 [r_e/tau0].
    box : numpy.ndarray
        (3,) float64 [r_e]: the frame's (L_x, L_y, L_z).
    """
    step: int
    time: float
    positions: np.ndarray
    velocities: np.ndarray
    box: np.ndarray


class TrajectoryReader:
    """The frames of one GSD file written by a run (or any HOOMD-schema GSD file)::

        with TrajectoryReader(path) as traj:
            times = traj.times              # (T,) tau0
            last = traj.frame(len(traj) - 1)

    Parameters
    ----------
    path : str or Path
        The GSD file.
    dt : float or None
        The time step [tau0], for files without ``log/taichi_school/time``: their
        frames get ``step * dt`` (NaN when ``dt`` is None).

    Attributes
    ----------
    path : Path
        The file.
    times : numpy.ndarray
        (T,) float64 [tau0], the time of every frame.

    Raises
    ------
    UsageError
        When the file cannot be read as a GSD trajectory.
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
        """Frame ``i``, its positions unwrapped.

        Parameters
        ----------
        i : int
            The frame's index, 0 <= i < len(self).
        box : array_like or None
            (3,) [r_e], the box to unwrap with (default: the frame's own box, which
            GSD stores in float32).

        Returns
        -------
        TrajectoryFrame
        """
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
        """Close the file."""
        self._traj.close()

    def __enter__(self) -> "TrajectoryReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
