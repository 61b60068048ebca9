"""``taichi-school render``: pictures of a finished run, from its trajectory GSD or a state file."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..analysis.rundata import (
    no_run_info,
    open_trajectory,
    read_run_info,
    read_state,
    trajectory_files,
)
from ..errors import UsageError
from ..run.checkpoint import CHECKPOINT
from .media import SNAPSHOT_COMPRESS_LEVEL, picture_names, time_text
from .renderer import SUPERSAMPLE
from .annotate import picture_label
from .camera import Camera, SteadyCamera, parse_camera
from .media import MovieWriter, write_png_atomic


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


def ensure_taichi(threads: int | None = None, arch: str = "cpu") -> None:
    """Initialise Taichi for pictures (``arch``, f32, at most ``threads`` CPU threads; None:
    every core) unless a runtime is already set up (tests, notebooks: it is kept)."""
    from ..engine import backend
    if backend.current() is None:
        backend.init_taichi(arch, "f32", threads=threads)


#: What ``taichi-school render`` accepts, for messages about a folder it cannot use.
RENDER_ACCEPTS = ("render draws a run folder whose run.json it can read (RUN_DIR), or a state "
                  "file given with --state FILE")


def render_run(folder, out=None, *, camera: Camera | None = None, every: float | None = None,
               size=None, replicas=None, state=None, times=(), movie: bool = True,
               fps: float | None = None, quality: float | None = None, supersample: int = SUPERSAMPLE,
               log=None, threads: int | None = None) -> list[Path]:
    """Re-render a run folder's pictures (``taichi-school render``); returns the files written.

    From the trajectory GSD (every frame, or frames ``every`` apart): a movie
    (unless ``movie`` is False or there is a single frame), ``snapshot-final.png``
    of the last frame and ``snapshot-t<time>.png`` of the frames nearest to
    ``times``. From ``state`` (an .npz state file), or from ``checkpoint.npz``
    when the run has no trajectory: one still, ``snapshot-t<time>.png``.
    ``replicas``: indices (default [0]) or "all"; names get ``-r<index>`` unless just
    replica 0 is drawn. ``camera``: None for the run's ``render.camera`` (the
    default view when it has none). ``log(message)`` receives a line about each movie
    written and about a run drawn from its checkpoint (default: none; the CLI prints
    them). Taichi is initialised (CPU, f32, ``threads`` threads, default the run's
    ``backend.threads``) unless it already is. A run.json that cannot be read is an
    error naming what render accepts; with ``state`` it is only reported (``log``) and
    the state drawn with the default settings.
    """
    from .renderer import Renderer
    folder = Path(folder)
    log = log or (lambda message: None)
    try:
        info = read_run_info(folder)
    except UsageError as exc:
        if state is None:
            raise UsageError(f"{exc}; {RENDER_ACCEPTS}") from None
        log(f"{exc}; drawing {state} with the default picture settings")
        info = no_run_info(folder)
    if info.meta is None and state is None:
        raise UsageError(f"{folder} is not a run folder (no run.json); give a run folder, or "
                         "--state FILE for a state file")
    if replicas == "all":
        replicas = list(range(info.n_replicas))
    replicas = [0] if replicas is None else sorted(set(int(r) for r in replicas))
    out = Path(out) if out is not None else folder / "render"
    rs = info.render
    if camera is None:
        camera = parse_camera(rs.get("camera"), "render.camera")
    size = tuple(size) if size else tuple(rs.get("size") or (1280, 720))
    fps = float(fps or rs.get("fps") or 30)
    quality = float(quality or rs.get("quality") or 7)
    suffixed = replicas != [0]
    ensure_taichi(threads if threads is not None else info.threads)
    renderer = Renderer(int(size[0]), int(size[1]), supersample=supersample, camera=camera)
    written: list[Path] = []

    def label(r, t):
        return picture_label(info.params, r, t, info.n_replicas)

    def still(name, pos, vel, L, t, r, cam=None):
        image = renderer.render(pos, vel, L, camera=cam or camera, label=label(r, t))
        written.append(write_png_atomic(out / name, image, compress_level=SNAPSHOT_COMPRESS_LEVEL))

    try:
        sources = None
        if state is None:
            paths = trajectory_files(folder, info.n_replicas)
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
            pos, vel, t, L = read_state(Path(state), info.L)
            for r in replicas:
                if r >= pos.shape[0]:
                    raise UsageError(f"--replica {r}: {state} holds {pos.shape[0]} replica(s)")
                name = picture_names(r, suffixed)["snapshot"](t if math.isfinite(t) else 0.0)
                still(name, pos[r], vel[r], L, t, r)
            return written
        for r in replicas:
            names = picture_names(r, suffixed)
            traj = open_trajectory(sources[r], dt=info.dt or 1.0)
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
                                                      label=label(r, traj.times[i])))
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
