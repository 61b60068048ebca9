"""HDF5 helpers shared by every HDF5 writer and reader: the one opener, the reopening
for a resume, chunk sizes, the replica table."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import RunError


def open_h5(path, mode: str = "r"):
    """``h5py.File(path, mode)`` without HDF5 file locking, so that a file a run is
    writing can be read at the same time (up to its last flush); h5py versions
    without the ``locking`` option open it with their default."""
    import h5py
    try:
        return h5py.File(path, mode, locking=False)
    except TypeError:  # h5py without the locking option
        return h5py.File(path, mode)


def reopen_h5_for_resume(path, resume_count: int, *, clock: str | None = "t",
                         keep: int | None = None, what: str = "records"):
    """The HDF5 file ``path`` of a run being resumed, opened to append to (``r+``).

    ``resume_count`` is the writer's record count in the checkpoint. ``clock`` is the
    time series whose length tells how many records the file holds (None: do not
    look); it must hold at least ``keep`` of them (default ``resume_count``; ``what``
    names them in the message). Raises :class:`~taichi_school.errors.RunError`,
    pointing at ``--force``, when the file is missing, cannot be opened or holds too
    few records; the file is closed again then. The caller cuts its time series
    back to ``keep`` records: what lies beyond was written after the checkpoint
    (by a run killed before its next one) and would be written again.
    """
    path = Path(path)
    if not path.is_file():
        raise RunError(f"cannot resume: {path} is missing but the checkpoint counts "
                       f"{resume_count} records in it; use --force to start over")
    try:
        f = open_h5(path, "r+")
    except OSError as exc:
        raise RunError(f"cannot resume: {path} cannot be opened ({exc}); use --force "
                       "to start over") from None
    keep = resume_count if keep is None else keep
    if clock is not None:
        have = f[clock].shape[0] if clock in f else 0
        if have < keep:
            f.close()
            raise RunError(f"cannot resume: {path} holds {have} {what} but the checkpoint "
                           f"counts {keep}; use --force to start over")
    return f


def chunk_rows(row_bytes: int) -> int:
    """Records per HDF5 chunk of a time series whose record takes ``row_bytes``:
    about 16 KiB a chunk, between 16 and 4096 records."""
    return int(min(4096, max(16, 16384 // max(1, row_bytes))))


def write_replica_table(h5, cfg):
    """The ``replicas`` group of an HDF5 file: every per-replica control parameter of
    ``cfg.replica_parameters()`` (N_u, lambda, zeta, in the config's table order) and the
    seed, each (R,)."""
    g = h5.create_group("replicas")
    for key, values in cfg.replica_parameters().items():
        g.create_dataset(key, data=np.asarray(values))
    g.create_dataset("seed", data=np.asarray(cfg.replica_seeds(), dtype=np.uint32))
    g.attrs["description"] = ("control parameters and seed of every replica r (the R axis of "
                              "every time series)")
    return g
