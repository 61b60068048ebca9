"""``taichi-school figure snapshots``: labelled snapshot panels of several runs with the colour sphere.

All panels share one scale by default (the zoom that fits the largest school), so school
sizes can be compared; each panel carries a scale bar in r_e. Captions use the Greek
letters (a font of :func:`~taichi_school.render.annotate.unicode_font`; without one, the
names ``lambda``, ``zeta``).
"""
from __future__ import annotations

import math
import string
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..analysis.rundata import expand_run_folders, read_final_state, read_run_info
from ..errors import UsageError
from ..files import display_path
from .media import SNAPSHOT_COMPRESS_LEVEL, time_text
from .renderer import SUPERSAMPLE
from .annotate import colour_sphere, load_font, replica_caption, unicode_font
from .camera import Camera
from .media import write_png_atomic
from .rerender import ensure_taichi


#: What ``taichi-school figure snapshots`` accepts, for messages about a folder it cannot use.
FIGURE_ACCEPTS = ("figure snapshots draws run folders whose run.json it can read; leave this "
                  "one out")
#: ``scale`` of :func:`compose_snapshots`: one zoom for every panel, or each fitted to its school.
SCALES = ("common", "per-panel")


def scale_bar_length(px_per_re: float, max_px: float) -> float:
    """The longest of 1, 2, 5 x 10^k r_e that is at most ``max_px`` pixels long at
    ``px_per_re`` pixels per r_e (at least 10^k of the smallest such k: never 0)."""
    if not (px_per_re > 0 and max_px > 0):
        return float("nan")
    limit = max_px / px_per_re  # r_e
    k = math.floor(math.log10(limit))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0 ** k <= limit * (1 + 1e-12):
            return m * 10.0 ** k
    return 10.0 ** k


@dataclass(frozen=True)
class SnapshotOptions:
    """How :func:`compose_snapshots` lays out and draws its panels.

    Parameters
    ----------
    replica : int
        The replica drawn of every run.
    panel_size : (int, int)
        (width, height) of each panel [px].
    columns : int or None
        Panels per row (None: up to 4 a row, the rows filled evenly).
    camera : Camera or None
        The view of every panel (None: the default camera); one with a ``distance`` fixes
        the zoom of all.
    supersample : int
        Samples per pixel along each axis.
    title : str or None
        A title line above the panels.
    legend : bool
        End with the colour-sphere legend panel.
    scale : str
        One of :data:`SCALES`: ``"common"`` draws every panel at the zoom that fits the
        largest school, ``"per-panel"`` fits each panel to its school.
    threads : int or None
        CPU threads for Taichi (None: the smallest ``backend.threads`` the runs' configs
        set; none set: every core).
    """
    replica: int = 0
    panel_size: tuple = (480, 360)
    columns: int | None = None
    camera: Camera | None = None
    supersample: int = SUPERSAMPLE
    title: str | None = None
    legend: bool = True
    scale: str = "common"
    threads: int | None = None


def compose_snapshots(runs, options: SnapshotOptions | None = None, *, warn=None,
                      **settings) -> tuple[np.ndarray, dict]:
    """The final states of ``runs`` (run folders) as one panel figure: (image, layout).

    Panels (a), (b), ... show each run's last state (checkpoint or last trajectory frame,
    whichever is later) of the replica, captioned with N_u, lambda, zeta (Greek letters when
    a font has them), N and t; the last panel is the colour-sphere legend (heading ->
    colour), like the paper's Fig. 1 (a-g, h). Each panel has a scale bar (1, 2 or 5 x 10^k
    r_e, at most a quarter of the panel's width); with a perspective camera it holds at the
    depth of the school's centre. Taichi is initialised (CPU, f32) unless it already is.

    Parameters
    ----------
    runs : iterable of path-like
        Run folders, or folders of run folders, one panel each, in this order.
    options : SnapshotOptions, optional
        Layout, camera, scale and threads (default: ``SnapshotOptions()``).
    warn : callable, optional
        ``warn(message)`` receives a line for every run that did not complete (status
        interrupted, failed, running ...: its panel shows the last state it recorded);
        default: none.
    **settings
        Fields of :class:`SnapshotOptions` by keyword, applied over ``options``.

    Returns
    -------
    image : (H, W, 3) uint8
    layout : dict
        ``panels`` (one dict per run: ``folder``, ``caption`` (two lines), ``px_per_re``
        (pixels per r_e at the school's centre), ``bar_re`` (the bar's length [r_e]) and
        ``bar_px``), ``greek`` (the captions use Greek letters), ``size`` (W, H).

    Raises
    ------
    UsageError
        For a folder it cannot draw, a replica a run does not have, or an unknown ``scale``.
    """
    from .renderer import Renderer
    options = replace(options or SnapshotOptions(), **settings)
    warn = warn or (lambda message: None)
    if options.scale not in SCALES:
        raise UsageError(f"--scale {options.scale!r}: choose {' or '.join(SCALES)}")
    runs = expand_run_folders(runs)
    if not runs:
        raise UsageError("figure snapshots: give at least one run folder")
    infos = _run_infos(runs, options.replica)
    threads = options.threads
    if threads is None:
        threads = min((i.threads for i in infos if i.threads is not None), default=None)
    sheet = _Sheet(_Grid.of(len(runs) + (1 if options.legend else 0), options), options.title)
    ensure_taichi(threads)
    renderer = Renderer(sheet.grid.pw, sheet.grid.ph, supersample=options.supersample, legend=False,
                        axes=False, camera=options.camera)
    layout = {"panels": [], "greek": sheet.greek, "size": sheet.grid.size}
    try:
        layout["panels"] = _draw_panels(sheet, renderer, runs, infos, options, warn)
        if options.legend:
            sheet.legend(len(runs), options.camera, renderer.background)
    finally:
        renderer.close()
    return np.asarray(sheet.canvas), layout


