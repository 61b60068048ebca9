"""HDF5 helpers shared by every HDF5 writer and reader: the one opener, chunk sizes, the replica table."""
from __future__ import annotations

import numpy as np


def open_h5(path, mode: str = "r"):
    """``h5py.File(path, mode)`` without HDF5 file locking, so that a file a run is
    writing can be read at the same time (up to its last flush); h5py versions
    without the ``locking`` option open it with their default."""
    import h5py
    try:
        return h5py.File(path, mode, locking=False)
    except TypeError:  # h5py without the locking option
        return h5py.File(path, mode)


def _chunk_rows(row_bytes: int) -> int:
    """Records per HDF5 chunk: about 16 KiB, between 16 and 4096."""
    return int(min(4096, max(16, 16384 // max(1, row_bytes))))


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
