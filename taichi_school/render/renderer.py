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

import numpy as np

from ..engine.geometry import unwrap_cluster
from .annotate import (
    DEFAULT_SATURATION,
    _blend,
    _premultiply,
    _text_patch,
    colour_sphere,
    format_label,
)
from .camera import Camera

#: Default arrow length: 2/3, one body length in simulation units.
DEFAULT_ARROW_LENGTH = 2.0 / 3.0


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

        from ..engine import backend
        from ..kernels import raster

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
