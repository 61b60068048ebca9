"""The offscreen arrow renderer: one state in, one RGB image out (:class:`Renderer`).

Headless: drawing is done by the Taichi kernels in
:mod:`taichi_school.kernels.raster` (no ti.ui / GGUI / display); text uses
Pillow's default font; movies use imageio with the imageio-ffmpeg plugin.

Taichi must be initialised by the caller through
:func:`taichi_school.engine.backend.init_taichi` before a :class:`Renderer` is made.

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
from ..errors import UsageError
from .annotate import (
    DEFAULT_SATURATION,
    blend_patch,
    colour_sphere,
    format_label,
    premultiply,
    text_patch,
)
from .camera import Camera

#: Supersampling of run pictures (2x2: smooth arrow edges; ~4 ms a frame for 300
#: agents at 640x360, ~24 ms for 3000 at 1280x720 on 2 cores).
SUPERSAMPLE = 2

#: Default arrow length: 2/3, one body length in simulation units.
DEFAULT_ARROW_LENGTH = 2.0 / 3.0
#: Label keys that :meth:`Renderer.render` accepts for :func:`format_label`'s arguments.
LABEL_ALIASES = {"lambda": "lam", "lambda_": "lam", "time": "t", "Nu": "N_u"}
#: Most patches a renderer keeps for the legend (by view) and for labels (by text).
LEGEND_CACHE_SIZE = 64
TEXT_CACHE_SIZE = 256


# --------------------------------------------------------------------------- renderer

def _box_edges(L, centre) -> np.ndarray:
    """The 12 edges, (12, 2, 3) endpoints, of the periodic box of sides ``L`` (a number or
    3 sides) centred on ``centre`` (3,)."""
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
    units, r_e, centred on the agent), shaft ``arrow_width`` and head
    ``head_width`` wide (default 0.11 and 0.32 of the length), head
    ``head_fraction`` of the length, at least ``min_width_px`` pixels wide;
    ``supersample`` k renders at k x size and box-filters down;
    ``legend``: colour-sphere inset (bottom right, ``legend_size`` pixels);
    ``box``: outline of the periodic cell around the cluster, in
    ``box_colour``; ``axes``: x, y, z axes on the legend (nothing is drawn
    there without ``legend``); ``background`` and ``box_colour``: RGB in
    [0, 1]; ``depth_shading``: how much darker the
    farthest arrow is than the nearest; ``outline``: darkening of arrow
    silhouettes (0 = none); ``saturation``: the colour sphere's chroma;
    ``font_size``: label pixels (default height / 40); ``camera``: the
    default camera (its ``None`` target/distance are auto-fitted to every
    frame).

    ``key_bits`` (64 on CPU/CUDA, 32 elsewhere) and ``strategy`` choose the
    depth-key width and the rasterisation strategy: ``"bands"`` (the CPU
    default: primitives binned by row bands, plain stores), ``"atomic"`` (the
    CUDA default: ``atomic_min`` per fragment) or ``"scan"`` (the default
    elsewhere, e.g. Vulkan: a thread per few rows scans every primitive, no
    atomics; lavapipe miscompiles atomics in divergent loops). ``banded``
    True/False is short for ``"bands"``/``"atomic"``. All give the same
    picture (32-bit keys but for rare depth ties); the defaults suit each
    device, other values are for tests.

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
                 key_bits: int | None = None, banded: bool | None = None,
                 strategy: str | None = None):
        import taichi as ti

        from ..engine import backend
        from ..kernels import raster

        if backend.current() is None:
            raise RuntimeError("Taichi is not initialised: call taichi_school.engine.backend.init_taichi() "
                               "before creating a Renderer")
        width, height, supersample = int(width), int(height), int(supersample)
        if width < 16 or height < 16:
            raise UsageError(f"picture size {width}x{height} is too small (at least 16x16)")
        if not 1 <= supersample <= 4:
            raise UsageError(f"supersample = {supersample} must be 1..4")
        if not arrow_length > 0:
            raise UsageError(f"arrow_length = {arrow_length} must be positive")
        self.ti = ti
        self.raster = raster
        self.width, self.height, self.supersample = width, height, supersample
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
            raise UsageError(f"background {background} must be 3 numbers in [0, 1]")
        background_bytes = [min(max(int(c * 255.0 + 0.5), 0), 255) for c in self.background]
        self._background_packed = (background_bytes[0] | (background_bytes[1] << 8)
                                   | (background_bytes[2] << 16))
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
            raise UsageError(f"key_bits = {key_bits} must be 32 or 64")
        self.wide = key_bits == 64
        self.key_dtype = ti.i64 if self.wide else ti.i32
        # CPUs: bin by row bands, plain stores; CUDA: atomic_min per fragment;
        # elsewhere (Vulkan, Metal, OpenGL) no atomics: threads own rows and scan
        if banded is not None:
            implied = "bands" if banded else "atomic"
            if strategy is not None and strategy != implied:
                raise UsageError(f"banded = {banded} contradicts strategy = {strategy!r}")
            strategy = implied
        if strategy is None:
            strategy = "bands" if arch == ti.cpu else "atomic" if arch == ti.cuda else "scan"
        strategies = {"atomic": raster.ATOMIC, "bands": raster.BANDS, "scan": raster.SCAN}
        if strategy not in strategies:
            raise UsageError(f"strategy = {strategy!r} must be one of {', '.join(strategies)}")
        self.strategy = strategy
        self._strategy_code = strategies[strategy]
        self.banded = strategy == "bands"

        sub_height, sub_width = height * supersample, width * supersample
        builder = ti.FieldsBuilder()
        self.key = ti.field(self.key_dtype)  # two halves, used by alternate frames
        builder.dense(ti.ijk, (2, sub_height, sub_width)).place(self.key)
        self.n_bands = (sub_height + raster.BAND - 1) // raster.BAND
        self.band_count = ti.field(ti.i32)
        builder.dense(ti.i, self.n_bands).place(self.band_count)
        self._tree = builder.finalize()
        raster.clear_keys(self.key, self.wide)
        self._key_half = 0  # the half of the key buffer the next frame draws into
        self._scratch_tree = None
        self.capacity = 0
        self._legend_cache: dict = {}
        self._text_cache: dict = {}

    # ---------------------------------------------------------------- fields
    def _ensure_capacity(self, n: int) -> None:
        """Per-primitive scratch (packed colours, projected geometry, band lists) for at
        least ``n`` primitives (a power of two, at least 64)."""
        if n <= self.capacity:
            return
        ti = self.ti
        capacity = max(64, 1 << (int(n) - 1).bit_length())
        if self._scratch_tree is not None:
            self._scratch_tree.destroy()
        builder = ti.FieldsBuilder()
        self.packed_colours = ti.field(ti.i32)
        self.geometry = ti.field(ti.f32)
        self.band_list = ti.field(ti.i32)
        builder.dense(ti.ij, (capacity, 2)).place(self.packed_colours)
        builder.dense(ti.ij, (capacity, 9)).place(self.geometry)
        # bands: the primitives of each band; scan: each primitive's rows [y0, y1)
        band_rows = self.n_bands if self.banded else 2 if self.strategy == "scan" else 1
        builder.dense(ti.ij, (band_rows, capacity)).place(self.band_list)
        self._scratch_tree = builder.finalize()
        self.capacity = capacity

    def close(self) -> None:
        """Free the Taichi fields (the renderer cannot draw afterwards)."""
        for tree in (self._scratch_tree, self._tree):
            if tree is not None:
                tree.destroy()
        self._scratch_tree = self._tree = None
        self.capacity = 0

    # ---------------------------------------------------------------- frame
    def prepare(self, positions, velocities, L=None, camera: Camera | None = None):
        """(relative positions, fitted camera) for a state, as :meth:`render` uses them.

        ``positions`` (N, 3) in the periodic box of side ``L`` (a number, 3
        sides or None) are made whole across the box and centred
        (:func:`~taichi_school.engine.geometry.unwrap_cluster`); agents with
        non-finite positions stay NaN. The camera (``camera`` or the
        renderer's) gets its None target/distance fitted to them, with room
        for the arrows. ``velocities`` is not used (the signature matches
        :meth:`render`).
        """
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        finite = np.isfinite(positions).all(axis=1) if not np.isfinite(positions).all() else None
        if finite is None:
            relative = unwrap_cluster(positions, L) if len(positions) else positions
        else:  # agents with non-finite positions stay NaN (and are not drawn)
            relative = np.full_like(positions, np.nan)
            if finite.any():
                relative[finite] = unwrap_cluster(positions[finite], L)
        camera = camera or self.camera
        reach = 0.5 * self.arrow_length + 0.5 * max(self.head_width, self.arrow_width)
        camera = camera.auto_fit(relative, self.width / self.height, pad=reach)
        return relative, camera

    def render(self, positions, velocities, L=None, camera: Camera | None = None,
               label=None) -> np.ndarray:
        """Draw the state as an (height, width, 3) uint8 RGB image.

        ``positions`` (N, 3), wrapped into the periodic box of side ``L``
        (scalar, 3 sides or None) or unwrapped; ``velocities`` (N, 3), which
        give each arrow's direction and colour; ``camera``: a :class:`Camera`
        (None: the renderer's default), its None target/distance fitted to
        the cluster; ``label``: a string or a dict of :func:`format_label`
        arguments (t, N_u, lam, zeta, N; also the keys of :data:`LABEL_ALIASES`).
        """
        if self._tree is None:
            raise RuntimeError("renderer is closed")
        velocities = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if positions.shape != velocities.shape:
            raise ValueError(f"positions {positions.shape} and velocities {velocities.shape} "
                             "differ in shape")
        n = positions.shape[0]
        relative, camera = self.prepare(positions, velocities, L, camera)
        if np.isfinite(relative).all():
            finite = slice(None)
        else:  # not drawn (NaN fails the kernel's depth test)
            finite = np.isfinite(relative).all(axis=1)
            relative = np.where(finite[:, None], relative, np.nan)
        supersample = self.supersample
        W, H = self.width, self.height
        S, focal = camera.screen_matrix(W * supersample, H * supersample)

        # line segments: the periodic cell around the cluster
        edges = np.zeros((0, 2, 3))
        if self.box and L is not None and np.all(np.isfinite(L)):
            edges = _box_edges(L, np.zeros(3))
        n_segments = len(edges)
        n_primitives = max(n + n_segments, 1)
        primitives = np.zeros((n_primitives, 6), np.float32)
        primitives[:n, :3] = relative
        primitives[:n, 3:] = np.nan_to_num(velocities, nan=0.0, posinf=0.0, neginf=0.0)
        primitives[n:n + n_segments] = edges.reshape(n_segments, 6)

        # depth range of everything drawn -> quantisation of the depth key
        half_length = 0.5 * self.arrow_length
        centres = np.concatenate([relative[finite], edges.reshape(-1, 3)])
        depth = centres @ S[2, :3] + S[2, 3] if len(centres) else np.zeros(1)
        depth_min = float(depth.min()) - half_length - 1e-6
        depth_max = float(depth.max()) + half_length + 1e-6
        id_bits = max(1, int(n_primitives).bit_length())
        depth_bits = min(31, (62 if self.wide else 31) - id_bits)
        if depth_bits < 8:
            raise ValueError(f"too many agents ({n}) for the {64 if self.wide else 32}-bit depth key")
        depth_levels = (1 << depth_bits) - 2  # the largest quantised depth
        depth_scale = depth_levels / (depth_max - depth_min)
        near = -3.0e38 if camera.orthographic else 1e-4 * camera.distance

        self._ensure_capacity(n_primitives)
        groups = (W + 3) // 4  # 4 RGB pixels in 3 int32 words
        words = np.empty((H, 3 * groups), np.int32)
        screen = self.ti.Matrix(S.astype(np.float32).tolist(), dt=self.ti.f32)
        self.raster.render_frame(
            primitives, n, n_segments, self.packed_colours, self.geometry, self.band_count,
            self.band_list, self.key, self._key_half, words, W, screen, focal,
            half_length, self.head_fraction, 0.5 * self.arrow_width, 0.5 * self.head_width,
            0.5 * self.min_width_px * supersample, near, depth_min, depth_scale, depth_levels,
            id_bits, self.saturation, self.depth_shading, self.outline, supersample,
            *self.box_colour, self._background_packed, supersample, self.wide,
            self._strategy_code)
        self._key_half = 1 - self._key_half
        image = words.view(np.uint8).reshape(H, 4 * groups, 3)
        if 4 * groups != W:
            image = np.ascontiguousarray(image[:, :W])
        if self.legend:
            self._draw_legend(image, camera)
        if label:
            if isinstance(label, dict):
                text = format_label(**{LABEL_ALIASES.get(k, k): v for k, v in label.items()})
            else:
                text = str(label)
            self._draw_text(image, text)
        return image

    # ---------------------------------------------------------------- overlays
    @staticmethod
    def _cached_patch(cache: dict, key, limit: int, make):
        """The premultiplied patch of ``key`` in ``cache``, made by ``make()`` when missing
        (the cache is emptied when it holds more than ``limit``)."""
        patch = cache.get(key)
        if patch is None:
            patch = premultiply(*make())
            if len(cache) > limit:
                cache.clear()
            cache[key] = patch
        return patch

    def _draw_legend(self, image: np.ndarray, camera: Camera) -> None:
        """The colour sphere seen from ``camera`` into the bottom right corner of ``image``."""
        size = self.legend_size
        key = (round(camera.azimuth, 3), round(camera.elevation, 3), size, self.axes)
        patch = self._cached_patch(
            self._legend_cache, key, LEGEND_CACHE_SIZE,
            lambda: colour_sphere(size, camera, axes=self.axes, saturation=self.saturation))
        margin = max(4, self.height // 60)
        blend_patch(image, patch, self.width - size - margin, self.height - size - margin)

    def _draw_text(self, image: np.ndarray, text: str) -> None:
        """``text`` on a plate into the top left corner of ``image``."""
        patch = self._cached_patch(self._text_cache, (text, self.font_size), TEXT_CACHE_SIZE,
                                   lambda: text_patch(text, self.font_size))
        margin = max(4, self.height // 60)
        blend_patch(image, patch, margin, margin)
