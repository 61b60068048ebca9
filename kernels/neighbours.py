"""Cell lists and neighbour selection on a periodic box (Taichi).

The cell list is a counting sort, rebuilt from scratch at every step start
(and at every stage of a step run in exact mode, see ``step.py``): count
agents per cell, exclusive prefix sum, scatter agent indices, then sort each
cell's segment by agent index. The last step makes every later sum run in a
fixed order, so results do not depend on the thread count. There is no
per-cell capacity, so no density can overflow it. Verlet lists (every agent
within r_e + skin) are built from it; a list too long for its capacity is
marked and its agent scans cells instead.

Geometry (``grid``) is a plain Python object passed as ``ti.template()``; its
attributes are compile-time constants:

- ``L`` (3 floats), box lengths; ``n`` (3 ints), cells per axis, ``n_k >= 3``;
  ``h`` (3 floats), cell sizes ``h_k = L_k / n_k >= r_e``;
  ``n_cells = n_x n_y n_z``; ``slab = n_y n_z`` cells per x-slab;
  ``reach`` (3 ints) = ceil((r_a + skin) / h_k), cells to search for the attraction shell;
  ``skin`` S = min(h_k) - r_e (see ``step.py`` for how it keeps lists and cells valid).

Field shapes: ``positions`` (B, R, N) vec3 (B stage buffers), ``cell_count``
(R, n_cells) i32, ``cell_start`` (R, n_cells + 1) i32, ``cell_agents`` (R, N)
i32, ``agent_cell`` (R, N) i32, ``slab_offset`` (R, n_x) i32.
"""
import taichi as ti


@ti.func
def minimum_image(d, grid: ti.template()):
    """Displacement ``d`` (vec3) folded into [-L/2, L/2] per axis.

    Both ends lie within about one box length of [0, L) (stage positions can
    step slightly outside), so one conditional shift suffices; it is much
    cheaper than a division and a rounding per axis.
    """
    for k in ti.static(range(3)):
        if d[k] > 0.5 * grid.L[k]:
            d[k] -= grid.L[k]
        elif d[k] < -0.5 * grid.L[k]:
            d[k] += grid.L[k]
    return d


@ti.func
def cell_coordinates(x, grid: ti.template()):
    """Integer cell coordinates (ivec3) of position ``x``, periodic in every axis."""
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
    """Cell coordinate ``c`` in [-n, 2n) folded into [0, n)."""
    w = c
    if w < 0:
        w += n
    elif w >= n:
        w -= n
    return w


@ti.func
def cell_index(c, grid: ti.template()) -> ti.i32:
    return (c[0] * grid.n[1] + c[1]) * grid.n[2] + c[2]


@ti.func
def build_cell_list(positions: ti.template(), buffer: ti.i32, grid: ti.template(),
                    cells: ti.template(), selected: ti.template(), everyone: ti.i32):
    """Counting-sort agents of ``positions[buffer]`` into cells (six parallel passes).

    Must be called at kernel top level so that each pass is its own parallel
    loop. ``cells.count`` must be all zero on entry and is all zero again on
    exit (occupancy is ``start[c + 1] - start[c]``). Unless ``everyone`` is
    nonzero, only replicas r with ``selected[r] != 0`` are rebuilt and the
    others keep their cells.
    """
    R = cells.agents.shape[0]
    N = cells.agents.shape[1]
    for r, i in cells.agents:
        if everyone != 0 or selected[r] != 0:
            c = cell_index(cell_coordinates(positions[buffer, r, i], grid), grid)
            cells.agent_cell[r, i] = c
            ti.atomic_add(cells.count[r, c], 1)
    for r, s in cells.slab_offset:
        if everyone != 0 or selected[r] != 0:
            total = 0
            for q in range(grid.slab):
                total += cells.count[r, s * grid.slab + q]
            cells.slab_offset[r, s] = total
    for r in range(R):
        if everyone != 0 or selected[r] != 0:
            running = 0
            for s in range(grid.n[0]):
                total = cells.slab_offset[r, s]
                cells.slab_offset[r, s] = running
                running += total
            cells.start[r, grid.n_cells] = N
    for r, s in cells.slab_offset:
        if everyone != 0 or selected[r] != 0:
            running = cells.slab_offset[r, s]
            for q in range(grid.slab):
                c = s * grid.slab + q
                cells.start[r, c] = running
                running += cells.count[r, c]
                cells.count[r, c] = 0
    for r, i in cells.agents:
        if everyone != 0 or selected[r] != 0:
            c = cells.agent_cell[r, i]
            slot = cells.start[r, c] + ti.atomic_add(cells.count[r, c], 1)
            cells.agents[r, slot] = i
    for r, c in cells.count:
        if everyone != 0 or selected[r] != 0:
            begin = cells.start[r, c]
            end = cells.start[r, c + 1]
            # Scatter order depends on thread scheduling; sort each segment by index.
            for a in range(begin + 1, end):
                key = cells.agents[r, a]
                b = a - 1
                while b >= begin and cells.agents[r, b] > key:
                    cells.agents[r, b + 1] = cells.agents[r, b]
                    b -= 1
                cells.agents[r, b + 1] = key
            cells.count[r, c] = 0


