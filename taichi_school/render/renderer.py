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

from dataclasses import replace

import numpy as np

from ..engine.geometry import unwrap_cluster
from .annotate import blend_patch, colour_sphere, format_label, premultiply, text_patch
from .camera import Camera
from .settings import DEFAULT_ARROW_LENGTH, ArrowSettings, RenderSettings, merge_settings

__all__ = ["Renderer", "RenderSettings", "ArrowSettings", "DEFAULT_ARROW_LENGTH", "SUPERSAMPLE",
           "LABEL_ALIASES"]

#: Supersampling of run pictures (2x2: smooth arrow edges; ~4 ms a frame for 300
#: agents at 640x360, ~24 ms for 3000 at 1280x720 on 2 cores).
SUPERSAMPLE = 2

#: Label keys that :meth:`Renderer.render` accepts for :func:`format_label`'s arguments.
LABEL_ALIASES = {"lambda": "lam", "lambda_": "lam", "time": "t", "Nu": "N_u"}
#: Most patches a renderer keeps for the legend (by view) and for labels (by text).
LEGEND_CACHE_SIZE = 64
TEXT_CACHE_SIZE = 256


# --------------------------------------------------------------------------- helpers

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


def _pack_rgb(rgb) -> int:
    """RGB in [0, 1] as one int: bytes R | G << 8 | B << 16 (the kernel's background)."""
    r, g, b = (min(max(int(c * 255.0 + 0.5), 0), 255) for c in rgb)
    return r | (g << 8) | (b << 16)


def _state_arrays(positions, velocities) -> tuple[np.ndarray, np.ndarray]:
    """``positions`` and ``velocities`` as (N, 3) float64 arrays of the same shape."""
    velocities = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if positions.shape != velocities.shape:
        raise ValueError(f"positions {positions.shape} and velocities {velocities.shape} "
                         "differ in shape")
    return positions, velocities


