"""The terms of Ito & Uchida's equation of motion, one ``ti.func`` each.

S. Ito and N. Uchida, J. Phys. Soc. Jpn. 91, 064806 (2022), arXiv:2106.05892;
and "Effect of gravitational field on collective motion of fish" (EPL):

    tau0 dv_i/dt = (v0 - |v_i|) v_i/|v_i|                                   self-propulsion
                 + 1/|L_i| sum_{j in L_i} g(|r_ij|) (v_j - v_i)              alignment
                 + 1/|L_i| sum_{j in L_i} g(|r_ij|) (v_r r_ij/|r_ij| - v_i)  repulsion
                 + Lambda_i/|A_i| sum_{j in A_i} (v_a r_ji/|r_ji| - v_i)     attraction
                 - zeta v_{z,i} e_z                                          gravity

with g(r) = r_b/r for r <= r_b, else 1. ``model`` is a NamedTuple of
compile-time constants (r_e, r_b, r_a, v0, v_r, v_a, tau0); the control
parameters N_u, lambda and zeta are per replica and read from fields.
Lengths are in r_e, times in tau0; every vector is a vec3.
"""
import taichi as ti

from .neighbours import cell_coordinates, minimum_image, nearest_within, wrap_cell


@ti.func
def unit_or_zero(d):
    """d/|d|, or the zero vector where |d| = 0 (no direction, never NaN)."""
    length = d.norm()
    result = ti.Vector([0.0, 0.0, 0.0])
    if length > 0:
        result = d / length
    return result


@ti.func
def self_propulsion(v, model: ti.template()):
    """(v0 - |v|) v/|v|; a zero velocity has no heading and gives 0."""
    return (model.v0 - v.norm()) * unit_or_zero(v)


@ti.func
def excluded_volume(distance, model: ti.template()):
    """g(r) = r_b / r for 0 < r <= r_b, else 1 (coincident agents: 1, see README)."""
    g = 1.0
    if distance <= model.r_b and distance > 0:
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
def attraction_pair(r_ij, v_i, model: ti.template()):
    """v_a r_ji/|r_ji| - v_i: pulls i towards j."""
    return model.v_a * unit_or_zero(-r_ij) - v_i


@ti.func
def gravity(v, zeta):
    """-zeta v_z e_z: damping of vertical motion."""
    return ti.Vector([0.0, 0.0, -zeta * v[2]])


@ti.func
def local_interactions(positions: ti.template(), velocities: ti.template(), buffer: ti.i32,
                       r: ti.i32, i: ti.i32, N_u: ti.i32, grid: ti.template(), model: ti.template(),
                       cell_start: ti.template(), cell_agents: ti.template(), capacity: ti.template()):
    """Alignment and repulsion averaged over L_i, the N_u nearest within r_e.

    Returns (alignment, repulsion, |L_i|, L_i indices padded with -1). Pairs are
    summed in the (distance, index) order of L_i, which fixes the rounding.
    """
    neighbours, _, count = nearest_within(positions, buffer, r, i, N_u, model.r_e * model.r_e,
                                          grid, cell_start, cell_agents, capacity)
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
    return alignment, repulsion, count, neighbours


@ti.func
def attraction_shell(positions: ti.template(), velocities: ti.template(), buffer: ti.i32,
                     r: ti.i32, i: ti.i32, grid: ti.template(), model: ti.template(),
                     cell_start: ti.template(), cell_agents: ti.template()):
    """Sum over A_i = {j : r_e < |r_ij| <= r_a} of (v_a r_ji/|r_ji| - v_i), and |A_i|.

    Visits every cell within ``grid.reach`` cells of i; an axis whose window
    would wrap onto itself is scanned once in full (``grid.full``), so no agent
    is counted twice. Cells are visited in a fixed order, agents by index.
    Where the window has more cells than the school has agents
    (``grid.shell_scan_all``), every agent is visited in index order instead.
    """
    xi = positions[buffer, r, i]
    vi = velocities[buffer, r, i]
    ci = cell_coordinates(xi, grid)
    base = ti.Vector([0, 0, 0])
    for k in ti.static(range(3)):
        if ti.static(grid.full[k]):
            base[k] = 0
        else:
            base[k] = ci[k] - grid.reach[k]
    total = ti.Vector([0.0, 0.0, 0.0])
    size = 0
    inner2 = model.r_e * model.r_e
    outer2 = model.r_a * model.r_a
    if ti.static(grid.shell_scan_all):
        # The window holds more cells than there are agents: visiting every
        # agent once is cheaper, and exact all the same.
        for j in range(grid.n_agents):
            r_ij = minimum_image(xi - positions[buffer, r, j], grid)
            d2 = r_ij.dot(r_ij)
            if d2 > inner2 and d2 <= outer2:
                total += attraction_pair(r_ij, vi, model)
                size += 1
    else:
        for tx in range(grid.window[0]):
            cx = wrap_cell(base[0] + tx, grid.n[0])
            for ty in range(grid.window[1]):
                cy = wrap_cell(base[1] + ty, grid.n[1])
                row = (cx * grid.n[1] + cy) * grid.n[2]
                for tz in range(grid.window[2]):
                    c = row + wrap_cell(base[2] + tz, grid.n[2])
                    for a in range(cell_start[r, c], cell_start[r, c + 1]):
                        j = cell_agents[r, a]
                        r_ij = minimum_image(xi - positions[buffer, r, j], grid)
                        d2 = r_ij.dot(r_ij)
                        if d2 > inner2 and d2 <= outer2:
                            total += attraction_pair(r_ij, vi, model)
                            size += 1
    return total, size


@ti.func
def equation_of_motion_terms(positions: ti.template(), velocities: ti.template(), buffer: ti.i32,
                             r: ti.i32, i: ti.i32, N_u: ti.i32, attraction_strength, zeta,
                             grid: ti.template(), model: ti.template(),
                             cell_start: ti.template(), cell_agents: ti.template(),
                             capacity: ti.template()):
    """Every term of Eq. (1) (right-hand side, before dividing by tau0) for agent i.

    Returns (self_propulsion, alignment, repulsion, attraction, gravity, |L_i|,
    |A_i|, L_i). The attraction shell is only searched where Lambda_i != 0.
    """
    vi = velocities[buffer, r, i]
    alignment, repulsion, count, neighbours = local_interactions(
        positions, velocities, buffer, r, i, N_u, grid, model, cell_start, cell_agents, capacity)
    attraction = ti.Vector([0.0, 0.0, 0.0])
    shell_size = 0
    if attraction_strength != 0:
        shell_sum, shell_size = attraction_shell(positions, velocities, buffer, r, i, grid, model,
                                                 cell_start, cell_agents)
        if shell_size > 0:
            attraction = attraction_strength / shell_size * shell_sum
    return (self_propulsion(vi, model), alignment, repulsion, attraction, gravity(vi, zeta),
            count, shell_size, neighbours)


@ti.func
def acceleration_from_terms(propulsion, alignment, repulsion, attraction, damping, model: ti.template()):
    """dv/dt = (sum of the terms of Eq. (1)) / tau0: the one place they are summed."""
    return (propulsion + alignment + repulsion + attraction + damping) / model.tau0
