"""Scan conversion of one projected arrow (or line segment) into depth keys (Taichi functions).

An arrow runs from its tail ``a`` to its tip ``c``, both projected points (vec4: screen x,
y in subpixels, view depth, 1/w). It is a thick shaft (a capsule around the segment tail
-> head base) and a head (the triangle head base -> tip, united with the ellipse that a
cone's base disc projects to, so an arrow seen end-on still shows as a disc). Row by row,
the exact x-intervals of these shapes are computed analytically, merged where they
overlap, and only covered pixels are visited; the depth is interpolated along the arrow.

``shape`` (vec4, subpixels): shaft half-width, head half-width, head fraction of the
length, head length; a segment has only a shaft (``head`` False, the rest 0). All
arithmetic is f32.
"""
import taichi as ti

from .raster_keys import store_fragment

f32 = ti.f32
vec2 = ti.types.vector(2, f32)

#: An x-interval bound no row reaches.
BIG = 3.0e38

#: The screen-space outline of one arrow (subpixels): the shaft's corners ``p0 .. p3``,
#: the head's base corners ``t1``, ``t2``, the head base ``base``, the unit direction
#: ``along`` (tail to tip; +x for a point), 1/screen length ``inv_length`` (0 for a
#: point), and the half-widths of the shaft, the head and the head's base ellipse along
#: the arrow (``ellipse_half``, 0 where not drawn).
ArrowOutline = ti.types.struct(p0=vec2, p1=vec2, p2=vec2, p3=vec2, t1=vec2, t2=vec2, base=vec2,
                               along=vec2, inv_length=f32, shaft_half=f32, head_half=f32,
                               ellipse_half=f32)


@ti.func
def row_range(a, c, pad: f32, H: ti.i32):
    """Rows [y0, y1) (clipped to [0, H)) that an arrow from a to c with reach ``pad`` can cover."""
    y0 = ti.cast(ti.max(ti.floor(ti.min(a[1], c[1]) - pad), f32(0.0)), ti.i32)
    y1 = ti.cast(ti.max(ti.min(ti.floor(ti.max(a[1], c[1]) + pad) + f32(1.0), ti.cast(H, f32)),
                        f32(0.0)), ti.i32)
    return y0, ti.max(y1, y0)


@ti.func
def edge_span(py: f32, p, q, lo: f32, hi: f32):
    """[lo, hi] extended by where the row y = py crosses the edge p - q (vec2 each)."""
    nlo = lo
    nhi = hi
    x0 = p[0]
    y0 = p[1]
    x1 = q[0]
    y1 = q[1]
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
def disc_span(py: f32, cx: f32, cy: f32, radius: f32, lo: f32, hi: f32):
    """[lo, hi] extended by the row y = py through the disc of ``radius`` about (cx, cy)."""
    nlo = lo
    nhi = hi
    dy = py - cy
    h2 = radius * radius - dy * dy
    if h2 >= f32(0.0):
        h = ti.sqrt(h2)
        nlo = ti.min(nlo, cx - h)
        nhi = ti.max(nhi, cx + h)
    return nlo, nhi


@ti.func
def ellipse_span(py: f32, centre, axis, A: f32, B: f32):
    """The row y = py through the ellipse about ``centre`` with semi-axis A along the unit
    vector ``axis`` and B across it (an empty interval where the row misses it)."""
    cx = centre[0]
    cy = centre[1]
    ex = axis[0]
    ey = axis[1]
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
def pixel_span(lo: f32, hi: f32, fw: f32):
    """Columns [xs, xe) (ivec2) whose pixel centres x + 0.5 lie in [lo, hi], clipped to [0, fw)."""
    xs = ti.cast(ti.min(ti.max(ti.ceil(lo - f32(0.5)), f32(0.0)), fw), ti.i32)
    xe = ti.cast(ti.min(ti.max(ti.floor(hi - f32(0.5)) + f32(1.0), f32(0.0)), fw), ti.i32)
    return ti.Vector([xs, ti.max(xe, xs)])


@ti.func
def arrow_outline(a, c, shape, head: ti.template()):
    """The :data:`ArrowOutline` of the arrow from ``a`` to ``c`` (``shape``: see the module)."""
    hw_shaft = shape[0]
    hw_head = shape[1]
    head_frac = shape[2]
    head_len_px = shape[3]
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
    hs = hw_shaft
    # The cone's base ellipse: semi-axis hw_head across and hw_head |cos| along the axis.
    ell = f32(0.0)
    if ti.static(head):
        r = ti.min(sc * head_frac / ti.max(head_len_px, f32(1e-6)), f32(1.0))
        ell = hw_head * ti.sqrt(ti.max(f32(1.0) - r * r, f32(0.0)))
    return ArrowOutline(p0=ti.Vector([a[0] + nx * hs, a[1] + ny * hs]),
                        p1=ti.Vector([bx + nx * hs, by + ny * hs]),
                        p2=ti.Vector([bx - nx * hs, by - ny * hs]),
                        p3=ti.Vector([a[0] - nx * hs, a[1] - ny * hs]),
                        t1=ti.Vector([bx + nx * hw_head, by + ny * hw_head]),
                        t2=ti.Vector([bx - nx * hw_head, by - ny * hw_head]),
                        base=ti.Vector([bx, by]), along=ti.Vector([ex, ey]), inv_length=inv_sc,
                        shaft_half=hs, head_half=hw_head, ellipse_half=ell)


