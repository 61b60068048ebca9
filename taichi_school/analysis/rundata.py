"""The one reader of run folders: run.json, observables.h5, analysis.h5, trajectories,
checkpoints.

- :func:`read_run_info`: what run.json says (light: no data file is opened);
- :func:`load_run`: everything the analysis needs (every observables series);
- :func:`read_analysis`, :func:`read_trajectory`: analysis.h5 and the GSD trajectory;
- :func:`read_state`, :func:`read_final_state`: a state file, and a run's last state
  (for the pictures of ``taichi-school render`` and ``figure``);
- :func:`find_run_folders` (folders with observables.h5, for the analysis) and
  :func:`expand_run_folders` (folders with run.json, for the pictures).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..engine.statefile import read_state_file
from ..errors import RunError, UsageError
from ..config.ensemble import control_parameters, replica_parameters
from ..config.schema import EnsembleConfig, ModelConfig
from ..files import display_path
from ..runfolder import (
    ANALYSIS_H5,
    CHECKPOINT,
    MEASUREMENTS,
    OBSERVABLES_H5,
    RUN_JSON,
    TrajectoryReader,
    open_h5,
    read_run_json,
    trajectory_paths,
)

# --------------------------------------------------------------------------- run.json

@dataclass
class RunInfo:
    """What a run folder's run.json says (see :func:`read_run_info`), for R replicas.

    - ``folder``; ``meta``: run.json as a dict, or None without one;
    - ``name``: the run's name (the folder's name without run.json or a name in it);
    - ``n_replicas``: R (1 when run.json does not say); ``n_agents``: N, or None;
    - ``params``: run.json's ``replica_parameters``, each key it lists -> (R,) array
      ({} without any); ``seeds``: the replica seeds, or None;
    - ``config``: the resolved config as a dict, or None; ``L``: its (3,) box [r_e], or
      None; ``dt``: the time step [tau0], or None;
    - ``status``: run.json's status ("unknown" without one).
    """
    folder: Path
    meta: dict | None
    name: str
    n_replicas: int
    n_agents: int | None
    params: dict
    seeds: list | None
    config: dict | None
    L: np.ndarray | None
    dt: float | None
    status: str

    @property
    def render(self) -> dict:
        """The config's ``render`` section ({} without one)."""
        return (self.config or {}).get("render") or {}

    @property
    def threads(self) -> int | None:
        """The config's ``backend.threads`` (None when unset: every core)."""
        backend = (self.config or {}).get("backend")
        t = backend.get("threads") if isinstance(backend, dict) else None
        return t if isinstance(t, int) and not isinstance(t, bool) and t > 0 else None

    @property
    def reason(self) -> str | None:
        """run.json's ``reason`` (why the run failed or was interrupted), or None."""
        r = (self.meta or {}).get("reason")
        return str(r) if r else None


def read_run_info(folder) -> RunInfo:
    """What the run.json of ``folder`` says (nothing else is read); a folder without
    run.json (or no folder) gives a :class:`RunInfo` with ``meta`` None and defaults.

    Raises :class:`~taichi_school.errors.RunError` when run.json cannot be read or its
    entries are not those of a run's record (the message names the file; what to do about
    it is for the command to say).
    """
    folder = Path(folder)
    meta = read_run_json(folder)
    m = meta or {}
    try:
        cfg = m.get("config") if isinstance(m.get("config"), dict) else None
        L = ((cfg or {}).get("box") or {}).get("L")
        params = m.get("replica_parameters") or {}
        n_replicas = int(m.get("n_replicas", 1))
        if n_replicas < 1:
            raise ValueError(f"n_replicas = {n_replicas}")
        return RunInfo(folder=folder, meta=meta, name=str(m.get("name") or folder.name),
                       n_replicas=n_replicas,
                       n_agents=int(m["n_agents"]) if m.get("n_agents") else None,
                       params={k: np.asarray(v) for k, v in params.items()},
                       seeds=m.get("seeds"), config=cfg,
                       L=None if L is None else np.asarray(L, dtype=np.float64),
                       dt=None if m.get("dt") is None else float(m["dt"]),
                       status=str(m.get("status", "unknown")))
    except (TypeError, ValueError, AttributeError) as exc:
        raise RunError(f"{display_path(folder / RUN_JSON)} is not a run's record "
                       f"({type(exc).__name__}: {exc})") from None


