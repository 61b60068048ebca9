"""``observables.h5``: the time series of :func:`taichi_school.observables.observe`."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..errors import RunError
from .base import Periodic, Writer
from .h5 import _chunk_rows, write_replica_table

OBSERVABLES_FORMAT = "taichi-school-observables-1"


class ObservablesWriter(Writer):
    """``observables.h5``: the time series of :func:`taichi_school.observables.observe`.

    Datasets (T records, R replicas), resizable along T, chunked, flushed
    after every record:

    - ``t`` (T,) float64 [tau0] and ``step`` (T,) int64;
    - ``P`` (T, R, 3), ``P_abs`` (T, R), ``M`` (T, R, 3), ``M_abs`` (T, R),
      ``R_o`` (T, R), ``S`` (T, R, 3) (S_1, S_2, S_3), ``axes`` (T, R, 3, 3)
      (``axes[t, r, a]`` = u_a), ``Theta_z`` (T, R), ``centre_of_mass``
      (T, R, 3) (continuous, unwrapped), ``n_clusters`` (T, R),
      ``largest_cluster_fraction`` (T, R), ``attraction_on_fraction`` (T, R),
      ``mean_neighbour_count`` (T, R).

    Each carries ``units``, ``formula`` and ``dims`` attributes. The root
    carries ``format``, ``name``, ``hash``, ``dt``, ``observe_every``,
    ``cluster_link_distance``, ``config`` (canonical JSON) and ``run``
    (run.json as a JSON string, rewritten when the file is closed);
    ``replicas/N_u``, ``replicas/lambda``, ``replicas/zeta`` and
    ``replicas/seed`` are (R,) datasets. The file is opened without HDF5 file
    locking, so it can be read while the run goes on (up to the last flush).
    """
    name = "observables"
    filename = "observables.h5"
    file_patterns = [filename]

    def __init__(self, cfg, folder):
        super().__init__(Periodic(cfg.observe_stride))
        self.cfg = cfg
        self.path = Path(folder) / self.filename
        self.L = np.asarray(cfg.box.L, dtype=np.float64)
        self.link = float(cfg.cluster_link_distance)
        self._file = None
        self.observe_seconds = 0.0

    def _open_file(self, mode):
        import h5py
        try:
            return h5py.File(self.path, mode, locking=False)
        except TypeError:  # h5py without the locking option
            return h5py.File(self.path, mode)

    def open(self, ctx, resume_count):
        if resume_count:
            if not self.path.is_file():
                raise RunError(f"cannot resume: {self.path} is missing but the checkpoint counts "
                               f"{resume_count} records in it; use --force to start over")
            try:
                f = self._open_file("r+")
            except OSError as exc:
                raise RunError(f"cannot resume: {self.path} cannot be opened ({exc}); use --force "
                               "to start over") from None
            have = f["t"].shape[0] if "t" in f else 0
            if have < resume_count:
                f.close()
                raise RunError(f"cannot resume: {self.path} holds {have} records but the checkpoint "
                               f"counts {resume_count}; use --force to start over")
            for name in self._series(f):
                ds = f[name]
                if ds.shape[0] < resume_count:
                    f.close()
                    raise RunError(f"cannot resume: {self.path}: dataset {name} holds {ds.shape[0]} "
                                   f"records, the checkpoint counts {resume_count}; use --force")
                ds.resize(resume_count, axis=0)
            f.flush()
            self._file = f
            self.count = resume_count
        else:
            f = self._open_file("w")
            self._write_root(f, ctx)
            f.flush()
            self._file = f
            self.count = 0

    @staticmethod
    def _series(f):
        import h5py
        return [k for k, v in f.items() if isinstance(v, h5py.Dataset)]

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

    def _create(self, values: dict):
        from ..observables import OBSERVABLE_METADATA
        f = self._file
        for name, value, meta, dims in [
            ("t", np.float64(0), {"units": "tau0", "formula": "t = t_0 + (step - step_0) dt"}, "t"),
            ("step", np.int64(0), {"units": "1", "formula": "RK4 steps of dt"}, "t"),
        ] + [(k, v, OBSERVABLE_METADATA.get(k, {}), None) for k, v in values.items()]:
            value = np.asarray(value)
            shape = value.shape
            if dims is None:
                dims = "t, replica" + {1: ", component", 2: ", axis, component"}.get(len(shape) - 1, "")
            rows = _chunk_rows(value.nbytes)
            ds = f.create_dataset(name, shape=(0,) + shape, maxshape=(None,) + shape,
                                  chunks=(rows,) + shape, dtype=value.dtype)
            for key, text in meta.items():
                ds.attrs[key] = text
            ds.attrs["dims"] = dims

    def write(self, snap):
        from ..observables import observe
        t0 = time.perf_counter()
        st = snap.state
        values = observe(st["positions"], st["velocities"], self.L, self.link,
                         attraction=st["attraction"], neighbour_counts=st["neighbour_count"])
        snap.cache["observables"] = values
        t1 = time.perf_counter()
        f = self._file
        if "t" not in f:
            self._create(values)
        n = self.count
        rows = {"t": np.float64(snap.time), "step": np.int64(snap.step), **values}
        for name, value in rows.items():
            ds = f[name]
            ds.resize(n + 1, axis=0)
            ds[n] = value
        f.flush()
        self.count = n + 1
        self.observe_seconds += t1 - t0
        self.seconds += time.perf_counter() - t0

    def flush(self):
        if self._file is not None:
            self._file.flush()

    def close(self, meta=None):
        if self._file is None:
            return
        try:
            if meta is not None:
                self._file.attrs["run"] = json.dumps(meta)
            self._file.flush()
        finally:
            self._file.close()
            self._file = None
