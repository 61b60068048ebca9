"""Offscreen, depth-buffered arrow rasteriser (Taichi kernels, no display).

Each agent is drawn as a 3D arrow projected to the screen: a thick shaft (a
capsule around the projected segment tail -> head base) and a head (the
triangle head base -> tip, united with the ellipse that a cone's base disc
projects to, so an arrow seen end-on still shows as a disc). Depth is
interpolated per pixel along the arrow.

Race-free, deterministic depth test: every covered (sub)pixel receives
``atomic_min(key, (quantised depth << id_bits) | primitive id)`` on an integer
field. The minimum of a set does not depend on the order of the updates, so
the key buffer, and the colours resolved from it in a second pass, are the
same bytes for any thread count or device schedule; equal depths are broken
by the lower primitive id. Primitives ``0 .. n-1`` are agents (coloured by
heading), ``n .. n+nseg-1`` are line segments (box outline) with their own
colour.

The resolve pass colours each pixel from its winning key: the primitive's
colour, darkened with depth ("farther = darker") and along silhouettes (a
pixel whose neighbour belongs to another primitive that lies behind it, or to
the background, is an outline pixel). With supersampling the key buffer is
``k`` times larger in each direction and the resolve box-filters ``k x k``
subpixels into one output pixel and writes the RGB bytes straight into an
int32 array argument (4 pixels in 3 words; viewed as uint8 that is the
(H, W, 3) image), so no 8-bit storage is needed on any device.

Kernels are pure: all fields come in as ``ti.template()`` arguments, nothing
here allocates fields or calls ``ti.init``. All arithmetic is explicit f32,
whatever the default precision.
"""

import taichi as ti

f32 = ti.f32

#: Empty-pixel keys (the largest value of the key type).
EMPTY_I64 = (1 << 63) - 1
EMPTY_I32 = (1 << 31) - 1


@ti.func
def _hsl_channel(n: f32, h12: f32, lum: f32, a: f32) -> f32:
    k = (n + h12) % f32(12.0)
    return lum - a * ti.max(f32(-1.0), ti.min(ti.min(k - f32(3.0), f32(9.0) - k), f32(1.0)))


@ti.func
def heading_colour(v, saturation: f32):
    """RGB in [0, 1] of the heading v/|v| on the colour sphere.

    Hue from the horizontal direction atan2(v_y, v_x) (+x red, +y
    yellow-green, -x cyan, -y violet), lightness (1 + v_z)/2 (up white, down
    black) with HSL chroma that vanishes at the poles, so the map is
    continuous on the whole sphere. Zero velocity gives mid grey.
    Same formula as :func:`taichi_school.render.heading_colour`.
    """
    vx = ti.cast(v[0], f32)
    vy = ti.cast(v[1], f32)
    vz = ti.cast(v[2], f32)
    norm = ti.sqrt(vx * vx + vy * vy + vz * vz)
    rgb = ti.Vector([f32(0.5), f32(0.5), f32(0.5)])
    if norm > f32(1e-30):
        uz = ti.min(ti.max(vz / norm, f32(-1.0)), f32(1.0))
        hue = ti.atan2(vy, vx)  # (-pi, pi]
        h12 = hue * f32(6.0 / 3.141592653589793)  # hue in units of 30 degrees
        h12 = h12 - f32(12.0) * ti.floor(h12 / f32(12.0))
        lum = f32(0.5) * (f32(1.0) + uz)
        a = saturation * ti.min(lum, f32(1.0) - lum)
        rgb = ti.Vector([_hsl_channel(f32(0.0), h12, lum, a),
                         _hsl_channel(f32(8.0), h12, lum, a),
                         _hsl_channel(f32(4.0), h12, lum, a)])
    return rgb


@ti.func
def _empty_key(wide: ti.template()):
    if ti.static(wide):
        return ti.i64(EMPTY_I64)
    else:
        return ti.i32(EMPTY_I32)


