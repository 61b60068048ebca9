"""``taichi-school render``: pictures of a finished run, from its trajectory GSD or a state file."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..run.checkpoint import CHECKPOINT
from ..run.meta import RUN_JSON
from ..engine.statefile import read_state_file
from ..errors import UsageError
from ..run.meta import read_run_json
from ..writers.movie import (
    SNAPSHOT_COMPRESS_LEVEL,
    SUPERSAMPLE,
    _label,
    _log,
    picture_names,
    time_text,
)
from ..writers.trajectory_gsd import TrajectoryReader, trajectory_paths
from .camera import Camera, SteadyCamera, parse_camera
from .media import MovieWriter, write_png_atomic

# --------------------------------------------------------------------------- reading runs

class _RunInfo:
    """What the pictures of a run folder need from its run.json."""

    def __init__(self, folder: Path, meta: dict | None):
        self.folder = folder
        self.meta = meta or {}
        cfg = self.meta.get("config") or {}
        self.n_replicas = int(self.meta.get("n_replicas", 1))
        params = self.meta.get("replica_parameters")
        self.params = {k: np.asarray(v) for k, v in params.items()} if params else None
        L = (cfg.get("box") or {}).get("L")
        self.L = None if L is None else np.asarray(L, dtype=np.float64)
        self.render = cfg.get("render") or {}
        self.name = self.meta.get("name") or folder.name

    def label(self, r: int, t: float) -> dict:
        return _label(self.params, r, t, self.n_replicas)

    def caption(self, r: int) -> str:
        if not self.params:
            return self.name
        p = self.params
        return f"N_u = {int(p['N_u'][r])}, lambda = {float(p['lambda'][r]):g}, zeta = {float(p['zeta'][r]):g}"


def _load_state_file(path: Path, L=None):
    """(wrapped or continuous positions (R, N, 3), velocities (R, N, 3), time, L) of an .npz state."""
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


def _select_frames(times: np.ndarray, every: float | None) -> list[int]:
    """Indices of frames at least ``every`` apart (greedy from the first; all when None)."""
    if not len(times):
        return []
    if not every:
        return list(range(len(times)))
    keep, nxt = [], -math.inf
    for i, t in enumerate(times):
        if t >= nxt - 1e-9 * max(1.0, abs(t)):
            keep.append(i)
            nxt = t + every
    return keep


def _init_taichi(threads: int | None = None, arch: str = "cpu") -> None:
    from ..engine import backend
    if backend.current() is None:  # keep a runtime already set up (tests, notebooks)
        backend.init_taichi(arch, "f32", threads=threads)


def _final_state(folder: Path, info: _RunInfo, replica: int):
    """(positions, velocities, t, L) of a run's last state: the checkpoint, or the last
    trajectory frame when that is later."""
    best = None
    ck = folder / CHECKPOINT
    if ck.is_file():
        pos, vel, t, L = _load_state_file(ck, info.L)
        best = (pos[replica], vel[replica], t, L)
    paths = trajectory_paths(folder, info.n_replicas)
    if paths[replica].is_file():
        traj = TrajectoryReader(paths[replica], dt=info.meta.get("dt") or 1.0)
        try:
            if len(traj) and (best is None or not traj.times[-1] <= best[2]):
                _, _, pos, vel, L = traj.frame(len(traj) - 1)
                best = (pos, vel, float(traj.times[-1]), L)
        finally:
            traj.close()
    if best is None:
        raise UsageError(f"{folder}: no checkpoint.npz and no trajectory to draw")
    return best


def render_run(folder, out=None, *, camera: Camera | None = None, every: float | None = None,
               size=None, replicas=None, state=None, times=(), movie: bool = True,
               fps: float | None = None, quality: float | None = None, supersample: int = SUPERSAMPLE,
               log=_log) -> list[Path]:
    """Re-render a run folder's pictures (``taichi-school render``); returns the files written.

    From the trajectory GSD (every frame, or frames ``every`` apart): a movie
    (unless ``movie`` is False or there is a single frame), ``snapshot-final.png``
    of the last frame and ``snapshot-t<time>.png`` of the frames nearest to
    ``times``. From ``state`` (an .npz state file), or from ``checkpoint.npz``
    when the run has no trajectory: one still, ``snapshot-t<time>.png``.
    ``replicas``: indices (default [0]); names get ``-r<index>`` unless just
    replica 0 is drawn. ``camera``: None for the run's ``render.camera`` (the
    default view when it has none). Taichi is initialised (CPU, f32) unless it
    already is.
    """
    from .renderer import Renderer
    folder = Path(folder)
    meta = read_run_json(folder) if folder.is_dir() else None
    if meta is None and state is None:
        raise UsageError(f"{folder} is not a run folder (no run.json); give a run folder, or "
                         "--state FILE for a state file")
    info = _RunInfo(folder, meta)
    replicas = [0] if replicas is None else sorted(set(int(r) for r in replicas))
    out = Path(out) if out is not None else folder / "render"
    rs = info.render
    if camera is None:
        camera = parse_camera(rs.get("camera"), "render.camera")
    size = tuple(size) if size else tuple(rs.get("size") or (1280, 720))
    fps = float(fps or rs.get("fps") or 30)
    quality = float(quality or rs.get("quality") or 7)
    suffixed = replicas != [0]
    _init_taichi()
    renderer = Renderer(int(size[0]), int(size[1]), supersample=supersample, camera=camera)
    written: list[Path] = []

    def still(name, pos, vel, L, t, r, cam=None):
        image = renderer.render(pos, vel, L, camera=cam or camera, label=info.label(r, t))
        written.append(write_png_atomic(out / name, image, compress_level=SNAPSHOT_COMPRESS_LEVEL))

    try:
        sources = None
        if state is None:
            paths = trajectory_paths(folder, info.n_replicas)
            if all(paths[r].is_file() for r in replicas if r < len(paths)):
                sources = paths
            else:
                state = folder / CHECKPOINT
                if not state.is_file():
                    raise UsageError(f"{folder}: no trajectory ({paths[0].name}) and no "
                                     "checkpoint.npz to draw")
                log(f"{folder}: no trajectory; drawing the state of {state.name}")
        bad = [r for r in replicas if r >= info.n_replicas and sources is not None]
        if bad:
            raise UsageError(f"--replica {bad[0]}: the run has {info.n_replicas} replica"
                             f"{'s' if info.n_replicas != 1 else ''} (0..{info.n_replicas - 1})")
        if sources is None:
            pos, vel, t, L = _load_state_file(Path(state), info.L)
            for r in replicas:
                if r >= pos.shape[0]:
                    raise UsageError(f"--replica {r}: {state} holds {pos.shape[0]} replica(s)")
                name = picture_names(r, suffixed)["snapshot"](t if math.isfinite(t) else 0.0)
                still(name, pos[r], vel[r], L, t, r)
            return written
        for r in replicas:
            names = picture_names(r, suffixed)
            traj = TrajectoryReader(sources[r], dt=info.meta.get("dt") or 1.0)
            try:
                if not len(traj):
                    raise UsageError(f"{sources[r]}: the trajectory holds no frame")
                picks = _select_frames(traj.times, every)
                if movie and len(picks) > 1:
                    final = out / names["movie"]
                    tmp = out / f".{final.stem}.partial{final.suffix}"
                    steady = SteadyCamera(camera)
                    t0 = time.perf_counter()
                    with MovieWriter(tmp, fps=fps, quality=quality, size=size) as mw:
                        for i in picks:
                            _, _, pos, vel, L = traj.frame(i)
                            rel, cam = steady.frame(renderer, pos, L)
                            mw.append(renderer.render(rel, vel, None, camera=cam,
                                                      label=info.label(r, traj.times[i])))
                    tmp.replace(final)
                    written.append(final)
                    log(f"wrote {final} ({len(picks)} frames, t = {time_text(traj.times[picks[0]])} .. "
                        f"{time_text(traj.times[picks[-1]])}, {time.perf_counter() - t0:.1f} s)")
                for t_want in times or ():
                    i = int(np.argmin(np.abs(traj.times - float(t_want))))
                    _, _, pos, vel, L = traj.frame(i)
                    still(names["snapshot"](traj.times[i]), pos, vel, L, traj.times[i], r)
                last = len(traj) - 1
                _, _, pos, vel, L = traj.frame(last)
                still(names["final"], pos, vel, L, traj.times[last], r)
            finally:
                traj.close()
        return written
    finally:
        renderer.close()


# --------------------------------------------------------------------------- the figure

def _expand_runs(paths) -> list[Path]:
    """Run folders (with run.json) named by ``paths``: each one, or the run folders inside it."""
    out = []
    for p in paths:
        p = Path(p)
        if (p / RUN_JSON).is_file():
            out.append(p)
        elif p.is_dir():
            inner = sorted(q for q in p.iterdir() if (q / RUN_JSON).is_file())
            if not inner:
                raise UsageError(f"{p}: neither a run folder (no run.json) nor a folder of run folders")
            out.extend(inner)
        else:
            raise UsageError(f"{p}: no such run folder")
    return out