def no_run_info(folder) -> RunInfo:
    """The :class:`RunInfo` of a folder without run.json (defaults: one replica, status
    "unknown"), for a state file drawn on its own."""
    folder = Path(folder)
    return RunInfo(folder=folder, meta=None, name=folder.name, n_replicas=1, n_agents=None,
                   params={}, seeds=None, config=None, L=None, dt=None, status="unknown")


def folders_inside(path: Path) -> list[Path]:
    """The folders a folder of runs holds: its subfolders, or for a sweep (a signac
    project: ``.signac/`` and ``workspace/``) the job folders of its ``workspace/``."""
    path = Path(path)
    if (path / ".signac").is_dir() and (path / "workspace").is_dir():
        path = path / "workspace"
    return sorted(q for q in path.iterdir() if q.is_dir())


def _along_t(ds, t) -> bool:
    """Whether the observables.h5 dataset ``ds`` is a record series (its first axis is
    ``t``): by its ``dims`` attribute (``"t replica component"``, also in files without
    dimension scales), else by its length."""
    dims = ds.attrs.get("dims")
    if isinstance(dims, bytes):
        dims = dims.decode()
    if isinstance(dims, str) and dims.strip():
        return dims.replace(",", " ").split()[0] == "t"
    return ds.ndim >= 1 and ds.shape[0] in (t.shape[0], t.shape[0] - 1)


def expand_run_folders(paths) -> list[Path]:
    """Run folders (with run.json) named by ``paths``: each one, or the run folders inside it
    (:func:`folders_inside`: a sweep's job folders too)."""
    out = []
    for p in paths:
        p = Path(p)
        if (p / RUN_JSON).is_file():
            out.append(p)
        elif p.is_dir():
            inner = [q for q in folders_inside(p) if (q / RUN_JSON).is_file()]
            if not inner:
                raise UsageError(f"{p}: neither a run folder (no run.json) nor a folder of run folders")
            out.extend(inner)
        else:
            raise UsageError(f"{p}: no such run folder")
    return out


# --------------------------------------------------------------------------- loading

def _is_run_folder(path: Path) -> bool:
    return (path / OBSERVABLES_H5).is_file()


def find_run_folders(paths) -> list[Path]:
    """Run folders named by ``paths``: each a run folder, or a folder whose subfolders are."""
    out: list[Path] = []
    for raw in paths:
        path = Path(raw).expanduser()
        if not path.exists():
            raise UsageError(f"{raw}: no such folder")
        if path.is_file() and path.name == OBSERVABLES_H5:
            path = path.parent
        if _is_run_folder(path):
            found = [path]
        elif path.is_dir():
            found = [p for p in folders_inside(path) if _is_run_folder(p)]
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
    - ``params``: every control parameter of :data:`CONTROL_PARAMETERS` (``N_u``, ``lambda``,
      ``zeta``) and ``seed``, each (R,) (see :func:`load_run` for a run recorded without one);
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
#: The per-replica control parameters (``N_u``, ``lambda``, ``zeta``), read off the config
#: schema, so a parameter made per replica later needs no edit here.
CONTROL_PARAMETERS = control_parameters(ModelConfig)


