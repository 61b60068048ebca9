"""``taichi-school figure snapshots``: labelled snapshot panels of several runs with the colour sphere."""
from __future__ import annotations

import math
import string
from pathlib import Path

import numpy as np

from ..analysis.rundata import expand_run_folders, read_final_state, read_run_info
from ..errors import UsageError
from ..files import display_path
from .media import SNAPSHOT_COMPRESS_LEVEL, time_text
from .renderer import SUPERSAMPLE
from .annotate import colour_sphere, load_font, replica_caption
from .camera import Camera
from .media import write_png_atomic
from .rerender import ensure_taichi


#: What ``taichi-school figure snapshots`` accepts, for messages about a folder it cannot use.
FIGURE_ACCEPTS = ("figure snapshots draws run folders whose run.json it can read; leave this "
                  "one out")


def snapshot_figure(runs, out, *, replica: int = 0, panel_size=(480, 360), columns: int | None = None,
                    camera: Camera | None = None, supersample: int = SUPERSAMPLE,
                    title: str | None = None, legend: bool = True, warn=None,
                    threads: int | None = None) -> Path:
    """Compose the final states of ``runs`` (run folders) into one PNG panel figure.

    Panels (a), (b), ... show each run's last state (checkpoint or last
    trajectory frame, whichever is later) of ``replica`` with the default
    camera fitted to the cluster, captioned with N_u, lambda, zeta and t; the
    last panel is the colour-sphere legend (heading -> colour), like the
    paper's Fig. 1 (a-g, h). Returns the path written.

    ``warn(message)`` receives a line for every run that did not complete (status
    interrupted, failed, running ...: its panel shows the last state it recorded);
    default: none. Taichi is initialised (CPU, f32) with ``threads`` threads, default
    the smallest ``backend.threads`` the runs' configs set (none set: every core),
    unless it already is.
    """
    from PIL import Image, ImageDraw

    from .renderer import Renderer
    warn = warn or (lambda message: None)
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
    cap_font, letter_font = load_font(cap_size), load_font(letter_size)
    if title:
        draw.text((pad, pad), title, fill=(0, 0, 0), font=letter_font)
    letters = string.ascii_lowercase
    ensure_taichi(threads)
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
                font = load_font(size)
            draw.text((x, y + ph + pad // 2 + int(i * cap_size * 1.25)), line, fill=(0, 0, 0), font=font)

    try:
        for k, (folder, info) in enumerate(zip(runs, infos)):
            pos, vel, t, L = read_final_state(folder, replica, info)
            if info.status != "completed":
                why = f": {info.reason}" if info.reason else ""
                when = f", t = {time_text(t)}" if math.isfinite(t) else ""
                warn(f"{display_path(folder)}: the run did not complete (status {info.status}{why}); "
                     f"panel ({letters[k % 26]}) shows the last state it recorded{when}")
            image = renderer.render(pos, vel, L)
            canvas.paste(Image.fromarray(image), origin(k))
            second = [f"N = {pos.shape[0]}"]
            if math.isfinite(t):
                second.append(f"t = {time_text(t)}")
            if info.n_replicas > 1:
                second.append(f"replica {replica}")
            caption(k, [replica_caption(info.params, replica) or info.name,
                        ", ".join(second) + f"   ({folder.name})"])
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
