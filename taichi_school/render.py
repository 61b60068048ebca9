"""Pictures of a school: camera, offscreen arrow renderer, PNG and MP4 output.

Headless: drawing is done by the Taichi kernels in
:mod:`taichi_school.kernels.raster` (no ti.ui / GGUI / display); text uses
Pillow's default font; movies use imageio with the imageio-ffmpeg plugin.

Taichi must be initialised by the caller through
:func:`taichi_school.backend.init_taichi` before a :class:`Renderer` is made.

Typical use::

    init_taichi("cpu", "f32")
    r = Renderer(1280, 720)
    img = r.render(positions, velocities, L, label=dict(t=10.0, N_u=8, lam=0.5, zeta=1.0))
    write_png_atomic("latest.png", img)
    with MovieWriter("movie.mp4", fps=30) as movie:
        movie.append(img)
"""
from __future__ import annotations

import atexit
import math
import os
import queue
import sys
import threading
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

#: Default chroma of the colour sphere at the equator (1 = full HSL saturation).
DEFAULT_SATURATION = 0.9
#: Default arrow length: 2/3, one body length in simulation units.
DEFAULT_ARROW_LENGTH = 2.0 / 3.0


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


# --------------------------------------------------------------------------- periodic box

def _relative_positions(positions, L):
    """Positions unwrapped around the periodic centre of mass (circular mean per axis)."""
    x = np.asarray(positions, dtype=np.float64)
    if L is None or not np.all(np.isfinite(L)):
        return x - x.mean(axis=0)
    L = np.broadcast_to(np.asarray(L, dtype=np.float64), (3,))
    theta = x * (2.0 * math.pi / L)
    centre = np.arctan2(np.sin(theta).mean(axis=0), np.cos(theta).mean(axis=0)) * (L / (2.0 * math.pi))
    d = x - centre
    return d - L * np.round(d / L)


def unwrap_cluster(positions, L) -> np.ndarray:
    """(N, 3) positions of the cluster made whole across the periodic box, centred near 0.

    ``positions`` may be wrapped into the box or unwrapped; ``L`` is the box
    side (scalar or 3 sides), ``None`` for no periodicity.
    """
    if L is not None and np.all(np.isfinite(L)):
        try:  # the shared helper, once taichi_school.observables exists
            from .observables import relative_positions
        except ImportError:
            relative_positions = None
        if relative_positions is not None:
            return np.asarray(relative_positions(np.asarray(positions, dtype=np.float64), L),
                              dtype=np.float64)
    return _relative_positions(positions, L)


# --------------------------------------------------------------------------- camera

