"""The terms of Ito & Uchida's equation of motion, one ``ti.func`` each, and their sum.

Eq. (1) (``docs/model.md`` §1), for agent i:

    tau0 dv_i/dt = (v0 - |v_i|) v_i/|v_i|                                   self-propulsion
                 + 1/|L_i| sum_{j in L_i} g(|r_ij|) (v_j - v_i)              alignment
                 + 1/|L_i| sum_{j in L_i} g(|r_ij|) (v_r r_ij/|r_ij| - v_i)  repulsion
                 + Lambda_i/|A_i| sum_{j in A_i} (v_a r_ji/|r_ji| - v_i)     attraction
                 - zeta v_{z,i} e_z                                          gravity

with g(r) = r_b/r for r <= r_b, else 1, and r_ij = r_i - r_j (minimum image). Each term
function returns a term of the right-hand side (a speed, r_e/tau0); :func:`acceleration`
is the one place they are added up, for the stepping kernels and the diagnostics alike.
``model`` is a NamedTuple of compile-time constants (r_e, r_b, r_a, v0, v_r, v_a, tau0,
...); the control parameters N_u, lambda and zeta are per replica and read from fields.
Lengths are in r_e, times in tau0; every vector is a vec3.
"""
import taichi as ti

from .cells import piece_range, row_pieces
from .periodic import minimum_image, wrap_cell


@ti.func
def unit_or_zero(d):
    """d/|d|, or the zero vector where |d| = 0 (no direction, never NaN)."""
    length = d.norm()
    # Selects, not a branch (a vector assigned under an ``if`` is kept in memory); the
    # division is the same one, by 1 where it is thrown away.
    return ti.select(length > 0, d / ti.select(length > 0, length, 1.0), 0.0)


@ti.func
def self_propulsion(v, model: ti.template()):
    """(v0 - |v|) v/|v|; a zero velocity has no heading and gives 0."""
    return (model.v0 - v.norm()) * unit_or_zero(v)


@ti.func
def excluded_volume(distance, model: ti.template()):
    """g(r) = r_b / r for 0 < r <= r_b, else 1 (coincident agents: 1, docs/model.md §1.8)."""
    g = 1.0
    if (distance <= model.r_b) & (distance > 0):
        g = model.r_b / distance
    return g


@ti.func
def alignment_pair(g, v_i, v_j):
    """g(|r_ij|) (v_j - v_i)."""
    return g * (v_j - v_i)


@ti.func
def repulsion_pair(g, r_ij, v_i, model: ti.template()):
    """g(|r_ij|) (v_r r_ij/|r_ij| - v_i): pushes i away from j."""
    return g * (model.v_r * unit_or_zero(r_ij) - v_i)


@ti.func
def shell_direction(xi, xj, grid: ti.template(), model: ti.template()):
    """(r_ij/|r_ij|, 1) for j in i's attraction shell (r_e < |r_ij| <= r_a), else (0, 0): one
    term of the direction sum of :func:`attraction_sum` and of |A_i|.

    Selects, not a branch: about half the agents of the cells scanned are in A_i, so a
    branch mispredicted often, and without one LLVM vectorises the loops that call this
    (8 agents an iteration with AVX-512)."""
    r_ij = minimum_image(xi - xj, grid)
    d2 = r_ij.dot(r_ij)
    in_shell = (d2 > model.r_e * model.r_e) & (d2 <= model.r_a * model.r_a)
    inverse = 1.0 / ti.sqrt(ti.select(in_shell, d2, 1.0))
    return ti.select(in_shell, r_ij * inverse, 0.0), ti.select(in_shell, 1, 0)


@ti.func
def attraction_sum(direction_sum, shell_size, v_i, model: ti.template()):
    """sum_{j in A_i} (v_a r_ji/|r_ji| - v_i) = -v_a sum_{j in A_i} r_ij/|r_ij| - |A_i| v_i,
    from the sum of the unit vectors r_ij/|r_ij| (``direction_sum``) and |A_i|."""
    return -model.v_a * direction_sum - shell_size * v_i


@ti.func
def gravity(v, zeta):
    """-zeta v_z e_z: damping of vertical motion."""
    return ti.Vector([0.0, 0.0, -zeta * v[2]])


@ti.func
def local_interactions(positions: ti.template(), velocities: ti.template(), buffer: ti.i32,
                       r: ti.i32, i: ti.i32, neighbours, count: ti.i32, grid: ti.template(),
                       model: ti.template(), capacity: ti.template()):
    """Alignment and repulsion averaged over L_i (``neighbours``, ``count`` = |L_i|).

    Pairs are summed in the (distance, index) order of L_i, which fixes the
    rounding; an empty L_i gives zero.
    """
    xi = positions[buffer, r, i]
    vi = velocities[buffer, r, i]
    alignment = ti.Vector([0.0, 0.0, 0.0])
    repulsion = ti.Vector([0.0, 0.0, 0.0])
    for s in ti.static(range(capacity)):
        if s < count:
            j = neighbours[s]
            r_ij = minimum_image(xi - positions[buffer, r, j], grid)
            g = excluded_volume(r_ij.norm(), model)
            alignment += alignment_pair(g, vi, velocities[buffer, r, j])
            repulsion += repulsion_pair(g, r_ij, vi, model)
    if count > 0:
        alignment /= count
        repulsion /= count
    return alignment, repulsion


