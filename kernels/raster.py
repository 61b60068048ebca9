"""Offscreen, depth-buffered arrow rasteriser (Taichi kernels, no display).

Each agent is drawn as a 3D arrow projected to the screen: a thick shaft (a
capsule around the projected segment tail -> head base) and a head (the
triangle head base -> tip, united with the ellipse that a cone's base disc
projects to, so an arrow seen end-on still shows as a disc). Depth is
interpolated per pixel along the arrow.

Race-free, deterministic depth test: every covered (sub)pixel keeps the
minimum of the packed keys ``(quantised depth << id_bits) | primitive id`` of
its fragments, in an integer field. The minimum of a set does not depend on
the order of the updates, so the key buffer, and the colours resolved from it
in a second pass, are the same bytes for any thread count or device
schedule; equal depths are broken by the lower primitive id. Three
strategies give the same minimum (``strategy``, a compile-time switch):

* ``ATOMIC`` (CUDA): each thread draws its primitives with ``atomic_min``;
* ``BANDS`` (CPUs): the primitives are binned by bands of ``BAND`` rows and
  one thread draws each band with plain compare-and-store (no atomics,
  cache-local);
* ``SCAN`` (Vulkan, Metal, OpenGL): one thread per ``SCAN_BAND`` rows scans
  every primitive and draws the rows of it that it owns, with plain
  compare-and-store: no atomics at all. Mesa's software Vulkan device
  (lavapipe, Mesa 22.3) miscompiles an atomic executed inside a loop while
  only some of the SIMD lanes are active (divergent loops, a partly used
  workgroup): the loop ends after about two iterations and the loops after it
  in that invocation do not run, so the ``ATOMIC`` strategy drew no arrows
  there.
Primitives ``0 .. n-1`` are agents (coloured by heading), ``n .. n+nseg-1``
are line segments (box outline).

Every primitive gets two packed colours in the raster pass: its colour
darkened with its depth ("farther = darker"), and that darkened further for
silhouette pixels (a pixel whose neighbour belongs to another primitive that
lies behind it, or to the background). The resolve pass picks one of them per
(sub)pixel from the winning key, box-filters ``ss x ss`` subpixels when
supersampling, and writes the RGB bytes straight into an int32 array argument
(4 pixels in 3 words; viewed as uint8 that is the (H, W, 3) image), so no
8-bit storage is needed on any device.

The key buffer has two halves, used by alternate frames: the resolve pass of
one frame clears the other half for the next frame, so no separate clearing
pass over memory is needed.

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
def _project(S, p):
    """Screen (x, y) in subpixels, view depth and 1/w of the point p (S: 4x4 matrix)."""
    hx = S[0, 0] * p[0] + S[0, 1] * p[1] + S[0, 2] * p[2] + S[0, 3]
    hy = S[1, 0] * p[0] + S[1, 1] * p[1] + S[1, 2] * p[2] + S[1, 3]
    hz = S[2, 0] * p[0] + S[2, 1] * p[1] + S[2, 2] * p[2] + S[2, 3]
    hw = S[3, 0] * p[0] + S[3, 1] * p[1] + S[3, 2] * p[2] + S[3, 3]
    inv = f32(1.0) / ti.max(hw, f32(1e-12))
    return ti.Vector([hx * inv, hy * inv, hz, inv])


@ti.func
def _pack(c):
    """Packed r | g<<8 | b<<16 of an RGB in 0..1."""
    r = ti.min(ti.max(ti.cast(c[0] * f32(255.0) + f32(0.5), ti.i32), 0), 255)
    g = ti.min(ti.max(ti.cast(c[1] * f32(255.0) + f32(0.5), ti.i32), 0), 255)
    b = ti.min(ti.max(ti.cast(c[2] * f32(255.0) + f32(0.5), ti.i32), 0), 255)
    return r | (g << 8) | (b << 16)


@ti.func
def _store(key: ti.template(), cur: ti.i32, x: ti.i32, y: ti.i32, qf: f32, pid: ti.i32,
           id_bits: ti.i32, wide: ti.template(), atomic: ti.template()):
    """Keep the smaller of the pixel's key and this fragment's packed (depth, id).

    ``atomic``: ``atomic_min`` (many threads may write the pixel); else a plain
    store (the calling thread owns the pixel's row band).
    """
    q = ti.cast(qf, ti.i32)
    if ti.static(wide):
        _keep_min(key, cur, x, y, (ti.cast(q, ti.i64) << ti.cast(id_bits, ti.i64))
                  | ti.cast(pid, ti.i64), atomic)
    else:
        _keep_min(key, cur, x, y, (q << id_bits) | pid, atomic)


@ti.func
def _keep_min(key: ti.template(), cur: ti.i32, x: ti.i32, y: ti.i32, k, atomic: ti.template()):
    if k < key[cur, y, x]:  # a plain load first: occluded fragments skip the write
        if ti.static(atomic):
            ti.atomic_min(key[cur, y, x], k)
        else:
            key[cur, y, x] = k


#: Rasterisation strategies (the ``strategy`` switch of :func:`render_frame`).
ATOMIC, BANDS, SCAN = 0, 1, 2
#: Rows (of subpixels) per band in the banded CPU rasteriser.
BAND = 32
#: Rows (of subpixels) each thread owns in the atomic-free ``SCAN`` strategy.
SCAN_BAND = 4
#: Iterations a parallel CPU loop should have: Taichi 1.7's CPU range-for
#: runs loops of fewer than ~1000 iterations on one thread.
CPU_ITERATIONS = 4096


@ti.func
def _row_range(a, c, pad: f32, H: ti.i32):
    """Rows [y0, y1) that an arrow from a to c with reach ``pad`` can cover."""
    y0 = ti.cast(ti.max(ti.floor(ti.min(a[1], c[1]) - pad), f32(0.0)), ti.i32)
    y1 = ti.cast(ti.max(ti.min(ti.floor(ti.max(a[1], c[1]) + pad) + f32(1.0), ti.cast(H, f32)),
                        f32(0.0)), ti.i32)
    return y0, ti.max(y1, y0)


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
def _draw_arrow(key: ti.template(), cur: ti.i32, a, c, hw_shaft: f32, hw_head: f32,
                head_frac: f32, head_len_px: f32, pid: ti.i32, d0: f32, qscale: f32,
                qmax: ti.i32, id_bits: ti.i32, ylo: ti.i32, yhi: ti.i32, wide: ti.template(),
                head: ti.template(), atomic: ti.template()):
    """Rasterise one arrow from tail ``a`` to tip ``c`` (projected: x, y, depth, 1/w).

    Row by row: the exact x-intervals of the shaft capsule, the head
    triangle and the head's base ellipse are computed analytically (merged
    where they overlap) and only covered pixels are visited.
    ``head = False`` draws only the shaft (a thick line segment). Only rows
    [ylo, yhi) are drawn.
    """
    W = key.shape[2]
    H = key.shape[1]
    fw = ti.cast(W, f32)
    fq = ti.cast(qmax, f32)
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
    y0, y1 = _row_range(a, c, pad, H)
    y0 = ti.max(y0, ylo)
    y1 = ti.min(y1, yhi)
    # quantised depth along the arrow: qa + t * qb, t = s / sc in [0, 1]
    qa = (a[2] - d0) * qscale
    qb = (c[2] - a[2]) * qscale
    dt = ex * inv_sc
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
        t0 = ((f32(0.5) - a[0]) * ex + (py - a[1]) * ey) * inv_sc
        for xx in range(xs1, xe1):
            t = ti.min(ti.max(t0 + ti.cast(xx, f32) * dt, f32(0.0)), f32(1.0))
            _store(key, cur, xx, yy, ti.min(ti.max(qa + t * qb, f32(0.0)), fq), pid, id_bits, wide, atomic)
        if ti.static(head):
            for xx in range(xs2, xe2):
                t = ti.min(ti.max(t0 + ti.cast(xx, f32) * dt, f32(0.0)), f32(1.0))
                _store(key, cur, xx, yy, ti.min(ti.max(qa + t * qb, f32(0.0)), fq), pid, id_bits, wide, atomic)
            for xx in range(xs3, xe3):
                t = ti.min(ti.max(t0 + ti.cast(xx, f32) * dt, f32(0.0)), f32(1.0))
                _store(key, cur, xx, yy, ti.min(ti.max(qa + t * qb, f32(0.0)), fq), pid, id_bits, wide, atomic)


@ti.kernel
def clear_keys(key: ti.template(), wide: ti.template()):
    """Fill both halves of the key buffer with the empty key."""
    for I in ti.grouped(key):
        key[I] = _empty_key(wide)


@ti.kernel
def render_frame(prims: ti.types.ndarray(dtype=f32, ndim=2), n: ti.i32, nseg: ti.i32,
                 pcol: ti.template(), geo: ti.template(), band_count: ti.template(),
                 band_list: ti.template(), key: ti.template(), cur: ti.i32,
                 out: ti.types.ndarray(dtype=ti.i32, ndim=2), width: ti.i32,
                 S: ti.types.matrix(4, 4, f32), focal: f32,
                 half_len: f32, head_frac: f32, half_shaft: f32, half_head: f32,
                 min_half_px: f32, near: f32, d0: f32, qscale: f32, qmax: ti.i32,
                 id_bits: ti.i32, saturation: f32, shade: f32, outline: f32,
                 outline_px: ti.i32, seg_r: f32, seg_g: f32, seg_b: f32, bg_packed: ti.i32,
                 ss: ti.template(), wide: ti.template(), strategy: ti.template()):
    """Draw ``n`` arrows and ``nseg`` segments into key half ``cur``, resolve into ``out``.

    ``prims``: (n + nseg, 6) float32 rows: an agent's position (camera-frame
    world coordinates, unwrapped) and velocity, then each segment's two
    endpoints. ``pcol``: (>= n + nseg, 2) int32 scratch for the packed
    (inner, silhouette) colours of every primitive. ``key``: (2, H*ss, W*ss)
    i64 (``wide``) or i32 key buffer whose half ``cur`` must be empty; the
    other half is cleared here for the next frame. ``out``: (H,
    3*ceil(W/4)) int32 receiving the RGB bytes of each row; ``width`` = W.
    ``S``: rows map world (x, y, z, 1) to (x*w, y*w, depth, w) in subpixels
    (``focal`` subpixels per world unit at w = 1). Arrows are centred on the
    agent, ``2*half_len`` long; widths are world half-widths, at least
    ``min_half_px`` subpixels. Depth ``d`` is quantised as
    ``clamp((d - d0) * qscale, 0, qmax)``.

    Compile-time switches: ``ss`` the supersampling factor; ``wide`` 64-bit
    keys; ``strategy``: ``BANDS`` (CPUs): bin the primitives by bands of
    ``BAND`` rows (``band_count`` (nbands,), ``band_list`` (nbands, >= n +
    nseg) and ``geo`` (>= n + nseg, 9) scratch) and let one thread draw each
    band with plain stores, cache-local and without atomics, and resolve row
    by row; ``SCAN``: keep every primitive's geometry in ``geo`` and its rows
    [y0, y1) in ``band_list`` (2, >= n + nseg), then one thread per
    ``SCAN_BAND`` rows draws every primitive's part of them with plain stores
    (no atomics anywhere) and resolves 4 pixels; ``ATOMIC`` (CUDA): each
    thread draws its primitives with ``atomic_min`` and resolves 4 pixels.
    """
    H = key.shape[1]
    if ti.static(strategy == BANDS):
        for b in range(band_count.shape[0]):
            band_count[b] = 0
    # --- per primitive: geometry, colours; draw it (GPU) or bin it by row band (CPU)
    for i in range(n + nseg):
        pa = ti.Vector([prims[i, 0], prims[i, 1], prims[i, 2]])
        pb = ti.Vector([prims[i, 3], prims[i, 4], prims[i, 5]])
        inner = 0
        edge = 0
        a = ti.Vector([f32(0.0), f32(0.0), f32(0.0), f32(0.0)])
        c = ti.Vector([f32(0.0), f32(0.0), f32(0.0), f32(0.0)])
        hws = min_half_px
        hwh = f32(0.0)
        hlen = f32(0.0)
        if i < n:
            rgb = heading_colour(pb, saturation)
            vn = ti.sqrt(pb.dot(pb))
            e = ti.Vector([f32(0.0), f32(0.0), f32(0.0)])
            if vn > f32(1e-30):
                e = pb / vn
            a = _project(S, pa - half_len * e)
            c = _project(S, pa + half_len * e)
            m = _project(S, pa)
            dim = f32(1.0) - shade * ti.min(ti.max((m[2] - d0) * qscale / ti.cast(qmax, f32),
                                                   f32(0.0)), f32(1.0))
            scale = focal * f32(0.5) * (a[3] + c[3])  # subpixels per world unit at the agent
            hws = ti.max(half_shaft * scale, min_half_px)
            hwh = ti.max(half_head * scale, f32(1.8) * min_half_px)
            hlen = f32(2.0) * half_len * head_frac * scale
            # silhouettes fade out for arrows too thin to show an outline and
            # their colour: shaft full width 1.5 px -> none, 4.5 px -> full
            edge_w = outline * ti.min(ti.max((hws * f32(2.0 / ss) - f32(1.5)) / f32(3.0),
                                             f32(0.0)), f32(1.0))
            inner = _pack(rgb * dim)
            edge = _pack(rgb * (dim * (f32(1.0) - edge_w)))
        else:
            a = _project(S, pa)
            c = _project(S, pb)
            dim = f32(1.0) - shade * ti.min(ti.max((f32(0.5) * (a[2] + c[2]) - d0) * qscale
                                                   / ti.cast(qmax, f32), f32(0.0)), f32(1.0))
            inner = _pack(ti.Vector([seg_r, seg_g, seg_b]) * dim)
            edge = inner
        pcol[i, 0] = inner
        pcol[i, 1] = edge
        if ti.static(strategy == SCAN):  # no rows: not drawn
            band_list[0, i] = 0
            band_list[1, i] = 0
        if a[2] > near and c[2] > near:
            if ti.static(strategy != ATOMIC):
                for t in ti.static(range(3)):
                    geo[i, t] = a[t]
                    geo[i, 3 + t] = c[t]
                geo[i, 6] = hws
                geo[i, 7] = hwh
                geo[i, 8] = hlen
                y0, y1 = _row_range(a, c, ti.max(hws, hwh) + f32(1.0), H)
                if ti.static(strategy == SCAN):
                    band_list[0, i] = y0
                    band_list[1, i] = y1
                else:
                    if y1 > y0:
                        for b in range(y0 // BAND, (y1 - 1) // BAND + 1):
                            slot = ti.atomic_add(band_count[b], 1)
                            band_list[b, slot] = i
            else:
                if i < n:
                    _draw_arrow(key, cur, a, c, hws, hwh, head_frac, hlen, i, d0, qscale, qmax,
                                id_bits, 0, H, wide, True, True)
                else:
                    _draw_arrow(key, cur, a, c, hws, f32(0.0), f32(0.0), f32(0.0), i, d0, qscale,
                                qmax, id_bits, 0, H, wide, False, True)
    if ti.static(strategy == SCAN):
        # --- one thread per SCAN_BAND rows: it owns them, so plain stores
        # suffice; it scans every primitive for those that reach its rows
        for b in range((H + SCAN_BAND - 1) // SCAN_BAND):
            ylo = b * SCAN_BAND
            yhi = ti.min(ylo + SCAN_BAND, H)
            for i in range(n + nseg):
                if band_list[0, i] < yhi and band_list[1, i] > ylo:
                    a = ti.Vector([geo[i, 0], geo[i, 1], geo[i, 2], f32(0.0)])
                    c = ti.Vector([geo[i, 3], geo[i, 4], geo[i, 5], f32(0.0)])
                    if i < n:
                        _draw_arrow(key, cur, a, c, geo[i, 6], geo[i, 7], head_frac, geo[i, 8], i,
                                    d0, qscale, qmax, id_bits, ylo, yhi, wide, True, False)
                    else:
                        _draw_arrow(key, cur, a, c, geo[i, 6], f32(0.0), f32(0.0), f32(0.0), i,
                                    d0, qscale, qmax, id_bits, ylo, yhi, wide, False, False)
    if ti.static(strategy == BANDS):
        # --- one thread per row band: it owns those rows, so plain stores suffice
        # Taichi's CPU range-for hands out blocks of many consecutive
        # iterations, so the few bands are spread over CPU_ITERATIONS
        # iterations (the others idle) to give every thread a share.
        nb = band_count.shape[0]
        spread = (CPU_ITERATIONS + nb - 1) // nb
        for it in range(nb * spread):
            if it % spread == 0:
                b = it // spread
                ylo = b * BAND
                yhi = ti.min(ylo + BAND, H)
                for j in range(band_count[b]):
                    i = band_list[b, j]
                    a = ti.Vector([geo[i, 0], geo[i, 1], geo[i, 2], f32(0.0)])
                    c = ti.Vector([geo[i, 3], geo[i, 4], geo[i, 5], f32(0.0)])
                    if i < n:
                        _draw_arrow(key, cur, a, c, geo[i, 6], geo[i, 7], head_frac, geo[i, 8], i,
                                    d0, qscale, qmax, id_bits, ylo, yhi, wide, True, False)
                    else:
                        _draw_arrow(key, cur, a, c, geo[i, 6], f32(0.0), f32(0.0), f32(0.0), i,
                                    d0, qscale, qmax, id_bits, ylo, yhi, wide, False, False)
    # --- resolve key[cur] (4 pixels -> 3 words), clear key[1 - cur]
    empty = _empty_key(wide)
    mask = (1 << id_bits) - 1
    nxt = 1 - cur
    groups = (width + 3) // 4
    if ti.static(strategy == BANDS):
        # CPU: rows cut into `parts` runs, serial along each (no index
        # division per pixel), enough runs for every thread to get a share
        rows = key.shape[1] // ss
        parts = ti.min((CPU_ITERATIONS + rows - 1) // rows, groups)
        per = (groups + parts - 1) // parts
        for it in range(rows * parts):
            y = it // parts
            g0 = (it % parts) * per
            for gi in range(g0, ti.min(g0 + per, groups)):
                _resolve_group(key, cur, nxt, pcol, out, y, gi, width, empty, mask, outline_px,
                               bg_packed, ss)
    else:
        for y, gi in ti.ndrange(key.shape[1] // ss, groups):
            _resolve_group(key, cur, nxt, pcol, out, y, gi, width, empty, mask, outline_px,
                           bg_packed, ss)


@ti.func
def _resolve_group(key: ti.template(), cur: ti.i32, nxt: ti.i32, pcol: ti.template(), out: ti.template(),
                   y: ti.i32, gi: ti.i32, width: ti.i32, empty, mask, outline_px: ti.i32,
                   bg_packed: ti.i32, ss: ti.template()):
    """Resolve output pixels 4 gi .. 4 gi + 3 of row y into 3 words of ``out``."""
    x = 4 * gi
    c0 = _resolve_pixel(key, cur, nxt, pcol, y, x, empty, mask, outline_px, bg_packed, ss)
    c1 = _resolve_pixel(key, cur, nxt, pcol, y, ti.min(x + 1, width - 1), empty, mask,
                        outline_px, bg_packed, ss)
    c2 = _resolve_pixel(key, cur, nxt, pcol, y, ti.min(x + 2, width - 1), empty, mask,
                        outline_px, bg_packed, ss)
    c3 = _resolve_pixel(key, cur, nxt, pcol, y, ti.min(x + 3, width - 1), empty, mask,
                        outline_px, bg_packed, ss)
    # little-endian bytes r0 g0 b0 r1 | g1 b1 r2 g2 | b2 r3 g3 b3
    out[y, 3 * gi] = c0 | (c1 << 24)
    out[y, 3 * gi + 1] = ((c1 >> 8) & 0xFFFF) | (c2 << 16)
    out[y, 3 * gi + 2] = ((c2 >> 16) & 0xFF) | (c3 << 8)


@ti.func
def _subpixel(key: ti.template(), cur: ti.i32, pcol: ti.template(), ky: ti.i32, kx: ti.i32,
              k, mask, outline_px: ti.i32):
    """Packed colour of a covered subpixel with key k: the silhouette colour of
    its primitive where a neighbour is another primitive behind it (or
    background; the image border is no edge), else the inner colour."""
    pid = ti.cast(k & mask, ti.i32)
    res = pcol[pid, 0]
    edge_col = pcol[pid, 1]
    if edge_col != res:
        KH = key.shape[1]
        KW = key.shape[2]
        kl = key[cur, ky, ti.max(kx - outline_px, 0)]
        kr = key[cur, ky, ti.min(kx + outline_px, KW - 1)]
        ku = key[cur, ti.max(ky - outline_px, 0), kx]
        kd = key[cur, ti.min(ky + outline_px, KH - 1), kx]
        me = k & mask
        # branch-free: bitwise & | on the comparison results
        edge = (((kl > k) & ((kl & mask) != me)) | ((kr > k) & ((kr & mask) != me))
                | ((ku > k) & ((ku & mask) != me)) | ((kd > k) & ((kd & mask) != me)))
        if edge:
            res = edge_col
    return res


@ti.func
def _resolve_pixel(key: ti.template(), cur: ti.i32, nxt: ti.i32, pcol: ti.template(),
                   y: ti.i32, x: ti.i32, empty, mask, outline_px: ti.i32, bg_packed: ti.i32,
                   ss: ti.template()):
    """Packed ``r | g<<8 | b<<16`` of output pixel (y, x) from its ss x ss keys."""
    res = bg_packed
    if ti.static(ss == 1):
        k = key[cur, y, x]
        key[nxt, y, x] = empty
        if k != empty:
            res = _subpixel(key, cur, pcol, y, x, k, mask, outline_px)
    else:
        r = 0
        g = 0
        b = 0
        covered = 0
        for sy, sx in ti.static(ti.ndrange(ss, ss)):
            ky = y * ss + sy
            kx = x * ss + sx
            k = key[cur, ky, kx]
            key[nxt, ky, kx] = empty
            c = bg_packed
            if k != empty:
                covered += 1
                c = _subpixel(key, cur, pcol, ky, kx, k, mask, outline_px)
            r += c & 0xFF
            g += (c >> 8) & 0xFF
            b += (c >> 16) & 0xFF
        if covered > 0:
            half = ss * ss // 2
            res = ((r + half) // (ss * ss)) | (((g + half) // (ss * ss)) << 8) \
                | (((b + half) // (ss * ss)) << 16)
    return res
