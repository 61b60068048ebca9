"""Colours and text on pictures: the heading colour sphere, labels and captions, alpha blending.

Patches are pairs (rgb, alpha) of uint8 arrays, shapes (h, w, 3) and (h, w);
:func:`premultiply` turns one into the float form that :func:`blend_patch`
lays onto an (H, W, 3) uint8 picture. Pillow is imported when text or the
sphere's outline is drawn, not at import time.
"""
from __future__ import annotations

import functools
import math
import os

import numpy as np

from .camera import Camera

#: Default chroma of the colour sphere at the equator (1 = full HSL saturation).
DEFAULT_SATURATION = 0.9
#: Fonts tried for text with Greek letters and subscripts (figure captions), in order: a
#: file name is looked up in matplotlib's fonts (found without importing matplotlib), a
#: path is used as it is. Pillow's default font (movie labels) has neither: it draws boxes.
UNICODE_FONT_FILES = ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                      "/usr/share/fonts/TTF/DejaVuSans.ttf", "/Library/Fonts/Arial Unicode.ttf")
#: The characters a font must draw to be used for captions (λ, ζ, subscripts u and e).
UNICODE_SAMPLE = "\u03bb\u03b6\u1d64\u2091"


# --------------------------------------------------------------------------- colours

def heading_colour(v, saturation: float = DEFAULT_SATURATION) -> np.ndarray:
    """RGB of headings on the colour sphere.

    Hue from the horizontal direction atan2(v_y, v_x) (+x red, +y
    yellow-green, -x cyan, -y violet); lightness (1 + v_z/|v|)/2, so up is
    white and down is black; HSL chroma ``saturation * min(l, 1 - l)``
    vanishes at the poles, which makes the map continuous on the whole
    sphere. Zero velocity gives mid grey (not NaN).
    Same formula as the kernel's ``heading_colour``.

    Parameters
    ----------
    v : array_like, shape (..., 3)
        Headings or velocities (any length, e.g. r_e/tau0).
    saturation : float, optional
        Chroma at the equator [1] (1 = full HSL saturation).

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        RGB in [0, 1], the shape of ``v``.
    """
    v = np.asarray(v, dtype=np.float64)
    norm = np.sqrt(np.sum(v * v, axis=-1))
    moving = norm > 1e-30
    safe_norm = np.where(moving, norm, 1.0)
    up = np.clip(v[..., 2] / safe_norm, -1.0, 1.0)  # v_z / |v|
    # hue in twelfths of a turn, in [0, 12)
    hue = np.arctan2(v[..., 1], v[..., 0]) * (6.0 / math.pi)
    hue = hue - 12.0 * np.floor(hue / 12.0)
    lightness = 0.5 * (1.0 + up)
    chroma = saturation * np.minimum(lightness, 1.0 - lightness)

    def channel(offset):
        k = (offset + hue) % 12.0
        return lightness - chroma * np.clip(np.minimum(k - 3.0, 9.0 - k), -1.0, 1.0)

    rgb = np.stack([channel(0.0), channel(8.0), channel(4.0)], axis=-1)
    rgb[~moving] = 0.5
    return rgb


# --------------------------------------------------------------------------- text and legend

def format_label(t=None, N_u=None, lam=None, zeta=None, N=None, extra: str | None = None) -> str:
    """A one-line label such as ``t = 100.0   N_u = 8   lambda = 0.5   zeta = 1``.

    None parts are left out.

    Parameters
    ----------
    t : float, optional
        Time [tau0].
    N_u : int, optional
        Interaction capacity, the most neighbours an agent interacts with.
    lam : float, optional
        lambda, the switched strength of the "on" state [1].
    zeta : float, optional
        zeta, the strength of the gravity term [1].
    N : int, optional
        Number of agents.
    extra : str, optional
        Appended as it is (e.g. ``replica 1``).

    Returns
    -------
    str
        The parts joined by three spaces.
    """
    parts = []
    if t is not None:
        parts.append(f"t = {float(t):.1f}")
    if N is not None:
        parts.append(f"N = {int(N)}")
    if N_u is not None:
        parts.append(f"N_u = {N_u}")
    if lam is not None:
        parts.append(f"lambda = {lam:g}")
    if zeta is not None:
        parts.append(f"zeta = {zeta:g}")
    if extra:
        parts.append(str(extra))
    return "   ".join(parts)


def picture_label(params: dict | None, r: int, t: float, n_replicas: int) -> dict:
    """The label of replica ``r``'s picture at time ``t``: :func:`format_label` arguments
    (``t``; ``N_u``, ``lam``, ``zeta`` from ``params``, name -> (R,) array, when given; the
    replica's index when the run has several)."""
    label = {"t": float(t)}
    if params:
        label.update(N_u=int(params["N_u"][r]), lam=float(params["lambda"][r]),
                     zeta=float(params["zeta"][r]))
    if n_replicas > 1:
        label["extra"] = f"replica {r}"
    return label


