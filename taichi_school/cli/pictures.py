"""``taichi-school render`` and ``taichi-school figure``: arguments and handlers."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..errors import UsageError
from ..render.camera import parse_camera, parse_size
from ..cameras import DEFAULT_CAMERA, preset_names
from ..files import display_path
from ..render.figure import SCALES, SnapshotOptions, snapshot_figure
from ..render.media import check_movie_size
from ..render.rerender import RenderOptions, render_run
from ..render.renderer import SUPERSAMPLE
from .common import PROG

# --------------------------------------------------------------------------- command line

def _camera_argument(p, default: str) -> None:
    p.add_argument("--camera", action="append", default=[], metavar="SPEC",
                   help=f"view: a preset ({preset_names()}), a projection (perspective, "
                        "orthographic) and/or KEY=VALUE items azimuth, elevation (degrees), "
                        "distance, fov (degrees), comma-separated or repeated, e.g. "
                        "--camera top,orthographic or --camera azimuth=30,elevation=10; distance "
                        f"fixes the zoom (default: fitted to the cluster). Default view: {default}")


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


def _threads(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of threads") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be >= 1")
    return n


def _threads_argument(p, default: str) -> None:
    p.add_argument("--threads", type=_threads, metavar="N",
                   help=f"CPU threads for Taichi (default: {default}; unset there: every core)")


def add_render_arguments(p) -> None:
    """Arguments of ``taichi-school render``."""
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder (it holds run.json and the "
                   "trajectory GSD)")
    _camera_argument(p, "the run's render.camera, else " + DEFAULT_CAMERA)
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
    _threads_argument(p, "the run's backend.threads")


def print_message(message: str) -> None:
    """A line of the command on stderr: ``taichi-school: ...``."""
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


def print_warning(message: str) -> None:
    """A warning of the command on stderr: ``taichi-school: warning: ...``."""
    print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def cmd_render(args) -> int:
    """``taichi-school render``: re-render a run's movie and stills with another camera."""
    camera = parse_camera(args.camera) if args.camera else None  # None: the run's render.camera
    size = parse_size(args.size)
    if size is not None and args.movie:
        check_movie_size(size, "--size")
    if args.quality is not None and not 1 <= args.quality <= 10:
        raise UsageError(f"--quality {args.quality:g}: must be in 1..10")
    folder = Path(args.run_dir)
    replicas = None
    if args.replica:
        replicas = "all" if "all" in args.replica else args.replica
    options = RenderOptions(camera=camera, every=args.every, size=size, replicas=replicas,
                            times=args.times, movie=args.movie, fps=args.fps, quality=args.quality,
                            supersample=args.supersample, threads=args.threads)
    written = render_run(folder, args.out, options, state=Path(args.state) if args.state else None,
                         log=print_message)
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
    _camera_argument(p, DEFAULT_CAMERA)
    p.add_argument("--title", help="a title line above the panels (default: none)")
    p.add_argument("--scale", choices=SCALES, default=SCALES[0],
                   help="common: every panel at the zoom that fits the largest school, so sizes "
                        "compare (default); per-panel: each panel fitted to its school. Each panel "
                        "has a scale bar in r_e")
    p.add_argument("--no-legend", dest="legend", action="store_false",
                   help="leave out the colour-sphere panel")
    p.add_argument("--supersample", type=int, default=SUPERSAMPLE, choices=(1, 2, 3, 4),
                   help=f"anti-aliasing factor (default {SUPERSAMPLE})")
    _threads_argument(p, "the smallest backend.threads of the runs")


def cmd_figure(args) -> int:
    """``taichi-school figure snapshots RUN_DIR... -o fig.png``: the PNG, and its path on
    stderr (``taichi-school: wrote fig.png``)."""
    if args.columns is not None and args.columns < 1:
        raise UsageError("--columns must be >= 1")
    if args.replica < 0:
        raise UsageError("--replica must be >= 0")
    options = SnapshotOptions(replica=args.replica, panel_size=parse_size(args.panel_size, "--panel-size"),
                              columns=args.columns,
                              camera=parse_camera(args.camera) if args.camera else None,
                              supersample=args.supersample, title=args.title, legend=args.legend,
                              scale=args.scale, threads=args.threads)
    out = snapshot_figure(args.runs, args.out, options, warn=print_warning)
    print_message(f"wrote {display_path(out)}")
    return 0
