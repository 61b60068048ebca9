"""``taichi-school figure snapshots``: labelled snapshot panels of several runs with the colour sphere.

All panels share one scale by default (the zoom that fits the largest school), so school
sizes can be compared; each panel carries a scale bar in r_e. Captions use the Greek
letters (a font of :func:`~taichi_school.render.annotate.unicode_font`; without one, the
names ``lambda``, ``zeta``).
"""
from __future__ import annotations

import math
import string
from dataclasses import replace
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


def compose_snapshots(runs, *, replica: int = 0, panel_size=(480, 360), columns: int | None = None,
                      camera: Camera | None = None, supersample: int = SUPERSAMPLE,
                      title: str | None = None, legend: bool = True, scale: str = "common",
                      warn=None, threads: int | None = None) -> tuple[np.ndarray, dict]:
    """The final states of ``runs`` (run folders) as one panel figure: (image, layout).

    Panels (a), (b), ... show each run's last state (checkpoint or last
    trajectory frame, whichever is later) of ``replica``, captioned with N_u, lambda,
    zeta (Greek letters when a font has them), N and t; the last panel is the
    colour-sphere legend (heading -> colour), like the paper's Fig. 1 (a-g, h).

    ``scale``: "common" (default) draws every panel at the zoom that fits the largest
    school (a camera with a ``distance`` fixes it for all), "per-panel" fits each panel
    to its school. Each panel has a scale bar (1, 2 or 5 x 10^k r_e, at most a quarter of
    the panel's width); with a perspective camera it holds at the depth of the
    school's centre. image: (H, W, 3) uint8. layout: ``panels`` (one dict per run:
    ``folder``, ``caption`` (two lines), ``px_per_re`` (pixels per r_e at the school's
    centre), ``bar_re`` (the bar's length [r_e]) and ``bar_px``), ``greek`` (the captions
    use Greek letters), ``size`` (W, H).

    ``warn(message)`` receives a line for every run that did not complete (status
    interrupted, failed, running ...: its panel shows the last state it recorded);
    default: none. Taichi is initialised (CPU, f32) with ``threads`` threads, default
    the smallest ``backend.threads`` the runs' configs set (none set: every core),
    unless it already is. Raises :class:`~taichi_school.errors.UsageError` for a
    folder it cannot draw or an unknown ``scale``.
    """
    from PIL import Image, ImageDraw

    from .renderer import Renderer
    warn = warn or (lambda message: None)
    if scale not in SCALES:
        raise UsageError(f"--scale {scale!r}: choose {' or '.join(SCALES)}")
    runs = expand_run_folders(runs)
    if not runs:
        raise UsageError("figure snapshots: give at least one run folder")
    infos = []
    for folder in runs:
        try:
            info = read_run_info(folder)
        except UsageError as exc:
            raise UsageError(f"{exc}; {FIGURE_ACCEPTS}") from None
        if replica >= info.n_replicas:
            raise UsageError(f"--replica {replica}: {folder} has {info.n_replicas} replica(s)")
        infos.append(info)
    if threads is None:
        threads = min((i.threads for i in infos if i.threads is not None), default=None)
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
    greek = unicode_font(cap_size) is not None

    def font(size):
        return (unicode_font(size) if greek else None) or load_font(size)

    cap_font, letter_font = font(cap_size), font(letter_size)
    if title:
        draw.text((pad, pad), title, fill=(0, 0, 0), font=letter_font)
    letters = string.ascii_lowercase
    ensure_taichi(threads)
    renderer = Renderer(pw, ph, supersample=supersample, legend=False, axes=False, camera=camera)
    bg = tuple(int(round(255 * c)) for c in renderer.background)
    layout = {"panels": [], "greek": greek, "size": (W, H)}

    def origin(k):
        r, c = divmod(k, cols)
        return pad + c * (pw + pad), title_h + pad + r * (ph + cap_h + pad)

    def caption(k, lines):
        x, y = origin(k)
        letter = f"({letters[k % 26]})"
        draw.text((x + pad // 2, y + pad // 2), letter, fill=(0, 0, 0), font=letter_font)
        for i, line in enumerate(lines):
            f, size = cap_font, cap_size
            while size > 8 and draw.textlength(line, font=f) > pw:  # shrink to fit the panel
                size -= 1
                f = font(size)
            draw.text((x, y + ph + pad // 2 + int(i * cap_size * 1.25)), line, fill=(0, 0, 0), font=f)

    def scale_bar(k, px_per_re):
        length = scale_bar_length(px_per_re, 0.25 * pw)
        px = length * px_per_re
        if not math.isfinite(px):
            return length, px
        x, y = origin(k)
        thick = max(2, ph // 90)
        x0, y1 = x + pad, y + ph - pad
        draw.rectangle([x0, y1 - thick, x0 + max(1, int(round(px))) - 1, y1 - 1], fill=(0, 0, 0))
        unit = "r\u2091" if greek else "r_e"
        draw.text((x0, y1 - thick - 2 - int(cap_size * 1.2)), f"{length:g} {unit}", fill=(0, 0, 0),
                  font=cap_font)
        return length, px

    try:
        states = [read_final_state(folder, replica, info) for folder, info in zip(runs, infos)]
        cams = [renderer.prepare(pos, vel, L)[1] for pos, vel, t, L in states]
        if scale == "common" and cams:
            far = max(c.distance for c in cams)
            cams = [replace(c, distance=far) for c in cams]
        for k, (folder, info, (pos, vel, t, L), cam) in enumerate(zip(runs, infos, states, cams)):
            if info.status != "completed":
                why = f": {info.reason}" if info.reason else ""
                when = f", t = {time_text(t)}" if math.isfinite(t) else ""
                warn(f"{display_path(folder)}: the run did not complete (status {info.status}{why}); "
                     f"panel ({letters[k % 26]}) shows the last state it recorded{when}")
            image = renderer.render(pos, vel, L, camera=cam)
            canvas.paste(Image.fromarray(image), origin(k))
            px_per_re = ph / (2.0 * cam.half_height())
            bar_re, bar_px = scale_bar(k, px_per_re)
            second = [f"N = {pos.shape[0]}"]
            if math.isfinite(t):
                second.append(f"t = {time_text(t)}")
            if info.n_replicas > 1:
                second.append(f"replica {replica}")
            lines = [replica_caption(info.params, replica, greek=greek) or info.name,
                     ", ".join(second) + f"   ({folder.name})"]
            caption(k, lines)
            layout["panels"].append({"folder": folder, "caption": lines, "px_per_re": px_per_re,
                                     "bar_re": bar_re, "bar_px": bar_px})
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
    return np.asarray(canvas), layout


def snapshot_figure(runs, out, **options) -> Path:
    """:func:`compose_snapshots` of ``runs`` (same keyword ``options``) written as the PNG
    ``out`` (atomically). Returns the path written."""
    image, _ = compose_snapshots(runs, **options)
    out = Path(out)
    write_png_atomic(out, image, compress_level=SNAPSHOT_COMPRESS_LEVEL)
    return out
