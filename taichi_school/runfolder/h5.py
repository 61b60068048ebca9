"""The one opener of a run folder's HDF5 files (observables.h5, analysis.h5) for reading."""
from __future__ import annotations


def open_h5(path, mode: str = "r"):
    """``h5py.File(path, mode)`` without HDF5 file locking, so that a file a run is
    writing can be read at the same time (up to its last flush).

    A run writes its files through :class:`taichi_school.writers.h5.RecordFile`; this
    opener is for reading.

    Parameters
    ----------
    path : str or Path
        The HDF5 file.
    mode : str
        h5py's file mode (``"r"``: read only).

    Returns
    -------
    h5py.File
        Opened with ``locking=False``, or with h5py's default where that h5py has no
        ``locking`` option.
    """
    import h5py
    try:
        return h5py.File(path, mode, locking=False)
    except TypeError:  # h5py without the locking option
        return h5py.File(path, mode)