def _run_infos(runs, replica: int) -> list:
    """The run.json summaries of ``runs``; a UsageError for one it cannot read or that lacks ``replica``."""
    infos = []
    for folder in runs:
        try:
            info = read_run_info(folder)
        except UsageError as exc:
            raise UsageError(f"{exc}; {FIGURE_ACCEPTS}") from None
        if replica >= info.n_replicas:
            raise UsageError(f"--replica {replica}: {folder} has {info.n_replicas} replica(s)")
        infos.append(info)
    return infos


def _draw_panels(sheet, renderer, runs, infos, options: SnapshotOptions, warn) -> list[dict]:
    """Draw every run's final state into its panel; returns the ``panels`` of the layout."""
    replica, panels = options.replica, []
    states = [read_final_state(folder, replica, info) for folder, info in zip(runs, infos)]
    cams = [renderer.prepare(pos, vel, L)[1] for pos, vel, t, L in states]
    if options.scale == "common" and cams:
        far = max(c.distance for c in cams)
        cams = [replace(c, distance=far) for c in cams]
    for k, (folder, info, (pos, vel, t, L), cam) in enumerate(zip(runs, infos, states, cams)):
        if info.status != "completed":
            why = f": {info.reason}" if info.reason else ""
            when = f", t = {time_text(t)}" if math.isfinite(t) else ""
            warn(f"{display_path(folder)}: the run did not complete (status {info.status}{why}); "
                 f"panel {_letter(k)} shows the last state it recorded{when}")
        sheet.paste(renderer.render(pos, vel, L, camera=cam), k)
        px_per_re = sheet.grid.ph / (2.0 * cam.half_height())
        bar_re, bar_px = sheet.scale_bar(k, px_per_re)
        second = [f"N = {pos.shape[0]}"]
        if math.isfinite(t):
            second.append(f"t = {time_text(t)}")
        if info.n_replicas > 1:
            second.append(f"replica {replica}")
        lines = [replica_caption(info.params, replica, greek=sheet.greek) or info.name,
                 ", ".join(second) + f"   ({folder.name})"]
        sheet.caption(k, lines)
        panels.append({"folder": folder, "caption": lines, "px_per_re": px_per_re,
                       "bar_re": bar_re, "bar_px": bar_px})
    return panels


def _letter(k: int) -> str:
    """The label of panel ``k``: (a), (b), ..."""
    return f"({string.ascii_lowercase[k % 26]})"


