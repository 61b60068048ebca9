"""Offscreen, depth-buffered arrow rasteriser (Taichi kernels, no display).

:func:`draw_frame` (the kernel :func:`render_frame`) draws one frame in three passes:

1. every primitive (an agent's arrow or a box edge) is projected and coloured
   (``raster_primitives.py``), and drawn at once (the ``ATOMIC`` strategy) or kept for
   the next pass;
2. (``BANDS``, ``SCAN``) threads that own rows of the picture draw the primitives that
   reach them (``raster_arrow.py``);
3. the depth keys are resolved into RGB bytes (``raster_resolve.py``).

The depth test is race-free and deterministic (``raster_keys.py``): the picture is the
same bytes for any thread count, device schedule or strategy. Kernels are pure: all
fields come in as arguments, nothing here allocates fields or calls ``ti.init``. All
arithmetic is explicit f32, whatever the default precision.

A frame's arguments come in four groups:

- ``raster`` (compile-time, a :class:`Raster`): the renderer's fields and switches;
- ``frame`` (a :class:`FrameView`): what changes from frame to frame (the camera, the
  depth range, the primitive counts, the key half);
- ``style`` (an :class:`ArrowStyle`): how arrows look (fixed for a renderer);
- ``prims`` and ``out``: the primitives in, the RGB bytes out (arrays).
"""
from typing import NamedTuple

import taichi as ti

from .raster_arrow import draw_arrow, row_range
from .raster_keys import ATOMIC, BANDS, SCAN, empty_key
from .raster_primitives import arrow_primitive, segment_primitive
from .raster_resolve import resolve_group

f32 = ti.f32

#: Rows (of subpixels) per band in the banded CPU rasteriser.
BAND = 32
#: Rows (of subpixels) each thread owns in the atomic-free ``SCAN`` strategy.
SCAN_BAND = 4
#: Iterations a parallel CPU loop should have: Taichi 1.7's CPU range-for
#: runs loops of fewer than ~1000 iterations on one thread.
CPU_ITERATIONS = 4096


class Raster(NamedTuple):
    """A renderer's fields and compile-time switches (a ``ti.template()`` argument).

    ``key``: (2, H ss, W ss) i64 (``wide``) or i32 depth keys, two halves used by alternate
    frames; ``colours``: (>= n + nseg, 2) i32, every primitive's packed (inner, silhouette)
    colours; ``geometry``: (>= n + nseg, 9) f32, every primitive's projected a (x, y,
    depth), c (x, y, depth), shaft half-width, head half-width, head length (``BANDS`` and
    ``SCAN``); ``band_count``: (n_bands,) i32 and ``band_list``: (n_bands, >= n + nseg) i32,
    the primitives of each band of :data:`BAND` rows (``BANDS``), or (2, >= n + nseg), each
    primitive's rows [y0, y1) (``SCAN``). ``supersample`` (ss): subpixels per pixel and
    axis; ``wide``: 64-bit keys; ``strategy``: ``ATOMIC``, ``BANDS`` or ``SCAN``
    (``raster_keys.py``).
    """
    key: object
    colours: object
    geometry: object
    band_count: object
    band_list: object
    supersample: int
    wide: bool
    strategy: int


class FrameView(NamedTuple):
    """What changes from frame to frame.

    ``screen`` (4 x 4 f32) maps world (x, y, z, 1) to (x w, y w, depth, w) in subpixels,
    ``focal``: subpixels per world unit at w = 1; primitives nearer than ``near`` are not
    drawn; a depth d is quantised as ``clamp((d - depth_origin) * depth_scale, 0,
    depth_levels)`` and packed above ``id_bits`` bits of primitive id; ``n_agents`` arrows
    then ``n_segments`` segments; ``half``: the key half drawn into (empty on entry; the
    other is cleared for the next frame); ``width``: W, in pixels. Inside the kernel each
    field is the kernel argument of that name.
    """
    screen: object
    focal: float
    near: float
    depth_origin: float
    depth_scale: float
    depth_levels: int
    id_bits: int
    n_agents: int
    n_segments: int
    half: int
    width: int


class ArrowStyle(NamedTuple):
    """How arrows look, world lengths in r_e.

    ``half_length``: half the arrow length (arrows are centred on the agent);
    ``head_fraction`` of the length; ``half_shaft`` and ``half_head``: half-widths, at
    least ``min_half_px`` subpixels; ``saturation`` of the colour sphere; ``shade``: how
    much darker the farthest primitive is; ``outline``: darkening of silhouettes,
    ``outline_px`` subpixels wide; ``segment_colour``: RGB in [0, 1] (3 floats; a vec3 in
    the kernel); ``background``: packed r | g<<8 | b<<16. Inside the kernel each field is
    the kernel argument of that name.
    """
    half_length: float
    head_fraction: float
    half_shaft: float
    half_head: float
    min_half_px: float
    saturation: float
    shade: float
    outline: float
    outline_px: int
    segment_colour: object
    background: int