def replica_caption(params: dict | None, r: int, greek: bool = False) -> str:
    """``N_u = 3, lambda = 9, zeta = 0.5`` of replica ``r`` (params: name -> (R,) array),
    or "" without params; ``greek``: ``N\u1d64 = 3, \u03bb = 9, \u03b6 = 0.5`` (for a font of
    :func:`unicode_font`)."""
    if not params:
        return ""
    names = ("N\u1d64", "\u03bb", "\u03b6") if greek else ("N_u", "lambda", "zeta")
    return (f"{names[0]} = {int(params['N_u'][r])}, {names[1]} = {float(params['lambda'][r]):g}, "
            f"{names[2]} = {float(params['zeta'][r]):g}")


def _font_files():
    import importlib.util
    spec = importlib.util.find_spec("matplotlib")
    base = (os.path.join(list(spec.submodule_search_locations)[0], "mpl-data", "fonts", "ttf")
            if spec is not None and spec.submodule_search_locations else None)
    for name in UNICODE_FONT_FILES:
        path = name if os.path.isabs(name) else (os.path.join(base, name) if base else None)
        if path and os.path.isfile(path):
            yield path


def draws_glyphs(font, text: str) -> bool:
    """Whether ``font`` (Pillow) draws every character of ``text`` as its own glyph, not as
    the missing-glyph box (compared with a private-use character, which no font has)."""
    missing = font.getmask("\ue000")
    box = (missing.size, bytes(missing))
    return all((m.size, bytes(m)) != box for m in (font.getmask(ch) for ch in text if not ch.isspace()))


@functools.lru_cache(maxsize=None)
def _unicode_font_file() -> str | None:
    from PIL import ImageFont
    for path in _font_files():
        try:
            if draws_glyphs(ImageFont.truetype(path, 24), UNICODE_SAMPLE):
                return path
        except OSError:
            continue
    return None


def unicode_font(size: int):
    """A TrueType font at ``size`` pixels that draws Greek letters and the subscripts of
    :data:`UNICODE_SAMPLE` (from :data:`UNICODE_FONT_FILES`), or None when none is found."""
    from PIL import ImageFont
    path = _unicode_font_file()
    return ImageFont.truetype(path, size) if path else None


def load_font(size: int):
    """Pillow's default font at ``size`` pixels (a fixed bitmap font on Pillow < 10.1)."""
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: a fixed bitmap font
        return ImageFont.load_default()


