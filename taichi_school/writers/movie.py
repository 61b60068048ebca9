"""The pictures a run makes while it goes on: ``movie.mp4``, ``latest.png`` and snapshots.

Drawing is done by :mod:`taichi_school.render` (offscreen Taichi kernels, no
display); this module decides *what* is drawn and *where it goes*. Snapshots
show each agent as an arrow of one body length (2/3 r_e) along v_i, coloured
by its heading on the colour sphere, with the cluster made whole across the
periodic box (docs/model.md §7).

During a run (``render.every`` or ``render.snapshot_times`` set)
-----------------------------------------------------------------
:class:`MovieFrames` is the run loop's ``movie`` writer (made by :func:`movie_writer`,
one of :data:`taichi_school.writers.defaults.DEFAULT_WRITERS`). In the
run folder it writes:

``movie.mp4``
    A frame every ``render.every`` time units from the start (H.264, yuv420p,
    ``render.fps``, ``render.quality``; ``render.size`` padded up to multiples
    of 16 by repeating the edge pixels). Frames go through a bounded queue to
    a writer thread feeding ffmpeg, so encoding runs beside the stepping.
    A resumed run cannot append to a finished MP4: it writes the next part,
    ``movie.part2.mp4`` (then ``part3`` ...), starting with the first frame after
    the checkpoint it resumed from, and says so on stderr and in run.json
    (``movie.parts``: file, replica, frames, first and last time, session).
    Play the parts one after the other, or join them losslessly with
    ``ffmpeg -f concat -safe 0 -i list.txt -c copy whole.mp4``.
``latest.png``
    The newest movie frame, replaced atomically (readers never see half a
    picture). PNG encoding costs ~6 ms at 640x360 and ~30 ms at 1280x720 even
    at zlib level 1 (the one used), so it is rewritten at most once per
    :data:`LATEST_MIN_INTERVAL_S` wall-clock second: every frame when frames
    are that far apart (big schools, production runs), otherwise the newest
    frame once a second, and always the last frame at the end (also on
    interruption). That bounds its cost to a few per cent of one core.
``snapshot-t<time>.png`` and ``snapshot-final.png``
    A still at every ``render.snapshot_times`` (times from the run's start)
    and at the run's end (only when it reaches ``t_end``), framed tightly
    around the cluster (a fresh camera fit, unlike the movie's steady zoom).

Camera: ``render.camera``, a preset of
:data:`taichi_school.cameras.CAMERA_PRESETS` (default ``default``: the
orbit camera from the front left, a little above, perspective) or a mapping
such as ``{preset: top, distance: 30}``
(:func:`~taichi_school.render.camera.parse_camera`); the movie and the stills
use it, and so does ``taichi-school render`` unless given ``--camera``. Unless
the camera fixes ``distance``, the movie's zoom is fitted at its first frame
and then held, re-centred on the cluster every frame (:class:`SteadyCamera`): it zooms out at once when
arrows would leave the picture and zooms in slowly (2 % per frame) only when
the cluster fills less than 60 % of it, so it never jitters. A resumed run
continues with the zoom stored in the checkpoint.

Replicas (``render.replicas``): "first" (default) draws replica 0 only, into
the names above; "all" or a list of indices draws those replicas, each into
names with ``-r<index>`` (``movie-r000.mp4``, ``latest-r001.png``,
``snapshot-final-r002.png``, ``movie-r000.part2.mp4``); the suffix is left out
exactly when replica 0 alone is drawn. The label gives t, N_u, lambda and
zeta of the replica (and its index when the run has several).

Rendering only reads the state: the other files of a run (observables,
trajectory, checkpoint state) are the same with or without it, bit for bit.

After a run (:mod:`taichi_school.render.rerender` and :mod:`taichi_school.render.figure`)
-----------------------------------------------------------------------------------------
``taichi-school render RUN_DIR`` re-renders a movie and snapshots from the
trajectory GSD (or one still from a state file) with another camera or size
into ``RUN_DIR/render/``; ``taichi-school figure snapshots RUN_DIR... -o
fig1.png`` composes the final states of several runs into one panel figure
(a, b, c, ... with N_u, lambda, zeta) with the colour-sphere legend as the
last panel, like Fig. 1 of Ito & Uchida.

Nothing here imports Taichi or Pillow at import time (the run loop imports the
default writers before it knows whether a movie is asked for).
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import OutputError, RunError
from ..render.annotate import picture_label
from ..render.camera import SteadyCamera, parse_camera
from ..render.media import SNAPSHOT_COMPRESS_LEVEL, MovieWriter, next_movie_path, write_png_atomic
from ..render.renderer import SUPERSAMPLE
from ..runfolder import picture_names, time_text
from .base import AtSteps, Or, Periodic, Writer

#: latest.png is rewritten at most this often (wall-clock seconds); see the module docstring.
LATEST_MIN_INTERVAL_S = 1.0
#: zlib level of latest.png (fast; snapshots use render.media.SNAPSHOT_COMPRESS_LEVEL).
LATEST_COMPRESS_LEVEL = 1


def _log(message: str) -> None:
    """One line of the run on stderr, ``taichi-school: ...``, as the run loop writes its own."""
    print(f"taichi-school: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- the run's writer

class MovieFrames(Writer):
    """The run loop's ``movie`` writer: movie frames, ``latest.png`` and snapshots
    (see the module docstring for the files). ``count`` is the number of movie
    frames (per replica) written so far by the whole run.

    Parameters
    ----------
    cfg : RunConfig
        The run's config (its ``render`` section, the box, the replicas drawn).
    folder : str or os.PathLike
        The run folder.

    Raises
    ------
    UsageError
        When ``render.camera`` is not a valid camera spec.
    """

    name = "movie"

    def __init__(self, cfg, folder):
        stride = cfg.render_stride
        super().__init__(Periodic(stride or 1))
        self.cfg = cfg
        self.folder = Path(folder)
        self.stride = stride
        self.dt = float(cfg.integrator.dt)
        self.R = int(cfg.n_replicas)
        self.replicas = list(cfg.render_replicas)
        self.suffixed = self.replicas != [0]
        self.names = {r: picture_names(r, self.suffixed) for r in self.replicas}
        self.params = {k: np.asarray(v) for k, v in cfg.replica_parameters().items()}
        self.L = np.asarray(cfg.box.L, dtype=np.float64)
        self.size = tuple(int(x) for x in cfg.render.size)
        self.paths = [self.folder / self.names[r]["movie"] for r in self.replicas] if stride else []
        self.paths += [self.folder / self.names[r]["latest"] for r in self.replicas] if stride else []
        self.renderer = None
        self.movies: dict = {}
        # the run's view (render.camera) for the movie and the stills
        self.camera = parse_camera(cfg.render.camera, "render.camera")
        self.cameras = {r: SteadyCamera(self.camera) for r in self.replicas}
        self.parts: list = []  # this session's entries of run.json movie.parts
        self._restored: dict = {}
        self._latest: dict = {}  # replica -> (image, time) not yet in latest.png
        self._latest_wall = -math.inf
        self._meta = None
        self.snapshot_steps: dict = {}
        self.end_step = None
        self.timing = {"render_s": 0.0, "png_s": 0.0, "queue_s": 0.0, "frames": 0, "snapshots": 0,
                       "renders": 0}

    # ------------------------------------------------------------ checkpoints
    def checkpoint_state(self) -> dict:
        """Frames written and the held zoom of every drawn replica (the resume keeps it).

        Returns
        -------
        dict of str to numpy.ndarray
            "count", "replicas" and "distance" (the held camera distances [r_e], NaN
            where none is held yet).
        """
        self._update_parts()
        dist = [np.nan if self.cameras[r].distance is None else self.cameras[r].distance
                for r in self.replicas]
        return {"count": np.array(self.count, dtype=np.int64),
                "replicas": np.asarray(self.replicas, dtype=np.int64),
                "distance": np.asarray(dist, dtype=np.float64)}

    def restore_state(self, state: dict) -> None:
        """Take the arrays of :meth:`checkpoint_state` back (used by :meth:`open`).

        Parameters
        ----------
        state : dict of str to numpy.ndarray
        """
        self._restored = dict(state)

    # ------------------------------------------------------------ files
    def _remove_stale(self, previous: dict | None) -> None:
        """Remove the pictures that a previous run of this folder recorded in its run.json
        (``movie``: its movie parts, snapshots and latest images), so a run started over
        from t = 0 shows no stale frames; never a file that no run of ours wrote."""
        if not isinstance(previous, dict):
            return
        names = []
        for part in previous.get("parts", []):
            if isinstance(part, dict) and isinstance(part.get("file"), str):
                names.append(part["file"])
                replica = part.get("replica", 0)
                names.append(picture_names(int(replica), "-r" in part["file"])["latest"])
        names += [n for n in previous.get("snapshots", []) if isinstance(n, str)]
        for name in names:
            path = self.folder / name
            if Path(name).name == name and path.is_file():  # a plain name inside the folder
                path.unlink()

    def planned_paths(self):
        """Every picture this session may write: the movie (a resume's next part is a
        name no file has), ``latest.png``, the snapshots and the final still.

        Returns
        -------
        list of pathlib.Path
        """
        paths = []
        for r in self.replicas:
            names = self.names[r]
            if self.stride:
                paths += [self.folder / names["movie"], self.folder / names["latest"]]
            paths += [self.folder / names["snapshot"](t) for t in self.cfg.render.snapshot_times]
            paths.append(self.folder / names["final"])
        return paths

    def appended_paths(self):
        """None: the pictures are replaced by a rename and a movie part is a new file.

        Returns
        -------
        list of pathlib.Path
            Empty.
        """
        return []

    def prepare(self, ctx, resume_count):
        """Refuse the run when a movie is asked for and there is no ffmpeg to encode it.

        Raises
        ------
        RunError
            When ``render.every`` is set and no ffmpeg is found.
        """
        if self.stride:
            try:
                import imageio_ffmpeg
                imageio_ffmpeg.get_ffmpeg_exe()
            except Exception as exc:  # noqa: BLE001
                raise RunError(f"render.every is set but no ffmpeg was found for the movie ({exc}); "
                               "install imageio-ffmpeg, or set render.every to null") from None

    def open(self, ctx, resume_count):
        """Make the renderer and open this session's movie parts (new parts on a resume)."""
        from ..render.renderer import Renderer
        self.prepare(ctx, resume_count)
        meta = ctx.meta
        self._meta = meta
        start = int(meta.get("start_step", ctx.sim.step_count))
        self.end_step = int(meta.get("end_step", start + int(self.cfg.integrator.n_steps)))
        self.snapshot_steps = {}
        for t in self.cfg.render.snapshot_times:
            self.snapshot_steps.setdefault(start + int(round(float(t) / self.dt)), float(t))
        # movie frames every render.every from the start; stills at the snapshot times and the end
        self.frame_trigger = Periodic(self.stride, start) if self.stride else None
        stills = AtSteps(list(self.snapshot_steps) + [self.end_step])
        self.trigger = stills if self.frame_trigger is None else Or(self.frame_trigger, stills)
        info = meta.get("movie") if isinstance(meta.get("movie"), dict) else None
        if resume_count is None:  # a new run (or one restarted from t = 0): no old pictures
            self._remove_stale(info)
            info = None
            self.count = 0
        else:
            self.count = int(resume_count)
            st = self._restored
            if "replicas" in st and [int(x) for x in np.ravel(st["replicas"])] == self.replicas:
                for r, d in zip(self.replicas, np.ravel(st.get("distance", []))):
                    self.cameras[r] = SteadyCamera(self.camera, distance=float(d))
        if info is None:
            info = {"replicas": self.replicas, "every": self.cfg.render.every,
                    "size": list(self.size), "fps": self.cfg.render.fps,
                    "quality": self.cfg.render.quality, "parts": [], "snapshots": []}
        for part in info.get("parts", []):
            if part.get("status") == "writing":  # that session was killed before closing it
                part["status"] = "unfinalised (the run was killed while writing it)"
        meta["movie"] = info
        try:
            self.renderer = Renderer(self.size[0], self.size[1], supersample=SUPERSAMPLE,
                                     camera=self.camera)
        except Exception as exc:  # noqa: BLE001
            raise RunError(f"cannot start the renderer: {exc}") from None
        session = max(len(meta.get("sessions", [])), 1)
        t_now = float(ctx.sim.time_at(ctx.sim.step_count))
        self.paths = []
        if self.stride:
            for r in self.replicas:
                base = self.folder / self.names[r]["movie"]
                path = base if resume_count is None else next_movie_path(base)
                try:
                    self.movies[r] = MovieWriter(path, fps=self.cfg.render.fps,
                                                 quality=self.cfg.render.quality, size=self.size)
                except OSError as exc:  # a link there (LinkedFileError) ...
                    self.close()
                    raise OutputError(path, exc) from None
                entry = {"file": path.name, "replica": r, "session": session, "frames": 0,
                         "t_first": None, "t_last": None, "status": "writing"}
                if resume_count is not None:
                    before = [p["file"] for p in info["parts"] if p.get("replica") == r]
                    entry["continues"] = before[-1] if before else None
                    entry["resumed_at_t"] = t_now
                info["parts"].append(entry)
                self.parts.append(entry)
                self.paths += [path, self.folder / self.names[r]["latest"]]
            if resume_count is not None:
                files = ", ".join(self.movies[r].path.name for r in self.replicas)
                earlier = sorted({p["file"] for p in info["parts"] if p not in self.parts})
                _log(f"resumed run: the movie continues in a new part, {files}, from t = "
                     f"{time_text(t_now)} (earlier part{'s' if len(earlier) != 1 else ''}: "
                     f"{', '.join(earlier) or 'none'})")
        files = meta.setdefault("files", {})
        files[self.name] = sorted({p["file"] for p in info["parts"]} |
                                  {self.names[r]["latest"] for r in self.replicas if self.stride} |
                                  set(info.get("snapshots", [])))

    def _update_parts(self) -> None:
        for entry in self.parts:
            movie = self.movies.get(entry["replica"])
            if movie is not None:
                entry["frames"] = int(movie.frames)
        if self._meta is not None and isinstance(self._meta.get("movie"), dict):
            t = dict(self.timing)
            # per picture after the first (which includes compiling the kernel)
            t["render_ms_per_picture"] = 1000.0 * t["render_s"] / max(1, t.get("renders", 0))
            self._meta["movie"]["timing"] = t

    def _snapshot(self, name: str) -> None:
        info = self._meta.get("movie") if self._meta else None
        if info is not None and name not in info["snapshots"]:
            info["snapshots"].append(name)
            files = self._meta.setdefault("files", {}).setdefault(self.name, [])
            if name not in files:
                files.append(name)

    def _time_render(self, seconds: float) -> None:
        if "first_render_s" not in self.timing:  # includes compiling the kernel
            self.timing["first_render_s"] = seconds
        else:
            self.timing["render_s"] += seconds
            self.timing["renders"] = self.timing.get("renders", 0) + 1

    def _append(self, r: int, image) -> None:
        """Queue a frame; a movie that fails (disk full ...) is given up, the run goes on."""
        movie = self.movies.get(r)
        if movie is None:
            return
        try:
            movie.append(image)
        except Exception as exc:  # noqa: BLE001
            del self.movies[r]
            with_err = str(exc)
            try:
                movie.close()
            except Exception:  # noqa: BLE001
                pass
            for entry in self.parts:
                if entry["replica"] == r:
                    entry["frames"] = int(movie.written)
                    entry["status"] = f"failed: {with_err}"
            _log(f"the movie {movie.path.name} failed ({with_err}); the run goes on without it")

    def _write_latest(self) -> None:
        t0 = time.perf_counter()
        for r, image in self._latest.items():
            write_png_atomic(self.folder / self.names[r]["latest"], image,
                             compress_level=LATEST_COMPRESS_LEVEL)
        self._latest.clear()
        self._latest_wall = time.monotonic()
        self.timing["png_s"] += time.perf_counter() - t0

    def write(self, snap) -> None:
        """Draw the movie frame and the stills due at ``snap``'s step."""
        t_start = time.perf_counter()
        st = snap.state
        is_frame = self.frame_trigger is not None and self.frame_trigger(snap.step)
        stills = []
        if snap.step in self.snapshot_steps:
            stills.append("snapshot")
        if snap.step == self.end_step:
            stills.append("final")
        for r in self.replicas:
            pos, vel = st["wrapped_positions"][r], st["velocities"][r]
            label = picture_label(self.params, r, snap.time, self.R)
            if is_frame:
                t0 = time.perf_counter()
                rel, cam = self.cameras[r].frame(self.renderer, pos, self.L)
                image = self.renderer.render(rel, vel, None, camera=cam, label=label)
                t1 = time.perf_counter()
                self._append(r, image)
                self._time_render(t1 - t0)
                self.timing["queue_s"] += time.perf_counter() - t1
                self._latest[r] = image
                entry = next(e for e in self.parts if e["replica"] == r)
                if entry["t_first"] is None:
                    entry["t_first"] = float(snap.time)
                entry["t_last"] = float(snap.time)
            if stills:
                t0 = time.perf_counter()
                image = self.renderer.render(pos, vel, self.L, label=label)
                self._time_render(time.perf_counter() - t0)
                self.timing["snapshots"] += 1
                t0 = time.perf_counter()
                for kind in stills:
                    name = self.names[r]["final"] if kind == "final" else \
                        self.names[r]["snapshot"](snap.time)
                    write_png_atomic(self.folder / name, image, compress_level=SNAPSHOT_COMPRESS_LEVEL)
                    self._snapshot(name)
                self.timing["png_s"] += time.perf_counter() - t0
        if is_frame:
            self.count += 1
            self.timing["frames"] += 1
            if time.monotonic() - self._latest_wall >= LATEST_MIN_INTERVAL_S:
                self._write_latest()
        self.seconds += time.perf_counter() - t_start

    def flush(self) -> None:
        """Write the pending ``latest.png`` and the movie parts' entries."""
        if self._latest:
            self._write_latest()
        self._update_parts()

    def close(self, meta=None) -> None:
        """Finalise the movies, remove empty parts and close the renderer.

        Parameters
        ----------
        meta : dict, optional
            The final run.json dict; its ``movie`` entry is updated.

        Raises
        ------
        RuntimeError
            When ``latest.png`` or a movie could not be finished (after closing all).
        """
        errors = []
        try:
            if self._latest:
                self._write_latest()
        except Exception as exc:  # noqa: BLE001
            errors.append(f"latest.png: {exc}")
        movies, self.movies = self.movies, {}
        for r, movie in movies.items():
            try:
                movie.close()
                status = "finalised"
            except Exception as exc:  # noqa: BLE001
                errors.append(str(exc))
                status = f"failed: {exc}"
            for entry in self.parts:
                if entry["replica"] == r and entry["status"] == "writing":
                    entry["frames"] = int(movie.frames)
                    entry["status"] = status if movie.frames else "empty"
        for entry in self.parts:  # a part without frames (e.g. resumed at the end) is removed
            path = self.folder / entry["file"]
            if entry["status"] == "empty" and path.is_file():
                path.unlink()
                entry["status"] = "empty (removed)"
        self._update_parts()
        if meta is not None and self._meta is not None and meta is not self._meta:
            meta["movie"] = self._meta.get("movie")
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        if errors:
            raise RuntimeError("; ".join(errors))


def movie_writer(cfg, folder):
    """The movie writer of a run.

    Parameters
    ----------
    cfg : RunConfig
    folder : str or os.PathLike
        The run folder.

    Returns
    -------
    MovieFrames or None
        None when nothing is to be drawn (``render.every`` and ``render.snapshot_times``
        unset).
    """
    render = getattr(cfg, "render", None)
    if render is None or (render.every is None and not render.snapshot_times):
        return None
    return MovieFrames(cfg, folder)