@ti.func
def _project(S: ti.template(), p):
    """Screen (x, y) in subpixels, view depth and the world-to-pixel scale at p."""
    px = ti.cast(p[0], f32)
    py = ti.cast(p[1], f32)
    pz = ti.cast(p[2], f32)
    hx = S[None][0, 0] * px + S[None][0, 1] * py + S[None][0, 2] * pz + S[None][0, 3]
    hy = S[None][1, 0] * px + S[None][1, 1] * py + S[None][1, 2] * pz + S[None][1, 3]
    hz = S[None][2, 0] * px + S[None][2, 1] * py + S[None][2, 2] * pz + S[None][2, 3]
    hw = S[None][3, 0] * px + S[None][3, 1] * py + S[None][3, 2] * pz + S[None][3, 3]
    inv = f32(1.0) / ti.max(hw, f32(1e-12))
    return ti.Vector([hx * inv, hy * inv, hz, inv])


@ti.func
def _store(key: ti.template(), x: ti.i32, y: ti.i32, depth: f32, pid: ti.i32,
           d0: f32, qscale: f32, qmax: ti.i32, id_bits: ti.i32, wide: ti.template()):
    qf = ti.min(ti.max((depth - d0) * qscale, f32(0.0)), ti.cast(qmax, f32))
    q = ti.min(ti.cast(qf, ti.i32), qmax)
    if ti.static(wide):
        k = (ti.cast(q, ti.i64) << ti.cast(id_bits, ti.i64)) | ti.cast(pid, ti.i64)
        if k < key[y, x]:  # a plain load first: occluded fragments skip the atomic
            ti.atomic_min(key[y, x], k)
    else:
        k = (q << id_bits) | pid
        if k < key[y, x]:
            ti.atomic_min(key[y, x], k)


BIG = 3.0e38


@ti.func
def _edge(py: f32, x0: f32, y0: f32, x1: f32, y1: f32, lo: f32, hi: f32):
    """Extend [lo, hi] by where the row y = py crosses the edge (x0, y0)-(x1, y1)."""
    nlo = lo
    nhi = hi
    if py >= ti.min(y0, y1) and py <= ti.max(y0, y1):
        if ti.abs(y1 - y0) > f32(1e-12):
            x = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
            nlo = ti.min(nlo, x)
            nhi = ti.max(nhi, x)
        else:
            nlo = ti.min(nlo, ti.min(x0, x1))
            nhi = ti.max(nhi, ti.max(x0, x1))
    return nlo, nhi


@ti.func
def _disc(py: f32, cx: f32, cy: f32, r: f32, lo: f32, hi: f32):
    """Extend [lo, hi] by the row y = py through the disc of radius r at (cx, cy)."""
    nlo = lo
    nhi = hi
    dy = py - cy
    h2 = r * r - dy * dy
    if h2 >= f32(0.0):
        h = ti.sqrt(h2)
        nlo = ti.min(nlo, cx - h)
        nhi = ti.max(nhi, cx + h)
    return nlo, nhi


@ti.func
def _ellipse(py: f32, cx: f32, cy: f32, ex: f32, ey: f32, A: f32, B: f32):
    """Row y = py through the ellipse at (cx, cy), semi-axis A along (ex, ey), B across."""
    lo = f32(BIG)
    hi = f32(-BIG)
    ry = py - cy
    ia = f32(1.0) / (A * A)
    ib = f32(1.0) / (B * B)
    qa = ex * ex * ia + ey * ey * ib
    qb = f32(2.0) * ry * ex * ey * (ia - ib)
    qc = ry * ry * (ey * ey * ia + ex * ex * ib) - f32(1.0)
    disc = qb * qb - f32(4.0) * qa * qc
    if disc >= f32(0.0):
        sq = ti.sqrt(disc)
        lo = cx + (-qb - sq) / (f32(2.0) * qa)
        hi = cx + (-qb + sq) / (f32(2.0) * qa)
    return lo, hi