def draw_frame(prims, out, frame: FrameView, style: ArrowStyle, raster: Raster) -> None:
    """Draw and resolve one frame (see the module): the kernel :func:`render_frame` with
    ``frame``'s and ``style``'s fields as its arguments, in its order.

    Parameters
    ----------
    prims : numpy.ndarray
        (n_agents + n_segments, 6) float32: an agent's position (camera-frame world
        coordinates, unwrapped) and velocity, then each segment's two end points.
    out : numpy.ndarray
        (H, 3 ceil(W/4)) int32, receiving the RGB bytes of each row (4 pixels in 3 words).
    frame, style, raster
        See :class:`FrameView`, :class:`ArrowStyle`, :class:`Raster`.
    """
    red, green, blue = style.segment_colour
    render_frame(prims, frame.n_agents, frame.n_segments, frame.half, out, frame.width, frame.screen,
                 frame.focal, style.half_length, style.head_fraction, style.half_shaft, style.half_head,
                 style.min_half_px, frame.near, frame.depth_origin, frame.depth_scale, frame.depth_levels,
                 frame.id_bits, style.saturation, style.shade, style.outline, style.outline_px, red, green,
                 blue, style.background, raster)


@ti.kernel
def clear_keys(key: ti.template(), wide: ti.template()):
    """Fill both halves of the key buffer with the empty key."""
    for I in ti.grouped(key):
        key[I] = empty_key(wide)


