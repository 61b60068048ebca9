"""``analysis.h5``: the online MSD correlator, density map and swirl weight measured during a run.

The measurements of S. Ito and N. Uchida, "Effect of gravitational field on
collective motion of fish" (EPL), and J. Phys. Soc. Jpn. 91, 064806 (2022),
arXiv:2106.05892 (docs/model.md §6) that need more than the
observables of ``observables.h5``: the vertical MSD Delta_z(dt) over lags
up to the run length, the cross-section density map f(x_P, z) and the swirl
weight w of the rotating-cylinder theory. A long run (t = 21500, N = 3000)
cannot store every frame, so
:class:`~taichi_school.writers.analysis_h5.OnlineAnalysisWriter` computes them
while the run goes on, switched on by the config's ``analysis`` section
(:class:`taichi_school.config.AnalysisConfig`)::

    analysis:
      start: 2500          # MSD origins and density snapshots from t >= 2500
      msd_every: 0.01      # a c_z sample every 0.01 (lags 0.01 .. run length)
      density_every: 1.0   # a density-map snapshot every 1.0
      swirl_every: 1.0     # the mean swirl weight every 1.0

``analysis.h5`` (in the run folder; opened without HDF5 file locking, so it
can be read during the run: its results are refreshed at every checkpoint):

- root attributes ``format`` (= :data:`~taichi_school.runfolder.ANALYSIS_FORMAT`),
  ``name``, ``hash``, ``dt``, ``start``, ``config`` (canonical JSON); ``replicas/N_u``,
  ``replicas/lambda``, ``replicas/zeta``, ``replicas/seed``, each (R,);
- ``msd/`` (analysis.msd_every set): ``lags`` (n_lags,) [tau0],
  ``msd`` (R, n_lags) [r_e^2] = Delta_z per replica, ``counts`` (n_lags,)
  (origin-lag pairs), ``block_widths`` (n_lags,) and ``relative_bias``
  (n_lags,) (see :meth:`MultipleTauCorrelator.diffusive_relative_bias`);
  attributes ``dt_sample``, ``start``, ``n_per_level``, ``levels`` (-1:
  grown as needed), ``n_samples``, ``t_first``, ``t_last``;
- ``density/`` (analysis.density_every set): ``counts`` (R, n_x, n_z) int64,
  ``f`` (R, n_x, n_z) [r_e^-2] (probability density of (x_P, z), sum f dx dz
  = 1), ``number_density`` (R, n_x, n_z) [r_e^-3], ``x_edges`` (n_x + 1,),
  ``z_edges`` (n_z + 1,) [r_e], ``n_snapshots``, ``n_skipped``,
  ``n_selected`` (R,); attributes ``every``, ``start``, ``slab``,
  ``t_first``, ``t_last``. Arrays are indexed [x_P bin, z bin];
- ``swirl/`` (analysis.swirl_every set): ``t`` (T,) [tau0], ``step`` (T,),
  ``w`` (T, R) = (1/N) sum_i |v_phi,i| / sqrt(v_r,i^2 + v_phi,i^2) about the
  vortex axis M/|M| through r_G, a time series (one record per
  swirl_every, from t = 0).

Write errors (disk full, file too large, I/O error): the file is a
:class:`~taichi_school.writers.h5.RecordFile`, put on disk after each swirl record
and each refresh of the results, so a failed write leaves it readable as it was
after the last complete one; the writer raises
:class:`~taichi_school.errors.OutputError` naming the file and the OS error and
writes nothing more to it.

Interruption and resume: the writer keeps its whole state (correlator
buffers, histogram counts, sample times) in the run's checkpoint (the
``checkpoint_state``/``restore_state`` hooks of :class:`taichi_school.writers.base.Writer`),
and a resume truncates the swirl series to the checkpoint's record count,
so the results of an interrupted and resumed run equal an uninterrupted
run's (bit for bit on the CPU in float64).

Cost: every sample computes the cluster-relative positions c_i (periodic
centre of mass, O(RN)); the correlator does about 23 squared differences of
(R, N) arrays per sample (p = 16). A sample also makes the run loop stop and
copy the state from the device, so on a GPU keep ``msd_every`` at 0.01 or
more (the run is then bounded by the copies, not by the kernels).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..analysis.cylinder import mean_swirl_weight
from ..analysis.density import DensityMapAccumulator
from ..analysis.msd import MultipleTauCorrelator
from ..engine.geometry import relative_positions
from ..errors import RunError
from ..observables import polar_order, rotational_order
from ..runfolder import ANALYSIS_FORMAT, ANALYSIS_H5, CHECKPOINT, MEASUREMENTS
from .base import Periodic, Writer
from .h5 import (
    RecordFile,
    attach_dims,
    check_h5_for_resume,
    coordinate,
    describe,
    refresh_session_attrs,
    reopen_h5_for_resume,
    write_replica_table,
)


def _put(group, name: str, value, dims=None, units: str | None = None,
         description: str | None = None):
    """Write ``value`` into dataset ``name`` of ``group``, in place when it exists
    (resizable datasets, so the file does not grow with every refresh); returns it.

    ``dims`` (names, one per axis) labels its axes with dimension scales (see
    :func:`~taichi_school.writers.h5.attach_dims`); a dataset whose name is one of them
    is made that dimension's scale (a coordinate). ``units`` and ``description`` become
    its attributes."""
    value = np.asarray(value)
    ds = None
    if name in group:
        ds = group[name]
        if ds.dtype == value.dtype and ds.ndim == value.ndim and ds.ndim > 0:
            ds.resize(value.shape)
            ds[...] = value
        else:
            del group[name]
            ds = None
    if ds is None:
        if value.ndim == 0:
            ds = group.create_dataset(name, data=value)
        else:
            ds = group.create_dataset(name, data=value, maxshape=(None,) * value.ndim, chunks=True)
    if dims is not None:
        if name in dims and not ds.is_scale:
            ds.make_scale(name)
        attach_dims(ds, dims)
    if units is not None:
        describe(ds, units, description or "")
    return ds


class OnlineAnalysisWriter(Writer):
    """Measure the MSD, the density map and the swirl weight during a run and write
    them to ``analysis.h5`` in the run folder.

    Trigger: :class:`~taichi_school.writers.base.Periodic`, every gcd(strides) steps
    from the run's start, where a measurement's stride is ``analysis.<x>_every / dt``
    (x = msd, density, swirl; null: off); each measurement takes the records at its
    own stride, the MSD and the density map only from t >= ``analysis.start``.

    Datasets (R replicas; L lags; n_x, n_z bins; T swirl records). The ``msd`` and
    ``density`` groups hold accumulated results, rewritten in place at every flush,
    checkpoint and close; ``swirl`` is a time series, resizable along T:

    ==============================  =============  =======  =================
    dataset                         shape          dtype    units
    ==============================  =============  =======  =================
    ``msd/lags``                    (L,)           float64  tau0
    ``msd/msd``                     (R, L)         float64  r_e^2
    ``msd/counts``                  (L,)           int64    (origin, lag) pairs
    ``msd/block_widths``            (L,)           int64    samples
    ``msd/relative_bias``           (L,)           float64  1
    ``density/counts``              (R, n_x, n_z)  int64    agent-snapshots
    ``density/f``                   (R, n_x, n_z)  float64  r_e^-2
    ``density/number_density``      (R, n_x, n_z)  float64  r_e^-3
    ``density/x_edges``             (n_x + 1,)     float64  r_e
    ``density/z_edges``             (n_z + 1,)     float64  r_e
    ``density/n_snapshots``         (R,)           int64    snapshots
    ``density/n_skipped``           (R,)           int64    snapshots
    ``density/n_selected``          (R,)           int64    agent-snapshots
    ``swirl/t``                     (T,)           float64  tau0
    ``swirl/step``                  (T,)           int64    RK4 steps of dt
    ``swirl/w``                     (T, R)         float64  1
    ``density/x_P``, ``density/z``  (n_x,), (n_z,) float64  r_e (bin centres)
    ``replica``, ``N_u``, ...       (R,)           -        as in observables.h5
    ``replicas/N_u``, ...           (R,)           -        as in observables.h5
    ==============================  =============  =======  =================

    Every dataset carries ``units`` and ``description``, and its axes are labelled by
    HDF5 dimension scales: ``replica`` (the root's, with the control parameters as
    coordinates, as in observables.h5), ``msd/lags``, ``density/x_P``, ``density/z``,
    ``density/x_edges``, ``density/z_edges`` and ``swirl/t`` (with ``swirl/step`` a
    coordinate along it), so ``xarray.open_dataset(path, engine="h5netcdf",
    group="msd")`` (or ``"density"``, ``"swirl"``) gives named dimensions and coordinates.

    A group is there only when its measurement is on (``msd``, ``density``: from its
    first sample). Attributes: ``msd`` ``dt_sample``, ``start``, ``n_per_level``,
    ``levels`` (-1: no limit), ``n_samples``, ``t_first``, ``t_last``, ``units``,
    ``formula``; ``density`` ``every``, ``start``, ``slab``, ``t_first``, ``t_last``,
    ``units``, ``dims``; ``swirl`` ``every``, ``formula``; the root ``format``,
    ``name``, ``hash``, ``dt``, ``start``, ``config`` (canonical JSON), ``units``.

    Resume: the accumulators come back from the checkpoint (:meth:`checkpoint_state`,
    :meth:`restore_state`), the file is reopened, the swirl series cut back to the
    checkpoint's swirl count and the results rewritten;
    :class:`~taichi_school.errors.RunError` when the checkpoint holds no state of this
    writer or one for another record count, or the file is missing, cannot be opened
    or holds fewer swirl records.

    Parameters
    ----------
    cfg : RunConfig
        The run's config (its ``analysis`` section, the box, N, R).
    folder : str or os.PathLike
        The run folder.

    Raises
    ------
    ValueError
        When no online measurement is switched on.
    """
    name = "analysis"
    filename = ANALYSIS_H5

    def __init__(self, cfg, folder):
        self.strides = {key: cfg.analysis_stride(f"{key}_every") for key in MEASUREMENTS}
        on = [s for s in self.strides.values() if s]
        if not on:
            raise ValueError("no online measurement is switched on in the analysis section")
        super().__init__(Periodic(math.gcd(*on)))
        self.cfg = cfg
        self.a = cfg.analysis
        self.path = Path(folder) / self.filename
        self.L = np.asarray(cfg.box.L, dtype=np.float64)
        self.R = int(cfg.n_replicas)
        self.N = int(cfg.model.N)
        self.start = float(self.a.start)
        self._file = None  # the h5py.File of self._out
        self._out: RecordFile | None = None
        self._restored: dict | None = None
        self._reset()

    # ------------------------------------------------------------ state
    def _reset(self) -> None:
        a = self.a
        self.msd = (MultipleTauCorrelator(a.msd_every, self.N, a.msd_per_level, a.msd_levels)
                    if self.strides["msd"] else None)
        self.density = (DensityMapAccumulator(a.density_x_range, a.density_z_range,
                                              tuple(a.density_bins), r_e=float(self.cfg.model.r_e))
                        if self.strides["density"] else None)
        self.msd_times = np.array([np.nan, np.nan])  # first and last sample
        self.density_times = np.array([np.nan, np.nan])
        self.swirl_count = 0

    def checkpoint_state(self) -> dict:
        """The whole state (for the run's checkpoint); also refreshes the results in the file.

        Returns
        -------
        dict of str to numpy.ndarray
            The counts, the sample times [tau0] and the accumulators' state dicts.
        """
        state = {"count": np.array(self.count, dtype=np.int64),
                 "swirl_count": np.array(self.swirl_count, dtype=np.int64),
                 "msd_times": self.msd_times.copy(), "density_times": self.density_times.copy()}
        if self.msd is not None:
            state.update({f"msd.{k}": v for k, v in self.msd.state_dict().items()})
        if self.density is not None and self.density.counts is not None:
            state.update({f"density.{k}": v for k, v in self.density.state_dict().items()})
        self.flush()
        return state

    def restore_state(self, state: dict) -> None:
        """Take the state stored by :meth:`checkpoint_state` (used by :meth:`open` on resume).

        Parameters
        ----------
        state : dict of str to numpy.ndarray
        """
        self._restored = dict(state)

    def _load_state(self, state: dict, resume_count: int) -> None:
        where = self.path.parent / CHECKPOINT
        if "count" not in state:
            raise RunError(f"cannot resume: {where} holds no state of the online analysis "
                           "(analysis.h5); use --force to start over")
        if int(state["count"]) != resume_count:
            raise RunError(f"cannot resume: {where}: the online analysis state is for "
                           f"{int(state['count'])} records, its record count is {resume_count}; "
                           "use --force to start over")
        self._reset()
        self.count = resume_count
        self.swirl_count = int(state["swirl_count"])
        self.msd_times = np.array(state["msd_times"], dtype=np.float64)
        self.density_times = np.array(state["density_times"], dtype=np.float64)
        if self.msd is not None:
            sub = {k[4:]: v for k, v in state.items() if k.startswith("msd.")}
            if not sub:
                raise RunError(f"cannot resume: {where} holds no MSD correlator state; use --force")
            self.msd = MultipleTauCorrelator.from_state_dict(sub)
        if self.density is not None:
            sub = {k[8:]: v for k, v in state.items() if k.startswith("density.")}
            if sub:
                self.density = DensityMapAccumulator.from_state_dict(sub)

    # ------------------------------------------------------------ files
    def prepare(self, ctx, resume_count):
        """On a resume: check the stored state and, reading only, the file
        (:func:`~taichi_school.writers.h5.check_h5_for_resume`)."""
        if resume_count:
            self._load_state(self._restored or {}, int(resume_count))
            check_h5_for_resume(self.path, resume_count, **self._resume_clock())

    def _resume_clock(self) -> dict:
        """How a resume counts the file's records: by ``swirl/t`` (the swirl records of
        the stored state) when swirl is measured, else not at all."""
        swirl = bool(self.strides["swirl"])
        return {"clock": "swirl/t" if swirl else None, "keep": self.swirl_count,
                "what": "swirl records"}

    def open(self, ctx, resume_count):
        """Create ``analysis.h5``, or reopen it for a resume (RunError when it cannot be)."""
        if resume_count:
            self._load_state(self._restored or {}, int(resume_count))
            swirl = bool(self.strides["swirl"])
            out = reopen_h5_for_resume(self.path, resume_count, **self._resume_clock())
            self._out, self._file = out, out.h5
            refresh_session_attrs(out.h5, self.cfg, getattr(ctx, "meta", None))
            if swirl:
                # the three series grow together, so swirl/t's length vouches for all of them
                for key in ("t", "step", "w"):
                    out.h5["swirl"][key].resize(self.swirl_count, axis=0)
            self._commit_or_close(results=True)
            return
        self._reset()
        self.count = 0
        self._out = RecordFile(self.path, "w")
        self._file = f = self._out.h5
        cfg = self.cfg
        f.attrs["format"] = ANALYSIS_FORMAT
        f.attrs["name"] = cfg.name or ""
        f.attrs["hash"] = cfg.hash8()
        f.attrs["dt"] = float(cfg.integrator.dt)
        f.attrs["start"] = self.start
        f.attrs["config"] = cfg.canonical_json()
        f.attrs["units"] = "lengths in r_e, times in tau0"
        write_replica_table(f, cfg)
        if self.strides["swirl"]:
            g = f.create_group("swirl")
            g.attrs["every"] = float(self.a.swirl_every)
            g.attrs["formula"] = ("w = (1/N) sum_i |v_phi,i| / sqrt(v_r,i^2 + v_phi,i^2), radial and "
                                  "tangential velocities about the axis M/|M| through r_G")
            g.attrs["coordinates"] = "step"
            for key, shape, dtype, units, description in (
                    ("t", (), np.float64, "tau0", "time of the swirl record"),
                    ("step", (), np.int64, "1", "RK4 step of the swirl record"),
                    ("w", (self.R,), np.float64, "1", "mean swirl weight w of each replica")):
                layout = dict(shape=(0,) + shape, maxshape=(None,) + shape, chunks=(256,) + shape,
                              dtype=dtype)
                if key == "t":
                    ds = coordinate(g, "t", units=units, description=description, **layout)
                else:
                    ds = g.create_dataset(key, **layout)
                    describe(ds, units, description)
                attach_dims(ds, ("t", "replica")[:ds.ndim])
        self._commit_or_close()

    def _kept(self) -> str:
        swirl = (f" ({self.swirl_count} swirl record{'s' if self.swirl_count != 1 else ''})"
                 if self.strides["swirl"] else "")
        return f"the file stays readable as it was after its last complete write{swirl}"

    def _commit(self, results: bool = False) -> None:
        """Refresh the results (``results``) and put the file on disk; raises
        :class:`~taichi_school.errors.OutputError` (also for every call after a failure)."""
        out = self._out
        if out.broken:
            raise out.error
        if results:
            self._write_results()
        out.commit(self._kept())

    def _commit_or_close(self, results: bool = False) -> None:
        """:meth:`_commit` for :meth:`open`; on failure the file is closed (then raise)."""
        try:
            self._commit(results)
        except BaseException:
            self.close()
            raise

    def _write_results(self) -> None:
        f = self._file
        if self.msd is not None and self.msd.n_samples > 0:
            g = f.require_group("msd")
            lag = ("lags",)
            _put(g, "lags", self.msd.lags(), lag, "tau0", "lag dt of the MSD")
            msd = self.msd.msd()
            _put(g, "msd", msd.reshape(self.R, -1), ("replica", "lags"), "r_e^2",
                 "vertical mean squared displacement Delta_z(dt) of each replica")
            _put(g, "counts", self.msd.counts(), lag, "1", "(origin, lag) pairs averaged at each lag")
            _put(g, "block_widths", self.msd.block_widths(), lag, "1",
                 "samples averaged into one block of the correlator at each lag")
            _put(g, "relative_bias", self.msd.diffusive_relative_bias(), lag, "1",
                 "relative bias of the blocked MSD for a diffusive motion at each lag")
            g.attrs["dt_sample"] = float(self.a.msd_every)
            g.attrs["start"] = self.start
            g.attrs["n_per_level"] = int(self.a.msd_per_level)
            g.attrs["levels"] = -1 if self.a.msd_levels is None else int(self.a.msd_levels)
            g.attrs["n_samples"] = int(self.msd.n_samples)
            g.attrs["t_first"], g.attrs["t_last"] = (float(x) for x in self.msd_times)
            g.attrs["units"] = "lags in tau0, msd in r_e^2"
            g.attrs["formula"] = ("Delta_z(dt) = <(1/N) sum_i (c_z,i(t0 + dt) - c_z,i(t0))^2>_t0, every "
                                  "sample from t_first an origin, multiple-tau correlator (block factor 2)")
        if self.density is not None and self.density.counts is not None:
            g = f.require_group("density")
            d = self.density
            _put(g, "x_edges", d.x_edges, ("x_edges",), "r_e", "edges of the x_P bins")
            _put(g, "z_edges", d.z_edges, ("z_edges",), "r_e", "edges of the z bins")
            _put(g, "x_P", 0.5 * (d.x_edges[1:] + d.x_edges[:-1]), ("x_P",), "r_e",
                 "centres of the x_P bins (x_P = e_x^(P) . c_i, e_x^(P) the horizontal direction of P)")
            _put(g, "z", 0.5 * (d.z_edges[1:] + d.z_edges[:-1]), ("z",), "r_e", "centres of the z bins")
            maps = ("replica", "x_P", "z")
            _put(g, "counts", d.counts, maps, "1", "agent-snapshots in each (x_P, z) bin of the slab")
            _put(g, "f", d.result("probability"), maps, "r_e^-2",
                 "probability density f(x_P, z) of the slab's agents, sum f dx_P dz = 1")
            _put(g, "number_density", d.result("number_density"), maps, "r_e^-3",
                 "mean number density of agents in each bin of the slab")
            per = ("replica",)
            _put(g, "n_snapshots", d.n_snapshots, per, "1", "snapshots added to the map")
            _put(g, "n_skipped", d.n_skipped, per, "1", "snapshots skipped (P without a horizontal part)")
            _put(g, "n_selected", d.n_selected, per, "1", "agent-snapshots inside the slab")
            g.attrs["every"] = float(self.a.density_every)
            g.attrs["start"] = self.start
            g.attrs["slab"] = f"|e_y^(P) . c_i| < r_e/2, r_e = {d.r_e:g}"
            g.attrs["t_first"], g.attrs["t_last"] = (float(x) for x in self.density_times)
            g.attrs["units"] = "edges in r_e, f in r_e^-2, number_density in r_e^-3"
            g.attrs["dims"] = "replica, x_P bin, z bin"

    def write(self, snap):
        """Feed the measurements due at ``snap``'s step; OutputError when a swirl record fails."""
        t0 = time.perf_counter()
        k = snap.step - self.trigger.phase
        due = {key: bool(s) and k % s == 0 for key, s in self.strides.items()}
        started = snap.time >= self.start - 1e-9 * max(1.0, abs(self.start))
        st = snap.state
        c = None
        if ((due["msd"] or due["density"]) and started) or due["swirl"]:
            c = relative_positions(np.asarray(st["positions"], dtype=np.float64).reshape(self.R, self.N, 3),
                                   self.L)
        v = np.asarray(st["velocities"], dtype=np.float64).reshape(self.R, self.N, 3)
        if due["msd"] and started:
            self.msd.add(c[..., 2])
            if not np.isfinite(self.msd_times[0]):
                self.msd_times[0] = snap.time
            self.msd_times[1] = snap.time
        if due["density"] and started:
            self.density.add(c, polar_order(v))
            if not np.isfinite(self.density_times[0]):
                self.density_times[0] = snap.time
            self.density_times[1] = snap.time
        if due["swirl"]:
            w = mean_swirl_weight(c, v, rotational_order(c, v))
            if self._out.broken:  # a write failed: nothing more goes to this file
                raise self._out.error
            g = self._file["swirl"]
            n = self.swirl_count
            for key, value in (("t", snap.time), ("step", snap.step), ("w", w)):
                g[key].resize(n + 1, axis=0)
                g[key][n] = value
            self._commit()  # OutputError: the file holds the n records before
            self.swirl_count = n + 1
        self.count += 1
        self.seconds += time.perf_counter() - t0

    def flush(self):
        """Rewrite the results and put the file on disk."""
        if self._out is not None:
            self._commit(results=True)

    def output_paths(self):
        return [self.path]

    def close(self, meta=None):
        """Refresh the results and close the file; after a failed write only close it
        (HDF5, then the file), writing nothing more."""
        out, self._out, self._file = self._out, None, None
        if out is None:
            return
        try:
            if not out.broken:
                self._file = out.h5
                self._write_results()
        finally:
            self._file = None
            out.close(self._kept())


def online_analysis_writer(cfg, folder):
    """The online-analysis writer of a run (one of
    :data:`taichi_school.writers.defaults.DEFAULT_WRITERS`).

    Parameters
    ----------
    cfg : RunConfig
    folder : str or os.PathLike
        The run folder.

    Returns
    -------
    OnlineAnalysisWriter or None
        None when the config's analysis section is off.
    """
    analysis = getattr(cfg, "analysis", None)
    if analysis is None or not analysis.enabled:
        return None
    return OnlineAnalysisWriter(cfg, folder)