def _primitives(relative: np.ndarray, velocities: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The kernel's (max(N + E, 1), 6) float32 primitives: N arrows (centre, velocity; a
    non-finite velocity draws as 0) then the E (E, 2, 3) line segments (two endpoints)."""
    n, n_segments = len(relative), len(edges)
    primitives = np.zeros((max(n + n_segments, 1), 6), np.float32)
    primitives[:n, :3] = relative
    primitives[:n, 3:] = np.nan_to_num(velocities, nan=0.0, posinf=0.0, neginf=0.0)
    primitives[n:n + n_segments] = edges.reshape(n_segments, 6)
    return primitives


def _require_taichi() -> None:
    """Raise RuntimeError unless Taichi is initialised (a renderer makes fields)."""
    from ..engine import backend

    if backend.current() is None:
        raise RuntimeError("Taichi is not initialised: call taichi_school.engine.backend.init_taichi() "
                           "before creating a Renderer")


class _Setting:
    """A :class:`Renderer` attribute that is one field of its frozen settings (``group``:
    the attribute holding them). Writing a writable one replaces the settings with that
    field changed (and checked), so the next frame uses it; the others size the Taichi
    fields or choose the kernel, so they are fixed when the renderer is made."""

    def __init__(self, group: str, writable: bool = True):
        self.group, self.writable = group, writable

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        return getattr(getattr(obj, self.group), self.name)

    def __set__(self, obj, value):
        if not self.writable:
            raise AttributeError(f"Renderer.{self.name} is fixed when the renderer is made")
        setattr(obj, self.group, replace(getattr(obj, self.group), **{self.name: value}))


# --------------------------------------------------------------------------- renderer

class Renderer:
    """Offscreen arrow renderer: one set of Taichi fields, reused for every frame.

    Parameters
    ----------
    width, height : int or None, optional
        Output pixels; None: ``settings``' (1280 x 720 by default).
    settings : RenderSettings or None, optional
        The picture's settings (size, supersampling, overlays, colours, camera,
        rasteriser); None: the defaults.
    arrows : ArrowSettings or None, optional
        The arrows' look (lengths in r_e, widths, shading); None: the defaults.
    banded : bool or None, optional
        Short for ``strategy="bands"`` (True) or ``"atomic"`` (False).
    **keywords
        Any field of :class:`RenderSettings` or :class:`ArrowSettings` (``supersample=2``,
        ``arrow_length=1.0``, ``box=True``, ...), replacing that field of ``settings`` or
        ``arrows``.

    Attributes
    ----------
    settings : RenderSettings
        The settings in use, every None filled in (``legend_size``, ``font_size``,
        ``camera``, ``key_bits`` and ``strategy`` for this device).
    arrows : ArrowSettings
        The arrow settings in use (``arrow_width`` and ``head_width`` filled in).

    Each field of both is also an attribute of the renderer (``r.box``,
    ``r.depth_shading``, ...). Those that change only how a frame looks can be set
    between frames; ``width``, ``height``, ``supersample``, ``key_bits`` and ``strategy``
    are fixed.

    Raises
    ------
    RuntimeError
        Taichi is not initialised.
    TypeError
        A keyword that names no setting.
    UsageError
        A bad setting (see :class:`RenderSettings` and :class:`ArrowSettings`).

    Notes
    -----
    Taichi must already be initialised (``backend.init_taichi``). Each Renderer compiles
    its kernel once (Taichi specialises on the fields), so make one per picture size and
    reuse it.
    """

    width = _Setting("settings", writable=False)
    height = _Setting("settings", writable=False)
    supersample = _Setting("settings", writable=False)
    key_bits = _Setting("settings", writable=False)
    strategy = _Setting("settings", writable=False)
    legend = _Setting("settings")
    legend_size = _Setting("settings")
    box = _Setting("settings")
    axes = _Setting("settings")
    background = _Setting("settings")
    box_colour = _Setting("settings")
    font_size = _Setting("settings")
    camera = _Setting("settings")
    arrow_length = _Setting("arrows")
    arrow_width = _Setting("arrows")
    head_width = _Setting("arrows")
    head_fraction = _Setting("arrows")
    min_width_px = _Setting("arrows")
    depth_shading = _Setting("arrows")
    outline = _Setting("arrows")
    saturation = _Setting("arrows")

    def __init__(self, width: int | None = None, height: int | None = None, *,
                 settings: RenderSettings | None = None, arrows: ArrowSettings | None = None,
                 banded: bool | None = None, **keywords):
        import taichi as ti

        from ..kernels import raster

        _require_taichi()
        size = {k: v for k, v in (("width", width), ("height", height)) if v is not None}
        settings, arrows = merge_settings(settings, arrows, {**keywords, **size}, banded)
        self.ti, self.raster = ti, raster
        self.arch = ti.lang.impl.current_cfg().arch
        self.settings = settings.resolved(*self._device_defaults())
        self.arrows = arrows.resolved()
        self._choose_kernel()
        self._allocate_keys()
        self._legend_cache: dict = {}
        self._text_cache: dict = {}

    def _device_defaults(self) -> tuple[int, str]:
        """(key bits, strategy) that suit this device."""
        ti, arch = self.ti, self.arch
        # 64-bit atomics where every device has them (CPU, CUDA); 32-bit keys
        # (fewer depth bits for large N) elsewhere
        key_bits = 64 if arch in (ti.cpu, ti.cuda) else 32
        # CPUs: bin by row bands, plain stores; CUDA: atomic_min per fragment;
        # elsewhere (Vulkan, Metal, OpenGL) no atomics: threads own rows and scan
        strategy = "bands" if arch == ti.cpu else "atomic" if arch == ti.cuda else "scan"
        return key_bits, strategy

    def _choose_kernel(self) -> None:
        """The kernel's switches from the settings: key width and dtype, strategy code."""
        self.wide = self.key_bits == 64
        self.key_dtype = self.ti.i64 if self.wide else self.ti.i32
        self._strategy_code = {"atomic": self.raster.ATOMIC, "bands": self.raster.BANDS,
                               "scan": self.raster.SCAN}[self.strategy]
        self.banded = self.strategy == "bands"

    def _allocate_keys(self) -> None:
        """The fields of the picture's size: the depth-key buffer, two (H*k, W*k) halves
        that alternate frames use, and the per-band primitive counts. The per-primitive
        scratch comes with the first frame (:meth:`_ensure_capacity`)."""
        ti = self.ti
        sub_height, sub_width = self.height * self.supersample, self.width * self.supersample
        builder = ti.FieldsBuilder()
        self.key = ti.field(self.key_dtype)
        builder.dense(ti.ijk, (2, sub_height, sub_width)).place(self.key)
        self.n_bands = (sub_height + self.raster.BAND - 1) // self.raster.BAND
        self.band_count = ti.field(ti.i32)
        builder.dense(ti.i, self.n_bands).place(self.band_count)
        self._tree = builder.finalize()
        self.raster.clear_keys(self.key, self.wide)
        self._key_half = 0  # the half of the key buffer the next frame draws into
        self._fields = None  # the kernel's Raster (fields and switches), made with the scratch
        self._scratch_tree = None
        self.capacity = 0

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
        self._fields = self.raster.Raster(
            key=self.key, colours=self.packed_colours, geometry=self.geometry,
            band_count=self.band_count, band_list=self.band_list, supersample=self.supersample,
            wide=self.wide, strategy=self._strategy_code)

    def close(self) -> None:
        """Free the Taichi fields (the renderer cannot draw afterwards)."""
        for tree in (self._scratch_tree, self._tree):
            if tree is not None:
                tree.destroy()
        self._scratch_tree = self._tree = None
        self._fields = None
        self.capacity = 0

    # ---------------------------------------------------------------- frame
    def prepare(self, positions, velocities, L=None, camera: Camera | None = None):
        """The state's positions relative to the cluster and the camera fitted to them, as
        :meth:`render` uses them.

        Parameters
        ----------
        positions : (N, 3) array_like
            Positions in r_e, in the periodic box of side ``L`` or unwrapped.
        velocities : (N, 3) array_like
            Not used (the signature matches :meth:`render`).
        L : float, (3,) array_like or None, optional
            The box side(s) in r_e; None: no periodic box.
        camera : Camera or None, optional
            None: the renderer's.

        Returns
        -------
        relative : (N, 3) ndarray of float64
            The positions made whole across the box and centred
            (:func:`~taichi_school.engine.geometry.unwrap_cluster`); agents with
            non-finite positions stay NaN.
        camera : Camera
            ``camera`` with its None target/distance fitted to ``relative``, with room for
            the arrows.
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
        """Draw a state.

        Parameters
        ----------
        positions : (N, 3) array_like
            Positions in r_e, wrapped into the periodic box of side ``L`` or unwrapped.
        velocities : (N, 3) array_like
            Each arrow's direction and colour.
        L : float, (3,) array_like or None, optional
            The box side(s) in r_e; None: no periodic box (and no cell outline).
        camera : Camera or None, optional
            None: the renderer's; its None target/distance are fitted to the cluster.
        label : str, dict or None, optional
            Text for the top left corner, or a dict of :func:`format_label` arguments
            (t, N_u, lam, zeta, N; also the keys of :data:`LABEL_ALIASES`).

        Returns
        -------
        (height, width, 3) ndarray of uint8
            The RGB image.

        Raises
        ------
        RuntimeError
            The renderer is closed.
        ValueError
            ``positions`` and ``velocities`` differ in shape, or too many agents for the
            depth key.
        """
        if self._tree is None:
            raise RuntimeError("renderer is closed")
        positions, velocities = _state_arrays(positions, velocities)
        relative, camera = self.prepare(positions, velocities, L, camera)
        if np.isfinite(relative).all():
            finite = slice(None)
        else:  # not drawn (NaN fails the kernel's depth test)
            finite = np.isfinite(relative).all(axis=1)
            relative = np.where(finite[:, None], relative, np.nan)
        edges = self._cell_edges(L)
        primitives = _primitives(relative, velocities, edges)
        centres = np.concatenate([relative[finite], edges.reshape(-1, 3)])
        frame = self._frame_view(camera, centres, len(relative), len(edges))
        image = self._rasterise(primitives, frame)
        self._overlay(image, camera, label)
        return image

    def _cell_edges(self, L) -> np.ndarray:
        """The (E, 2, 3) line segments drawn: the periodic cell around the cluster (E = 12)
        when ``box`` is on and ``L`` is finite, else none."""
        if self.box and L is not None and np.all(np.isfinite(L)):
            return _box_edges(L, np.zeros(3))
        return np.zeros((0, 2, 3))

    def _frame_view(self, camera: Camera, centres: np.ndarray, n_agents: int, n_segments: int):
        """The kernel's FrameView: ``camera``'s screen matrix at the subpixel size and the
        depth key's quantisation, fitted to the depths of ``centres`` (M, 3), the centres of
        everything drawn."""
        supersample = self.supersample
        S, focal = camera.screen_matrix(self.width * supersample, self.height * supersample)
        n_primitives = max(n_agents + n_segments, 1)
        half_length = 0.5 * self.arrow_length
        depth = centres @ S[2, :3] + S[2, 3] if len(centres) else np.zeros(1)
        depth_min = float(depth.min()) - half_length - 1e-6
        depth_max = float(depth.max()) + half_length + 1e-6
        # a key is (quantised depth, primitive id): the id takes the bits it needs
        id_bits = max(1, int(n_primitives).bit_length())
        depth_bits = min(31, (62 if self.wide else 31) - id_bits)
        if depth_bits < 8:
            raise ValueError(f"too many agents ({n_agents}) for the {64 if self.wide else 32}-bit depth key")
        depth_levels = (1 << depth_bits) - 2  # the largest quantised depth
        depth_scale = depth_levels / (depth_max - depth_min)
        near = -3.0e38 if camera.orthographic else 1e-4 * camera.distance
        return self.raster.FrameView(
            screen=self.ti.Matrix(S.astype(np.float32).tolist(), dt=self.ti.f32), focal=focal,
            near=near, depth_origin=depth_min, depth_scale=depth_scale, depth_levels=depth_levels,
            id_bits=id_bits, n_agents=n_agents, n_segments=n_segments, half=self._key_half,
            width=self.width)

    def _rasterise(self, primitives: np.ndarray, frame) -> np.ndarray:
        """Run the kernel on ``primitives`` (:func:`_primitives`) for ``frame``: the
        (height, width, 3) uint8 image, box-filtered down from the subpixels."""
        self._ensure_capacity(len(primitives))
        W, H = self.width, self.height
        groups = (W + 3) // 4  # 4 RGB pixels in 3 int32 words
        words = np.empty((H, 3 * groups), np.int32)
        self.raster.draw_frame(primitives, words, frame, self._arrow_style(), self._fields)
        self._key_half = 1 - self._key_half
        image = words.view(np.uint8).reshape(H, 4 * groups, 3)
        if 4 * groups != W:
            image = np.ascontiguousarray(image[:, :W])
        return image

    def _arrow_style(self):
        """How arrows look, from the renderer's settings as they are now (kernels/raster.py
        ArrowStyle; ``min_half_px`` and ``outline_px`` in subpixels)."""
        supersample = self.supersample
        return self.raster.ArrowStyle(
            half_length=0.5 * self.arrow_length, head_fraction=self.head_fraction,
            half_shaft=0.5 * self.arrow_width, half_head=0.5 * self.head_width,
            min_half_px=0.5 * self.min_width_px * supersample, saturation=self.saturation,
            shade=self.depth_shading, outline=self.outline, outline_px=supersample,
            segment_colour=self.box_colour, background=_pack_rgb(self.background))

    # ---------------------------------------------------------------- overlays
    def _overlay(self, image: np.ndarray, camera: Camera, label) -> None:
        """The legend (when on) and ``label`` (:meth:`render`'s) onto ``image``."""
        if self.legend:
            self._draw_legend(image, camera)
        if label:
            if isinstance(label, dict):
                text = format_label(**{LABEL_ALIASES.get(k, k): v for k, v in label.items()})
            else:
                text = str(label)
            self._draw_text(image, text)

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
