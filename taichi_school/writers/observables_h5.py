"""``observables.h5``: the time series of :func:`taichi_school.observables.observe`."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..runfolder import OBSERVABLES_FORMAT, OBSERVABLES_H5, open_h5
from .base import Periodic, Writer
from .h5 import (
    RecordFile,
    attach_dims,
    check_h5_for_resume,
    chunk_rows,
    coordinate,
    describe,
    dimension,
    is_record_series,
    refresh_session_attrs,
    reopen_h5_for_resume,
    write_replica_table,
)

#: The frame of ``centre_of_mass`` (its ``frame`` attribute).
COM_FRAME = ("taichi-school's: the box [0, L) plus whole images, continuous in time (the "
             "positions the run integrates); the GSD trajectory's positions are shifted by -L/2 "
             "(box [-L/2, L/2)), so r_G in the GSD frame (position + image * L) is "
             "centre_of_mass - L/2")

#: The ``description`` attribute of each dataset (an observable without one here is
#: described by its formula).
DESCRIPTIONS = {
    "t": "time of the record",
    "step": "RK4 step of the record (t = t_0 + (step - step_0) dt)",
    "P": "polar order vector P of each replica (x, y, z components)",
    "P_abs": "polar order parameter |P|",
    "M": "rotational order vector M of each replica (x, y, z components)",
    "M_abs": "rotational order parameter |M|",
    "R_o": "outer radius R_o of the school about its vortex axis",
    "S": "sizes S_1, S_2, S_3 along the principal axes u_1, u_2, u_3 of the inertia tensor "
         "(entry a of the component axis is S_(a+1), not an x, y, z component)",
    "axes": "principal axes of the inertia tensor: axes[t, r, a] = u_(a+1), x, y, z components",
    "Theta_z": "vortex-axis angle Theta_z = theta_z/pi - 1/2",
    "centre_of_mass": "periodic centre of mass r_G (x, y, z) in taichi-school's frame [0, L), "
                      "continuous; in the GSD frame it is centre_of_mass - L/2",
    "n_clusters": "number of clusters (link distance: the root attribute cluster_link_distance)",
    "largest_cluster_fraction": "fraction of the agents in the largest cluster",
    "attraction_on_fraction": "fraction of the agents whose attraction is on (Lambda_i > 0)",
    "mean_neighbour_count": "mean number |L_i| of interacting neighbours of an agent (docs/model.md §1.7)",
}

#: The ``description`` of each dimension without coordinate values.
DIMENSIONS = {
    "component": "x, y, z components of a vector (for S: the principal axis a, S_(a+1))",
    "axis": "principal axis a of the inertia tensor (u_1, u_2, u_3 for a = 0, 1, 2)",
}


def blank_held_replicas(values: dict, held) -> dict:
    """Observables with the entries of the held replicas blanked.

    Parameters
    ----------
    values : dict of str to numpy.ndarray, each shape (R, ...)
        Observables by name.
    held : array_like of bool, shape (R,), or None
        The replicas that failed and are held where they were (see
        ``Simulation.hold_replicas``); None: none.

    Returns
    -------
    dict of str to numpy.ndarray
        ``values`` (copies where changed) with the held replicas' entries NaN for a
        float observable, -1 for an integer one (``n_clusters``).
    """
    if held is None or not np.any(held):
        return values
    held = np.asarray(held, dtype=bool)
    out = {}
    for name, value in values.items():
        v = np.array(value, copy=True)
        v[held] = np.nan if v.dtype.kind == "f" else -1
        out[name] = v
    return out


class ObservablesWriter(Writer):
    """Write the observables of every replica to ``observables.h5`` in the run folder.

    Trigger: :class:`~taichi_school.writers.base.Periodic`, every ``output.observe_every
    / dt`` steps from the run's start (records at t = 0, observe_every, 2 observe_every, ...).

    Datasets, T records of R replicas, resizable and chunked along T; each carries its
    ``units``, ``description``, ``formula`` and ``dims`` as attributes, and its axes are
    labelled by HDF5 dimension scales (``t``, ``replica``, ``component``, ``axis``), so
    that ``xarray.open_dataset(path, engine="h5netcdf")`` gives them by name:

    ============================  ============  =======  ===============================
    dataset                       shape         dtype    units
    ============================  ============  =======  ===============================
    ``t``                         (T,)          float64  tau0
    ``step``                      (T,)          int64    RK4 steps of dt
    ``P``, ``M``                  (T, R, 3)     float64  1 (polar, rotational order)
    ``P_abs``, ``M_abs``          (T, R)        float64  1
    ``R_o``                       (T, R)        float64  r_e
    ``S``                         (T, R, 3)     float64  r_e (S_1, S_2, S_3)
    ``axes``                      (T, R, 3, 3)  float64  1 (``axes[t, r, a]`` = u_a)
    ``Theta_z``                   (T, R)        float64  1
    ``centre_of_mass``            (T, R, 3)     float64  r_e (continuous, frame [0, L))
    ``n_clusters``                (T, R)        int64    1
    ``largest_cluster_fraction``  (T, R)        float64  1
    ``attraction_on_fraction``    (T, R)        float64  1
    ``mean_neighbour_count``      (T, R)        float64  1
    ``replica``                   (R,)          int64    0 .. R-1 (coordinate)
    ``N_u``, ``lambda``, ...      (R,)          -        N_u, lambda, zeta, seed of each r
    ``replicas/N_u``, ...         (R,)          -        the same, in the group
    ============================  ============  =======  ===============================

    Coordinates: ``t`` (the records' dimension scale), ``step`` along ``t``, ``replica``
    and the control parameters and seed along ``replica`` (the root attribute
    ``coordinates`` names the non-dimension ones); ``component`` and ``axis`` (3) are
    dimensions without coordinate values. Only the datasets whose ``dims`` start with
    ``t`` are time series (:func:`~taichi_school.writers.h5.is_record_series`).

    ``centre_of_mass`` is in taichi-school's frame (attribute ``frame``,
    :data:`COM_FRAME`): the box [0, L) plus whole images, continuous in time. The GSD
    trajectory's positions are shifted by -L/2, so the centre of mass of a trajectory
    frame's ``position + image * L`` is ``centre_of_mass - L/2`` of the same step.

    After ``t`` and ``step`` come the rows of :data:`taichi_school.observables.OBSERVABLES`,
    in its order (the table above is today's list). Root attributes: ``format``,
    ``name``, ``hash``, ``dt``, ``observe_every``, ``cluster_link_distance``, ``config``
    (canonical JSON), ``units`` and ``run`` (run.json as a JSON string, rewritten when
    the file is closed).

    The file is flushed after every record and opened without HDF5 file locking, so it
    can be read while the run goes on. Each record's values are also left in
    ``snap.cache["observables"]`` for the writers after this one.

    Write errors (disk full, file too large, I/O error): the file is a
    :class:`~taichi_school.writers.h5.RecordFile`, put on disk after each complete
    record, so a failed write leaves it readable with every record before;
    :meth:`write` raises :class:`~taichi_school.errors.OutputError` naming the file,
    the OS error and the records it holds, and nothing more is written to it.

    Resume: the file is reopened and every dataset cut back to the checkpoint's record
    count; :class:`~taichi_school.errors.RunError` when the file is missing, cannot be
    opened or holds fewer records.

    Parameters
    ----------
    cfg : RunConfig
        The run's config (``output.observe_every``, the box, ``cluster_link_distance``).
    folder : str or os.PathLike
        The run folder.
    """
    name = "observables"
    filename = OBSERVABLES_H5

    def __init__(self, cfg, folder):
        super().__init__(Periodic(cfg.observe_stride))
        self.cfg = cfg
        self.path = Path(folder) / self.filename
        self.L = np.asarray(cfg.box.L, dtype=np.float64)
        self.link = float(cfg.cluster_link_distance)
        self._file = None  # the h5py.File of self._out
        self._out: RecordFile | None = None
        self.observe_seconds = 0.0

    def _kept(self, count: int | None = None) -> str:
        n = self.count if count is None else count
        return (f"the file stays readable with its first {n} record{'s' if n != 1 else ''}" if n
                else "the file stays readable, with no record")

    def prepare(self, ctx, resume_count):
        """On a resume: check, reading only, that the file holds the checkpoint's records
        in every time series (:func:`~taichi_school.writers.h5.check_h5_for_resume`).

        Parameters
        ----------
        ctx : RunContext
            The run.
        resume_count : int or None
            The checkpoint's record count; None or 0 checks nothing.

        Raises
        ------
        RunError
            When the file is missing, cannot be opened or holds fewer records.
        """
        if resume_count:
            check_h5_for_resume(self.path, resume_count, series=self._series)

    def open(self, ctx, resume_count):
        """Create ``observables.h5``, or reopen it cut back to ``resume_count`` records.

        Parameters
        ----------
        ctx : RunContext
            The run (its config and run.json go into the root attributes).
        resume_count : int or None
            None or 0: a new file; else the records to keep.

        Raises
        ------
        RunError
            When the file to resume is missing, cannot be opened or holds fewer records.
        OutputError
            When the file cannot be written.
        """
        if resume_count:
            out = reopen_h5_for_resume(self.path, resume_count, series=self._series)
            f = out.h5
            for name in self._series(f):  # the time series only, not the coordinates
                f[name].resize(resume_count, axis=0)
            self._out, self._file = out, f
            self.count = resume_count
            refresh_session_attrs(f, self.cfg, getattr(ctx, "meta", None))
            self._commit_or_close()
        else:
            self._out = out = RecordFile(self.path, "w")
            self._file = out.h5
            self.count = 0
            self._write_root(out.h5, ctx)
            self._commit_or_close()

    def _commit_or_close(self) -> None:
        """Commit the file opened by :meth:`open`; on failure close it (then raise)."""
        try:
            self._out.commit(self._kept())
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _series(f):
        import h5py
        return [k for k, v in f.items() if isinstance(v, h5py.Dataset) and is_record_series(v)]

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

    #: The record datasets written before the observables: (name, units, formula, dims).
    RECORD_DATASETS = (("t", "tau0", "t = t_0 + (step - step_0) dt", "t"),
                       ("step", "1", "RK4 steps of dt", "t"))

    def _create(self, values: dict):
        """Create the datasets of the first record: ``t`` (the records' dimension scale),
        ``step``, then one per entry of ``values`` (:func:`observe`'s result, rows of
        OBSERVABLES), with their attributes, each axis labelled by its dimension scale
        (a dimension an observable names for the first time is created, of its size)."""
        from ..observables import OBSERVABLES
        table = {o.name: o for o in OBSERVABLES}
        first = {"t": np.float64(0), "step": np.int64(0)}
        specs = [(name, first[name], units, formula, dims)
                 for name, units, formula, dims in self.RECORD_DATASETS]
        specs += [(k, v, table[k].units, table[k].formula, table[k].dataset_dims)
                  for k, v in values.items()]
        f = self._file
        for name, value, units, formula, dims in specs:
            value = np.asarray(value)
            shape = value.shape
            layout = dict(shape=(0,) + shape, maxshape=(None,) + shape,
                          chunks=(chunk_rows(value.nbytes),) + shape, dtype=value.dtype)
            description = DESCRIPTIONS.get(name, formula)
            if name == "t":
                ds = coordinate(f, "t", units=units, description=description, **layout)
            else:
                ds = f.create_dataset(name, **layout)
                describe(ds, units, description)
            ds.attrs["formula"] = formula
            names = [d.strip() for d in dims.split(",")]
            for axis, dim in enumerate(names[1:], start=1):
                if dim not in f:
                    dimension(f, dim, ds.shape[axis], DIMENSIONS.get(dim, ""))
            attach_dims(ds, names)
            if name == "centre_of_mass":
                ds.attrs["frame"] = COM_FRAME
        f.attrs["coordinates"] = " ".join(["step"] + str(f.attrs["coordinates"]).split())

    def write(self, snap):
        """Compute the observables of ``snap`` and append them as one record.

        Parameters
        ----------
        snap : Snapshot
            The state; its ``cache["observables"]`` receives the values.

        Raises
        ------
        OutputError
            When the record cannot be written (the file keeps the records before).
        """
        from ..observables import observe
        t0 = time.perf_counter()
        st = snap.state
        values = observe(st["positions"], st["velocities"], self.L, self.link,
                         attraction=st["attraction"], neighbour_counts=st["neighbour_count"])
        values = blank_held_replicas(values, st.get("held"))
        snap.cache["observables"] = values
        t1 = time.perf_counter()
        f = self._file
        if self._out.broken:  # a write failed: nothing more goes to this file
            raise self._out.error
        if "t" not in f:
            self._create(values)
        n = self.count
        rows = {"t": np.float64(snap.time), "step": np.int64(snap.step), **values}
        for name, value in rows.items():
            ds = f[name]
            ds.resize(n + 1, axis=0)
            ds[n] = value
        self._out.commit(self._kept(n))  # OutputError: the file holds the n records before
        self.count = n + 1
        self.observe_seconds += t1 - t0
        self.seconds += time.perf_counter() - t0

    def flush(self):
        """Put the records written so far on disk."""
        if self._out is not None:
            self._out.commit(self._kept())

    def output_paths(self):
        """``[observables.h5]``.

        Returns
        -------
        list of pathlib.Path
        """
        return [self.path]

    def session_timing(self):
        """The part of ``seconds`` spent computing the observables.

        Returns
        -------
        dict
            ``{"observing_s": seconds}`` [s].
        """
        return {"observing_s": self.observe_seconds}

    def summary(self, max_replicas: int = 4) -> list[str]:
        """The last recorded observables of the first replicas.

        Parameters
        ----------
        max_replicas : int, optional
            How many replicas.

        Returns
        -------
        list of str
            One line per replica; none when the file cannot be read.
        """
        lines = []
        try:
            with open_h5(self.path, "r") as h5:
                if len(h5["t"]):
                    t = float(h5["t"][-1])
                    for r in range(min(h5["P_abs"].shape[1], max_replicas)):
                        lines.append(f"replica {r} at t = {t:.6g}: P = {h5['P_abs'][-1, r]:.3f}, "
                                     f"M = {h5['M_abs'][-1, r]:.3f}, R_o = {h5['R_o'][-1, r]:.2f}, "
                                     f"Theta_z = {h5['Theta_z'][-1, r]:+.3f}, "
                                     f"clusters = {int(h5['n_clusters'][-1, r])}")
        except (OSError, KeyError, ImportError):
            pass
        return lines

    def close(self, meta=None):
        """Write run.json into the root's ``run`` attribute and close the file; after a
        failed write only close it (HDF5, then the file), writing nothing more.

        Parameters
        ----------
        meta : dict, optional
            The final run.json dict; None leaves the attribute as it is.
        """
        out, self._out, self._file = self._out, None, None
        if out is None:
            return
        try:
            if meta is not None and not out.broken:
                out.h5.attrs["run"] = json.dumps(meta)
        finally:
            out.close(self._kept())


def observables_writer(cfg, folder) -> ObservablesWriter:
    """The :class:`ObservablesWriter` of every run.

    Parameters
    ----------
    cfg : RunConfig
        The run's config.
    folder : str or os.PathLike
        The run folder.

    Returns
    -------
    ObservablesWriter
    """
    return ObservablesWriter(cfg, folder)
