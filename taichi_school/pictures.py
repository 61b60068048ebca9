"""Pictures of runs: the movie of ``taichi-school run``, ``taichi-school render`` and
``taichi-school figure snapshots``.

Drawing is done by :mod:`taichi_school.render` (offscreen Taichi kernels, no
display); this module decides *what* is drawn and *where it goes*. Snapshots
show each agent as an arrow of one body length (2/3 r_e) along v_i, coloured
by its heading on the colour sphere, with the cluster made whole across the
periodic box (MODEL.md "Pictures").

During a run (``render.every`` or ``render.snapshot_times`` set)
-----------------------------------------------------------------
:class:`MovieFrames` is the run loop's ``movie`` writer (made by :func:`movie_writer`,
one of :data:`taichi_school.run.WRITER_FACTORIES`). In the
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

Camera: the default orbit camera (azimuth -60, elevation 25, perspective).
The movie's zoom is fitted at its first frame and then held, re-centred on
the cluster every frame (:class:`SteadyCamera`): it zooms out at once when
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

After a run
-----------
``taichi-school render RUN_DIR`` re-renders a movie and snapshots from the
trajectory GSD (or one still from a state file) with another camera or size
into ``RUN_DIR/render/``; ``taichi-school figure snapshots RUN_DIR... -o
fig1.png`` composes the final states of several runs into one panel figure
(a, b, c, ... with N_u, lambda, zeta) with the colour-sphere legend as the
last panel, like Fig. 1 of Ito & Uchida.

Nothing here imports Taichi or Pillow at import time (the CLI imports this
module to build its parser).
"""
from __future__ import annotations

import argparse
import math
import string
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .render import Camera, MovieWriter, next_movie_path, write_png_atomic
from .run import Periodic, RunError, Writer, read_run_json, trajectory_paths
from . import run as _run

__all__ = [
    "MOVIE", "LATEST", "LATEST_MIN_INTERVAL_S", "SUPERSAMPLE", "CAMERA_PRESETS",
    "SteadyCamera", "MovieFrames", "movie_writer", "parse_camera", "parse_size",
    "picture_names", "time_text", "render_run", "snapshot_figure",
    "add_render_arguments", "cmd_render", "add_figure_arguments", "cmd_figure",
]

MOVIE = "movie.mp4"
LATEST = "latest.png"
#: latest.png is rewritten at most this often (wall-clock seconds); see the module docstring.
LATEST_MIN_INTERVAL_S = 1.0
#: zlib level of latest.png (fast) and of snapshots (written once: smaller files).
LATEST_COMPRESS_LEVEL = 1
SNAPSHOT_COMPRESS_LEVEL = 6
#: Supersampling of run pictures (2x2: smooth arrow edges; ~4 ms a frame for 300
#: agents at 640x360, ~24 ms for 3000 at 1280x720 on 2 cores).
SUPERSAMPLE = 2
#: SteadyCamera: zoom in (slowly) only when the cluster needs less than this
#: fraction of the held camera distance, by at most ZOOM_IN_RATE per frame.
ZOOM_IN_BELOW = 0.6
ZOOM_IN_RATE = 0.02

#: Named views for ``--camera`` (azimuth, elevation in degrees).
CAMERA_PRESETS = {
    "default": {"azimuth": -60.0, "elevation": 25.0},
    "top": {"azimuth": -90.0, "elevation": 90.0},     # looking down: +x right, +y up
    "side": {"azimuth": -90.0, "elevation": 0.0},     # along +y: +x right, +z up
    "front": {"azimuth": 0.0, "elevation": 0.0},      # along -x: +y right, +z up
}


def _cli_error(message: str) -> Exception:
    from .cli import CLIError
    return CLIError(message)


