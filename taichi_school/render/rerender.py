"""``taichi-school render``: pictures of a finished run, from its trajectory GSD or a state file."""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..analysis.rundata import (
    no_run_info,
    open_trajectory,
    read_run_info,
    read_state,
    trajectory_files,
)
from ..errors import OutputError, UsageError
from ..files import check_own_file, claim_own_file, display_path
from ..runfolder import CHECKPOINT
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


@dataclass(frozen=True)
class RenderOptions:
    """What :func:`render_run` draws and how.

    Parameters
    ----------
    camera : Camera or None
        The view (None: the run's ``render.camera``, the default view when it has none).
    every : float or None
        Frames at least this far apart [tau0] (None: every frame of the trajectory).
    size : (int, int) or None
        (width, height) [px] (None: the run's ``render.size``, else 1280 x 720).
    replicas : list of int, "all" or None
        The replicas drawn (None: [0]); names get ``-r<index>`` unless just replica 0 is drawn.
    times : sequence of float
        Also a still of the trajectory frame nearest to each of these times [tau0].
    movie : bool
        Write a movie (when the trajectory has more than one frame picked).
    fps, quality : float or None
        The movie's frames per second and quality in 1..10 (None: the run's ``render.fps``
        and ``render.quality``, else 30 and 7).
    supersample : int
        Samples per pixel along each axis.
    threads : int or None
        CPU threads for Taichi (None: the run's ``backend.threads``).
    """
    camera: Camera | None = None
    every: float | None = None
    size: tuple | None = None
    replicas: list[int] | str | None = None
    times: tuple = ()
    movie: bool = True
    fps: float | None = None
    quality: float | None = None
    supersample: int = SUPERSAMPLE
    threads: int | None = None


def render_run(folder, out=None, options: RenderOptions | None = None, *, state=None, log=None,
               **settings) -> list[Path]:
    """Re-render a run folder's pictures (``taichi-school render``); returns the files written.

    From the trajectory GSD (every frame, or frames ``every`` apart): a movie (unless
    ``movie`` is False or there is a single frame), ``snapshot-final.png`` of the last frame
    and ``snapshot-t<time>.png`` of the frames nearest to ``times``. From ``state``, or from
    ``checkpoint.npz`` when the run has no trajectory: one still, ``snapshot-t<time>.png``.
    Taichi is initialised (CPU, f32) unless it already is.

    Parameters
    ----------
    folder : path-like
        The run folder.
    out : path-like, optional
        Where the pictures go (default ``folder/render``).
    options : RenderOptions, optional
        Camera, frames, size, replicas, movie settings and threads (default:
        ``RenderOptions()``: the run's own ``render`` settings).
    state : path-like, optional
        An .npz state file to draw instead of the run's trajectory.
    log : callable, optional
        ``log(message)`` receives a line about each movie written and about a run drawn from
        its checkpoint (default: none; the CLI prints them).
    **settings
        Fields of :class:`RenderOptions` by keyword, applied over ``options``.

    Returns
    -------
    list of Path
        The files written, in order.

    Raises
    ------
    UsageError
        For a run.json that cannot be read (naming what render accepts; with ``state`` it is
        only reported to ``log`` and the state drawn with the default settings), a folder
        with nothing to draw, a replica the run does not have, or a default ``render``
        folder that is a symbolic link.
    OutputError
        When a picture cannot be written (a read-only folder, a full disk, a picture's
        name that is a link or not a regular file: never written through), naming it.
    """
    from .renderer import Renderer
    options = replace(options or RenderOptions(), **settings)
    folder = Path(folder)
    log = log or (lambda message: None)
    info = _run_info(folder, state, log)
    replicas = options.replicas
    if replicas == "all":
        replicas = list(range(info.n_replicas))
    replicas = [0] if replicas is None else sorted(set(int(r) for r in replicas))
    if out is None:
        out = folder / "render"
        if out.is_symlink():  # the run folder's own subfolder: not written through a link
            raise UsageError(f"{out} is a symbolic link (to {os.readlink(out)}); render writes "
                             "into the run folder's own render/ folder only: remove the link, "
                             "or give another folder with --out")
    out = Path(out)
    options = _with_run_settings(options, info.render)
    ensure_taichi(options.threads if options.threads is not None else info.threads)
    renderer = Renderer(int(options.size[0]), int(options.size[1]), supersample=options.supersample,
                        camera=options.camera)
    pictures = _Pictures(renderer, info, out, options, suffixed=replicas != [0], log=log)
    try:
        sources, state = _sources(folder, info, replicas, state, log)
        try:
            if sources is None:
                pictures.from_state(Path(state), replicas)
            else:
                for r in replicas:
                    pictures.from_trajectory(sources[r], r)
        except OSError as exc:  # the pictures' folder: read-only, full, a link there ...
            raise OutputError(display_path(exc.filename or out), exc) from None
        return pictures.written
    finally:
        renderer.close()