@ti.func
def _pixels(lo: f32, hi: f32, fw: f32):
    """Columns [xs, xe) whose pixel centres x + 0.5 lie in [lo, hi], clipped to [0, W)."""
    xs = ti.cast(ti.min(ti.max(ti.ceil(lo - f32(0.5)), f32(0.0)), fw), ti.i32)
    xe = ti.cast(ti.min(ti.max(ti.floor(hi - f32(0.5)) + f32(1.0), f32(0.0)), fw), ti.i32)
    return xs, ti.max(xe, xs)


@ti.func
def _draw_arrow(key: ti.template(), a, c, hw_shaft: f32, hw_head: f32, head_frac: f32,
                head_len_px: f32, pid: ti.i32, d0: f32, qscale: f32, qmax: ti.i32,
                id_bits: ti.i32, wide: ti.template(), head: ti.template()):
    """Rasterise one arrow from tail ``a`` to tip ``c`` (projected: x, y, depth, 1/w).

    Row by row: the exact x-intervals of the shaft capsule, the head
    triangle and the head's base ellipse are computed analytically (merged
    where they overlap) and only covered pixels are visited.
    ``head = False`` draws only the shaft (a thick line segment).
    """
    W = key.shape[1]
    H = key.shape[0]
    fw = ti.cast(W, f32)
    dx = c[0] - a[0]
    dy = c[1] - a[1]
    sc = ti.sqrt(dx * dx + dy * dy)  # screen length of the arrow
    ex = f32(1.0)
    ey = f32(0.0)
    inv_sc = f32(0.0)
    if sc > f32(1e-6):
        inv_sc = f32(1.0) / sc
        ex = dx * inv_sc
        ey = dy * inv_sc
    nx = -ey
    ny = ex
    fb = f32(1.0)
    if ti.static(head):
        fb = f32(1.0) - head_frac
    bx = a[0] + fb * dx  # head base (end of the shaft)
    by = a[1] + fb * dy
    # shaft rectangle corners (a +- n*hw, b +- n*hw)
    hs = hw_shaft
    p0x = a[0] + nx * hs
    p0y = a[1] + ny * hs
    p1x = bx + nx * hs
    p1y = by + ny * hs
    p2x = bx - nx * hs
    p2y = by - ny * hs
    p3x = a[0] - nx * hs
    p3y = a[1] - ny * hs
    # head triangle (tip, base corners) and the cone base ellipse: semi-axis
    # hw_head across and hw_head*|cos| along the projected axis
    t1x = bx + nx * hw_head
    t1y = by + ny * hw_head
    t2x = bx - nx * hw_head
    t2y = by - ny * hw_head
    ell = f32(0.0)
    if ti.static(head):
        r = ti.min(sc * head_frac / ti.max(head_len_px, f32(1e-6)), f32(1.0))
        ell = hw_head * ti.sqrt(ti.max(f32(1.0) - r * r, f32(0.0)))
    pad = ti.max(hw_shaft, hw_head) + f32(1.0)
    if ti.static(not head):
        pad = hw_shaft + f32(1.0)
    y0 = ti.cast(ti.max(ti.floor(ti.min(a[1], c[1]) - pad), f32(0.0)), ti.i32)
    y1 = ti.cast(ti.min(ti.floor(ti.max(a[1], c[1]) + pad) + f32(1.0), ti.cast(H, f32)), ti.i32)
    da = a[2]
    ddepth = c[2] - a[2]
    for yy in range(y0, y1):
        py = ti.cast(yy, f32) + f32(0.5)
        # shaft: a convex capsule, so one interval
        lo1 = f32(BIG)
        hi1 = f32(-BIG)
        lo1, hi1 = _edge(py, p0x, p0y, p1x, p1y, lo1, hi1)
        lo1, hi1 = _edge(py, p1x, p1y, p2x, p2y, lo1, hi1)
        lo1, hi1 = _edge(py, p2x, p2y, p3x, p3y, lo1, hi1)
        lo1, hi1 = _edge(py, p3x, p3y, p0x, p0y, lo1, hi1)
        lo1, hi1 = _disc(py, a[0], a[1], hs, lo1, hi1)
        lo1, hi1 = _disc(py, bx, by, hs, lo1, hi1)
        xs1, xe1 = _pixels(lo1, hi1, fw)
        xs2 = 0
        xe2 = 0
        xs3 = 0
        xe3 = 0
        if ti.static(head):
            lo2 = f32(BIG)
            hi2 = f32(-BIG)
            lo2, hi2 = _edge(py, c[0], c[1], t1x, t1y, lo2, hi2)
            lo2, hi2 = _edge(py, t1x, t1y, t2x, t2y, lo2, hi2)
            lo2, hi2 = _edge(py, t2x, t2y, c[0], c[1], lo2, hi2)
            xs2, xe2 = _pixels(lo2, hi2, fw)
            if ell > f32(0.25):
                lo3, hi3 = _ellipse(py, bx, by, ex, ey, ell, hw_head)
                xs3, xe3 = _pixels(lo3, hi3, fw)
            # merge overlapping intervals so that pixels are visited once
            if xs3 < xe3 and xs2 < xe2 and xs3 <= xe2 and xs2 <= xe3:
                xs2 = ti.min(xs2, xs3)
                xe2 = ti.max(xe2, xe3)
                xe3 = xs3
            if xs2 < xe2 and xs1 < xe1 and xs2 <= xe1 and xs1 <= xe2:
                xs1 = ti.min(xs1, xs2)
                xe1 = ti.max(xe1, xe2)
                xe2 = xs2
            if xs3 < xe3 and xs1 < xe1 and xs3 <= xe1 and xs1 <= xe3:
                xs1 = ti.min(xs1, xs3)
                xe1 = ti.max(xe1, xe3)
                xe3 = xs3
        # depth along the arrow: t = s / sc, s the pixel's coordinate along it
        sy = (py - a[1]) * ey
        for xx in range(xs1, xe1):
            t = ti.min(ti.max(((ti.cast(xx, f32) + f32(0.5) - a[0]) * ex + sy) * inv_sc, f32(0.0)), f32(1.0))
            _store(key, xx, yy, da + t * ddepth, pid, d0, qscale, qmax, id_bits, wide)
        if ti.static(head):
            for xx in range(xs2, xe2):
                t = ti.min(ti.max(((ti.cast(xx, f32) + f32(0.5) - a[0]) * ex + sy) * inv_sc, f32(0.0)), f32(1.0))
                _store(key, xx, yy, da + t * ddepth, pid, d0, qscale, qmax, id_bits, wide)
            for xx in range(xs3, xe3):
                t = ti.min(ti.max(((ti.cast(xx, f32) + f32(0.5) - a[0]) * ex + sy) * inv_sc, f32(0.0)), f32(1.0))
                _store(key, xx, yy, da + t * ddepth, pid, d0, qscale, qmax, id_bits, wide)