@dataclass(frozen=True)
class _Grid:
    """The figure's geometry [px]: panels ``pw`` x ``ph`` in ``cols`` x ``rows``, ``pad``
    around each, captions ``cap_h`` high below them, a title ``title_h`` high above."""
    pw: int
    ph: int
    cols: int
    rows: int
    pad: int
    cap_size: int
    letter_size: int
    cap_h: int
    title_h: int

    @classmethod
    def of(cls, n: int, options: SnapshotOptions) -> "_Grid":
        """The grid of ``n`` panels for ``options`` (panel size, columns, title)."""
        pw, ph = (int(x) for x in options.panel_size)
        if options.columns:
            cols = int(options.columns)
        else:  # up to 4 a row, rows filled evenly (5 panels: 3 + 2, not 4 + 1)
            cols = -(-n // -(-n // 4))
        cap_size, letter_size = max(12, ph // 18), max(16, ph // 12)
        pad = max(6, pw // 40)
        return cls(pw=pw, ph=ph, cols=cols, rows=(n + cols - 1) // cols, pad=pad, cap_size=cap_size,
                   letter_size=letter_size, cap_h=int(cap_size * 2.6) + pad,  # two caption lines
                   title_h=int(letter_size * 1.8) if options.title else 0)

    @property
    def size(self) -> tuple[int, int]:
        """(W, H) of the figure."""
        return (self.cols * self.pw + (self.cols + 1) * self.pad,
                self.title_h + self.rows * (self.ph + self.cap_h) + (self.rows + 1) * self.pad)

    def origin(self, k: int) -> tuple[int, int]:
        """(x, y) of panel ``k``'s top left corner."""
        r, c = divmod(k, self.cols)
        return (self.pad + c * (self.pw + self.pad),
                self.title_h + self.pad + r * (self.ph + self.cap_h + self.pad))


class _Sheet:
    """The figure being drawn: its canvas on a :class:`_Grid`, fonts, captions and scale bars."""

    def __init__(self, grid: _Grid, title: str | None):
        from PIL import Image, ImageDraw
        self.grid = grid
        self.canvas = Image.new("RGB", grid.size, (255, 255, 255))
        self.draw = ImageDraw.Draw(self.canvas)
        self.greek = unicode_font(grid.cap_size) is not None
        self.cap_font, self.letter_font = self.font(grid.cap_size), self.font(grid.letter_size)
        if title:
            self.draw.text((grid.pad, grid.pad), title, fill=(0, 0, 0), font=self.letter_font)

    def font(self, size: int):
        """The captions' font at ``size`` pixels (one with Greek letters when there is one)."""
        return (unicode_font(size) if self.greek else None) or load_font(size)

    def paste(self, image: np.ndarray, k: int) -> None:
        """Lay the (ph, pw, 3) uint8 ``image`` into panel ``k``."""
        from PIL import Image
        self.canvas.paste(Image.fromarray(image), self.grid.origin(k))

    def caption(self, k: int, lines) -> None:
        """Panel ``k``'s letter and the caption ``lines`` below it, each shrunk to the panel's width."""
        g, draw = self.grid, self.draw
        x, y = g.origin(k)
        draw.text((x + g.pad // 2, y + g.pad // 2), _letter(k), fill=(0, 0, 0), font=self.letter_font)
        for i, line in enumerate(lines):
            f, size = self.cap_font, g.cap_size
            while size > 8 and draw.textlength(line, font=f) > g.pw:  # shrink to fit the panel
                size -= 1
                f = self.font(size)
            draw.text((x, y + g.ph + g.pad // 2 + int(i * g.cap_size * 1.25)), line, fill=(0, 0, 0), font=f)

    def scale_bar(self, k: int, px_per_re: float) -> tuple[float, float]:
        """Draw panel ``k``'s scale bar; returns its length [r_e] and [px] (NaN px: none drawn)."""
        g = self.grid
        length = scale_bar_length(px_per_re, 0.25 * g.pw)
        px = length * px_per_re
        if not math.isfinite(px):
            return length, px
        x, y = g.origin(k)
        thick = max(2, g.ph // 90)
        x0, y1 = x + g.pad, y + g.ph - g.pad
        self.draw.rectangle([x0, y1 - thick, x0 + max(1, int(round(px))) - 1, y1 - 1], fill=(0, 0, 0))
        unit = "r\u2091" if self.greek else "r_e"
        self.draw.text((x0, y1 - thick - 2 - int(g.cap_size * 1.2)), f"{length:g} {unit}",
                       fill=(0, 0, 0), font=self.cap_font)
        return length, px

    def legend(self, k: int, camera: Camera | None, background) -> None:
        """The colour-sphere legend as panel ``k``, seen from ``camera``, on ``background``
        (RGB in [0, 1])."""
        from PIL import Image
        pw, ph = self.grid.pw, self.grid.ph
        size = int(min(pw, ph) * 0.9)
        rgb, alpha = colour_sphere(size, camera or Camera(), axes=True)
        panel = Image.new("RGB", (pw, ph), tuple(int(round(255 * c)) for c in background))
        panel.paste(Image.fromarray(rgb), ((pw - size) // 2, (ph - size) // 2), Image.fromarray(alpha))
        self.canvas.paste(panel, self.grid.origin(k))
        self.caption(k, ["colour of the heading v/|v|", "hue: horizontal direction; light: up, dark: down"])


def snapshot_figure(runs, out, options: SnapshotOptions | None = None, *, warn=None,
                    **settings) -> Path:
    """:func:`compose_snapshots` of ``runs`` written as the PNG ``out`` (atomically).

    Parameters
    ----------
    runs : iterable of path-like
        Run folders, or folders of run folders, one panel each.
    out : path-like
        The PNG to write.
    options, warn, **settings
        As for :func:`compose_snapshots`.

    Returns
    -------
    Path
        The path written.
    """
    image, _ = compose_snapshots(runs, options, warn=warn, **settings)
    out = Path(out)
    write_png_atomic(out, image, compress_level=SNAPSHOT_COMPRESS_LEVEL)
    return out
