"""The resolve pass of the arrow rasteriser: depth keys to RGB bytes (Taichi functions).

Each (sub)pixel takes one of its winning primitive's two packed colours (``colours[pid]``:
inner, silhouette): the silhouette colour where a neighbour ``style.outline_px``
subpixels away belongs to another primitive that lies behind it, or to the background
(the image border is no edge). ``ss x ss`` subpixels are box-filtered into a pixel, and 4
pixels are written as 3 int32 words of ``out`` (viewed as uint8, the (H, W, 3) image), so
no 8-bit storage is needed on any device. Reading key half ``frame.half`` clears the other
half, which the next frame draws into.

``raster`` is the renderer's ``Raster`` (fields and compile-time switches), ``frame`` and
``style`` the kernel's ``FrameView`` and ``ArrowStyle`` (``raster.py``).
"""
import taichi as ti

from .raster_keys import empty_key


@ti.func
def subpixel_colour(raster: ti.template(), frame: ti.template(), style: ti.template(), ky: ti.i32, kx: ti.i32, k):
    """Packed colour of the covered key pixel (ky, kx) whose key is k (see the module)."""
    mask = (1 << frame.id_bits) - 1
    outline_px = style.outline_px
    half = frame.half
    pid = ti.cast(k & mask, ti.i32)
    res = raster.colours[pid, 0]
    edge_col = raster.colours[pid, 1]
    if edge_col != res:
        KH = raster.key.shape[1]
        KW = raster.key.shape[2]
        kl = raster.key[half, ky, ti.max(kx - outline_px, 0)]
        kr = raster.key[half, ky, ti.min(kx + outline_px, KW - 1)]
        ku = raster.key[half, ti.max(ky - outline_px, 0), kx]
        kd = raster.key[half, ti.min(ky + outline_px, KH - 1), kx]
        me = k & mask
        # branch-free: bitwise & | on the comparison results
        edge = (((kl > k) & ((kl & mask) != me)) | ((kr > k) & ((kr & mask) != me))
                | ((ku > k) & ((ku & mask) != me)) | ((kd > k) & ((kd & mask) != me)))
        if edge:
            res = edge_col
    return res


@ti.func
def resolve_pixel(raster: ti.template(), frame: ti.template(), style: ti.template(), y: ti.i32, x: ti.i32):
    """Packed ``r | g<<8 | b<<16`` of output pixel (y, x) from its ss x ss keys (each
    subpixel's colour, the background where empty, averaged with rounding)."""
    ss = ti.static(raster.supersample)
    empty = empty_key(raster.wide)
    half = frame.half
    nxt = 1 - half
    res = style.background
    if ti.static(ss == 1):
        k = raster.key[half, y, x]
        raster.key[nxt, y, x] = empty
        if k != empty:
            res = subpixel_colour(raster, frame, style, y, x, k)
    else:
        r = 0
        g = 0
        b = 0
        covered = 0
        for sy, sx in ti.static(ti.ndrange(ss, ss)):
            ky = y * ss + sy
            kx = x * ss + sx
            k = raster.key[half, ky, kx]
            raster.key[nxt, ky, kx] = empty
            c = style.background
            if k != empty:
                covered += 1
                c = subpixel_colour(raster, frame, style, ky, kx, k)
            r += c & 0xFF
            g += (c >> 8) & 0xFF
            b += (c >> 16) & 0xFF
        if covered > 0:
            half_count = ss * ss // 2
            res = ((r + half_count) // (ss * ss)) | (((g + half_count) // (ss * ss)) << 8) \
                | (((b + half_count) // (ss * ss)) << 16)
    return res


@ti.func
def resolve_group(raster: ti.template(), frame: ti.template(), style: ti.template(), out: ti.template(), y: ti.i32, gi: ti.i32):
    """Resolve output pixels 4 gi .. 4 gi + 3 of row y (the last repeated past the width)
    into the 3 words ``out[y, 3 gi .. 3 gi + 2]``."""
    width = frame.width
    x = 4 * gi
    c0 = resolve_pixel(raster, frame, style, y, x)
    c1 = resolve_pixel(raster, frame, style, y, ti.min(x + 1, width - 1))
    c2 = resolve_pixel(raster, frame, style, y, ti.min(x + 2, width - 1))
    c3 = resolve_pixel(raster, frame, style, y, ti.min(x + 3, width - 1))
    # little-endian bytes r0 g0 b0 r1 | g1 b1 r2 g2 | b2 r3 g3 b3
    out[y, 3 * gi] = c0 | (c1 << 24)
    out[y, 3 * gi + 1] = ((c1 >> 8) & 0xFFFF) | (c2 << 16)
    out[y, 3 * gi + 2] = ((c2 >> 16) & 0xFF) | (c3 << 8)
