"""Colours and text on pictures: the heading colour sphere, labels, alpha blending."""
from __future__ import annotations

import math

import numpy as np

from .camera import Camera

#: Default chroma of the colour sphere at the equator (1 = full HSL saturation).
DEFAULT_SATURATION = 0.9


# --------------------------------------------------------------------------- colours

def heading_colour(v, saturation: float = DEFAULT_SATURATION) -> np.ndarray:
    """RGB in [0, 1] (shape ``v.shape``) of headings ``v`` (``(..., 3)``) on the colour sphere.

    Hue from the horizontal direction atan2(v_y, v_x) (+x red, +y
    yellow-green, -x cyan, -y violet); lightness (1 + v_z/|v|)/2, so up is
    white and down is black; HSL chroma ``saturation * min(l, 1 - l)``
    vanishes at the poles, which makes the map continuous on the whole
    sphere. Zero velocity gives mid grey (not NaN).
    Same formula as the kernel's ``heading_colour``.
    """
    v = np.asarray(v, dtype=np.float64)
    norm = np.sqrt(np.sum(v * v, axis=-1))
    ok = norm > 1e-30
    safe = np.where(ok, norm, 1.0)
    uz = np.clip(v[..., 2] / safe, -1.0, 1.0)
    h12 = np.arctan2(v[..., 1], v[..., 0]) * (6.0 / math.pi)
    h12 = h12 - 12.0 * np.floor(h12 / 12.0)
    lum = 0.5 * (1.0 + uz)
    a = saturation * np.minimum(lum, 1.0 - lum)

    def channel(n):
        k = (n + h12) % 12.0
        return lum - a * np.clip(np.minimum(k - 3.0, 9.0 - k), -1.0, 1.0)

    rgb = np.stack([channel(0.0), channel(8.0), channel(4.0)], axis=-1)
    rgb[~ok] = 0.5
    return rgb


# --------------------------------------------------------------------------- text and legend

def format_label(t=None, N_u=None, lam=None, zeta=None, N=None, extra: str | None = None) -> str:
    """A one-line label such as ``t = 100.0   N_u = 8   lambda = 0.5   zeta = 1``."""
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


def _font(size: int):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: a fixed bitmap font
        return ImageFont.load_default()