def _run_info(folder: Path, state, log):
    """The run's summary (:func:`read_run_info`); with ``state``, a run.json that cannot be
    read is only reported and the defaults used. A UsageError when there is nothing to draw."""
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
    return info


def _with_run_settings(options: RenderOptions, rs: dict) -> RenderOptions:
    """``options`` with the camera, size, fps and quality it leaves open taken from the run's
    ``render`` section ``rs`` (then the defaults)."""
    camera = options.camera
    if camera is None:
        camera = parse_camera(rs.get("camera"), "render.camera")
    return replace(options, camera=camera,
                   size=tuple(options.size) if options.size else tuple(rs.get("size") or (1280, 720)),
                   fps=float(options.fps or rs.get("fps") or 30),
                   quality=float(options.quality or rs.get("quality") or 7))


def _sources(folder: Path, info, replicas, state, log):
    """(trajectory files, None) to draw from, or (None, state file): ``state``, else the
    checkpoint when a replica has no trajectory. A UsageError when neither is there or a
    replica is out of range."""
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
    return sources, state


class _Pictures:
    """The pictures of one :func:`render_run`: drawn with ``renderer`` into ``out``, each
    labelled from the run's ``info``; ``written`` lists the files in order."""

    def __init__(self, renderer, info, out: Path, options: RenderOptions, suffixed: bool, log):
        self.renderer, self.info, self.out, self.options = renderer, info, out, options
        self.suffixed, self.log = suffixed, log
        self.written: list[Path] = []

    def label(self, r: int, t: float) -> str:
        """The caption drawn on replica ``r``'s picture at time ``t``."""
        return picture_label(self.info.params, r, t, self.info.n_replicas)

    def still(self, name: str, pos, vel, L, t: float, r: int) -> None:
        """One PNG ``name`` of replica ``r``'s state at time ``t``."""
        image = self.renderer.render(pos, vel, L, camera=self.options.camera, label=self.label(r, t))
        check_own_file(self.out / name)  # replaced by a rename, but not where a link is
        self.written.append(write_png_atomic(self.out / name, image, compress_level=SNAPSHOT_COMPRESS_LEVEL))

    def from_state(self, state: Path, replicas) -> None:
        """One still of each of ``replicas`` from the state file ``state``."""
        pos, vel, t, L = read_state(state, self.info.L)
        for r in replicas:
            if r >= pos.shape[0]:
                raise UsageError(f"--replica {r}: {state} holds {pos.shape[0]} replica(s)")
            name = picture_names(r, self.suffixed)["snapshot"](t if math.isfinite(t) else 0.0)
            self.still(name, pos[r], vel[r], L, t, r)

    def from_trajectory(self, path: Path, r: int) -> None:
        """The movie, the stills at ``times`` and the final still of replica ``r`` from its GSD ``path``."""
        names = picture_names(r, self.suffixed)
        traj = open_trajectory(path, dt=self.info.dt or 1.0)
        try:
            if not len(traj):
                raise UsageError(f"{path}: the trajectory holds no frame")
            picks = _select_frames(traj.times, self.options.every)
            movie = self.options.movie and len(picks) > 1
            last = len(traj) - 1
            stills = [(names["snapshot"](traj.times[i]), i) for i in
                      (int(np.argmin(np.abs(traj.times - float(t)))) for t in self.options.times or ())]
            stills.append((names["final"], last))
            for name in [n for n, _ in stills] + ([names["movie"]] if movie else []):
                check_own_file(self.out / name)  # every name before the first picture
            if movie:
                self.movie(traj, picks, r, self.out / names["movie"])
            for name, i in stills:
                _, _, pos, vel, L = traj.frame(i)
                self.still(name, pos, vel, L, traj.times[i], r)
        finally:
            traj.close()

    def movie(self, traj, picks, r: int, final: Path) -> None:
        """The movie ``final`` of the frames ``picks``, the camera following the school steadily;
        written under a partial name and moved into place when complete."""
        o = self.options
        tmp = self.out / f".{final.stem}.partial{final.suffix}"
        self.out.mkdir(parents=True, exist_ok=True)
        check_own_file(final)
        if check_own_file(tmp):
            tmp.unlink()  # left by a render that was killed
        claim_own_file(tmp)  # here, so a folder that cannot take it is one OSError, not ffmpeg's
        steady = SteadyCamera(o.camera)
        t0 = time.perf_counter()
        with MovieWriter(tmp, fps=o.fps, quality=o.quality, size=o.size) as mw:
            for i in picks:
                _, _, pos, vel, L = traj.frame(i)
                rel, cam = steady.frame(self.renderer, pos, L)
                mw.append(self.renderer.render(rel, vel, None, camera=cam,
                                               label=self.label(r, traj.times[i])))
        tmp.replace(final)
        self.written.append(final)
        self.log(f"wrote {final} ({len(picks)} frames, t = {time_text(traj.times[picks[0]])} .. "
                 f"{time_text(traj.times[picks[-1]])}, {time.perf_counter() - t0:.1f} s)")
