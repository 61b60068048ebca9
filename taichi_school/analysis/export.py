"""``taichi-school export``: the scalar observables of run folders as one tidy table.

One row per (run, replica, record), the columns (in this order):

- ``run``: the run folder, relative to the folder given (``"."`` for the run itself);
- ``replica``: r = 0 .. R-1; the control parameters of the replica (``N_u``, ``lambda``,
  ``zeta``: :data:`taichi_school.analysis.table.CONTROL_PARAMETERS`, read off the config
  schema), ``N`` (agents) and ``seed`` (the replica's 32-bit seed);
- ``failed``: why the replica failed, as run.json's ``failed_replicas`` gives it (a replica
  that blew up, or whose checkpoint was not finite, is held from then on and its later
  records are NaN), on every row of that replica; ``""`` for a replica that did not fail
  (read back from CSV, pandas makes that NaN: ``table["failed"].fillna("") != ""`` selects
  the failed ones);
- ``t`` [tau0] and ``step`` of the record;
- every scalar observable of :data:`taichi_school.observables.OBSERVABLES` (a row with no
  ``dims``: one value per record and replica, e.g. ``P_abs``, ``M_abs``, ``R_o``,
  ``Theta_z``, ``n_clusters``), in the table's order, in its units (the dataset's
  ``units`` attribute in observables.h5); an observable a run did not record is NaN.

So ``len(table) = sum over runs of T x R``, and
``table.groupby(["N_u", "lambda", "zeta", "N"])`` pools nothing unlike. The values are
those of observables.h5 (read through :func:`taichi_school.analysis.rundata.load_run`).

A sweep folder is any folder holding run folders, also a signac project, whose run folders
are its jobs under ``workspace/`` (:func:`~taichi_school.analysis.rundata.expand_run_folders`).
A run folder among several that cannot be read is left out with a warning naming it and the
reason, as ``analyze`` does (:func:`export_table`); the others are exported.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..files import atomic_write, display_path
from ..observables import OBSERVABLES
from .rundata import expand_run_folders, load_run
from .table import CONTROL_PARAMETERS, SKIPPED, control_value, failed_replicas

#: Output formats and their file suffixes.
FORMATS = {"csv": ".csv", "parquet": ".parquet"}
#: The name of the default output file, in the folder given, without its suffix.
DEFAULT_NAME = "observables"


def scalar_observables() -> list[str]:
    """Names of the scalar rows of :data:`~taichi_school.observables.OBSERVABLES` (no
    ``dims``: one value per record and replica), in the table's order."""
    return [o.name for o in OBSERVABLES if not o.dims]


def table_columns() -> list[str]:
    """The columns of :func:`export_table`, in order (see the module)."""
    return (["run", "replica"] + [p.key for p in CONTROL_PARAMETERS]
            + ["N", "seed", "failed", "t", "step"] + scalar_observables())