def text_patch(text: str, size: int, colour=(20, 20, 20)):
    """(rgb, alpha) uint8 patch, shapes (h, w, 3) and (h, w), with ``text`` (lines split at
    ``\n``) in ``colour`` at ``size`` pixels on a translucent white plate."""
    from PIL import Image, ImageDraw
    font = load_font(size)
    lines = text.split("\n")
    probe = ImageDraw.Draw(Image.new("L", (1, 1)))
    boxes = [probe.textbbox((0, 0), line or " ", font=font) for line in lines]
    line_gap = max(2, size // 5)
    line_height = max(box[3] for box in boxes) + line_gap
    pad = max(3, size // 3)
    width = max(box[2] for box in boxes) + 2 * pad
    height = line_height * len(lines) + 2 * pad - line_gap
    mask = Image.new("L", (width, height), 0)
    draw = ImageDraw.Draw(mask)
    for i, line in enumerate(lines):
        draw.text((pad, pad + i * line_height), line, font=font, fill=255)
    text_alpha = np.asarray(mask, dtype=np.float32) / 255.0
    plate = 0.6
    alpha = np.maximum(text_alpha, plate)
    # premultiplied mix: white plate under the text
    rgb = (text_alpha[..., None] * np.asarray(colour, np.float32)
           + (1 - text_alpha[..., None]) * plate * 255.0) / np.maximum(alpha[..., None], 1e-6)
    return np.clip(rgb + 0.5, 0, 255).astype(np.uint8), np.clip(alpha * 255 + 0.5, 0, 255).astype(np.uint8)


def premultiply(patch_rgb: np.ndarray, patch_alpha: np.ndarray):
    """(premultiplied rgb + 0.5, 1 - alpha): float32 arrays (h, w, 3) and (h, w, 1) of a
    (rgb, alpha) uint8 patch, for :func:`blend_patch`."""
    alpha = patch_alpha[..., None].astype(np.float32) / 255.0
    return patch_rgb.astype(np.float32) * alpha + 0.5, 1.0 - alpha


def blend_patch(image: np.ndarray, patch, x: int, y: int) -> None:
    """Alpha-blend a :func:`premultiply`'d patch into ``image`` ((H, W, 3) uint8, in place)
    with its top-left corner at pixel (x, y), clipped to the picture."""
    premultiplied, transparency = patch
    H, W = image.shape[:2]
    h, w = transparency.shape[:2]
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, W), min(y + h, H)
    if x1 <= x0 or y1 <= y0:
        return
    region = image[y0:y1, x0:x1]
    out = region * transparency[y0 - y:y1 - y, x0 - x:x1 - x]
    out += premultiplied[y0 - y:y1 - y, x0 - x:x1 - x]
    np.minimum(out, 255.0, out=out)
    region[...] = out.astype(np.uint8)


def colour_sphere(size: int, camera: Camera | None = None, axes: bool = True,
                  saturation: float = DEFAULT_SATURATION, oversample: int = 3):
    """The colour-sphere legend seen from ``camera``'s direction.

    Each point of the sphere is painted with the colour of the heading that
    points there (so the picture's arrows take the colour of the sphere point
    they point to, as seen on screen).

    Parameters
    ----------
    size : int
        Side of the patch [pixels].
    camera : Camera, optional
        The view direction; None is the default :class:`Camera`.
    axes : bool, optional
        Add x, y, z axes with labels.
    saturation : float, optional
        Chroma at the equator [1], as in :func:`heading_colour`.
    oversample : int, optional
        k: k x k samples a pixel, box-filtered.

    Returns
    -------
    rgb : numpy.ndarray of uint8, shape (size, size, 3)
    alpha : numpy.ndarray of uint8, shape (size, size)
    """
    from PIL import Image, ImageDraw
    camera = camera or Camera()
    right, up, back = camera.basis()
    label_room = int(round(0.2 * size)) if axes else 2
    radius = (size - 2 * label_room) / 2.0
    k = oversample
    # sample centres, in pixels from the patch centre
    offsets = (np.arange(size * k) + 0.5) / k - size / 2.0
    X, Y = np.meshgrid(offsets / radius, -offsets / radius)
    r2 = X * X + Y * Y
    Z = np.sqrt(np.clip(1.0 - r2, 0.0, None))
    normal = X[..., None] * right + Y[..., None] * up + Z[..., None] * back
    rgb = heading_colour(normal, saturation)
    inside = (r2 <= 1.0).astype(np.float64)
    # box-filter the oversampled sphere
    rgb = (rgb * inside[..., None]).reshape(size, k, size, k, 3).mean(axis=(1, 3))
    coverage = inside.reshape(size, k, size, k).mean(axis=(1, 3))
    rgb = rgb / np.maximum(coverage[..., None], 1e-9)
    picture = Image.fromarray(np.clip(rgb * 255 + 0.5, 0, 255).astype(np.uint8), "RGB")
    alpha = Image.fromarray(np.clip(coverage * 255 + 0.5, 0, 255).astype(np.uint8), "L")
    picture.putalpha(alpha)
    draw = ImageDraw.Draw(picture)
    cx = cy = size / 2.0
    draw.ellipse([cx - radius, cy - radius, cx + radius, cy + radius], outline=(90, 90, 90, 255),
                 width=max(1, size // 120))
    if axes:
        font = load_font(max(9, int(size * 0.11)))
        for name, axis in (("x", (1.0, 0.0, 0.0)), ("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
            axis = np.asarray(axis)
            # on screen: right, down, towards the viewer
            sx, sy, sz = float(axis @ right), float(-(axis @ up)), float(axis @ back)
            if sx * sx + sy * sy < 1e-6:
                continue
            front = sz >= -1e-9
            colour = (20, 20, 20, 255) if front else (20, 20, 20, 150)
            ux, uy = sx / math.hypot(sx, sy), sy / math.hypot(sx, sy)
            # an axis towards the viewer is drawn from the centre across the
            # sphere, one pointing away only where it shows beyond the rim
            r_start = 0.0 if front else 1.0
            r_end = 1.22
            draw.line([cx + r_start * ux * radius, cy + r_start * uy * radius,
                       cx + r_end * ux * radius, cy + r_end * uy * radius], fill=colour,
                      width=max(1, size // 60))
            label_x = cx + (r_end * radius + 0.45 * label_room) * ux
            label_y = cy + (r_end * radius + 0.45 * label_room) * uy
            try:
                draw.text((label_x, label_y), name, font=font, fill=colour, anchor="mm")
            except (ValueError, TypeError):  # bitmap fonts have no anchors
                draw.text((label_x - 3, label_y - 5), name, font=font, fill=colour)
    rgba = np.asarray(picture)
    return np.ascontiguousarray(rgba[..., :3]), np.ascontiguousarray(rgba[..., 3])