def _log(message: str) -> None:
    print(f"taichi-school: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- names

def time_text(t: float) -> str:
    """A time for a file name: ``10``, ``0.5``, ``2500.25`` (no exponent, no trailing zeros)."""
    text = f"{float(t):.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def picture_names(replica: int, suffixed: bool) -> dict:
    """File names of one replica's pictures: ``movie``, ``latest``, ``final`` and
    ``snapshot`` (a function of the time)."""
    sfx = f"-r{int(replica):03d}" if suffixed else ""
    return {
        "movie": f"movie{sfx}.mp4",
        "latest": f"latest{sfx}.png",
        "final": f"snapshot-final{sfx}.png",
        "snapshot": lambda t: f"snapshot-t{time_text(t)}{sfx}.png",
    }


def _label(params: dict | None, r: int, t: float, n_replicas: int) -> dict:
    """format_label arguments for replica ``r`` at time ``t``."""
    label = {"t": float(t)}
    if params:
        label.update(N_u=int(params["N_u"][r]), lam=float(params["lambda"][r]),
                     zeta=float(params["zeta"][r]))
    if n_replicas > 1:
        label["extra"] = f"replica {r}"
    return label


# --------------------------------------------------------------------------- camera

class SteadyCamera:
    """A movie camera whose zoom is fitted once and then held, re-centred every frame.

    ``camera``: the view (azimuth, elevation, projection, fov); with an explicit
    ``distance`` that distance is used for every frame, else it is fitted to the
    first frame and then kept, except that it grows at once when the cluster
    would leave the picture and shrinks by at most :data:`ZOOM_IN_RATE` per
    frame when the cluster needs less than :data:`ZOOM_IN_BELOW` of it.
    ``distance`` (optional) restores a held zoom (a resumed run).
    """

    def __init__(self, camera: Camera | None = None, distance: float | None = None):
        self.camera = replace(camera or Camera(), target=None)
        self.fixed = self.camera.distance is not None
        self.distance = float(self.camera.distance) if self.fixed else (
            None if distance is None or not math.isfinite(distance) else float(distance))

    def frame(self, renderer, positions, L):
        """(relative positions, camera) for one frame: pass both to ``renderer.render``
        with ``L=None`` (the positions are already unwrapped and centred)."""
        free = replace(self.camera, distance=None)
        rel, fitted = renderer.prepare(positions, None, L, free)
        if not self.fixed:
            need = float(fitted.distance)
            if self.distance is None or need > self.distance:
                self.distance = need
            elif need < ZOOM_IN_BELOW * self.distance:
                self.distance = max(need / ZOOM_IN_BELOW, self.distance * (1.0 - ZOOM_IN_RATE))
        return rel, replace(self.camera, distance=self.distance)


def parse_camera(specs) -> Camera:
    """A :class:`Camera` from ``--camera`` values: presets (``default``, ``top``,
    ``side``, ``front``), projections (``perspective``, ``orthographic``/``ortho``)
    and ``key=value`` items (``azimuth``, ``elevation``, ``projection``,
    ``distance``, ``fov``), separated by commas or given as several values."""
    items = []
    for spec in specs or []:
        items.extend(x.strip() for x in str(spec).split(",") if x.strip())
    kw: dict = {}
    aliases = {"az": "azimuth", "azimuth": "azimuth", "el": "elevation", "elev": "elevation",
               "elevation": "elevation", "proj": "projection", "projection": "projection",
               "dist": "distance", "distance": "distance", "fov": "fov"}
    projections = {"perspective": "perspective", "persp": "perspective",
                   "orthographic": "orthographic", "ortho": "orthographic"}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip().lower()
        if not sep:
            if key in CAMERA_PRESETS:
                kw.update(CAMERA_PRESETS[key])
            elif key in projections:
                kw["projection"] = projections[key]
            else:
                raise _cli_error(f"--camera {item!r}: not a view ({', '.join(CAMERA_PRESETS)}), "
                                 "a projection (perspective, orthographic) or KEY=VALUE with KEY "
                                 "one of azimuth, elevation, projection, distance, fov")
            continue
        name = aliases.get(key)
        if name is None:
            raise _cli_error(f"--camera {item!r}: unknown key {key!r} (azimuth, elevation, "
                             "projection, distance, fov)")
        value = value.strip()
        if name == "projection":
            if value.lower() not in projections:
                raise _cli_error(f"--camera {item!r}: projection must be perspective or orthographic")
            kw[name] = projections[value.lower()]
            continue
        try:
            number = float(value)
        except ValueError:
            raise _cli_error(f"--camera {item!r}: {name} must be a number") from None
        if not math.isfinite(number) or (name == "distance" and number <= 0):
            raise _cli_error(f"--camera {item!r}: {name} must be a finite number"
                             + (" > 0" if name == "distance" else ""))
        kw[name] = number
    try:
        return Camera(**kw)
    except ValueError as exc:
        raise _cli_error(f"--camera: {exc}") from None


def parse_size(text, option: str = "--size") -> tuple[int, int] | None:
    """``"640x360"`` -> (640, 360); None stays None."""
    if text is None:
        return None
    w, sep, h = str(text).lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = None
    if not sep or size is None or min(size) < 16 or max(size) > 16384:
        raise _cli_error(f"{option} {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 1280x720 "
                         "(each 16..16384)")
    return size


# --------------------------------------------------------------------------- the run's writer

class _Trigger:
    """Fires at movie frames (``phase + k * period``, when ``period``) and at ``extra`` steps."""

    def __init__(self, period: int | None, phase: int, extra=()):
        self.period = None if not period else int(period)
        self.phase = int(phase)
        self.extra = sorted(set(int(s) for s in extra))

    def frame(self, step: int) -> bool:
        return self.period is not None and step >= self.phase and \
            (step - self.phase) % self.period == 0

    def __call__(self, step: int) -> bool:
        return self.frame(step) or step in self.extra

    def next_after(self, step: int) -> int:
        cands = [s for s in self.extra if s > step][:1]
        if self.period is not None:
            cands.append(Periodic(self.period, self.phase).next_after(step))
        return min(cands) if cands else sys.maxsize


class MovieFrames(Writer):
    """The run loop's ``movie`` writer: movie frames, ``latest.png`` and snapshots
    (see the module docstring for the files). ``count`` is the number of movie
    frames (per replica) written so far by the whole run."""

    name = "movie"
    file_patterns = ["movie.mp4", "movie.part*.mp4", "movie-r*.mp4", "latest.png", "latest-r*.png",
                     "snapshot-*.png", ".latest*.tmp", ".snapshot-*.tmp"]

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
        self.cameras = {r: SteadyCamera() for r in self.replicas}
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
        """Frames written and the held zoom of every drawn replica (the resume keeps it)."""
        self._update_parts()
        dist = [np.nan if self.cameras[r].distance is None else self.cameras[r].distance
                for r in self.replicas]
        return {"count": np.array(self.count, dtype=np.int64),
                "replicas": np.asarray(self.replicas, dtype=np.int64),
                "distance": np.asarray(dist, dtype=np.float64)}

    def restore_state(self, state: dict) -> None:
        self._restored = dict(state)

    # ------------------------------------------------------------ files
    def _remove_stale(self) -> None:
        for p in self.files(self.folder):
            if p.is_file():
                p.unlink()

    def open(self, ctx, resume_count):
        from .render import Renderer
        meta = ctx.meta
        self._meta = meta
        start = int(meta.get("start_step", ctx.sim.step_count))
        self.end_step = int(meta.get("end_step", start + int(self.cfg.integrator.n_steps)))
        self.snapshot_steps = {}
        for t in self.cfg.render.snapshot_times:
            self.snapshot_steps.setdefault(start + int(round(float(t) / self.dt)), float(t))
        self.trigger = _Trigger(self.stride, start, list(self.snapshot_steps) + [self.end_step])
        info = meta.get("movie") if isinstance(meta.get("movie"), dict) else None
        if resume_count is None:  # a new run (or one restarted from t = 0): no old pictures
            self._remove_stale()
            info = None
            self.count = 0
        else:
            self.count = int(resume_count)
            st = self._restored
            if "replicas" in st and [int(x) for x in np.ravel(st["replicas"])] == self.replicas:
                for r, d in zip(self.replicas, np.ravel(st.get("distance", []))):
                    self.cameras[r] = SteadyCamera(distance=float(d))
        if info is None:
            info = {"replicas": self.replicas, "every": self.cfg.render.every,
                    "size": list(self.size), "fps": self.cfg.render.fps,
                    "quality": self.cfg.render.quality, "parts": [], "snapshots": []}
        for part in info.get("parts", []):
            if part.get("status") == "writing":  # that session was killed before closing it
                part["status"] = "unfinalised (the run was killed while writing it)"
        meta["movie"] = info
        if self.stride:
            try:
                import imageio_ffmpeg
                imageio_ffmpeg.get_ffmpeg_exe()
            except Exception as exc:  # noqa: BLE001
                raise RunError(f"render.every is set but no ffmpeg was found for the movie ({exc}); "
                               "install imageio-ffmpeg, or set render.every to null") from None
        try:
            self.renderer = Renderer(self.size[0], self.size[1], supersample=SUPERSAMPLE)
        except Exception as exc:  # noqa: BLE001
            raise RunError(f"cannot start the renderer: {exc}") from None
        session = max(len(meta.get("sessions", [])), 1)
        t_now = float(ctx.sim.time_at(ctx.sim.step_count))
        self.paths = []
        if self.stride:
            for r in self.replicas:
                base = self.folder / self.names[r]["movie"]
                path = base if resume_count is None else next_movie_path(base)
                self.movies[r] = MovieWriter(path, fps=self.cfg.render.fps,
                                             quality=self.cfg.render.quality, size=self.size)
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
        t_start = time.perf_counter()
        st = snap.state
        is_frame = self.trigger.frame(snap.step)
        stills = []
        if snap.step in self.snapshot_steps:
            stills.append("snapshot")
        if snap.step == self.end_step:
            stills.append("final")
        for r in self.replicas:
            pos, vel = st["wrapped_positions"][r], st["velocities"][r]
            label = _label(self.params, r, snap.time, self.R)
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
        if self._latest:
            self._write_latest()
        self._update_parts()

    def close(self, meta=None) -> None:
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
    """The :class:`MovieFrames` writer of ``cfg``, or None when nothing is to be drawn
    (``render.every`` and ``render.snapshot_times`` unset)."""
    render = getattr(cfg, "render", None)
    if render is None or (render.every is None and not render.snapshot_times):
        return None
    return MovieFrames(cfg, folder)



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
    try:
        with np.load(path, allow_pickle=False) as data:
            pos = data["wrapped_positions"] if "wrapped_positions" in data.files else data["positions"]
            pos = np.asarray(pos, dtype=np.float64)
            vel = np.asarray(data["velocities"], dtype=np.float64)
            t = float(data["time"]) if "time" in data.files else float("nan")
            if "box" in data.files:
                L = np.asarray(data["box"], dtype=np.float64)
    except (OSError, KeyError, ValueError) as exc:
        raise _cli_error(f"{path}: not a readable state file with positions and velocities ({exc})") from None
    if pos.ndim == 2:
        pos, vel = pos[None], vel[None]
    if pos.shape != vel.shape or pos.ndim != 3 or pos.shape[-1] != 3:
        raise _cli_error(f"{path}: positions {pos.shape} and velocities {vel.shape} are not (R, N, 3)")
    return pos, vel, t, L


class _Trajectory:
    """Frames of one replica's GSD file: times, and (positions, velocities, L) by index."""

    def __init__(self, path: Path, dt: float | None):
        import gsd.hoomd
        self.path = path
        try:
            self.traj = gsd.hoomd.open(str(path), "r")
        except Exception as exc:  # noqa: BLE001
            raise _cli_error(f"{path}: cannot be read as a GSD trajectory ({exc})") from None
        f = self.traj.file
        times = []
        for i in range(len(self.traj)):
            if f.chunk_exists(frame=i, name="log/taichi_school/time"):
                times.append(float(f.read_chunk(frame=i, name="log/taichi_school/time")[0]))
            else:
                step = f.read_chunk(frame=i, name="configuration/step") if \
                    f.chunk_exists(frame=i, name="configuration/step") else [i]
                times.append(float(step[0]) * (dt or 1.0))
        self.times = np.asarray(times)

    def __len__(self):
        return len(self.traj)

    def state(self, i: int):
        frame = self.traj[int(i)]
        L = np.asarray(frame.configuration.box[:3], dtype=np.float64)
        pos = np.asarray(frame.particles.position, dtype=np.float64)
        img = frame.particles.image
        if img is not None and len(img) == len(pos):
            pos = pos + np.asarray(img, dtype=np.float64) * L
        return pos, np.asarray(frame.particles.velocity, dtype=np.float64), L

    def close(self):
        self.traj.close()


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
    from . import backend
    if backend.current() is None:  # keep a runtime already set up (tests, notebooks)
        backend.init_taichi(arch, "f32", threads=threads)


def _final_state(folder: Path, info: _RunInfo, replica: int):
    """(positions, velocities, t, L) of a run's last state: the checkpoint, or the last
    trajectory frame when that is later."""
    best = None
    ck = folder / _run.CHECKPOINT
    if ck.is_file():
        pos, vel, t, L = _load_state_file(ck, info.L)
        best = (pos[replica], vel[replica], t, L)
    paths = trajectory_paths(folder, info.n_replicas)
    if paths[replica].is_file():
        traj = _Trajectory(paths[replica], info.meta.get("dt"))
        try:
            if len(traj) and (best is None or not traj.times[-1] <= best[2]):
                pos, vel, L = traj.state(len(traj) - 1)
                best = (pos, vel, float(traj.times[-1]), L)
        finally:
            traj.close()
    if best is None:
        raise _cli_error(f"{folder}: no checkpoint.npz and no trajectory to draw")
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
    replica 0 is drawn. Taichi is initialised (CPU, f32) unless it already is.
    """
    from .render import Renderer
    folder = Path(folder)
    meta = read_run_json(folder) if folder.is_dir() else None
    if meta is None and state is None:
        raise _cli_error(f"{folder} is not a run folder (no run.json); give a run folder, or "
                         "--state FILE for a state file")
    info = _RunInfo(folder, meta)
    replicas = [0] if replicas is None else sorted(set(int(r) for r in replicas))
    out = Path(out) if out is not None else folder / "render"
    rs = info.render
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
                state = folder / _run.CHECKPOINT
                if not state.is_file():
                    raise _cli_error(f"{folder}: no trajectory ({paths[0].name}) and no "
                                     "checkpoint.npz to draw")
                log(f"{folder}: no trajectory; drawing the state of {state.name}")
        bad = [r for r in replicas if r >= info.n_replicas and sources is not None]
        if bad:
            raise _cli_error(f"--replica {bad[0]}: the run has {info.n_replicas} replica"
                             f"{'s' if info.n_replicas != 1 else ''} (0..{info.n_replicas - 1})")
        if sources is None:
            pos, vel, t, L = _load_state_file(Path(state), info.L)
            for r in replicas:
                if r >= pos.shape[0]:
                    raise _cli_error(f"--replica {r}: {state} holds {pos.shape[0]} replica(s)")
                name = picture_names(r, suffixed)["snapshot"](t if math.isfinite(t) else 0.0)
                still(name, pos[r], vel[r], L, t, r)
            return written
        for r in replicas:
            names = picture_names(r, suffixed)
            traj = _Trajectory(sources[r], info.meta.get("dt"))
            try:
                if not len(traj):
                    raise _cli_error(f"{sources[r]}: the trajectory holds no frame")
                picks = _select_frames(traj.times, every)
                if movie and len(picks) > 1:
                    final = out / names["movie"]
                    tmp = out / f".{final.stem}.partial{final.suffix}"
                    steady = SteadyCamera(camera)
                    t0 = time.perf_counter()
                    with MovieWriter(tmp, fps=fps, quality=quality, size=size) as mw:
                        for i in picks:
                            pos, vel, L = traj.state(i)
                            rel, cam = steady.frame(renderer, pos, L)
                            mw.append(renderer.render(rel, vel, None, camera=cam,
                                                      label=info.label(r, traj.times[i])))
                    tmp.replace(final)
                    written.append(final)
                    log(f"wrote {final} ({len(picks)} frames, t = {time_text(traj.times[picks[0]])} .. "
                        f"{time_text(traj.times[picks[-1]])}, {time.perf_counter() - t0:.1f} s)")
                for t_want in times or ():
                    i = int(np.argmin(np.abs(traj.times - float(t_want))))
                    pos, vel, L = traj.state(i)
                    still(names["snapshot"](traj.times[i]), pos, vel, L, traj.times[i], r)
                last = len(traj) - 1
                pos, vel, L = traj.state(last)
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
        if (p / _run.RUN_JSON).is_file():
            out.append(p)
        elif p.is_dir():
            inner = sorted(q for q in p.iterdir() if (q / _run.RUN_JSON).is_file())
            if not inner:
                raise _cli_error(f"{p}: neither a run folder (no run.json) nor a folder of run folders")
            out.extend(inner)
        else:
            raise _cli_error(f"{p}: no such run folder")
    return out


def snapshot_figure(runs, out, *, replica: int = 0, panel_size=(480, 360), columns: int | None = None,
                    camera: Camera | None = None, supersample: int = SUPERSAMPLE,
                    title: str | None = None, legend: bool = True) -> Path:
    """Compose the final states of ``runs`` (run folders) into one PNG panel figure.

    Panels (a), (b), ... show each run's last state (checkpoint or last
    trajectory frame, whichever is later) of ``replica`` with the default
    camera fitted to the cluster, captioned with N_u, lambda, zeta and t; the
    last panel is the colour-sphere legend (heading -> colour), like the
    paper's Fig. 1 (a-g, h). Returns the path written.
    """
    from PIL import Image, ImageDraw
    from .render import Renderer, _font, colour_sphere
    runs = _expand_runs(runs)
    if not runs:
        raise _cli_error("figure snapshots: give at least one run folder")
    pw, ph = (int(x) for x in panel_size)
    n = len(runs) + (1 if legend else 0)
    if columns:
        cols = int(columns)
    else:  # up to 4 a row, rows filled evenly (5 panels: 3 + 2, not 4 + 1)
        cols = -(-n // -(-n // 4))
    rows = (n + cols - 1) // cols
    pad = max(6, pw // 40)
    cap_size = max(12, ph // 18)
    letter_size = max(16, ph // 12)
    cap_h = int(cap_size * 2.6) + pad  # two caption lines
    title_h = int(letter_size * 1.8) if title else 0
    W = cols * pw + (cols + 1) * pad
    H = title_h + rows * (ph + cap_h) + (rows + 1) * pad
    canvas = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    cap_font, letter_font = _font(cap_size), _font(letter_size)
    if title:
        draw.text((pad, pad), title, fill=(0, 0, 0), font=letter_font)
    letters = string.ascii_lowercase
    _init_taichi()
    renderer = Renderer(pw, ph, supersample=supersample, legend=False, axes=False, camera=camera)
    bg = tuple(int(round(255 * c)) for c in renderer.background)

    def origin(k):
        r, c = divmod(k, cols)
        return pad + c * (pw + pad), title_h + pad + r * (ph + cap_h + pad)

    def caption(k, lines):
        x, y = origin(k)
        letter = f"({letters[k % 26]})"
        draw.text((x + pad // 2, y + pad // 2), letter, fill=(0, 0, 0), font=letter_font)
        for i, line in enumerate(lines):
            font, size = cap_font, cap_size
            while size > 8 and draw.textlength(line, font=font) > pw:  # shrink to fit the panel
                size -= 1
                font = _font(size)
            draw.text((x, y + ph + pad // 2 + int(i * cap_size * 1.25)), line, fill=(0, 0, 0), font=font)

    try:
        for k, folder in enumerate(runs):
            info = _RunInfo(folder, read_run_json(folder))
            if replica >= info.n_replicas:
                raise _cli_error(f"--replica {replica}: {folder} has {info.n_replicas} replica(s)")
            pos, vel, t, L = _final_state(folder, info, replica)
            image = renderer.render(pos, vel, L)
            canvas.paste(Image.fromarray(image), origin(k))
            second = [f"N = {pos.shape[0]}"]
            if math.isfinite(t):
                second.append(f"t = {time_text(t)}")
            if info.n_replicas > 1:
                second.append(f"replica {replica}")
            caption(k, [info.caption(replica), ", ".join(second) + f"   ({folder.name})"])
        if legend:
            k = len(runs)
            size = int(min(pw, ph) * 0.9)
            rgb, alpha = colour_sphere(size, camera or Camera(), axes=True)
            panel = Image.new("RGB", (pw, ph), bg)
            sphere = Image.fromarray(rgb)
            panel.paste(sphere, ((pw - size) // 2, (ph - size) // 2), Image.fromarray(alpha))
            canvas.paste(panel, origin(k))
            caption(k, ["colour of the heading v/|v|", "hue: horizontal direction; light: up, dark: down"])
    finally:
        renderer.close()
    out = Path(out)
    write_png_atomic(out, np.asarray(canvas), compress_level=SNAPSHOT_COMPRESS_LEVEL)
    return out


# --------------------------------------------------------------------------- command line

def _camera_argument(p) -> None:
    p.add_argument("--camera", action="append", default=[], metavar="SPEC",
                   help="view: a preset (default, top, side, front), a projection (perspective, "
                        "orthographic) and/or KEY=VALUE items azimuth, elevation (degrees), "
                        "distance, fov (degrees), comma-separated or repeated, e.g. "
                        "--camera top,orthographic or --camera azimuth=30,elevation=10; distance "
                        "fixes the zoom (default: fitted to the cluster)")


def _replica_value(text: str):
    if str(text).lower() == "all":
        return "all"
    try:
        r = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a replica index or 'all'") from None
    if r < 0:
        raise argparse.ArgumentTypeError(f"replica index {r} must be >= 0")
    return r


def _positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not x > 0 or not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"{text!r} must be a number > 0")
    return x


def add_render_arguments(p) -> None:
    """Arguments of ``taichi-school render``."""
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder (it holds run.json and the "
                   "trajectory GSD)")
    _camera_argument(p)
    p.add_argument("--every", type=_positive, metavar="T",
                   help="movie frames at least T time units apart (default: every trajectory frame)")
    p.add_argument("--size", metavar="WxH", help="picture size in pixels (default: the run's "
                   "render.size, else 1280x720)")
    p.add_argument("--replica", action="append", type=_replica_value, metavar="R",
                   help="replica to draw (repeatable, or 'all'; default 0)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: RUN_DIR/render)")
    p.add_argument("--state", metavar="FILE", help="draw this .npz state file (e.g. a "
                   "checkpoint.npz) instead of the trajectory: one still")
    p.add_argument("--times", type=float, nargs="+", default=[], metavar="T",
                   help="also stills of the trajectory frames nearest these times")
    p.add_argument("--no-movie", dest="movie", action="store_false",
                   help="only the stills, no movie")
    p.add_argument("--fps", type=_positive, help="movie frames per second (default: the run's "
                   "render.fps, else 30)")
    p.add_argument("--quality", type=float, help="H.264 quality 1..10 (default: the run's "
                   "render.quality, else 7)")
    p.add_argument("--supersample", type=int, default=SUPERSAMPLE, choices=(1, 2, 3, 4),
                   help=f"anti-aliasing: render k x k times larger and filter down (default {SUPERSAMPLE})")


def cmd_render(args) -> int:
    """``taichi-school render``: re-render a run's movie and stills with another camera."""
    camera = parse_camera(args.camera)
    size = parse_size(args.size)
    if args.quality is not None and not 1 <= args.quality <= 10:
        raise _cli_error(f"--quality {args.quality:g}: must be in 1..10")
    folder = Path(args.run_dir)
    replicas = None
    if args.replica:
        if "all" in args.replica:
            meta = read_run_json(folder) if folder.is_dir() else None
            replicas = list(range(int((meta or {}).get("n_replicas", 1))))
        else:
            replicas = args.replica
    written = render_run(folder, args.out, camera=camera, every=args.every, size=size,
                         replicas=replicas, state=Path(args.state) if args.state else None,
                         times=args.times, movie=args.movie, fps=args.fps, quality=args.quality,
                         supersample=args.supersample)
    for path in written:
        print(path)
    return 0