def export_folders(folder) -> list[Path]:
    """The run folders of ``folder``: itself when it is a run folder, else the run folders
    in it, or a sweep's job folders (:func:`~taichi_school.analysis.rundata.expand_run_folders`).
    Raises :class:`~taichi_school.errors.UsageError` when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UsageError(f"{folder}: no such folder")
    try:
        return expand_run_folders([folder])
    except UsageError:
        raise UsageError(f"{folder}: no run folders found (neither a run folder, nor a folder of run "
                         "folders, nor a sweep with run folders under workspace/)") from None


def _run_name(folder: Path, root: Path) -> str:
    try:
        rel = folder.resolve().relative_to(root.resolve())
    except ValueError:
        return str(folder)
    return rel.as_posix() if rel.parts else "."


def run_table(folder, root=None):
    """The rows of one run folder (a :class:`pandas.DataFrame` with :func:`table_columns`);
    ``root``: the folder the ``run`` column is relative to (default: the run's parent).
    Raises :class:`~taichi_school.errors.UsageError` when the folder cannot be read (its
    run.json's ``failed_replicas`` included)."""
    import pandas as pd
    folder = Path(folder)
    run = load_run(folder)
    failed = failed_replicas(run)
    T, R = run.t.size, run.R
    name = _run_name(folder, Path(root) if root is not None else folder.parent)
    cols: dict = {"run": np.full(T * R, name, dtype=object),
                  "replica": np.tile(np.arange(R, dtype=np.int64), T)}
    for p in CONTROL_PARAMETERS:
        values = [control_value(p, v) for v in np.asarray(run.params[p.key]).ravel()]
        cols[p.key] = np.tile(np.asarray(values), T)
    cols["N"] = np.full(T * R, int(run.N), dtype=np.int64)
    cols["seed"] = np.tile(np.asarray(run.params["seed"]).astype(np.int64), T)
    cols["failed"] = np.tile(np.asarray([failed.get(r, "") for r in range(R)], dtype=object), T)
    cols["t"] = np.repeat(run.t, R)
    cols["step"] = (np.repeat(np.asarray(run.obs["step"]).astype(np.int64), R) if "step" in run.obs
                    else np.full(T * R, -1, dtype=np.int64))
    for key in scalar_observables():
        series = run.obs.get(key)
        if series is None or np.shape(series)[:2] != (T, R):
            cols[key] = np.full(T * R, np.nan)
        else:
            cols[key] = np.asarray(series).reshape(T * R)  # record-major: (t, replica)
    return pd.DataFrame(cols, columns=table_columns())


def _warn(message: str) -> None:
    warnings.warn(message, stacklevel=3)


def export_table(folder, *, warn=None, skipped: list | None = None):
    """Every run folder of ``folder`` (see :func:`export_folders`) as one table.

    Parameters
    ----------
    folder : path-like
        A run folder, a folder of run folders or a sweep.
    warn : callable, optional
        ``warn(message)`` receives ``"<run>: skipped, unreadable: <reason>"`` for each run
        folder left out (default: :func:`warnings.warn`).
    skipped : list, optional
        Gets ``{"run": label, "reason": message}`` for each run folder left out.

    Returns
    -------
    pandas.DataFrame
        The rows of :func:`run_table`, runs in folder order, each record-major (t, then
        replica).

    Raises
    ------
    UsageError
        When there is no run folder, when ``folder`` is a single run folder that cannot be
        read, or when none of its run folders can be read. Among several, one that cannot be
        read is left out (``warn``, ``skipped``) and the others are exported.
    """
    import pandas as pd
    root = Path(folder)
    warn = _warn if warn is None else warn
    folders = export_folders(root)
    frames, left_out = [], []
    for f in folders:
        try:
            frames.append(run_table(f, root))
        except UsageError as exc:
            if len(folders) == 1:
                raise
            label = display_path(f)
            warn(f"{label}: {SKIPPED}: {exc}")
            left_out.append({"run": label, "reason": str(exc)})
    if skipped is not None:
        skipped.extend(left_out)
    if not frames:
        raise UsageError(f"none of the {len(folders)} run folders in {display_path(root)} could be "
                         "read (each is named in a warning above)")
    return pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]


def default_path(folder, fmt: str = "csv") -> Path:
    """``<folder>/observables.csv`` (or ``.parquet``)."""
    return Path(folder) / (DEFAULT_NAME + FORMATS[fmt])


def write_table(table, path, fmt: str = "csv") -> Path:
    """Write ``table`` to ``path`` atomically (a temporary file renamed over it) as CSV or
    parquet; parquet needs pyarrow (:class:`~taichi_school.errors.UsageError` saying
    ``pip install pyarrow`` without it)."""
    if fmt not in FORMATS:
        raise UsageError(f"unknown export format {fmt!r}: use one of {', '.join(FORMATS)}")
    path = Path(path)
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise UsageError("parquet output needs pyarrow: pip install pyarrow "
                             "(or use --format csv)") from None
    try:
        if fmt == "csv":
            with atomic_write(path, "w", encoding="utf-8") as handle:
                table.to_csv(handle, index=False)
        else:
            with atomic_write(path, "wb") as handle:
                table.to_parquet(handle, index=False)
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def export(folder, fmt: str = "csv", out=None, *, warn=None, skipped: list | None = None
           ) -> tuple[Path, int]:
    """Write the table of ``folder`` (:func:`export_table`, with its ``warn`` and
    ``skipped``: run folders that cannot be read are left out) to ``out`` (default
    :func:`default_path`); returns (the path written, the number of rows)."""
    if fmt not in FORMATS:
        raise UsageError(f"unknown export format {fmt!r}: use one of {', '.join(FORMATS)}")
    table = export_table(folder, warn=warn, skipped=skipped)
    path = write_table(table, default_path(folder, fmt) if out is None else out, fmt)
    return path, len(table)
