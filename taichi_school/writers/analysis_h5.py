"""``analysis.h5``: the online MSD correlator, density map and swirl weight measured during a run."""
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
from .base import Periodic, Writer
from .h5 import open_h5, write_replica_table

ANALYSIS_FORMAT = "taichi-school-analysis-1"
ANALYSIS_FILE = "analysis.h5"
_MEASUREMENTS = ("msd", "density", "swirl")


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
                f = open_h5(self.path, "r+")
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
        self._file = f = open_h5(self.path, "w")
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

    def output_paths(self):
        return [self.path]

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
    (one of :data:`taichi_school.writers.defaults.DEFAULT_WRITERS`)."""
    analysis = getattr(cfg, "analysis", None)
    if analysis is None or not analysis.enabled:
        return None
    return OnlineAnalysisWriter(cfg, folder)