def recorded_replica_parameters(cfg: dict, R: int) -> dict | None:
    """The control parameters of every replica as a recorded config gives them: its ``model``
    values (a key it lacks, recorded before that parameter existed, takes its schema default)
    expanded over its ``ensemble`` as a run expands them (:func:`.ensemble.replica_parameters`).

    Parameters
    ----------
    cfg : dict
        The resolved config as recorded (run.json's or observables.h5's ``config``).
    R : int
        The number of replicas the run holds.

    Returns
    -------
    dict[str, numpy.ndarray] or None
        Key -> (R,) array for each of :data:`CONTROL_PARAMETERS`; None when the config has no
        model section or does not expand to R replicas.
    """
    model, ens = cfg.get("model"), cfg.get("ensemble") or {}
    if not isinstance(model, dict) or not isinstance(ens, dict):
        return None
    values = {p.attr: model.get(p.key, p.default) for p in CONTROL_PARAMETERS}
    try:  # unvalidated: the recorded values as they are, with the expansion a run makes
        table = replica_parameters(ModelConfig.model_construct(**values), EnsembleConfig.model_construct(
            grid=ens.get("grid") or None, replicas=int(ens.get("replicas", 1))))
    except (TypeError, ValueError, IndexError, AttributeError):  # not a config this version can read
        return None
    return table if all(v.shape == (R,) for v in table.values()) else None


def load_run(folder) -> RunData:
    """Read a run folder's observables.h5, run.json and analysis.h5 (if any).

    A control parameter comes from the file's replica table, else run.json's
    ``replica_parameters``, else the recorded config (:func:`recorded_replica_parameters`:
    a run recorded before the parameter existed gets its schema default), else NaN.

    Parameters
    ----------
    folder : str or pathlib.Path
        The run folder.

    Returns
    -------
    RunData

    Raises
    ------
    taichi_school.errors.UsageError
        When observables.h5 or run.json cannot be read or is not a run's.
    """
    import h5py

    folder = Path(folder)
    path = folder / OBSERVABLES_H5
    try:
        f = open_h5(path, "r")
    except OSError as exc:
        raise UsageError(f"{display_path(path)} cannot be read ({exc})") from None
    with f:
        if "t" not in f:
            raise UsageError(f"{display_path(path)} holds no records yet")
        try:
            obs = {k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset) and _along_t(f[k], f["t"])}
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
            params = {k: f["replicas"][k][()] for k in f["replicas"]} if "replicas" in f else {}
        except (OSError, KeyError, ValueError, TypeError) as exc:  # a damaged file
            raise UsageError(f"{display_path(path)} cannot be read ({exc})") from None
    for key in REQUIRED_SERIES:
        if key not in obs:
            raise UsageError(f"{display_path(path)} has no {key} series (not a taichi-school "
                             "observables file?)")
    try:
        t = np.asarray(obs["t"], dtype=np.float64)
        n = min(t.size, *(np.shape(v)[0] for v in obs.values()))  # a run may be half-way through a record
        t = t[:n]
        obs = {k: np.asarray(v)[:n] for k, v in obs.items()}
        R = int(np.shape(obs["P_abs"])[1])
    except (IndexError, TypeError, ValueError) as exc:
        raise UsageError(f"{display_path(path)}: its series are not (records, replicas, ...) "
                         f"arrays ({exc}; not a taichi-school observables file?)") from None
    if n == 0:
        raise UsageError(f"{display_path(path)} holds no records yet")
    try:
        info = read_run_info(folder)
    except RunError as exc:
        raise UsageError(str(exc)) from None
    meta = info.meta
    cfg = {}
    if info.config is not None:
        cfg = info.config
    elif "config" in attrs:
        try:
            cfg = json.loads(attrs["config"])
        except ValueError:
            cfg = {}
    L = np.asarray(cfg.get("box", {}).get("L", [np.nan] * 3), dtype=np.float64)
    N = info.n_agents if info.n_agents is not None else int(cfg.get("model", {}).get("N", 0))
    recorded = recorded_replica_parameters(cfg, R) or {}
    for p in CONTROL_PARAMETERS:
        if p.key not in params:
            params[p.key] = info.params.get(p.key, recorded.get(p.key, np.asarray([np.nan] * R)))
    if "seed" not in params:
        params["seed"] = np.asarray(info.seeds if info.seeds is not None else [-1] * R)
    status = info.status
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
    path = Path(folder) / ANALYSIS_H5
    if not path.is_file():
        return None
    out: dict = {"msd": None, "density": None, "swirl": None}
    with open_h5(path, "r") as f:
        out["attrs"] = {k: _plain(v) for k, v in f.attrs.items()}
        out["replicas"] = {k: f["replicas"][k][()] for k in f["replicas"]} if "replicas" in f else {}
        for name in MEASUREMENTS:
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