@ti.func
def shaft_span(py: f32, a, outline, fw: f32):
    """Columns (ivec2) of row y = py covered by the shaft: a convex capsule, so one interval."""
    lo = f32(BIG)
    hi = f32(-BIG)
    lo, hi = edge_span(py, outline.p0, outline.p1, lo, hi)
    lo, hi = edge_span(py, outline.p1, outline.p2, lo, hi)
    lo, hi = edge_span(py, outline.p2, outline.p3, lo, hi)
    lo, hi = edge_span(py, outline.p3, outline.p0, lo, hi)
    lo, hi = disc_span(py, a[0], a[1], outline.shaft_half, lo, hi)
    lo, hi = disc_span(py, outline.base[0], outline.base[1], outline.shaft_half, lo, hi)
    return pixel_span(lo, hi, fw)


@ti.func
def head_spans(py: f32, c, outline, fw: f32):
    """Columns (ivec2 each) of row y = py covered by the head triangle and by its base ellipse."""
    tip = ti.Vector([c[0], c[1]])
    lo = f32(BIG)
    hi = f32(-BIG)
    lo, hi = edge_span(py, tip, outline.t1, lo, hi)
    lo, hi = edge_span(py, outline.t1, outline.t2, lo, hi)
    lo, hi = edge_span(py, outline.t2, tip, lo, hi)
    triangle = pixel_span(lo, hi, fw)
    ellipse = ti.Vector([0, 0])
    if outline.ellipse_half > f32(0.25):
        lo3, hi3 = ellipse_span(py, outline.base, outline.along, outline.ellipse_half, outline.head_half)
        ellipse = pixel_span(lo3, hi3, fw)
    return triangle, ellipse


@ti.func
def merge_spans(s1, s2, s3):
    """The column intervals s1, s2, s3 (ivec2 [start, end)) with every overlapping pair
    merged into the earlier one (the later left empty), so that each pixel is visited once."""
    xs1 = s1[0]
    xe1 = s1[1]
    xs2 = s2[0]
    xe2 = s2[1]
    xs3 = s3[0]
    xe3 = s3[1]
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
    return ti.Vector([xs1, xe1]), ti.Vector([xs2, xe2]), ti.Vector([xs3, xe3])


@ti.func
def fill_span(raster: ti.template(), frame: ti.template(), span, y: ti.i32, depth, pid: ti.i32):
    """Store primitive ``pid``'s fragments at columns [span[0], span[1]) of row y.

    ``depth`` (vec4): t at column 0, dt per column (t in [0, 1] along the arrow), and the
    quantised depth qa + t qb at t as (qa, qb); clamped to [0, frame.depth_levels].
    """
    fq = ti.cast(frame.depth_levels, f32)
    for xx in range(span[0], span[1]):
        t = ti.min(ti.max(depth[0] + ti.cast(xx, f32) * depth[1], f32(0.0)), f32(1.0))
        store_fragment(raster, frame, xx, y, ti.min(ti.max(depth[2] + t * depth[3], f32(0.0)), fq), pid)


@ti.func
def draw_arrow(raster: ti.template(), frame: ti.template(), a, c, shape, pid: ti.i32, rows, head: ti.template()):
    """Rasterise primitive ``pid``, the arrow (``head``) or segment from ``a`` to ``c``, into
    the rows [rows[0], rows[1]) of key half ``frame.half`` (see the module).

    Depth ``d`` is quantised as ``clamp((d - frame.depth_origin) * frame.depth_scale, 0,
    frame.depth_levels)``, interpolated linearly along the arrow.
    """
    W = raster.key.shape[2]
    H = raster.key.shape[1]
    fw = ti.cast(W, f32)
    outline = arrow_outline(a, c, shape, head)
    pad = ti.max(shape[0], shape[1]) + f32(1.0)
    if ti.static(not head):
        pad = shape[0] + f32(1.0)
    y0, y1 = row_range(a, c, pad, H)
    y0 = ti.max(y0, rows[0])
    y1 = ti.min(y1, rows[1])
    # quantised depth along the arrow: qa + t * qb, t = s / screen length in [0, 1]
    qa = (a[2] - frame.depth_origin) * frame.depth_scale
    qb = (c[2] - a[2]) * frame.depth_scale
    ex = outline.along[0]
    ey = outline.along[1]
    inv_sc = outline.inv_length
    dt = ex * inv_sc
    for yy in range(y0, y1):
        py = ti.cast(yy, f32) + f32(0.5)
        s1 = shaft_span(py, a, outline, fw)
        s2 = ti.Vector([0, 0])
        s3 = ti.Vector([0, 0])
        if ti.static(head):
            s2, s3 = head_spans(py, c, outline, fw)
            s1, s2, s3 = merge_spans(s1, s2, s3)
        t0 = ((f32(0.5) - a[0]) * ex + (py - a[1]) * ey) * inv_sc
        depth = ti.Vector([t0, dt, qa, qb])
        fill_span(raster, frame, s1, yy, depth, pid)
        if ti.static(head):
            fill_span(raster, frame, s2, yy, depth, pid)
            fill_span(raster, frame, s3, yy, depth, pid)
