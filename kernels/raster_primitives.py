"""One primitive of a frame, projected and coloured (Taichi functions, explicit f32).

Primitives ``0 .. n-1`` are agents, drawn as arrows centred on the agent and coloured by
heading; ``n .. n+nseg-1`` are line segments (the box outline). Each gets its projected
end points ``a``, ``c`` (vec4: screen x, y in subpixels, view depth, 1/w), its ``shape``
(vec4, see ``raster_arrow.py``) and two packed colours ``r | g<<8 | b<<16`` (ivec2): its
colour darkened with its depth ("farther = darker"), and that darkened further for its
silhouette pixels.

``frame`` and ``style`` are the kernel's ``FrameView`` and ``ArrowStyle`` (``raster.py``);
``supersample`` the compile-time supersampling factor.
"""
import taichi as ti

f32 = ti.f32


@ti.func
def hsl_channel(n: f32, h12: f32, lum: f32, a: f32) -> f32:
    """One channel of the HSL colour with hue ``h12`` (units of 30 degrees), lightness
    ``lum`` and chroma ``a`` (``n``: 0 red, 8 green, 4 blue)."""
    k = (n + h12) % f32(12.0)
    return lum - a * ti.max(f32(-1.0), ti.min(ti.min(k - f32(3.0), f32(9.0) - k), f32(1.0)))


@ti.func
def heading_colour(v, saturation: f32):
    """RGB in [0, 1] (vec3) of the heading v/|v| on the colour sphere.

    Hue from the horizontal direction atan2(v_y, v_x) (+x red, +y yellow-green, -x cyan,
    -y violet), lightness (1 + v_z)/2 (up white, down black) with HSL chroma
    ``saturation`` min(lum, 1 - lum), which vanishes at the poles, so the map is
    continuous on the whole sphere. Zero velocity gives mid grey. The same formula as
    :func:`taichi_school.render.heading_colour` (``docs/model.md`` §7).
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
        rgb = ti.Vector([hsl_channel(f32(0.0), h12, lum, a),
                         hsl_channel(f32(8.0), h12, lum, a),
                         hsl_channel(f32(4.0), h12, lum, a)])
    return rgb


@ti.func
def project(S, p):
    """Screen (x, y) in subpixels, view depth and 1/w (vec4) of the point p (vec3), by the
    4 x 4 matrix S, whose rows map (x, y, z, 1) to (x w, y w, depth, w)."""
    hx = S[0, 0] * p[0] + S[0, 1] * p[1] + S[0, 2] * p[2] + S[0, 3]
    hy = S[1, 0] * p[0] + S[1, 1] * p[1] + S[1, 2] * p[2] + S[1, 3]
    hz = S[2, 0] * p[0] + S[2, 1] * p[1] + S[2, 2] * p[2] + S[2, 3]
    hw = S[3, 0] * p[0] + S[3, 1] * p[1] + S[3, 2] * p[2] + S[3, 3]
    inv = f32(1.0) / ti.max(hw, f32(1e-12))
    return ti.Vector([hx * inv, hy * inv, hz, inv])


@ti.func
def pack_rgb(c):
    """Packed r | g<<8 | b<<16 (i32) of an RGB (vec3) in [0, 1], rounded to bytes."""
    r = ti.min(ti.max(ti.cast(c[0] * f32(255.0) + f32(0.5), ti.i32), 0), 255)
    g = ti.min(ti.max(ti.cast(c[1] * f32(255.0) + f32(0.5), ti.i32), 0), 255)
    b = ti.min(ti.max(ti.cast(c[2] * f32(255.0) + f32(0.5), ti.i32), 0), 255)
    return r | (g << 8) | (b << 16)


@ti.func
def depth_dim(depth: f32, frame: ti.template(), style: ti.template()):
    """The brightness factor 1 - shade q / q_max at view ``depth`` (q its quantised depth,
    clamped to [0, q_max]): the farthest primitive is ``style.shade`` darker."""
    return f32(1.0) - style.shade * ti.min(ti.max((depth - frame.depth_origin) * frame.depth_scale
                                                  / ti.cast(frame.depth_levels, f32), f32(0.0)), f32(1.0))


@ti.func
def arrow_primitive(position, velocity, frame: ti.template(), style: ti.template(), supersample: ti.template()):
    """The arrow of an agent at ``position`` heading along ``velocity`` (vec3 each, camera-
    frame world coordinates): (a, c, shape, colours), see the module.

    It is ``2 style.half_length`` long; its widths are world half-widths scaled by the
    projection at the agent, the shaft at least ``style.min_half_px`` subpixels and the
    head 1.8 times that. Silhouettes fade out on arrows too thin to show an outline and
    their colour: shaft full width 1.5 px -> none, 4.5 px -> full.
    """
    rgb = heading_colour(velocity, style.saturation)
    vn = ti.sqrt(velocity.dot(velocity))
    e = ti.Vector([f32(0.0), f32(0.0), f32(0.0)])
    if vn > f32(1e-30):
        e = velocity / vn
    a = project(frame.screen, position - style.half_length * e)
    c = project(frame.screen, position + style.half_length * e)
    m = project(frame.screen, position)
    dim = depth_dim(m[2], frame, style)
    scale = frame.focal * f32(0.5) * (a[3] + c[3])  # subpixels per world unit at the agent
    hws = ti.max(style.half_shaft * scale, style.min_half_px)
    hwh = ti.max(style.half_head * scale, f32(1.8) * style.min_half_px)
    hlen = f32(2.0) * style.half_length * style.head_fraction * scale
    edge_w = style.outline * ti.min(ti.max((hws * f32(2.0 / supersample) - f32(1.5)) / f32(3.0),
                                           f32(0.0)), f32(1.0))
    colours = ti.Vector([pack_rgb(rgb * dim), pack_rgb(rgb * (dim * (f32(1.0) - edge_w)))])
    return a, c, ti.Vector([hws, hwh, style.head_fraction, hlen]), colours


@ti.func
def segment_primitive(start, end, frame: ti.template(), style: ti.template()):
    """The segment from ``start`` to ``end`` (vec3 each): (a, c, shape, colours), see the
    module; ``style.min_half_px`` subpixels wide, in ``style.segment_colour`` darkened with
    the depth of its midpoint, no silhouette."""
    a = project(frame.screen, start)
    c = project(frame.screen, end)
    dim = depth_dim(f32(0.5) * (a[2] + c[2]), frame, style)
    inner = pack_rgb(style.segment_colour * dim)
    return a, c, ti.Vector([style.min_half_px, f32(0.0), f32(0.0), f32(0.0)]), ti.Vector([inner, inner])