def trajectory_files(folder, n_replicas: int) -> list[Path]:
    """The GSD trajectory file of each of the ``n_replicas`` replicas of a run folder
    (``trajectory.gsd``, or ``trajectory-r000.gsd`` ... for R > 1); they may not exist."""
    return trajectory_paths(folder, n_replicas)


def open_trajectory(path, dt: float | None = None) -> TrajectoryReader:
    """One replica's GSD trajectory, read a frame at a time (a movie need not hold every
    frame): :class:`~taichi_school.runfolder.TrajectoryReader`."""
    return TrajectoryReader(path, dt=dt)


def has_trajectory(folder, n_replicas: int) -> bool:
    """Whether a run folder holds the GSD trajectory of every one of its ``n_replicas`` replicas."""
    return all(p.is_file() for p in trajectory_paths(folder, n_replicas))


def read_trajectory(folder, n_replicas: int, L, replicas=None, t_min=None, t_max=None) -> dict:
    """Frames of a run's GSD trajectory (:class:`taichi_school.writers.trajectory_gsd.TrajectoryWriter`) as arrays.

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


def read_state(path, L=None):
    """(positions (R, N, 3), velocities (R, N, 3), time, L) of an .npz state file.

    Positions are the wrapped ones when the file holds them, else the continuous
    ones; an (N, 3) state is one replica; time is NaN when the file gives none; L is
    the file's ``box``, else the ``L`` given. Raises
    :class:`~taichi_school.errors.UsageError` when the file is no state file.
    """
    data = read_state_file(path)
    pos = data["wrapped_positions"] if "wrapped_positions" in data else data["positions"]
    pos = np.asarray(pos, dtype=np.float64)
    vel = np.asarray(data["velocities"], dtype=np.float64)
    t = float(data["time"]) if "time" in data else float("nan")
    if "box" in data:
        L = np.asarray(data["box"], dtype=np.float64)
    if pos.ndim == 2:
        pos, vel = pos[None], vel[None]
    if pos.shape != vel.shape or pos.ndim != 3 or pos.shape[-1] != 3:
        raise UsageError(f"{path}: positions {pos.shape} and velocities {vel.shape} are not (R, N, 3)")
    return pos, vel, t, L


def read_final_state(folder, replica: int, info: RunInfo | None = None):
    """(positions (N, 3), velocities (N, 3), t, L) of replica ``replica``'s last state in a
    run folder: its checkpoint.npz, or the last trajectory frame when that is later.

    ``info``: the folder's :func:`read_run_info` (read when None). Raises
    :class:`~taichi_school.errors.UsageError` when the folder holds neither.
    """
    folder = Path(folder)
    info = read_run_info(folder) if info is None else info
    best = None
    ck = folder / CHECKPOINT
    if ck.is_file():
        pos, vel, t, L = read_state(ck, info.L)
        best = (pos[replica], vel[replica], t, L)
    paths = trajectory_paths(folder, info.n_replicas)
    if paths[replica].is_file():
        traj = TrajectoryReader(paths[replica], dt=info.dt or 1.0)
        try:
            if len(traj) and (best is None or not traj.times[-1] <= best[2]):
                _, _, pos, vel, L = traj.frame(len(traj) - 1)
                best = (pos, vel, float(traj.times[-1]), L)
        finally:
            traj.close()
    if best is None:
        raise UsageError(f"{folder}: no checkpoint.npz and no trajectory to draw")
    return best
