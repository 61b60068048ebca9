"""Geometry of the periodic box and its cell grid (Taichi functions, no fields).

``grid`` is the batch's :class:`~taichi_school.engine.grid.Grid`, passed as
``ti.template()``; its attributes are compile-time constants:

- ``L`` (3 floats): box lengths, in r_e;
- ``n`` (3 ints): cells per axis, ``n_k >= 3``; ``h`` (3 floats): cell sizes
  ``h_k = L_k / n_k >= r_e``;
- ``n_cells = n_x n_y n_z``; ``slab = n_y n_z``, the cells of one x-slab.

Cells are numbered x-major: cell (c_x, c_y, c_z) is ``(c_x n_y + c_y) n_z + c_z``.
"""
import taichi as ti


@ti.func
def minimum_image(d, grid: ti.template()):
    """The displacement ``d`` (vec3) folded into [-L/2, L/2] per axis.

    Both ends lie within about one box length of [0, L) (stage positions can step slightly
    outside), so one conditional shift suffices, much cheaper than a division and a
    rounding per axis.
    """
    # Selects, not branches: Taichi keeps a vector whose components are assigned under
    # an ``if`` in memory; the values are the same.
    L = ti.Vector([grid.L[0], grid.L[1], grid.L[2]])
    return ti.select(d > 0.5 * L, d - L, ti.select(d < -0.5 * L, d + L, d))


@ti.func
def cell_coordinates(x, grid: ti.template()):
    """Integer cell coordinates (ivec3) of the position ``x`` (vec3), periodic in every axis:
    ``floor(x_k / h_k) mod n_k``."""
    c = ti.Vector([0, 0, 0])
    for k in ti.static(range(3)):
        ck = ti.cast(ti.floor(x[k] / grid.h[k]), ti.i32) % grid.n[k]
        # Taichi's % on ints follows C for negative operands.
        if ck < 0:
            ck += grid.n[k]
        c[k] = ck
    return c


@ti.func
def wrap_cell(c: ti.i32, n: ti.template()) -> ti.i32:
    """The cell coordinate ``c`` in [-n, 2n) folded into [0, n)."""
    w = c
    if w < 0:
        w += n
    elif w >= n:
        w -= n
    return w


@ti.func
def cell_index(c, grid: ti.template()) -> ti.i32:
    """The flat index of the cell with coordinates ``c`` (ivec3, each in [0, n_k))."""
    return (c[0] * grid.n[1] + c[1]) * grid.n[2] + c[2]


@ti.func
def unflatten_cell(c: ti.i32, grid: ti.template()):
    """The cell coordinates (ivec3) of the flat cell index ``c``."""
    return ti.Vector([c // grid.slab, (c // grid.n[2]) % grid.n[1], c % grid.n[2]])