@ti.func
def axis_cell_range(x, reach_radius, k: ti.template(), grid: ti.template()):
    """Unwrapped cell indices [first, last] along axis k within ``reach_radius`` of x.

    An axis whose search window would wrap onto itself (``grid.full[k]``)
    is scanned once in full instead.
    """
    first = 0
    last = grid.n[k] - 1
    if ti.static(not grid.full[k]):
        # A hair of margin: extra cells cost little, a missed one is a wrong sum.
        margin = reach_radius + 1e-6 * grid.h[k]
        first = ti.cast(ti.floor((x - margin) / grid.h[k]), ti.i32)
        last = ti.cast(ti.floor((x + margin) / grid.h[k]), ti.i32)
    return first, last


@ti.func
def gap_to_cell(x, q: ti.i32, k: ti.template(), grid: ti.template()):
    """Distance along axis k from x to the unwrapped cell q (0 on full axes: no pruning)."""
    gap = 0.0
    if ti.static(not grid.full[k]):
        gap = ti.max(0.0, q * grid.h[k] - x, x - (q + 1) * grid.h[k])
    return gap


@ti.func
def attraction_shell_block(positions: ti.template(), velocities: ti.template(), buffer: ti.i32,
                           r: ti.i32, i: ti.i32, query, query_radius, block: ti.i32,
                           grid: ti.template(), model: ti.template(), cells: ti.template()):
    """Block ``block`` (0 .. grid.shell_blocks - 1) of the sum over A_i of r_ij/|r_ij|,
    and its number of agents (see :func:`attraction_shell`).

    Block b is the x-slab of cells ``first + b`` of the window that meets the ball of
    ``query_radius`` about ``query`` (nothing where the window has fewer slabs), the
    y range shrinking with the x gap and the z range with both, in a fixed order,
    agents by index within a cell. Where the ball's window has more cells than the
    school has agents (``grid.shell_scan_all``) block b is the b-th run of agent indices.
    """
    xi = positions[buffer, r, i]
    total = ti.Vector([0.0, 0.0, 0.0])
    size = 0
    if ti.static(grid.shell_scan_all):
        run = (grid.n_agents + grid.shell_blocks - 1) // grid.shell_blocks
        for j in range(block * run, ti.min((block + 1) * run, grid.n_agents)):
            direction, counted = shell_direction(xi, positions[buffer, r, j], grid, model)
            total += direction
            size += counted
    else:
        reach2 = query_radius * query_radius
        x_first, x_last = axis_cell_range(query[0], query_radius, 0, grid)
        qx = x_first + block
        if qx <= x_last:
            gx = gap_to_cell(query[0], qx, 0, grid)
            rest_x = reach2 - gx * gx
            y_first, y_last = axis_cell_range(query[1], ti.sqrt(ti.max(rest_x, 0.0)), 1, grid)
            cx = wrap_cell(qx, grid.n[0])
            for qy in range(y_first, y_last + 1):
                gy = gap_to_cell(query[1], qy, 1, grid)
                rest_y = rest_x - gy * gy
                z_first, z_last = axis_cell_range(query[2], ti.sqrt(ti.max(rest_y, 0.0)), 2, grid)
                row = (cx * grid.n[1] + wrap_cell(qy, grid.n[1])) * grid.n[2]
                # The row's cells z_first..z_last are one or two runs of the cell list:
                # the same agents in the same order as cell by cell, in fewer loops.
                f0, l0, f1, l1 = row_pieces(z_first, z_last, grid.n[2])
                for piece in range(2):
                    begin, end = piece_range(cells, r, row, f0, l0, f1, l1, piece)
                    for a in range(begin, end):
                        direction, counted = shell_direction(xi, positions[buffer, r, cells.agents[r, a]],
                                                             grid, model)
                        total += direction
                        size += counted
    return total, size


@ti.func
def attraction_shell(positions: ti.template(), velocities: ti.template(), buffer: ti.i32,
                     r: ti.i32, i: ti.i32, query, query_radius, grid: ti.template(),
                     model: ti.template(), cells: ti.template()):
    """Sum over A_i = {j : r_e < |r_ij| <= r_a} of (v_a r_ji/|r_ji| - v_i), and |A_i|.

    Visits only the cells that meet the ball of ``query_radius`` about
    ``query`` (i's position when the cells were built; the radius is r_a plus
    the skin when positions have moved since). The sum is taken per block (an
    x-slab of cells, :func:`attraction_shell_block`) and the blocks' sums are added
    in block order, a fixed order that does not depend on threads. What is summed is
    r_ij/|r_ij| (:func:`attraction_sum` makes the sum of Eq. (1) of it once): fewer
    operations a pair than the term itself.
    """
    directions = ti.Vector([0.0, 0.0, 0.0])
    size = 0
    for block in range(grid.shell_blocks):
        part, count = attraction_shell_block(positions, velocities, buffer, r, i, query, query_radius,
                                             block, grid, model, cells)
        directions += part
        size += count
    return attraction_sum(directions, size, velocities[buffer, r, i], model), size


@ti.func
def attraction_term(strength, shell_sum, shell_size: ti.i32):
    """Lambda_i/|A_i| sum_{j in A_i} (v_a r_ji/|r_ji| - v_i); an empty A_i gives zero."""
    attraction = ti.Vector([0.0, 0.0, 0.0])
    if shell_size > 0:
        attraction = strength / shell_size * shell_sum
    return attraction


@ti.func
def acceleration(propulsion, alignment, repulsion, attraction, damping, model: ti.template()):
    """dv_i/dt of Eq. (1): the five terms (vec3 each, r_e/tau0), added left to right in the
    order of the equation, divided by tau0 (r_e/tau0^2).

    The one place the terms are summed: the stepping stages and the diagnostic kernel both
    call it, so ``Simulation.acceleration()`` is the derivative the integrator uses.
    """
    return (propulsion + alignment + repulsion + attraction + damping) / model.tau0