@dataclass(frozen=True)
class Camera:
    """Orbit camera around ``target`` (world +z is up).

    ``azimuth``: degrees around +z from +x to the eye; ``elevation``: degrees
    of the eye above the xy plane; ``distance``: eye-target distance; ``fov``:
    vertical field of view in degrees. An orthographic camera shows a view of
    half-height ``distance * tan(fov/2)``, so one set of numbers frames both
    projections alike. ``target`` or ``distance`` left ``None`` are filled in
    by :meth:`auto_fit` (the renderer does that for every frame).
    Azimuth -90, elevation 0 looks along +y with +x to the right and +z up;
    elevation 90 looks down with +x right, +y up (for azimuth -90).
    """
    projection: str = "perspective"
    azimuth: float = -60.0
    elevation: float = 25.0
    distance: float | None = None
    fov: float = 30.0
    target: tuple[float, float, float] | None = None
    margin: float = 1.06

    def __post_init__(self):
        if self.projection not in ("perspective", "orthographic"):
            raise ValueError(f"camera projection {self.projection!r} is not 'perspective' or 'orthographic'")
        if not 0.0 < self.fov < 179.0:
            raise ValueError(f"camera fov {self.fov} must be in (0, 179) degrees")

    @property
    def orthographic(self) -> bool:
        return self.projection == "orthographic"

    def basis(self):
        """(right, up, back) unit vectors; the camera looks along -back."""
        phi = math.radians(self.azimuth)
        th = math.radians(self.elevation)
        back = np.array([math.cos(th) * math.cos(phi), math.cos(th) * math.sin(phi), math.sin(th)])
        right = np.array([-math.sin(phi), math.cos(phi), 0.0])
        up = np.cross(back, right)
        return right, up, back

    def eye(self) -> np.ndarray:
        if self.target is None or self.distance is None:
            raise ValueError("camera has no target/distance yet; call auto_fit first")
        return np.asarray(self.target, dtype=np.float64) + self.distance * self.basis()[2]

    def view_matrix(self) -> np.ndarray:
        """4x4 world -> camera matrix (x right, y up, z towards the viewer)."""
        right, up, back = self.basis()
        eye = self.eye()
        V = np.eye(4)
        V[0, :3], V[1, :3], V[2, :3] = right, up, back
        V[:3, 3] = -V[:3, :3] @ eye
        return V

    def half_height(self) -> float:
        return float(self.distance) * math.tan(math.radians(self.fov) / 2.0)

    def projection_matrix(self, aspect: float, near: float = 0.01, far: float = 1000.0) -> np.ndarray:
        """OpenGL-style 4x4 projection (camera -> clip) for width/height ``aspect``."""
        P = np.zeros((4, 4))
        if self.orthographic:
            hh = self.half_height()
            P[0, 0] = 1.0 / (hh * aspect)
            P[1, 1] = 1.0 / hh
            P[2, 2] = -2.0 / (far - near)
            P[2, 3] = -(far + near) / (far - near)
            P[3, 3] = 1.0
        else:
            f = 1.0 / math.tan(math.radians(self.fov) / 2.0)
            P[0, 0] = f / aspect
            P[1, 1] = f
            P[2, 2] = (far + near) / (near - far)
            P[2, 3] = 2.0 * far * near / (near - far)
            P[3, 2] = -1.0
        return P

    def screen_matrix(self, width: int, height: int):
        """(S, focal): rows of S map world (x, y, z, 1) to (px*w, py*w, depth, w) in pixels.

        Pixel (0, 0) is the top-left corner; ``depth`` is the distance along
        the view direction; ``w`` is 1 (orthographic) or the depth
        (perspective); ``focal`` is pixels per world unit at w = 1.
        """
        V = self.view_matrix()
        cx, cy = width / 2.0, height / 2.0
        S = np.zeros((4, 4))
        if self.orthographic:
            focal = (height / 2.0) / self.half_height()
            S[0] = focal * V[0]
            S[0, 3] += cx
            S[1] = -focal * V[1]
            S[1, 3] += cy
            S[2] = -V[2]
            S[3, 3] = 1.0
        else:
            focal = (height / 2.0) / math.tan(math.radians(self.fov) / 2.0)
            S[0] = focal * V[0] - cx * V[2]
            S[1] = -focal * V[1] - cy * V[2]
            S[2] = -V[2]
            S[3] = -V[2]
        return S, focal

    def auto_fit(self, points, aspect: float, pad: float = 0.0, force: bool = False) -> "Camera":
        """A copy with ``target``/``distance`` (those None, or all if ``force``) framing ``points``.

        The frame holds every point with ``pad`` world units to spare
        (the arrows' reach), times ``margin``.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(pts).all():
            pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.shape[0] == 0:
            pts = np.zeros((1, 3))
        right, up, back = self.basis()
        R = np.stack([right, up, back])
        c = np.ascontiguousarray(R @ pts.T)  # camera-axis coordinates, (3, N)
        fit_target = self.target is None or force
        fit_distance = self.distance is None or force
        if fit_target:
            mid = 0.5 * (c.min(axis=1) + c.max(axis=1))
        else:
            mid = R @ np.asarray(self.target, dtype=np.float64)
        t_half = math.tan(math.radians(self.fov) / 2.0)
        ty = t_half / self.margin
        tx = ty * aspect
        lo, hi = c.min(axis=1), c.max(axis=1)
        if self.orthographic:
            if fit_target:
                mid = 0.5 * (lo + hi)
            hh = max(float(np.max(np.abs(c[1] - mid[1]))) + pad,
                     (float(np.max(np.abs(c[0] - mid[0]))) + pad) / aspect, 1e-6) * self.margin
            distance = hh / t_half if fit_distance else float(self.distance)
        else:
            # the eye at camera-axis depth z_e sees a point (x, y, z) with
            # |x - m_x| + pad <= tx (z_e - z) (same for y): four linear bounds,
            # so the maxima below give the tight fit in closed form, and
            # m_x, m_y that make opposite bounds equal centre the picture
            z = c[2]
            xp = float(np.max(z + c[0] / tx)) + pad / tx
            xm = float(np.max(z - c[0] / tx)) + pad / tx
            yp = float(np.max(z + c[1] / ty)) + pad / ty
            ym = float(np.max(z - c[1] / ty)) + pad / ty
            if fit_target:
                mid = np.array([0.5 * tx * (xp - xm), 0.5 * ty * (yp - ym), 0.5 * (lo[2] + hi[2])])
            if fit_distance:
                z_eye = max(xp - mid[0] / tx, xm + mid[0] / tx, yp - mid[1] / ty, ym + mid[1] / ty,
                            hi[2] + 2.0 * pad + 1e-3)
                distance = max(z_eye - mid[2], 1e-3)
            else:
                distance = float(self.distance)
        target = tuple(float(t) for t in R.T @ mid) if fit_target else self.target
        return replace(self, target=target, distance=float(distance))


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


# --------------------------------------------------------------------------- renderer

def _box_edges(L, centre) -> np.ndarray:
    L = np.broadcast_to(np.asarray(L, dtype=np.float64), (3,))
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.float64)
    corners = (corners - 0.5) * L + centre
    edges = []
    for a in range(8):
        for b in range(a + 1, 8):
            if bin(a ^ b).count("1") == 1:
                edges.append((corners[a], corners[b]))
    return np.asarray(edges)


class Renderer:
    """Offscreen arrow renderer: one set of Taichi fields, reused for every frame.

    ``width`` x ``height`` output pixels; arrows ``arrow_length`` long (world
    units, centred on the agent), shaft ``arrow_width`` and head
    ``head_width`` wide, head ``head_fraction`` of the length;
    ``supersample`` k renders at k x size and box-filters down;
    ``legend``: colour-sphere inset (bottom right); ``box``: outline of the
    periodic cell around the cluster; ``axes``: x, y, z axes on the legend;
    ``depth_shading``: how much darker the farthest arrow is than the
    nearest; ``outline``: darkening of arrow silhouettes (0 = none);
    ``camera``: the default camera (its ``None`` target/distance are
    auto-fitted to every frame).

    ``key_bits`` (64 on CPU/CUDA, 32 elsewhere) and ``banded`` (True on
    CPU) choose the depth-key width and the rasterisation strategy; the
    defaults suit each device, other values are for tests.

    Taichi must already be initialised (``backend.init_taichi``). Each
    Renderer compiles its kernel once (Taichi specialises on the fields), so
    make one per picture size and reuse it.
    """

    def __init__(self, width: int = 1280, height: int = 720, *,
                 arrow_length: float = DEFAULT_ARROW_LENGTH, arrow_width: float | None = None,
                 head_width: float | None = None, head_fraction: float = 0.38,
                 supersample: int = 1, legend: bool = True, legend_size: int | None = None,
                 box: bool = False, axes: bool = True, background=(0.6, 0.6, 0.6),
                 depth_shading: float = 0.25, outline: float = 0.5, box_colour=(0.4, 0.4, 0.45),
                 saturation: float = DEFAULT_SATURATION, min_width_px: float = 1.2,
                 font_size: int | None = None, camera: Camera | None = None,
                 key_bits: int | None = None, banded: bool | None = None):
        import taichi as ti
        from . import backend
        from .kernels import raster

        if backend.current() is None:
            raise RuntimeError("Taichi is not initialised: call taichi_school.backend.init_taichi() "
                               "before creating a Renderer")
        width, height, supersample = int(width), int(height), int(supersample)
        if width < 16 or height < 16:
            raise ValueError(f"picture size {width}x{height} is too small (at least 16x16)")
        if not 1 <= supersample <= 4:
            raise ValueError(f"supersample = {supersample} must be 1..4")
        if not arrow_length > 0:
            raise ValueError("arrow_length must be positive")
        self.ti = ti
        self.raster = raster
        self.width, self.height, self.ss = width, height, supersample
        self.arrow_length = float(arrow_length)
        self.arrow_width = float(arrow_width) if arrow_width is not None else 0.11 * self.arrow_length
        self.head_width = float(head_width) if head_width is not None else 0.32 * self.arrow_length
        self.head_fraction = float(head_fraction)
        self.legend = bool(legend)
        self.legend_size = int(legend_size or max(56, round(0.24 * min(width, height))))
        self.box = bool(box)
        self.axes = bool(axes)
        self.background = tuple(float(c) for c in background)
        if len(self.background) != 3 or not all(0.0 <= c <= 1.0 for c in self.background):
            raise ValueError(f"background {background} must be 3 numbers in [0, 1]")
        bg8 = [min(max(int(c * 255.0 + 0.5), 0), 255) for c in self.background]
        self._bg_packed = bg8[0] | (bg8[1] << 8) | (bg8[2] << 16)
        self.depth_shading = float(depth_shading)
        self.box_colour = tuple(float(c) for c in box_colour)
        self.outline = float(outline)
        self.saturation = float(saturation)
        self.min_width_px = float(min_width_px)
        self.font_size = int(font_size or max(10, round(height / 40)))
        self.camera = camera or Camera()
        arch = ti.lang.impl.current_cfg().arch
        self.arch = arch
        # 64-bit atomics where every device has them (CPU, CUDA); 32-bit keys
        # (fewer depth bits for large N) elsewhere
        if key_bits is None:
            key_bits = 64 if arch in (ti.cpu, ti.cuda) else 32
        if key_bits not in (32, 64):
            raise ValueError(f"key_bits = {key_bits} must be 32 or 64")
        self.wide = key_bits == 64
        self.key_dtype = ti.i64 if self.wide else ti.i32

        Hs, Ws = height * supersample, width * supersample
        self._fb = ti.FieldsBuilder()
        self.key = ti.field(self.key_dtype)  # two halves, used by alternate frames
        self._fb.dense(ti.ijk, (2, Hs, Ws)).place(self.key)
        # CPUs: bin by row bands, plain stores; GPUs: atomic_min per fragment
        self.banded = (arch == ti.cpu) if banded is None else bool(banded)
        self.nbands = (Hs + raster.BAND - 1) // raster.BAND
        self.band_count = ti.field(ti.i32)
        self._fb.dense(ti.i, self.nbands).place(self.band_count)
        self._tree = self._fb.finalize()
        raster.clear_keys(self.key, self.wide)
        self._cur = 0
        self._pcol_tree = None
        self.capacity = 0
        self._legend_cache: dict = {}
        self._text_cache: dict = {}

    # ---------------------------------------------------------------- fields
    def _ensure_capacity(self, n: int) -> None:
        """Per-primitive scratch (packed colours) for at least n primitives."""
        if n <= self.capacity:
            return
        ti = self.ti
        cap = max(64, 1 << (int(n) - 1).bit_length())
        if self._pcol_tree is not None:
            self._pcol_tree.destroy()
        fb = ti.FieldsBuilder()
        self.pcol = ti.field(ti.i32)
        self.geo = ti.field(ti.f32)
        self.band_list = ti.field(ti.i32)
        fb.dense(ti.ij, (cap, 2)).place(self.pcol)
        fb.dense(ti.ij, (cap, 9)).place(self.geo)
        fb.dense(ti.ij, (self.nbands if self.banded else 1, cap)).place(self.band_list)
        self._pcol_tree = fb.finalize()
        self.capacity = cap

    def close(self) -> None:
        """Free the Taichi fields (the renderer cannot draw afterwards)."""
        for tree in (self._pcol_tree, self._tree):
            if tree is not None:
                tree.destroy()
        self._pcol_tree = self._tree = None
        self.capacity = 0

    # ---------------------------------------------------------------- frame
    def prepare(self, positions, velocities, L=None, camera: Camera | None = None):
        """(relative positions, fitted camera) for a state, as :meth:`render` uses them."""
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        finite = np.isfinite(pos).all(axis=1) if not np.isfinite(pos).all() else None
        if finite is None:
            rel = unwrap_cluster(pos, L) if len(pos) else pos
        else:  # agents with non-finite positions stay NaN (and are not drawn)
            rel = np.full_like(pos, np.nan)
            if finite.any():
                rel[finite] = unwrap_cluster(pos[finite], L)
        cam = camera or self.camera
        reach = 0.5 * self.arrow_length + 0.5 * max(self.head_width, self.arrow_width)
        cam = cam.auto_fit(rel, self.width / self.height, pad=reach)
        return rel, cam

    def render(self, positions, velocities, L=None, camera: Camera | None = None,
               label=None) -> np.ndarray:
        """Draw the state as an (height, width, 3) uint8 RGB image.

        ``positions`` (N, 3), wrapped into the periodic box of side ``L``
        (scalar, 3 sides or None) or unwrapped; ``velocities`` (N, 3);
        ``camera``: a :class:`Camera` (None: the renderer's default), its
        None target/distance fitted to the cluster; ``label``: a string or a
        dict of :func:`format_label` arguments (t, N_u, lam, zeta, N).
        """
        if self._tree is None:
            raise RuntimeError("renderer is closed")
        vel = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if pos.shape != vel.shape:
            raise ValueError(f"positions {pos.shape} and velocities {vel.shape} differ in shape")
        n = pos.shape[0]
        rel, cam = self.prepare(pos, vel, L, camera)
        if np.isfinite(rel).all():
            finite = slice(None)
        else:  # not drawn (NaN fails the kernel's depth test)
            finite = np.isfinite(rel).all(axis=1)
            rel = np.where(finite[:, None], rel, np.nan)
        ss = self.ss
        W, H = self.width, self.height
        S, focal = cam.screen_matrix(W * ss, H * ss)

        # line segments: the periodic cell around the cluster
        edges = np.zeros((0, 2, 3))
        if self.box and L is not None and np.all(np.isfinite(L)):
            edges = _box_edges(L, np.zeros(3))
        nseg = len(edges)
        prims = np.zeros((max(n + nseg, 1), 6), np.float32)
        prims[:n, :3] = rel
        prims[:n, 3:] = np.nan_to_num(vel, nan=0.0, posinf=0.0, neginf=0.0)
        prims[n:n + nseg] = edges.reshape(nseg, 6)

        # depth range of everything drawn -> quantisation of the depth key
        half_len = 0.5 * self.arrow_length
        centres = np.concatenate([rel[finite], edges.reshape(-1, 3)])
        depth = centres @ S[2, :3] + S[2, 3] if len(centres) else np.zeros(1)
        d0 = float(depth.min()) - half_len - 1e-6
        d1 = float(depth.max()) + half_len + 1e-6
        id_bits = max(1, int(max(n + nseg, 1)).bit_length())
        depth_bits = min(31, (62 if self.wide else 31) - id_bits)
        if depth_bits < 8:
            raise ValueError(f"too many agents ({n}) for the {64 if self.wide else 32}-bit depth key")
        qmax = (1 << depth_bits) - 2
        qscale = qmax / (d1 - d0)
        near = -3.0e38 if cam.orthographic else 1e-4 * cam.distance

        self._ensure_capacity(max(n + nseg, 1))
        groups = (W + 3) // 4
        words = np.empty((H, 3 * groups), np.int32)
        Sm = self.ti.Matrix(S.astype(np.float32).tolist(), dt=self.ti.f32)
        self.raster.render_frame(
            prims, n, nseg, self.pcol, self.geo, self.band_count, self.band_list,
            self.key, self._cur, words, W, Sm, focal,
            half_len, self.head_fraction, 0.5 * self.arrow_width, 0.5 * self.head_width,
            0.5 * self.min_width_px * ss, near, d0, qscale, qmax, id_bits,
            self.saturation, self.depth_shading, self.outline, ss,
            *self.box_colour, self._bg_packed, ss, self.wide, self.banded)
        self._cur = 1 - self._cur
        image = words.view(np.uint8).reshape(H, 4 * groups, 3)
        if 4 * groups != W:
            image = np.ascontiguousarray(image[:, :W])
        if self.legend or self.axes:
            self._draw_legend(image, cam)
        if label:
            if isinstance(label, dict):
                aliases = {"lambda": "lam", "lambda_": "lam", "time": "t", "Nu": "N_u"}
                text = format_label(**{aliases.get(k, k): v for k, v in label.items()})
            else:
                text = str(label)
            self._draw_text(image, text)
        return image

    def _draw_legend(self, image: np.ndarray, cam: Camera) -> None:
        size = self.legend_size
        key = (round(cam.azimuth, 3), round(cam.elevation, 3), size, self.legend, self.axes)
        patch = self._legend_cache.get(key)
        if patch is None:
            # without the legend the axes alone would lack orientation: draw both
            patch = _premultiply(*colour_sphere(size, cam, axes=self.axes or not self.legend,
                                                saturation=self.saturation))
            if len(self._legend_cache) > 64:
                self._legend_cache.clear()
            self._legend_cache[key] = patch
        m = max(4, self.height // 60)
        _blend(image, patch, self.width - size - m, self.height - size - m)

    def _draw_text(self, image: np.ndarray, text: str) -> None:
        key = (text, self.font_size)
        patch = self._text_cache.get(key)
        if patch is None:
            patch = _premultiply(*_text_patch(text, self.font_size))
            if len(self._text_cache) > 256:
                self._text_cache.clear()
            self._text_cache[key] = patch
        m = max(4, self.height // 60)
        _blend(image, patch, m, m)


# --------------------------------------------------------------------------- files

def write_png_atomic(path, image: np.ndarray, compress_level: int = 3) -> Path:
    """Write ``image`` (H, W, 3 or 4 uint8) as a PNG at ``path`` atomically.

    The PNG goes to a temporary file in the same folder, is flushed and
    fsync'ed, then replaces ``path`` (``os.replace``, then the folder is
    fsync'ed), so a reader sees the old picture or the new one, never half of
    one (:func:`taichi_school.atomic.atomic_write`). ``compress_level`` is
    zlib's 0..9: 1 is several times faster than the default 6 and the files
    are only somewhat larger (good for ``latest.png``, rewritten every frame).
    """
    from PIL import Image
    from .atomic import atomic_write
    path = Path(path)
    img = Image.fromarray(np.ascontiguousarray(np.asarray(image, dtype=np.uint8)))
    with atomic_write(path, "wb") as fh:
        img.save(fh, format="PNG", compress_level=int(compress_level))
    return path


def next_movie_path(path) -> Path:
    """``path`` if it does not exist, else the first free ``stem.partK.suffix`` (K = 2, 3, ...)."""
    path = Path(path)
    if not path.exists():
        return path
    k = 2
    while True:
        cand = path.with_name(f"{path.stem}.part{k}{path.suffix}")
        if not cand.exists():
            return cand
        k += 1


def _round16(n: int) -> int:
    return max(16, (int(n) + 15) // 16 * 16)


class MovieWriter:
    """H.264 (yuv420p) MP4 writer fed from a bounded queue by a background thread.

    ``append(frame)`` copies the frame into the queue and returns at once
    unless ``queue_size`` frames are already waiting (then it blocks, so
    memory stays bounded); a writer thread hands the frames to imageio's
    ffmpeg plugin. Frame dimensions are padded (edge pixels repeated) up to
    multiples of 16; ``size`` = (width, height) fixes them, else the first
    frame does. ``quality`` is imageio's 1..10 (10 best). ``close()``
    always finalises the file (also on errors, at exit, and when used as a
    context manager); an error of the writer thread is raised from the next
    ``append``/``close``. Any path works, e.g. ``movie.part2.mp4`` for the
    second part of a resumed run (see :func:`next_movie_path`).

    Sharing the CPU with a simulation: ffmpeg runs with ``threads`` encoder
    threads (default 1) and x264 ``preset`` (default "veryfast": a third of
    the CPU time of x264's default for files ~5 % larger), and the writer
    thread and its ffmpeg process run ``nice`` steps below the caller's
    priority (Linux, where niceness is per thread), so the encoder uses the
    gaps between the simulation's parallel loops instead of stretching them.
    ``None`` leaves ffmpeg's own choice.
    """

    def __init__(self, path, fps: float = 30.0, quality: float | None = 7.0,
                 size: tuple[int, int] | None = None, queue_size: int = 8,
                 codec: str = "libx264", preset: str | None = "veryfast",
                 threads: int | None = 1, nice: int | None = 10):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = float(fps)
        if quality is not None and not 1 <= float(quality) <= 10:
            raise ValueError(f"movie quality {quality} must be in 1..10")
        self.quality = None if quality is None else float(quality)
        self.codec = codec
        self.preset = preset
        self.threads = threads
        self.nice = nice
        self.size = None if size is None else (_round16(size[0]), _round16(size[1]))
        self.frames = 0  # frames accepted
        self.written = 0  # frames handed to ffmpeg
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_size)))
        self._error: BaseException | None = None
        self._closed = False
        self._abort = False
        self._lock = threading.Lock()
        self._writer = None
        self._thread = threading.Thread(target=self._run, name=f"movie:{self.path.name}", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    def _open(self):
        import imageio.v2 as imageio
        kwargs = dict(format="FFMPEG", mode="I", fps=self.fps, codec=self.codec,
                      pixelformat="yuv420p", macro_block_size=16, ffmpeg_log_level="error")
        if self.quality is not None:
            kwargs["quality"] = self.quality
        params = []
        if self.preset and "264" in self.codec:
            params += ["-preset", str(self.preset)]
        if self.threads:
            params += ["-threads", str(int(self.threads))]
        if params:
            kwargs["output_params"] = params
        return imageio.get_writer(str(self.path), **kwargs)

    def _lower_priority(self):
        """Nice this thread (and so the ffmpeg it starts) on Linux; elsewhere do nothing."""
        if not self.nice or not sys.platform.startswith("linux"):
            return
        try:
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid)
                                                     + int(self.nice)))
        except (AttributeError, OSError):
            pass

    def _run(self):
        self._lower_priority()
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            if self._error is not None or self._abort:
                continue  # drain
            try:
                if self._writer is None:
                    self._writer = self._open()
                self._writer.append_data(frame)
                self.written += 1
            except BaseException as exc:  # noqa: BLE001 - reported to the caller
                self._error = exc

    def _fit(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.dtype != np.uint8:
            raise ValueError(f"movie frames must be uint8, not {frame.dtype}")
        if frame.ndim == 2:
            frame = np.repeat(frame[..., None], 3, axis=2)
        frame = frame[..., :3]
        if self.size is None:
            self.size = (_round16(frame.shape[1]), _round16(frame.shape[0]))
        w, h = self.size
        frame = frame[:h, :w]
        ph, pw = h - frame.shape[0], w - frame.shape[1]
        if ph or pw:
            frame = np.pad(frame, ((0, ph), (0, pw), (0, 0)), mode="edge")
        return np.array(frame, dtype=np.uint8, order="C", copy=True)

    def append(self, frame: np.ndarray) -> None:
        """Queue one (H, W, 3) uint8 frame (blocks only while the queue is full)."""
        if self._closed:
            raise RuntimeError(f"movie {self.path} is closed")
        if self._error is not None:
            raise RuntimeError(f"writing movie {self.path} failed: {self._error}") from self._error
        self._queue.put(self._fit(frame))
        self.frames += 1

    write = append

    def close(self) -> None:
        """Finish the queued frames and finalise the MP4 (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            atexit.unregister(self.close)
        except Exception:  # noqa: BLE001
            pass
        try:
            try:
                self._queue.put(None)
                self._thread.join()
            except BaseException:
                # interrupted (Ctrl-C): drop the frames still queued, but let
                # the thread finish the one it is encoding before finalising
                self._abort = True
                self._thread.join()
                raise
        finally:
            if self._writer is not None:
                try:
                    self._writer.close()
                except BaseException as exc:  # noqa: BLE001
                    if self._error is None:
                        self._error = exc
        if self._error is not None:
            raise RuntimeError(f"writing movie {self.path} failed: {self._error}") from self._error

    def __enter__(self) -> "MovieWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # finalise the file, but let the original exception propagate
            self.close()
        except Exception as err:  # noqa: BLE001
            import warnings
            warnings.warn(f"closing movie {self.path}: {err}", RuntimeWarning, stacklevel=2)