@ti.kernel
def render_frame(prims: ti.types.ndarray(dtype=f32, ndim=2), n_agents: ti.i32, n_segments: ti.i32,
                 half: ti.i32, out: ti.types.ndarray(dtype=ti.i32, ndim=2), width: ti.i32,
                 screen: ti.types.matrix(4, 4, f32), focal: f32, half_length: f32, head_fraction: f32,
                 half_shaft: f32, half_head: f32, min_half_px: f32, near: f32, depth_origin: f32,
                 depth_scale: f32, depth_levels: ti.i32, id_bits: ti.i32, saturation: f32, shade: f32,
                 outline: f32, outline_px: ti.i32, segment_r: f32, segment_g: f32, segment_b: f32,
                 background: ti.i32, raster: ti.template()):
    """The kernel of :func:`draw_frame`, which gives its arguments (see there).

    The scalars are plain kernel arguments, grouped into a :class:`FrameView` and an
    :class:`ArrowStyle` at compile time: as fields of a struct or argument pack they
    compiled to other fast-math roundings of the projection, and pictures changed in a
    few pixels.
    """
    frame = ti.static(FrameView(screen=screen, focal=focal, near=near, depth_origin=depth_origin,
                                depth_scale=depth_scale, depth_levels=depth_levels, id_bits=id_bits,
                                n_agents=n_agents, n_segments=n_segments, half=half, width=width))
    style = ti.static(ArrowStyle(half_length=half_length, head_fraction=head_fraction, half_shaft=half_shaft,
                                 half_head=half_head, min_half_px=min_half_px, saturation=saturation,
                                 shade=shade, outline=outline, outline_px=outline_px,
                                 segment_colour=ti.Vector([segment_r, segment_g, segment_b]),
                                 background=background))
    if ti.static(raster.strategy == BANDS):
        for b in range(raster.band_count.shape[0]):
            raster.band_count[b] = 0
    for i in range(frame.n_agents + frame.n_segments):
        primitive_pass(prims, i, frame, style, raster)
    if ti.static(raster.strategy == SCAN):
        # one thread per SCAN_BAND rows: it owns them, so plain stores suffice
        for b in range((raster.key.shape[1] + SCAN_BAND - 1) // SCAN_BAND):
            draw_scan_band(b, frame, style, raster)
    if ti.static(raster.strategy == BANDS):
        # one thread per row band: it owns those rows, so plain stores suffice. Taichi's
        # CPU range-for hands out blocks of many consecutive iterations, so the few bands
        # are spread over CPU_ITERATIONS iterations (the others idle) to give every thread
        # a share.
        nb = raster.band_count.shape[0]
        spread = (CPU_ITERATIONS + nb - 1) // nb
        for it in range(nb * spread):
            if it % spread == 0:
                draw_row_band(it // spread, frame, style, raster)
    resolve_frame(out, frame, style, raster)


@ti.func
def primitive_pass(prims: ti.template(), i: ti.i32, frame: ti.template(), style: ti.template(),
                   raster: ti.template()):
    """Primitive i's colours into ``raster.colours``; if it lies beyond ``frame.near``, draw
    it (``ATOMIC``) or keep its geometry and rows for the row pass (``BANDS``, ``SCAN``)."""
    H = raster.key.shape[1]
    pa = ti.Vector([prims[i, 0], prims[i, 1], prims[i, 2]])
    pb = ti.Vector([prims[i, 3], prims[i, 4], prims[i, 5]])
    a = ti.Vector([f32(0.0), f32(0.0), f32(0.0), f32(0.0)])
    c = ti.Vector([f32(0.0), f32(0.0), f32(0.0), f32(0.0)])
    shape = ti.Vector([f32(0.0), f32(0.0), f32(0.0), f32(0.0)])
    colours = ti.Vector([0, 0])
    if i < frame.n_agents:
        a, c, shape, colours = arrow_primitive(pa, pb, frame, style, raster.supersample)
    else:
        a, c, shape, colours = segment_primitive(pa, pb, frame, style)
    raster.colours[i, 0] = colours[0]
    raster.colours[i, 1] = colours[1]
    if ti.static(raster.strategy == SCAN):  # no rows: not drawn
        raster.band_list[0, i] = 0
        raster.band_list[1, i] = 0
    if a[2] > frame.near and c[2] > frame.near:
        if ti.static(raster.strategy != ATOMIC):
            keep_primitive(i, a, c, shape, H, raster)
        else:
            rows = ti.Vector([0, H])
            if i < frame.n_agents:
                draw_arrow(raster, frame, a, c, shape, i, rows, True)
            else:
                draw_arrow(raster, frame, a, c, shape, i, rows, False)


@ti.func
def keep_primitive(i: ti.i32, a, c, shape, H: ti.i32, raster: ti.template()):
    """Primitive i's geometry into ``raster.geometry``, and its rows into ``band_list``
    (``SCAN``: [y0, y1); ``BANDS``: i appended to every band it reaches)."""
    for t in ti.static(range(3)):
        raster.geometry[i, t] = a[t]
        raster.geometry[i, 3 + t] = c[t]
    raster.geometry[i, 6] = shape[0]
    raster.geometry[i, 7] = shape[1]
    raster.geometry[i, 8] = shape[3]
    y0, y1 = row_range(a, c, ti.max(shape[0], shape[1]) + f32(1.0), H)
    if ti.static(raster.strategy == SCAN):
        raster.band_list[0, i] = y0
        raster.band_list[1, i] = y1
    else:
        if y1 > y0:
            for b in range(y0 // BAND, (y1 - 1) // BAND + 1):
                slot = ti.atomic_add(raster.band_count[b], 1)
                raster.band_list[b, slot] = i


@ti.func
def draw_kept(i: ti.i32, rows, frame: ti.template(), style: ti.template(), raster: ti.template()):
    """Draw primitive i from its kept geometry, only its rows [rows[0], rows[1])."""
    a = ti.Vector([raster.geometry[i, 0], raster.geometry[i, 1], raster.geometry[i, 2], f32(0.0)])
    c = ti.Vector([raster.geometry[i, 3], raster.geometry[i, 4], raster.geometry[i, 5], f32(0.0)])
    shaft = raster.geometry[i, 6]
    if i < frame.n_agents:
        shape = ti.Vector([shaft, raster.geometry[i, 7], style.head_fraction, raster.geometry[i, 8]])
        draw_arrow(raster, frame, a, c, shape, i, rows, True)
    else:
        draw_arrow(raster, frame, a, c, ti.Vector([shaft, f32(0.0), f32(0.0), f32(0.0)]), i, rows, False)


@ti.func
def draw_scan_band(b: ti.i32, frame: ti.template(), style: ti.template(), raster: ti.template()):
    """(``SCAN``) Rows b SCAN_BAND .. (b + 1) SCAN_BAND - 1: every primitive that reaches them."""
    ylo = b * SCAN_BAND
    yhi = ti.min(ylo + SCAN_BAND, raster.key.shape[1])
    for i in range(frame.n_agents + frame.n_segments):
        if raster.band_list[0, i] < yhi and raster.band_list[1, i] > ylo:
            draw_kept(i, ti.Vector([ylo, yhi]), frame, style, raster)


@ti.func
def draw_row_band(b: ti.i32, frame: ti.template(), style: ti.template(), raster: ti.template()):
    """(``BANDS``) Rows b BAND .. (b + 1) BAND - 1: the primitives binned into band b."""
    ylo = b * BAND
    yhi = ti.min(ylo + BAND, raster.key.shape[1])
    for j in range(raster.band_count[b]):
        draw_kept(raster.band_list[b, j], ti.Vector([ylo, yhi]), frame, style, raster)


@ti.func
def resolve_frame(out: ti.template(), frame: ti.template(), style: ti.template(), raster: ti.template()):
    """Resolve key half ``frame.half`` into ``out`` (4 pixels -> 3 words) and clear the
    other half. Must be called at kernel top level (its loop is parallel)."""
    groups = (frame.width + 3) // 4
    if ti.static(raster.strategy == BANDS):
        # CPU: rows cut into `parts` runs, serial along each (no index division per
        # pixel), enough runs for every thread to get a share
        rows = raster.key.shape[1] // raster.supersample
        parts = ti.min((CPU_ITERATIONS + rows - 1) // rows, groups)
        per = (groups + parts - 1) // parts
        for it in range(rows * parts):
            y = it // parts
            g0 = (it % parts) * per
            for gi in range(g0, ti.min(g0 + per, groups)):
                resolve_group(raster, frame, style, out, y, gi)
    else:
        for y, gi in ti.ndrange(raster.key.shape[1] // raster.supersample, groups):
            resolve_group(raster, frame, style, out, y, gi)