def add_figure_arguments(p) -> None:
    """Arguments of ``taichi-school figure``."""
    p.add_argument("kind", choices=("snapshots",),
                   help="snapshots: the final states of several runs side by side, with the "
                        "colour-sphere legend (the paper's Fig. 1)")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="run folders (or folders of run folders), one panel each, in this order")
    p.add_argument("-o", "--out", default="figure-snapshots.png", metavar="PNG",
                   help="output PNG (default: figure-snapshots.png)")
    p.add_argument("--replica", type=int, default=0, metavar="R", help="replica to draw (default 0)")
    p.add_argument("--panel-size", default="480x360", metavar="WxH",
                   help="size of each panel in pixels (default 480x360)")
    p.add_argument("--columns", type=int, metavar="C", help="panels per row (default: up to 4)")
    _camera_argument(p)
    p.add_argument("--title", help="a title line above the panels")
    p.add_argument("--no-legend", dest="legend", action="store_false",
                   help="leave out the colour-sphere panel")
    p.add_argument("--supersample", type=int, default=SUPERSAMPLE, choices=(1, 2, 3, 4),
                   help=f"anti-aliasing factor (default {SUPERSAMPLE})")


def cmd_figure(args) -> int:
    """``taichi-school figure snapshots RUN_DIR... -o fig.png``."""
    if args.columns is not None and args.columns < 1:
        raise _cli_error("--columns must be >= 1")
    if args.replica < 0:
        raise _cli_error("--replica must be >= 0")
    out = snapshot_figure(args.runs, args.out, replica=args.replica,
                          panel_size=parse_size(args.panel_size, "--panel-size"),
                          columns=args.columns, camera=parse_camera(args.camera) if args.camera else None,
                          supersample=args.supersample, title=args.title, legend=args.legend)
    print(out)
    return 0
