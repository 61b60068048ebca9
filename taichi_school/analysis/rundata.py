"""The one reader of run folders: run.json, observables.h5, analysis.h5, trajectories."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RunError, UsageError
from ..files import display_path
from ..writers.analysis_h5 import _MEASUREMENTS, ANALYSIS_FILE, _open_h5
from ..writers.trajectory_gsd import trajectory_paths

# --------------------------------------------------------------------------- loading

def _is_run_folder(path: Path) -> bool:
    return (path / "observables.h5").is_file()


def find_run_folders(paths) -> list[Path]:
    """Run folders named by ``paths``: each a run folder, or a folder whose subfolders are."""
    out: list[Path] = []
    for raw in paths:
        path = Path(raw).expanduser()
        if not path.exists():
            raise UsageError(f"{raw}: no such folder")
        if path.is_file() and path.name == "observables.h5":
            path = path.parent
        if _is_run_folder(path):
            found = [path]
        elif path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_dir() and _is_run_folder(p))
            if not found:
                raise UsageError(f"{raw}: not a run folder (no observables.h5 in it or in its "
                                 "subfolders)")
        else:
            raise UsageError(f"{raw}: not a run folder")
        for p in found:
            if p.resolve() not in {q.resolve() for q in out}:
                out.append(p)
    return out


@dataclass
class RunData:
    """What a run folder holds: ``obs`` the observables.h5 series (t along axis 0),
    ``params`` N_u, lambda, zeta, seed per replica, ``meta`` run.json (or None)."""
    folder: Path
    label: str
    t: np.ndarray
    obs: dict
    params: dict
    meta: dict | None
    attrs: dict
    L: np.ndarray
    N: int
    R: int
    status: str
    online: dict | None = None
    notes: list = field(default_factory=list)

    @property
    def completed(self) -> bool:
        return self.status in ("completed", "unknown")


def load_run(folder) -> RunData:
    """Read a run folder's observables.h5, run.json and analysis.h5 (if any)."""
    import h5py

    from ..run.meta import read_run_json
    from .rundata import read_analysis
    folder = Path(folder)
    path = folder / "observables.h5"
    try:
        try:
            f = h5py.File(path, "r", locking=False)
        except TypeError:
            f = h5py.File(path, "r")
    except OSError as exc:
        raise UsageError(f"{display_path(path)} cannot be read ({exc})") from None
    with f:
        if "t" not in f:
            raise UsageError(f"{display_path(path)} holds no records yet")
        obs = {k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset)}
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        params = {k: f["replicas"][k][()] for k in f["replicas"]} if "replicas" in f else {}
    for key in ("P_abs", "M_abs", "R_o", "S", "Theta_z", "n_clusters"):
        if key not in obs:
            raise UsageError(f"{display_path(path)} has no {key} series (not a taichi-school "
                             "observables file?)")
    t = np.asarray(obs["t"], dtype=np.float64)
    n = min(t.size, *(np.shape(v)[0] for v in obs.values()))  # a run may be half-way through a record
    t = t[:n]
    obs = {k: np.asarray(v)[:n] for k, v in obs.items()}
    R = int(np.shape(obs["P_abs"])[1])
    try:
        meta = read_run_json(folder)
    except RunError as exc:
        raise UsageError(str(exc)) from None
    cfg = {}
    if meta is not None and isinstance(meta.get("config"), dict):
        cfg = meta["config"]
    elif "config" in attrs:
        try:
            cfg = json.loads(attrs["config"])
        except ValueError:
            cfg = {}
    L = np.asarray(cfg.get("box", {}).get("L", [np.nan] * 3), dtype=np.float64)
    N = int(meta.get("n_agents")) if meta and meta.get("n_agents") else int(cfg.get("model", {}).get("N", 0))
    for key in ("N_u", "lambda", "zeta"):
        if key not in params:
            rp = (meta or {}).get("replica_parameters", {})
            params[key] = np.asarray(rp.get(key, [np.nan] * R))
    if "seed" not in params:
        params["seed"] = np.asarray((meta or {}).get("seeds", [-1] * R))
    status = (meta or {}).get("status", "unknown")
    run = RunData(folder=folder, label=display_path(folder), t=t, obs=obs, params=params, meta=meta,
                  attrs=attrs, L=L, N=N, R=R, status=status)
    if meta is None:
        run.notes.append("no run.json: taken as a completed run")
    try:
        run.online = read_analysis(folder)
    except OSError as exc:
        run.notes.append(f"analysis.h5 cannot be read ({exc}); online measurements ignored")
    return run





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