@ti.kernel
def render_frame(pos: ti.template(), vel: ti.template(), colour: ti.template(), n: ti.i32,
                 seg: ti.template(), seg_colour: ti.template(), nseg: ti.i32,
                 S: ti.template(), key: ti.template(), out: ti.types.ndarray(dtype=ti.i32, ndim=2),
                 width: ti.i32,
                 focal: f32, half_len: f32, head_frac: f32, half_shaft: f32, half_head: f32,
                 min_half_px: f32, near: f32, d0: f32, qscale: f32, qmax: ti.i32,
                 id_bits: ti.i32, saturation: f32, shade: f32, outline: f32,
                 outline_px: ti.i32, bg_r: f32, bg_g: f32, bg_b: f32, bg_packed: ti.i32,
                 ss: ti.template(), wide: ti.template()):
    """Clear, draw ``n`` arrows and ``nseg`` segments, resolve into ``out``.

    ``pos``/``vel``: agent positions (camera-frame world coordinates, already
    unwrapped) and velocities; ``colour``: per-agent RGB scratch; ``seg``:
    (nseg, 2) endpoints of line segments and ``seg_colour`` their RGB; ``S``: a
    0-d 4x4 matrix field whose rows give (x*w, y*w, depth, w) in subpixels
    (``focal`` subpixels per world unit at w = 1);
    ``key``: (H*ss, W*ss) i64 (``wide``) or i32 key buffer; ``out``: an
    (H, 3*ceil(W/4)) int32 array receiving the RGB bytes of each row (4
    pixels in 3 words, so that viewed as uint8 it is the (H, 4*ceil(W/4), 3)
    image; no 8-bit storage needed on any device); ``width`` = W;
    ``ss``: supersampling factor (compile-time).
    Arrows are centred on the agent, ``2*half_len`` long; widths are world
    half-widths, at least ``min_half_px`` subpixels.
    """
    empty = _empty_key(wide)
    for I in ti.grouped(key):
        key[I] = empty
    mask = (1 << id_bits) - 1
    # --- agents
    for i in range(n):
        v = vel[i]
        colour[i] = heading_colour(v, saturation)
        vx = ti.cast(v[0], f32)
        vy = ti.cast(v[1], f32)
        vz = ti.cast(v[2], f32)
        vn = ti.sqrt(vx * vx + vy * vy + vz * vz)
        e = ti.Vector([f32(0.0), f32(0.0), f32(0.0)])
        if vn > f32(1e-30):
            e = ti.Vector([vx, vy, vz]) / vn
        p = ti.Vector([ti.cast(pos[i][0], f32), ti.cast(pos[i][1], f32), ti.cast(pos[i][2], f32)])
        a = _project(S, p - half_len * e)
        c = _project(S, p + half_len * e)
        if a[2] > near and c[2] > near:
            scale = focal * f32(0.5) * (a[3] + c[3])  # subpixels per world unit at the agent
            hws = ti.max(half_shaft * scale, min_half_px)
            hwh = ti.max(half_head * scale, f32(1.8) * min_half_px)
            hlen = f32(2.0) * half_len * head_frac * scale
            _draw_arrow(key, a, c, hws, hwh, head_frac, hlen, i, d0, qscale, qmax,
                        id_bits, wide, True)
    # --- line segments (box outline)
    for j in range(nseg):
        a = _project(S, seg[j, 0])
        c = _project(S, seg[j, 1])
        if a[2] > near and c[2] > near:
            _draw_arrow(key, a, c, min_half_px, f32(0.0), f32(0.0), f32(0.0), n + j,
                        d0, qscale, qmax, id_bits, wide, False)
    # --- resolve, box-filter ss x ss subpixels, write 4 pixels as 3 words
    inv_q = f32(1.0) / ti.cast(ti.max(qmax, 1), f32)
    bg = ti.Vector([bg_r, bg_g, bg_b])
    groups = (width + 3) // 4
    for y, gi in ti.ndrange(key.shape[0] // ss, groups):
        x = 4 * gi
        c0 = _resolve_pixel(key, colour, seg_colour, n, y, x, empty, mask, id_bits, inv_q,
                            shade, outline, outline_px, bg, bg_packed, ss)
        c1 = _resolve_pixel(key, colour, seg_colour, n, y, ti.min(x + 1, width - 1), empty, mask,
                            id_bits, inv_q, shade, outline, outline_px, bg, bg_packed, ss)
        c2 = _resolve_pixel(key, colour, seg_colour, n, y, ti.min(x + 2, width - 1), empty, mask,
                            id_bits, inv_q, shade, outline, outline_px, bg, bg_packed, ss)
        c3 = _resolve_pixel(key, colour, seg_colour, n, y, ti.min(x + 3, width - 1), empty, mask,
                            id_bits, inv_q, shade, outline, outline_px, bg, bg_packed, ss)
        # little-endian bytes r0 g0 b0 r1 | g1 b1 r2 g2 | b2 r3 g3 b3
        out[y, 3 * gi] = c0 | (c1 << 24)
        out[y, 3 * gi + 1] = ((c1 >> 8) & 0xFFFF) | (c2 << 16)
        out[y, 3 * gi + 2] = ((c2 >> 16) & 0xFF) | (c3 << 8)


@ti.func
def _subpixel(key: ti.template(), colour: ti.template(), seg_colour: ti.template(), n: ti.i32,
              ky: ti.i32, kx: ti.i32, k, mask, id_bits: ti.i32, inv_q: f32, shade: f32,
              outline: f32, outline_px: ti.i32):
    """RGB of a covered subpixel with key k: its primitive's colour, darker with
    depth, and darker still on a silhouette (a neighbour that is another
    primitive behind this one, or background; the image border is no edge)."""
    KH = key.shape[0]
    KW = key.shape[1]
    pid = ti.cast(k & mask, ti.i32)
    q = ti.cast(k >> id_bits, ti.i32)
    base = ti.Vector([f32(0.0), f32(0.0), f32(0.0)])
    if pid < n:
        base = colour[pid]
    else:
        base = seg_colour[pid - n]
    f = f32(1.0) - shade * ti.cast(q, f32) * inv_q
    if pid < n and outline > f32(0.0):
        kl = key[ky, ti.max(kx - outline_px, 0)]
        kr = key[ky, ti.min(kx + outline_px, KW - 1)]
        ku = key[ti.max(ky - outline_px, 0), kx]
        kd = key[ti.min(ky + outline_px, KH - 1), kx]
        me = k & mask
        edge = ((kl > k and (kl & mask) != me) or (kr > k and (kr & mask) != me)
                or (ku > k and (ku & mask) != me) or (kd > k and (kd & mask) != me))
        if edge:
            f = f * (f32(1.0) - outline)
    return base * f


@ti.func
def _resolve_pixel(key: ti.template(), colour: ti.template(), seg_colour: ti.template(), n: ti.i32,
                   y: ti.i32, x: ti.i32, empty, mask, id_bits: ti.i32, inv_q: f32, shade: f32,
                   outline: f32, outline_px: ti.i32, bg, bg_packed: ti.i32, ss: ti.template()):
    """Packed ``r | g<<8 | b<<16`` of output pixel (y, x) from its ss x ss keys."""
    res = 0
    if ti.static(ss == 1):
        k = key[y, x]
        if k == empty:
            res = bg_packed
        else:
            res = _pack(_subpixel(key, colour, seg_colour, n, y, x, k, mask, id_bits, inv_q, shade, outline, outline_px) * f32(255.0))
    else:
        acc = ti.Vector([f32(0.0), f32(0.0), f32(0.0)])
        covered = 0
        for sy, sx in ti.static(ti.ndrange(ss, ss)):
            ky = y * ss + sy
            kx = x * ss + sx
            k = key[ky, kx]
            if k == empty:
                acc += bg
            else:
                covered += 1
                acc += _subpixel(key, colour, seg_colour, n, ky, kx, k, mask, id_bits, inv_q,
                                 shade, outline, outline_px)
        res = bg_packed
        if covered > 0:
            res = _pack(acc * f32(255.0 / (ss * ss)))
    return res


@ti.func
def _pack(c):
    """Packed r | g<<8 | b<<16 of an RGB in 0..255."""
    r = ti.min(ti.max(ti.cast(c[0] + f32(0.5), ti.i32), 0), 255)
    g = ti.min(ti.max(ti.cast(c[1] + f32(0.5), ti.i32), 0), 255)
    b = ti.min(ti.max(ti.cast(c[2] + f32(0.5), ti.i32), 0), 255)
    return r | (g << 8) | (b << 16)