def _text_patch(text: str, size: int, colour=(20, 20, 20)):
    """(rgb uint8, alpha uint8) patch with ``text`` on a translucent white plate."""
    from PIL import Image, ImageDraw
    font = _font(size)
    lines = text.split("\n")
    probe = ImageDraw.Draw(Image.new("L", (1, 1)))
    boxes = [probe.textbbox((0, 0), ln or " ", font=font) for ln in lines]
    line_h = max(b[3] for b in boxes) + max(2, size // 5)
    pad = max(3, size // 3)
    w = max(b[2] for b in boxes) + 2 * pad
    h = line_h * len(lines) + 2 * pad - max(2, size // 5)
    mask = Image.new("L", (w, h), 0)
    d = ImageDraw.Draw(mask)
    for i, ln in enumerate(lines):
        d.text((pad, pad + i * line_h), ln, font=font, fill=255)
    text_a = np.asarray(mask, dtype=np.float32) / 255.0
    plate = 0.6
    alpha = np.maximum(text_a, plate)
    # premultiplied mix: white plate under the text
    rgb = (text_a[..., None] * np.asarray(colour, np.float32)
           + (1 - text_a[..., None]) * plate * 255.0) / np.maximum(alpha[..., None], 1e-6)
    return np.clip(rgb + 0.5, 0, 255).astype(np.uint8), np.clip(alpha * 255 + 0.5, 0, 255).astype(np.uint8)


def _premultiply(patch_rgb: np.ndarray, patch_a: np.ndarray):
    """(premultiplied rgb + 0.5, 1 - alpha) float32 arrays of a patch, for :func:`_blend`."""
    a = patch_a[..., None].astype(np.float32) / 255.0
    return patch_rgb.astype(np.float32) * a + 0.5, 1.0 - a


def _blend(image: np.ndarray, patch, x: int, y: int) -> None:
    """Alpha-blend a premultiplied patch into ``image`` at top-left (x, y), clipped."""
    pre, inv_a = patch
    H, W = image.shape[:2]
    h, w = inv_a.shape[:2]
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, W), min(y + h, H)
    if x1 <= x0 or y1 <= y0:
        return
    region = image[y0:y1, x0:x1]
    out = region * inv_a[y0 - y:y1 - y, x0 - x:x1 - x]
    out += pre[y0 - y:y1 - y, x0 - x:x1 - x]
    np.minimum(out, 255.0, out=out)
    region[...] = out.astype(np.uint8)


def colour_sphere(size: int, camera: Camera | None = None, axes: bool = True,
                  saturation: float = DEFAULT_SATURATION, oversample: int = 3):
    """The colour-sphere legend seen from ``camera``'s direction: (rgb, alpha) uint8 patches.

    Each point of the sphere is painted with the colour of the heading that
    points there (so the picture's arrows take the colour of the sphere point
    they point to, as seen on screen); ``axes`` adds x, y, z axes with labels.
    """
    from PIL import Image, ImageDraw
    camera = camera or Camera()
    right, up, back = camera.basis()
    label_room = int(round(0.2 * size)) if axes else 2
    radius = (size - 2 * label_room) / 2.0
    k = oversample
    n = size * k
    c = (np.arange(n) + 0.5) / k - size / 2.0
    X, Y = np.meshgrid(c / radius, -c / radius)
    r2 = X * X + Y * Y
    Z = np.sqrt(np.clip(1.0 - r2, 0.0, None))
    normal = X[..., None] * right + Y[..., None] * up + Z[..., None] * back
    rgb = heading_colour(normal, saturation)
    inside = (r2 <= 1.0).astype(np.float64)
    # box-filter the oversampled sphere
    rgb = (rgb * inside[..., None]).reshape(size, k, size, k, 3).mean(axis=(1, 3))
    cov = inside.reshape(size, k, size, k).mean(axis=(1, 3))
    rgb = rgb / np.maximum(cov[..., None], 1e-9)
    img = Image.fromarray(np.clip(rgb * 255 + 0.5, 0, 255).astype(np.uint8), "RGB")
    alpha = Image.fromarray(np.clip(cov * 255 + 0.5, 0, 255).astype(np.uint8), "L")
    img.putalpha(alpha)
    d = ImageDraw.Draw(img)
    cx = cy = size / 2.0
    d.ellipse([cx - radius, cy - radius, cx + radius, cy + radius], outline=(90, 90, 90, 255),
              width=max(1, size // 120))
    if axes:
        font = _font(max(9, int(size * 0.11)))
        for name, e in (("x", (1.0, 0.0, 0.0)), ("y", (0.0, 1.0, 0.0)), ("z", (0.0, 0.0, 1.0))):
            e = np.asarray(e)
            sx, sy, sz = float(e @ right), float(-(e @ up)), float(e @ back)
            if sx * sx + sy * sy < 1e-6:
                continue
            front = sz >= -1e-9
            col = (20, 20, 20, 255) if front else (20, 20, 20, 150)
            ux, uy = sx / math.hypot(sx, sy), sy / math.hypot(sx, sy)
            # an axis towards the viewer is drawn from the centre across the
            # sphere, one pointing away only where it shows beyond the rim
            r0 = 0.0 if front else 1.0
            r1 = 1.22
            d.line([cx + r0 * ux * radius, cy + r0 * uy * radius,
                    cx + r1 * ux * radius, cy + r1 * uy * radius], fill=col, width=max(1, size // 60))
            lx = cx + (r1 * radius + 0.45 * label_room) * ux
            ly = cy + (r1 * radius + 0.45 * label_room) * uy
            try:
                d.text((lx, ly), name, font=font, fill=col, anchor="mm")
            except (ValueError, TypeError):  # bitmap fonts have no anchors
                d.text((lx - 3, ly - 5), name, font=font, fill=col)
    arr = np.asarray(img)
    return np.ascontiguousarray(arr[..., :3]), np.ascontiguousarray(arr[..., 3])