@ti.func
def neighbour_cell(centre, k: ti.i32, grid: ti.template()) -> ti.i32:
    """Flat index of the k-th (0..26) of the 27 cells around cell ``centre`` (ivec3),
    periodic; k runs over the offsets (-1..1)^3 in x-major order."""
    cx = wrap_cell(centre[0] + k // 9 - 1, grid.n[0])
    cy = wrap_cell(centre[1] + (k // 3) % 3 - 1, grid.n[1])
    cz = wrap_cell(centre[2] + k % 3 - 1, grid.n[2])
    return (cx * grid.n[1] + cy) * grid.n[2] + cz


@ti.func
def precedes(d2a, ja, d2b, jb) -> ti.i32:
    """Order of neighbour candidates: by squared distance, ties by smaller index."""
    return (d2a < d2b) or (d2a == d2b and ja < jb)


@ti.func
def insert_candidate(candidate_d2, candidate_j: ti.i32, best_d2, best_index, count: ti.i32,
                     capacity_used: ti.i32, capacity: ti.template()):
    """Bounded-k insertion of candidate j into the sorted slots (best_d2, best_index).

    The candidate swaps with every filled slot it precedes, carrying the
    displaced entry on; the entry pushed past slot ``capacity_used`` - 1 is
    dropped; an empty slot takes it and stops. Returns the updated slots and count.
    """
    for s in ti.static(range(capacity)):
        if s < capacity_used and candidate_j >= 0:
            if s >= count:
                best_d2[s] = candidate_d2
                best_index[s] = candidate_j
                candidate_j = -1
            elif precedes(candidate_d2, candidate_j, best_d2[s], best_index[s]):
                held_d2 = best_d2[s]
                held_j = best_index[s]
                best_d2[s] = candidate_d2
                best_index[s] = candidate_j
                candidate_d2 = held_d2
                candidate_j = held_j
    if count < capacity_used:
        count += 1
    return best_d2, best_index, count


@ti.func
def nearest_in_cells(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                     query_cell, capacity_used: ti.i32, radius2, grid: ti.template(),
                     cells: ti.template(), capacity: ti.template()):
    """The up-to-``capacity_used`` nearest agents j != i with |r_ij|^2 <= ``radius2``.

    Scans the 27 cells around ``query_cell`` (ivec3); valid while every agent
    is within (h - sqrt(radius2))/2 of where it was binned. Ordered by squared
    distance with ties to the smaller index, so the result never depends on
    scan order. Returns (indices ivec[capacity], squared distances, count);
    unused slots hold index -1. ``capacity`` (compile-time) >= ``capacity_used``.
    """
    best_index = ti.Vector([-1] * capacity)
    best_d2 = ti.Vector([0.0] * capacity)
    count = 0
    xi = positions[buffer, r, i]
    for k in range(27):
        c = neighbour_cell(query_cell, k, grid)
        for a in range(cells.start[r, c], cells.start[r, c + 1]):
            j = cells.agents[r, a]
            d = minimum_image(xi - positions[buffer, r, j], grid)
            d2 = d.dot(d)
            if d2 <= radius2 and j != i:
                best_d2, best_index, count = insert_candidate(
                    d2, j, best_d2, best_index, count, capacity_used, capacity)
    return best_index, best_d2, count


@ti.func
def unflatten_cell(c: ti.i32, grid: ti.template()):
    """Cell coordinates (ivec3) of the flat cell index c."""
    return ti.Vector([c // grid.slab, (c // grid.n[2]) % grid.n[1], c % grid.n[2]])


@ti.func
def nearest_in_candidates(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                          capacity_used: ti.i32, radius2, grid: ti.template(),
                          cells: ti.template(), candidates: ti.template(), capacity: ti.template()):
    """As :func:`nearest_in_cells`, from i's Verlet list (all j within r_e + skin of where
    the list was built); an agent whose list overflowed scans its 27 cells instead."""
    best_index = ti.Vector([-1] * capacity)
    best_d2 = ti.Vector([0.0] * capacity)
    count = 0
    size = candidates.size[r, i]
    if size < 0:
        best_index, best_d2, count = nearest_in_cells(
            positions, buffer, r, i, unflatten_cell(cells.agent_cell[r, i], grid), capacity_used,
            radius2, grid, cells, capacity)
    else:
        xi = positions[buffer, r, i]
        for a in range(size):
            j = candidates.index[r, i, a]
            d = minimum_image(xi - positions[buffer, r, j], grid)
            d2 = d.dot(d)
            if d2 <= radius2:
                best_d2, best_index, count = insert_candidate(
                    d2, j, best_d2, best_index, count, capacity_used, capacity)
    return best_index, best_d2, count


@ti.func
def build_candidate_lists(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32, radius2,
                          grid: ti.template(), cells: ti.template(), candidates: ti.template()):
    """Agent i's Verlet list: every j != i within ``radius2`` ((r_e + skin)^2) of it.

    Uses the cell list built from the same positions. ``candidates.index`` is
    (R, N, C); a list that would exceed C is marked with size -1 and its
    agent scans cells instead (nothing is dropped).
    """
    xi = positions[buffer, r, i]
    ci = unflatten_cell(cells.agent_cell[r, i], grid)
    size = 0
    for k in range(27):
        c = neighbour_cell(ci, k, grid)
        for a in range(cells.start[r, c], cells.start[r, c + 1]):
            j = cells.agents[r, a]
            d = minimum_image(xi - positions[buffer, r, j], grid)
            if d.dot(d) <= radius2 and j != i and size >= 0:
                if size < candidates.index.shape[2]:
                    candidates.index[r, i, size] = j
                    size += 1
                else:
                    size = -1
    candidates.size[r, i] = size
