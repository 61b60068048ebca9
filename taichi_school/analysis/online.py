"""Online measurements during a run, and their offline counterparts from a trajectory.

The measurements of S. Ito and N. Uchida, "Effect of gravitational field on
collective motion of fish" (EPL), and J. Phys. Soc. Jpn. 91, 064806 (2022),
arXiv:2106.05892 (MODEL.md "Measurements") that need more than the
observables of ``observables.h5``: the vertical MSD Delta_z(dt) over lags
up to the run length, the cross-section density map f(x_P, z) and the swirl
weight w of the rotating-cylinder theory. A long run (t = 21500, N = 3000)
cannot store every frame, so :class:`OnlineAnalysisWriter` computes them
while the run goes on, switched on by the config's ``analysis`` section
(:class:`taichi_school.config.AnalysisConfig`)::

    analysis:
      start: 2500          # MSD origins and density snapshots from t >= 2500
      msd_every: 0.01      # a c_z sample every 0.01 (lags 0.01 .. run length)
      density_every: 1.0   # a density-map snapshot every 1.0
      swirl_every: 1.0     # the mean swirl weight every 1.0

``analysis.h5`` (in the run folder; opened without HDF5 file locking, so it
can be read during the run: its results are refreshed at every checkpoint):

- root attributes ``format`` (= :data:`ANALYSIS_FORMAT`), ``name``, ``hash``,
  ``dt``, ``start``, ``config`` (canonical JSON); ``replicas/N_u``,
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

Interruption and resume: the writer keeps its whole state (correlator
buffers, histogram counts, sample times) in the run's checkpoint (the
``checkpoint_state``/``restore_state`` hooks of :class:`taichi_school.run.Writer`),
and a resume truncates the swirl series to the checkpoint's record count,
so the results of an interrupted and resumed run equal an uninterrupted
run's (bit for bit on the CPU in float64).

Cost: every sample computes the cluster-relative positions c_i (periodic
centre of mass, O(RN)); the correlator does about 23 squared differences of
(R, N) arrays per sample (p = 16). A sample also makes the run loop stop and
copy the state from the device, so on a GPU keep ``msd_every`` at 0.01 or
more (the run is then bounded by the copies, not by the kernels).

Offline counterparts read the GSD trajectory of a run (:func:`read_trajectory`)
and apply the same definitions: :func:`trajectory_msd` (direct over every
origin, or the same multiple-tau correlator), :func:`trajectory_density`,
:func:`trajectory_swirl`. With frames every ``msd_every`` from ``start``, the
multiple-tau MSD of the trajectory equals the online one up to the float32
rounding of GSD positions, and the direct MSD equals it exactly at the
first level's lags and within the documented block-averaging bias beyond.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..observables import polar_order, relative_positions, rotational_order
from ..run import Periodic, RunError, Writer, trajectory_paths, write_replica_table
from .cylinder import mean_swirl_weight
from .density import DensityMapAccumulator
from .msd import MultipleTauCorrelator, direct_msd

__all__ = [
    "ANALYSIS_FORMAT", "ANALYSIS_FILE", "OnlineAnalysisWriter", "online_analysis_writer",
    "read_analysis", "read_trajectory", "cluster_relative_heights", "trajectory_msd",
    "trajectory_density", "trajectory_swirl", "default_lags",
]

ANALYSIS_FORMAT = "taichi-school-analysis-1"
ANALYSIS_FILE = "analysis.h5"
_MEASUREMENTS = ("msd", "density", "swirl")


def _open_h5(path, mode):
    import h5py
    try:
        return h5py.File(path, mode, locking=False)
    except TypeError:  # h5py without the locking option
        return h5py.File(path, mode)


def _put(group, name: str, value) -> None:
    """Write ``value`` into dataset ``name`` of ``group``, in place when it exists
    (resizable datasets, so the file does not grow with every refresh)."""
    value = np.asarray(value)
    if name in group:
        ds = group[name]
        if ds.dtype == value.dtype and ds.ndim == value.ndim and ds.ndim > 0:
            ds.resize(value.shape)
            ds[...] = value
            return
        del group[name]
    if value.ndim == 0:
        group.create_dataset(name, data=value)
    else:
        group.create_dataset(name, data=value, maxshape=(None,) * value.ndim, chunks=True)


class OnlineAnalysisWriter(Writer):
    """``analysis.h5``: online MSD, density map and swirl weight of a run (see the module).

    One writer for the three measurements: its trigger fires every
    gcd(strides) steps from the run's start and each measurement takes the
    records at its own stride (``analysis.<x>_every / dt`` steps); the MSD
    correlator and the density map only from ``analysis.start``.
    """
    name = "analysis"
    filename = ANALYSIS_FILE
    file_patterns = [ANALYSIS_FILE]

    def __init__(self, cfg, folder):
        self.strides = {key: cfg.analysis_stride(f"{key}_every") for key in _MEASUREMENTS}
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
        self._file = None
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
        """The whole state (for the run's checkpoint); also refreshes the results in the file."""
        state = {"count": np.array(self.count, dtype=np.int64),
                 "swirl_count": np.array(self.swirl_count, dtype=np.int64),
                 "msd_times": self.msd_times.copy(), "density_times": self.density_times.copy()}
        if self.msd is not None:
            state.update({f"msd.{k}": v for k, v in self.msd.state_dict().items()})
        if self.density is not None and self.density.counts is not None:
            state.update({f"density.{k}": v for k, v in self.density.state_dict().items()})
        if self._file is not None:
            self._write_results()
            self._file.flush()
        return state

    def restore_state(self, state: dict) -> None:
        """Take the state stored by :meth:`checkpoint_state` (used by :meth:`open` on resume)."""
        self._restored = dict(state)

    def _load_state(self, state: dict, resume_count: int) -> None:
        where = self.path.parent / "checkpoint.npz"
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
    def open(self, ctx, resume_count):
        if resume_count:
            self._load_state(self._restored or {}, int(resume_count))
            if not self.path.is_file():
                raise RunError(f"cannot resume: {self.path} is missing but the checkpoint counts "
                               f"{resume_count} records in it; use --force to start over")
            try:
                f = _open_h5(self.path, "r+")
            except OSError as exc:
                raise RunError(f"cannot resume: {self.path} cannot be opened ({exc}); use --force "
                               "to start over") from None
            if self.strides["swirl"]:
                have = f["swirl/t"].shape[0] if "swirl/t" in f else 0
                if have < self.swirl_count:
                    f.close()
                    raise RunError(f"cannot resume: {self.path} holds {have} swirl records but the "
                                   f"checkpoint counts {self.swirl_count}; use --force to start over")
                for key in ("t", "step", "w"):
                    f["swirl"][key].resize(self.swirl_count, axis=0)
            self._file = f
            self._write_results()
            f.flush()
            return
        self._reset()
        self.count = 0
        self._file = f = _open_h5(self.path, "w")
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
            for key, shape, dtype, units in (("t", (), np.float64, "tau0"), ("step", (), np.int64, "1"),
                                             ("w", (self.R,), np.float64, "1")):
                ds = g.create_dataset(key, shape=(0,) + shape, maxshape=(None,) + shape,
                                      chunks=(256,) + shape, dtype=dtype)
                ds.attrs["units"] = units
        f.flush()

    def _write_results(self) -> None:
        f = self._file
        if self.msd is not None and self.msd.n_samples > 0:
            g = f.require_group("msd")
            _put(g, "lags", self.msd.lags())
            msd = self.msd.msd()
            _put(g, "msd", msd.reshape(self.R, -1))
            _put(g, "counts", self.msd.counts())
            _put(g, "block_widths", self.msd.block_widths())
            _put(g, "relative_bias", self.msd.diffusive_relative_bias())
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
            _put(g, "counts", d.counts)
            _put(g, "f", d.result("probability"))
            _put(g, "number_density", d.result("number_density"))
            _put(g, "x_edges", d.x_edges)
            _put(g, "z_edges", d.z_edges)
            _put(g, "n_snapshots", d.n_snapshots)
            _put(g, "n_skipped", d.n_skipped)
            _put(g, "n_selected", d.n_selected)
            g.attrs["every"] = float(self.a.density_every)
            g.attrs["start"] = self.start
            g.attrs["slab"] = f"|e_y^(P) . c_i| < r_e/2, r_e = {d.r_e:g}"
            g.attrs["t_first"], g.attrs["t_last"] = (float(x) for x in self.density_times)
            g.attrs["units"] = "edges in r_e, f in r_e^-2, number_density in r_e^-3"
            g.attrs["dims"] = "replica, x_P bin, z bin"

    def write(self, snap):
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
            g = self._file["swirl"]
            n = self.swirl_count
            for key, value in (("t", snap.time), ("step", snap.step), ("w", w)):
                g[key].resize(n + 1, axis=0)
                g[key][n] = value
            self.swirl_count = n + 1
        self.count += 1
        self.seconds += time.perf_counter() - t0

    def flush(self):
        if self._file is not None:
            self._write_results()
            self._file.flush()

    def close(self, meta=None):
        if self._file is None:
            return
        try:
            self._write_results()
            self._file.flush()
        finally:
            self._file.close()
            self._file = None


def online_analysis_writer(cfg, folder):
    """The :class:`OnlineAnalysisWriter` of ``cfg``, or None when its analysis section is off
    (registered in :data:`taichi_school.run.WRITER_FACTORIES`)."""
    analysis = getattr(cfg, "analysis", None)
    if analysis is None or not analysis.enabled:
        return None
    return OnlineAnalysisWriter(cfg, folder)


# --------------------------------------------------------------------------- reading

def read_analysis(folder) -> dict | None:
    """The contents of a run folder's ``analysis.h5`` as NumPy arrays, or None without one.

    Returns {"attrs": root attributes, "replicas": {...}, "msd": {...} | None,
    "density": {...} | None, "swirl": {...} | None}; each group's dict holds its
    datasets and attributes (see the module docstring for names, shapes and units).
    """
    path = Path(folder) / ANALYSIS_FILE
    if not path.is_file():
        return None
    out: dict = {"msd": None, "density": None, "swirl": None}
    with _open_h5(path, "r") as f:
        out["attrs"] = {k: _plain(v) for k, v in f.attrs.items()}
        out["replicas"] = {k: f["replicas"][k][()] for k in f["replicas"]} if "replicas" in f else {}
        for name in _MEASUREMENTS:
            if name in f:
                g = f[name]
                d = {k: g[k][()] for k in g}
                d.update({k: _plain(v) for k, v in g.attrs.items()})
                out[name] = d
    return out


def _plain(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_trajectory(folder, n_replicas: int, L, replicas=None, t_min=None, t_max=None) -> dict:
    """Frames of a run's GSD trajectory (:class:`taichi_school.run.TrajectoryWriter`) as arrays.

    folder: the run folder; n_replicas: R of the run (names the files);
    L: (3,) box; replicas: indices to read (default all); t_min, t_max: keep
    frames with t_min <= t <= t_max (tau0).

    Returns {"t": (T,) tau0, "step": (T,), "positions": (T, R', N, 3)
    continuous positions in r_e (float32 GSD values plus images, shifted back
    to [0, L)), "velocities": (T, R', N, 3) r_e/tau0, "replicas": (R',)}.
    Raises FileNotFoundError when a trajectory file is missing and
    ValueError when the replicas' frames differ.
    """
    import gsd.hoomd
    L = np.asarray(L, dtype=np.float64)
    paths = trajectory_paths(folder, n_replicas)
    replicas = list(range(n_replicas)) if replicas is None else [int(r) for r in replicas]
    times = steps = None
    pos_all, vel_all = [], []
    for r in replicas:
        path = paths[r]
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such trajectory file")
        t_r, s_r, pos_r, vel_r = [], [], [], []
        with gsd.hoomd.open(str(path), "r") as traj:
            for frame in traj:
                t = frame.log.get("taichi_school/time")
                t = float(np.asarray(t).ravel()[0]) if t is not None else float("nan")
                if (t_min is not None and t < t_min - 1e-9 * max(1.0, abs(t_min))) or \
                        (t_max is not None and t > t_max + 1e-9 * max(1.0, abs(t_max))):
                    continue
                t_r.append(t)
                s_r.append(int(frame.configuration.step))
                p = frame.particles.position.astype(np.float64) + \
                    frame.particles.image.astype(np.float64) * L + L / 2
                pos_r.append(p)
                vel_r.append(frame.particles.velocity.astype(np.float64))
        t_r = np.asarray(t_r, dtype=np.float64)
        if times is None:
            times, steps = t_r, np.asarray(s_r, dtype=np.int64)
        elif not np.array_equal(t_r, times):
            raise ValueError(f"{path}: its frames are at other times than replica {replicas[0]}'s")
        pos_all.append(np.stack(pos_r) if pos_r else np.zeros((0, 0, 3)))
        vel_all.append(np.stack(vel_r) if vel_r else np.zeros((0, 0, 3)))
    return {"t": times, "step": steps, "positions": np.stack(pos_all, axis=1),
            "velocities": np.stack(vel_all, axis=1), "replicas": np.asarray(replicas)}


def cluster_relative_heights(positions, L) -> np.ndarray:
    """c_z of every agent: (T, R, N) for positions (T, R, N, 3) (the online writer's c_z)."""
    x = np.asarray(positions, dtype=np.float64)
    T, R, N, _ = x.shape
    return relative_positions(x.reshape(T * R, N, 3), L)[..., 2].reshape(T, R, N)


def default_lags(n_frames: int, per_decade: int = 20) -> np.ndarray:
    """Integer lags 1 .. n_frames-1: all of them up to 100 frames, log-spaced beyond."""
    if n_frames < 2:
        return np.zeros(0, dtype=np.int64)
    if n_frames <= 101:
        return np.arange(1, n_frames, dtype=np.int64)
    n = int(np.ceil(np.log10(n_frames - 1) * per_decade)) + 1
    lags = np.unique(np.round(np.logspace(0, np.log10(n_frames - 1), n)).astype(np.int64))
    return np.unique(np.concatenate([np.arange(1, 21, dtype=np.int64), lags]))


def _spacing(t) -> float:
    t = np.asarray(t, dtype=np.float64)
    if t.size < 2:
        raise ValueError("need at least two frames")
    d = np.diff(t)
    if not np.allclose(d, d[0], rtol=1e-6, atol=1e-9):
        raise ValueError("trajectory frames are not evenly spaced in time")
    return float(d[0])


def trajectory_msd(t, c_z, lags=None, method: str = "direct", origins_from: float | None = None,
                   n_per_level: int = 16, levels: int | None = None) -> dict:
    """Vertical MSD Delta_z from a stored series of c_z (offline counterpart of the online MSD).

    t: (T,) evenly spaced frame times [tau0]; c_z: (T, R, N) [r_e] (see
    :func:`cluster_relative_heights`); origins_from: only frames with
    t >= origins_from are used (None: all).

    method "direct": :func:`taichi_school.analysis.direct_msd` over every
    origin at integer frame lags ``lags`` (default :func:`default_lags`);
    "multiple-tau": the frames fed to the same :class:`MultipleTauCorrelator`
    as the online writer (``lags`` ignored).

    Returns {"lags": (n_lags,) tau0, "msd": (R, n_lags) r_e^2, "counts":
    (n_lags,) origins behind each lag, "dt_sample": frame spacing, "t_first"}.
    """
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(c_z, dtype=np.float64)
    if origins_from is not None:
        keep = t >= origins_from - 1e-9 * max(1.0, abs(origins_from))
        t, x = t[keep], x[keep]
    dt = _spacing(t)
    if method == "direct":
        lags = default_lags(t.size) if lags is None else np.asarray(lags, dtype=np.int64)
        msd = direct_msd(x, lags)
        counts = np.maximum(t.size - lags, 0)
        return {"lags": lags * dt, "msd": msd, "counts": counts, "dt_sample": dt, "t_first": float(t[0])}
    if method == "multiple-tau":
        corr = MultipleTauCorrelator(dt, x.shape[-1], n_per_level, levels)
        for sample in x:
            corr.add(sample)
        return {"lags": corr.lags(), "msd": corr.msd(), "counts": corr.counts(), "dt_sample": dt,
                "t_first": float(t[0])}
    raise ValueError(f"method must be 'direct' or 'multiple-tau', got {method!r}")


def trajectory_density(positions, velocities, L, x_range, z_range, bins, r_e: float = 1.0):
    """A :class:`DensityMapAccumulator` filled with every frame: positions, velocities (T, R, N, 3)."""
    acc = DensityMapAccumulator(x_range, z_range, bins, r_e=r_e)
    for x, v in zip(np.asarray(positions, dtype=np.float64), np.asarray(velocities, dtype=np.float64)):
        acc.add(relative_positions(x, L), polar_order(v))
    return acc


def trajectory_swirl(positions, velocities, L) -> np.ndarray:
    """Mean swirl weight w of every frame, (T, R), as recorded online (axis M/|M| through r_G)."""
    out = []
    for x, v in zip(np.asarray(positions, dtype=np.float64), np.asarray(velocities, dtype=np.float64)):
        c = relative_positions(x, L)
        out.append(mean_swirl_weight(c, v, rotational_order(c, v)))
    return np.asarray(out).reshape(len(out), -1)
