"""The one reader of run folders: run.json, observables.h5, analysis.h5, trajectories."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RunError, UsageError
from ..files import display_path
from ..writers.analysis_h5 import _MEASUREMENTS, ANALYSIS_FILE
from ..writers.h5 import open_h5
from ..writers.trajectory_gsd import TrajectoryReader, trajectory_paths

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
    """What a run folder holds (see :func:`load_run`), for T records of R replicas of N agents.

    - ``folder``, ``label`` (the folder as shown to the user);
    - ``t``: (T,) record times [tau0]; ``obs``: every observables.h5 dataset, name -> (T, R, ...)
      (one per row of :data:`taichi_school.observables.OBSERVABLES`, plus ``t`` and ``step``),
      cut to the records every dataset holds; ``attrs``: its root attributes;
    - ``params``: ``N_u``, ``lambda``, ``zeta``, ``seed``, each (R,);
    - ``meta``: run.json as a dict, or None without one; ``status``: its status ("unknown"
      without one);
    - ``L``: (3,) box [r_e] (NaN when unknown); ``N``, ``R``: agents and replicas;
    - ``online``: :func:`read_analysis` (analysis.h5), or None; ``notes``: what the reader
      noticed, for the user.
    """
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


#: The observables.h5 series a run folder must hold: those the analysis itself uses (P_abs
#: and M_abs for the rotating criterion, n_clusters for the single-cluster one, R_o and S for
#: the cylinder theory, Theta_z for the axis plots). Any other series is optional: a window
#: mean of one that a file lacks is NaN, with a note.
REQUIRED_SERIES = ("P_abs", "M_abs", "R_o", "S", "Theta_z", "n_clusters")


def load_run(folder) -> RunData:
    """Read a run folder's observables.h5, run.json and analysis.h5 (if any)."""
    import h5py

    from ..run.meta import read_run_json
    folder = Path(folder)
    path = folder / "observables.h5"
    try:
        f = open_h5(path, "r")
    except OSError as exc:
        raise UsageError(f"{display_path(path)} cannot be read ({exc})") from None
    with f:
        if "t" not in f:
            raise UsageError(f"{display_path(path)} holds no records yet")
        obs = {k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset)}
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        params = {k: f["replicas"][k][()] for k in f["replicas"]} if "replicas" in f else {}
    for key in REQUIRED_SERIES:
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
    with open_h5(path, "r") as f:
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


def has_trajectory(folder, n_replicas: int) -> bool:
    """Whether a run folder holds the GSD trajectory of every one of its ``n_replicas`` replicas."""
    return all(p.is_file() for p in trajectory_paths(folder, n_replicas))


def read_trajectory(folder, n_replicas: int, L, replicas=None, t_min=None, t_max=None) -> dict:
    """Frames of a run's GSD trajectory (:class:`taichi_school.run.TrajectoryWriter`) as arrays.

    folder: the run folder; n_replicas: R of the run (names the files);
    L: (3,) box; replicas: indices to read (default all); t_min, t_max: keep
    frames with t_min <= t <= t_max (tau0).

    Returns {"t": (T,) tau0, "step": (T,), "positions": (T, R', N, 3)
    continuous positions in r_e (float32 GSD values plus images, shifted back
    to [0, L)), "velocities": (T, R', N, 3) r_e/tau0, "replicas": (R',)}.
    Raises FileNotFoundError when a trajectory file is missing and
    ValueError when one cannot be read or the replicas' frames differ.
    """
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
        try:
            traj = TrajectoryReader(path)
        except UsageError as exc:
            raise ValueError(str(exc)) from None
        with traj:
            for i, t in enumerate(traj.times):
                if (t_min is not None and t < t_min - 1e-9 * max(1.0, abs(t_min))) or \
                        (t_max is not None and t > t_max + 1e-9 * max(1.0, abs(t_max))):
                    continue
                frame = traj.frame(i, box=L)  # positions + images * L, HOOMD-centred
                t_r.append(float(t))
                s_r.append(frame.step)
                pos_r.append(frame.positions + L / 2)
                vel_r.append(frame.velocities)
        t_r = np.asarray(t_r, dtype=np.float64)
        if times is None:
            times, steps = t_r, np.asarray(s_r, dtype=np.int64)
        elif not np.array_equal(t_r, times):
            raise ValueError(f"{path}: its frames are at other times than replica {replicas[0]}'s")
        pos_all.append(np.stack(pos_r) if pos_r else np.zeros((0, 0, 3)))
        vel_all.append(np.stack(vel_r) if vel_r else np.zeros((0, 0, 3)))
    return {"t": times, "step": steps, "positions": np.stack(pos_all, axis=1),
            "velocities": np.stack(vel_all, axis=1), "replicas": np.asarray(replicas)}
