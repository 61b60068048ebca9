"""Cell lists and neighbour selection on a periodic box (Taichi).

The cell list is a counting sort, rebuilt from scratch at every step start
(and at every stage of a step run in exact mode, see ``step.py``), serially
per replica (one thread per replica; it costs about 0.1 ms at N = 3000, less
than waking the thread pool for the passes of a parallel sort): count agents
per cell, prefix sum, scatter agent indices in descending order from the end
of each cell's segment. Each segment is then sorted by agent index, so every
later sum runs in a fixed order and results do not depend on the thread count. There is no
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
i32, ``agent_cell`` (R, N) i32, ``slab_offset`` (R, n_x) i32 (GPUs' parallel sort only).
"""
import taichi as ti


@ti.func
def minimum_image(d, grid: ti.template()):
    """Displacement ``d`` (vec3) folded into [-L/2, L/2] per axis.

    Both ends lie within about one box length of [0, L) (stage positions can
    step slightly outside), so one conditional shift suffices; it is much
    cheaper than a division and a rounding per axis.
    """
    # Selects, not branches: Taichi keeps a vector whose components are assigned under
    # an ``if`` in memory, which made this ten times slower; the values are the same.
    L = ti.Vector([grid.L[0], grid.L[1], grid.L[2]])
    return ti.select(d > 0.5 * L, d - L, ti.select(d < -0.5 * L, d + L, d))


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
def bin_replica(positions: ti.template(), buffer: ti.i32, r: ti.i32, grid: ti.template(),
                cells: ti.template()):
    """Counting-sort the agents of replica r (``positions[buffer, r]``) into cells, serially.

    Called once per replica inside a loop over replicas (one thread per replica):
    count agents per cell, exclusive prefix sum over the cells, then scatter the
    agents in descending index order from the end of each cell's segment, so each
    segment comes out sorted by index (every later sum runs in this fixed order;
    no sort pass, no atomics) and ``cells.count`` returns to all zero, as it must
    be on entry (occupancy is ``start[c + 1] - start[c]``).
    """
    N = cells.agents.shape[1]
    for i in range(N):
        c = cell_index(cell_coordinates(positions[buffer, r, i], grid), grid)
        cells.agent_cell[r, i] = c
        cells.count[r, c] = cells.count[r, c] + 1
    running = 0
    for c in range(grid.n_cells):
        running += cells.count[r, c]
        cells.start[r, c + 1] = running
    cells.start[r, 0] = 0
    for k in range(N):
        i = N - 1 - k
        c = cells.agent_cell[r, i]
        left = cells.count[r, c] - 1
        cells.count[r, c] = left
        cells.agents[r, cells.start[r, c] + left] = i


@ti.func
def build_cell_list(positions: ti.template(), buffer: ti.i32, grid: ti.template(),
                    cells: ti.template(), selected: ti.template(), everyone: ti.i32):
    """Counting-sort agents of ``positions[buffer]`` into cells (six parallel passes; on
    GPUs, where a thread per replica would be slow, instead of :func:`bin_replica`).

    Must be called at kernel top level so that each pass is its own parallel
    loop. Gives the cells :func:`bin_replica` gives. ``cells.count`` must be all zero on entry and is all zero again on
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
def row_pieces(first: ti.i32, last: ti.i32, n: ti.template()):
    """Cells [first, last] of one z-row (unwrapped, at most n of them) as at most two runs
    of wrapped cells, in scan order: (f0, l0) then (f1, l1), the second empty (l1 < f1)
    unless the row wraps. The agents of a run of cells are contiguous in the cell list,
    sorted by cell then index, so one loop visits them in the order the cells would."""
    f0 = first
    l0 = last
    f1 = 0
    l1 = -1
    if first < 0:
        f0 = first + n
        l0 = n - 1
        l1 = last
    elif last >= n:
        l0 = n - 1
        l1 = last - n
    return f0, l0, f1, l1


@ti.func
def piece_range(cells: ti.template(), r: ti.i32, row: ti.i32, f0: ti.i32, l0: ti.i32, f1: ti.i32,
                l1: ti.i32, piece: ti.i32):
    """[begin, end) in replica r's cell list of run ``piece`` (0 or 1) of :func:`row_pieces`
    in the z-row starting at cell ``row``."""
    begin = cells.start[r, row + f0]
    end = cells.start[r, row + l0 + 1]
    if piece == 1:
        begin = cells.start[r, row + f1]
        end = cells.start[r, row + l1 + 1]
    return begin, end


@ti.func
def precedes(d2a, ja, d2b, jb) -> ti.i32:
    """Order of neighbour candidates: by squared distance, ties by smaller index."""
    return (d2a < d2b) | ((d2a == d2b) & (ja < jb))


#: Squared distance and index of an empty slot (and of a candidate that is not offered):
#: farther than any candidate, so it never precedes a filled slot; indices are < 2^31 - 1.
EMPTY_D2 = 1e30
EMPTY_INDEX = 2147483647


@ti.func
def empty_slots(capacity: ti.template()):
    """Slots (squared distances, indices) for :func:`offer_candidate`, all empty."""
    return ti.Vector([EMPTY_D2] * capacity), ti.Vector([EMPTY_INDEX] * capacity)


@ti.func
def insert_candidate(candidate_d2, candidate_j: ti.i32, best_d2, best_index, capacity: ti.template(),
                     in_index_order: ti.template()):
    """Bounded-k insertion of candidate j into the sorted slots (best_d2, best_index).

    The candidate goes into the first slot it precedes and every later slot takes the
    entry of the one before it; what is shifted past the last slot is dropped. Each slot's
    comparison is with the candidate itself, so the comparisons are independent of one
    another. Empty slots hold (EMPTY_D2, EMPTY_INDEX), which every real candidate
    precedes, and an empty candidate precedes nothing. Where candidates come
    ``in_index_order`` (compile-time: increasing j, as in a Verlet list), each filled slot
    holds a smaller index than the candidate, so "precedes" is "nearer" and one comparison
    per slot does. Written with selects, not branches: Taichi keeps a vector whose
    components are assigned under an ``if`` in memory, which made this the costliest part
    of a stage.
    """
    took = 0  # an i32 like the comparisons (a bool would be narrowed on every assignment)
    incoming_d2 = candidate_d2
    incoming_j = candidate_j
    for s in ti.static(range(capacity)):
        held_d2 = best_d2[s]
        held_j = best_index[s]
        nearer = ti.cast(candidate_d2 < held_d2, ti.i32)
        if ti.static(not in_index_order):
            nearer = precedes(candidate_d2, candidate_j, held_d2, held_j)
        take = took | nearer
        best_d2[s] = ti.select(take, incoming_d2, held_d2)
        best_index[s] = ti.select(take, incoming_j, held_j)
        incoming_d2 = ti.select(take, held_d2, incoming_d2)
        incoming_j = ti.select(take, held_j, incoming_j)
        took = take
    return best_d2, best_index


@ti.func
def offer_candidate(d2, j: ti.i32, valid, best_d2, best_index, count: ti.i32, capacity: ti.template(),
                    in_index_order: ti.template()):
    """Insert j (squared distance d2) where ``valid``; returns the slots and the number of
    valid candidates offered so far (more than the filled slots once they are full). Slots
    beyond those the search uses may fill too: :func:`finish_slots` ignores them."""
    best_d2, best_index = insert_candidate(ti.select(valid, d2, EMPTY_D2), ti.select(valid, j, EMPTY_INDEX),
                                           best_d2, best_index, capacity, in_index_order)
    return best_d2, best_index, count + ti.select(valid, 1, 0)


@ti.func
def finish_slots(best_d2, best_index, offered: ti.i32, capacity_used: ti.i32, capacity: ti.template()):
    """The filled slots as the neighbour search returns them: (indices with -1 in unused
    slots, squared distances, count = min(offered, capacity_used))."""
    count = ti.min(offered, capacity_used)
    for s in ti.static(range(capacity)):
        best_index[s] = ti.select(s < count, best_index[s], -1)
    return best_index, best_d2, count


@ti.func
def nearest_in_cells(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                     query_cell, capacity_used: ti.i32, radius2, grid: ti.template(),
                     cells: ti.template(), capacity: ti.template()):
    """The up-to-``capacity_used`` nearest agents j != i with |r_ij|^2 <= ``radius2``.

    Scans the 27 cells around ``query_cell`` (ivec3), as 9 z-rows of 3; valid while every agent
    is within (h - sqrt(radius2))/2 of where it was binned. Ordered by squared
    distance with ties to the smaller index, so the result never depends on
    scan order. Returns (indices ivec[capacity], squared distances, count);
    unused slots hold index -1. ``capacity`` (compile-time) >= ``capacity_used``.
    """
    best_d2, best_index = empty_slots(capacity)
    offered = 0
    xi = positions[buffer, r, i]
    f0, l0, f1, l1 = row_pieces(query_cell[2] - 1, query_cell[2] + 1, grid.n[2])
    for k in range(9):
        row = (wrap_cell(query_cell[0] + k // 3 - 1, grid.n[0]) * grid.n[1]
               + wrap_cell(query_cell[1] + k % 3 - 1, grid.n[1])) * grid.n[2]
        for piece in range(2):
            begin, end = piece_range(cells, r, row, f0, l0, f1, l1, piece)
            for a in range(begin, end):
                j = cells.agents[r, a]
                d = minimum_image(xi - positions[buffer, r, j], grid)
                d2 = d.dot(d)
                best_d2, best_index, offered = offer_candidate(d2, j, (d2 <= radius2) & (j != i), best_d2,
                                                               best_index, offered, capacity, False)
    return finish_slots(best_d2, best_index, offered, capacity_used, capacity)


@ti.func
def unflatten_cell(c: ti.i32, grid: ti.template()):
    """Cell coordinates (ivec3) of the flat cell index c."""
    return ti.Vector([c // grid.slab, (c // grid.n[2]) % grid.n[1], c % grid.n[2]])


@ti.func
def nearest_in_candidates(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                          capacity_used: ti.i32, radius2, grid: ti.template(),
                          cells: ti.template(), candidates: ti.template(), capacity: ti.template(),
                          step_list: ti.template()):
    """As :func:`nearest_in_cells`, from i's Verlet list (all j within r_e + skin of where
    the list was built); an agent whose list overflowed scans its 27 cells instead.

    ``step_list`` (compile-time): 0 scan the Verlet list; 1 (stage 0) scan it and keep the
    agents that can be in L_i at a later stage of this step (see :func:`scan_candidates`)
    and L_i itself (``candidates.members``); 2 (stages 1-3) find L_i from that shorter
    list (:func:`again_in_step_list`, confirming stage 0's), or the Verlet list where it
    overflowed. Both hold every agent that the stage can choose, so L_i is the same either
    way. (Confirming the previous step's L_i at stage 0 the same way measured no faster
    and made the kernel compile 2 s longer.)"""
    best_index = ti.Vector([-1] * capacity)
    best_d2 = ti.Vector([0.0] * capacity)
    count = 0
    size = candidates.size[r, i]
    if size < 0:
        best_index, best_d2, count = nearest_in_cells(
            positions, buffer, r, i, unflatten_cell(cells.agent_cell[r, i], grid), capacity_used,
            radius2, grid, cells, capacity)
        if ti.static(step_list == 1):
            candidates.step_size[r, i] = -1
    elif ti.static(step_list == 2):
        if candidates.step_size[r, i] >= 0:
            best_index, best_d2, count = again_in_step_list(positions, buffer, r, i, capacity_used, radius2,
                                                            grid, candidates, capacity)
        else:
            best_index, best_d2, count = scan_list(positions, buffer, r, i, capacity_used, radius2, grid,
                                                   candidates, candidates.index, size, False, capacity)
    else:
        best_index, best_d2, count = scan_list(positions, buffer, r, i, capacity_used, radius2, grid,
                                               candidates, candidates.index, size, step_list == 1,
                                               capacity)
    if ti.static(step_list == 1):
        for s in ti.static(range(capacity)):
            candidates.members[r, i, s] = best_index[s]
        candidates.member_count[r, i] = count
    return best_index, best_d2, count


#: Relative margin on squared distances of :func:`again_in_step_list`: LLVM's fast math may fuse
#: a dot product into FMAs differently at two places in the code, so one |r_ij|^2 can differ
#: in its last bits between them (seen: a member of L_i 1 ulp beyond itself); 1e-6 is far
#: above that in f64 and f32, and a near-tie within it is settled by the full scan.
TIE_MARGIN = 1e-6


@ti.func
def again_in_step_list(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                       capacity_used: ti.i32, radius2, grid: ti.template(), candidates: ti.template(),
                       capacity: ti.template()):
    """L_i at stage 1-3 from i's step list (see :func:`nearest_in_candidates`), as
    :func:`scan_candidates` gives it, with less work where L_i keeps its stage-0 members
    (``candidates.members``).

    Let m be the largest squared distance of the ``capacity_used`` members now, and
    m' = m (1 + :data:`TIE_MARGIN`). If exactly ``capacity_used`` agents of the list lie
    within m', m' is inside r_e and no two members tie, then the members are the
    ``capacity_used`` nearest within r_e, in the order a full scan gives: the members are
    among those counted (each is within m, so within m' however its last bits round here,
    m being taken from its own distance), so every other
    agent of the list is beyond m', and an agent outside the list is beyond r_e (a member
    outside it would put m beyond r_e). Every comparison holds with the margin to spare,
    so the last bits of a distance (computed here and again in the full scan) cannot
    decide it. The members then only need sorting by distance, and a candidate costs a
    comparison instead of an insertion. Otherwise (fewer members at stage 0, a changed set,
    a near-tie) the list is scanned in full, so the result never depends on which path
    gave it."""
    best_index = ti.Vector([-1] * capacity)
    best_d2 = ti.Vector([0.0] * capacity)
    count = 0
    if interior(positions[buffer, r, i], grid):
        best_index, best_d2, count = again_in_step_list_at(positions, buffer, r, i, capacity_used, radius2,
                                                           grid, candidates, capacity, False)
    else:
        best_index, best_d2, count = again_in_step_list_at(positions, buffer, r, i, capacity_used, radius2,
                                                           grid, candidates, capacity, True)
    return best_index, best_d2, count


@ti.func
def again_in_step_list_at(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                          capacity_used: ti.i32, radius2, grid: ti.template(), candidates: ti.template(),
                          capacity: ti.template(), wrap: ti.template()):
    """:func:`again_in_step_list`; ``wrap`` as in :func:`scan_candidates`."""
    xi = positions[buffer, r, i]
    slot_d2, slot_index = empty_slots(capacity)
    for s in ti.static(range(capacity)):
        member = s < capacity_used
        j = ti.select(member, candidates.members[r, i, s], i)  # i: a safe index, not used
        d = list_displacement(xi, positions[buffer, r, j], grid, wrap)
        slot_d2, slot_index = insert_candidate(ti.select(member, d.dot(d), EMPTY_D2),
                                               ti.select(member, j, EMPTY_INDEX), slot_d2, slot_index,
                                               capacity, False)
    largest = 0.0
    separated = True
    for s in ti.static(range(capacity)):
        member = s < capacity_used
        largest = ti.select(member, slot_d2[s], largest)
        if ti.static(s > 0):
            separated = separated & ((not member) | (slot_d2[s] > slot_d2[s - 1] * (1.0 + TIE_MARGIN)))
    bound = largest * (1.0 + TIE_MARGIN)
    within = 0
    size = candidates.step_size[r, i]
    for a in range(size):
        j = candidates.step_index[r, i, a]
        d = list_displacement(xi, positions[buffer, r, j], grid, wrap)
        within += ti.select(d.dot(d) <= bound, 1, 0)
    best_index, best_d2, count = finish_slots(slot_d2, slot_index, capacity_used, capacity_used, capacity)
    confirmed = (candidates.member_count[r, i] >= capacity_used) & (within == capacity_used) & separated \
        & (bound <= radius2 * (1.0 - TIE_MARGIN))
    if not confirmed:
        best_index, best_d2, count = scan_candidates(positions, buffer, r, i, capacity_used, radius2, grid,
                                                     candidates, candidates.step_index, size, False,
                                                     capacity, wrap)
    return best_index, best_d2, count


@ti.func
def scan_list(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32, capacity_used: ti.i32,
              radius2, grid: ti.template(), candidates: ti.template(), index: ti.template(), size: ti.i32,
              keep: ti.template(), capacity: ti.template()):
    """:func:`scan_candidates` over ``index[r, i, 0:size]``, with the minimum image only for
    an agent that is not :func:`interior`; ``keep``: see there."""
    best_index = ti.Vector([-1] * capacity)
    best_d2 = ti.Vector([0.0] * capacity)
    count = 0
    if interior(positions[buffer, r, i], grid):
        best_index, best_d2, count = scan_candidates(positions, buffer, r, i, capacity_used, radius2, grid,
                                                     candidates, index, size, keep, capacity, False)
    else:
        best_index, best_d2, count = scan_candidates(positions, buffer, r, i, capacity_used, radius2, grid,
                                                     candidates, index, size, keep, capacity, True)
    return best_index, best_d2, count


@ti.func
def interior(x, grid: ti.template()):
    """Whether x is ``grid.interior_margin`` (r_e + 3 S) or more from every face of the box.

    Then every agent of its Verlet list (within r_e + S at the build, each moved less than
    S/2 since) is held in the same periodic image as x: its stored position (the wrapped
    start-of-step one, moved less than S/4 in the step) is within r_e + 2 S of x and more
    than S from every face, where no other image of it lies, so x - x_j is already the
    minimum image, which would return it unchanged."""
    m = grid.interior_margin
    inside = True
    for k in ti.static(range(3)):
        inside = inside & (x[k] >= m) & (x[k] < grid.L[k] - m)
    return inside


@ti.func
def list_displacement(xi, xj, grid: ti.template(), wrap: ti.template()):
    """xi - xj, folded by the minimum image where ``wrap`` (compile-time; see :func:`interior`)."""
    d = xi - xj
    if ti.static(wrap):
        d = minimum_image(d, grid)
    return d


@ti.func
def scan_candidates(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                    capacity_used: ti.i32, radius2, grid: ti.template(), candidates: ti.template(),
                    index: ti.template(), size: ti.i32, keep: ti.template(), capacity: ti.template(),
                    wrap: ti.template()):
    """The nearest of the agents ``index[r, i, 0:size]`` (see :func:`nearest_in_candidates`);
    ``wrap`` (compile-time): take the minimum image of each displacement (not needed, and
    skipped, for an :func:`interior` agent).

    ``keep`` (compile-time, stage 0): also write to ``candidates.step_index[r, i]`` every
    agent of the list that can be in L_i at a later stage of this step (``step_size`` -1
    where they overflow). Within a step no stage input is S/4 or more from the
    start-of-step position (a step where one is runs again in exact mode), so every
    distance |r_ij| changes by less than S/2: an agent beyond r_e + S/2 now is beyond r_e
    at every stage of the step. The others (plus a hair for rounding) are kept."""
    slot_d2, slot_index = empty_slots(capacity)
    offered = 0
    kept = 0
    reach = grid.step_list_reach + 1e-9
    reach2 = reach * reach
    last = candidates.step_index.shape[2] - 1
    xi = positions[buffer, r, i]
    for a in range(size):
        j = index[r, i, a]
        d = list_displacement(xi, positions[buffer, r, j], grid, wrap)
        d2 = d.dot(d)
        slot_d2, slot_index, offered = offer_candidate(d2, j, d2 <= radius2, slot_d2, slot_index,
                                                       offered, capacity, True)
        if ti.static(keep):
            # Stored at once and counted where kept (a branch per candidate mispredicts); the
            # field has one slot more than a part may hold, written over once it is full.
            candidates.step_index[r, i, ti.min(kept, last)] = j
            kept += ti.select(d2 <= reach2, 1, 0)
    if ti.static(keep):
        candidates.step_size[r, i] = ti.select(kept <= last, kept, -1)
    return finish_slots(slot_d2, slot_index, offered, capacity_used, capacity)


@ti.func
def build_candidate_lists(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32, radius2,
                          grid: ti.template(), cells: ti.template(), candidates: ti.template()):
    """Agent i's Verlet list: every j != i within ``radius2`` ((r_e + skin)^2) of it.

    Uses the cell list built from the same positions, row by row (z-rows of up to 3
    cells), skipping the neighbour cells that lie farther than the radius from xi
    (about a quarter of the 27), then sorts it by index (which the scans of the list rely
    on; L_i is still chosen by distance, ties to the smaller index). ``candidates.index`` is
    (R, N, C); a list that would exceed C is marked with size -1 and its
    agent scans cells instead (nothing is dropped).
    """
    xi = positions[buffer, r, i]
    ci = unflatten_cell(cells.agent_cell[r, i], grid)
    # Squared gaps from xi to the lower and upper neighbour cell per axis, less a hair
    # (binning rounds): cells farther than sqrt(radius2) hold no candidate and are skipped.
    low2 = ti.Vector([0.0, 0.0, 0.0])
    high2 = ti.Vector([0.0, 0.0, 0.0])
    for k in ti.static(range(3)):
        low = ti.max(xi[k] - ci[k] * grid.h[k] - 1e-6 * grid.h[k], 0.0)
        high = ti.max((ci[k] + 1) * grid.h[k] - xi[k] - 1e-6 * grid.h[k], 0.0)
        low2[k] = low * low
        high2[k] = high * high
    size = 0
    list_capacity = candidates.index.shape[2] - 1  # C; slot C is scratch
    for k in range(9):
        ox = k // 3 - 1
        oy = k % 3 - 1
        gap2 = ti.select(ox < 0, low2[0], ti.select(ox > 0, high2[0], 0.0)) \
            + ti.select(oy < 0, low2[1], ti.select(oy > 0, high2[1], 0.0))
        if gap2 <= radius2:
            first = ci[2] - ti.select(gap2 + low2[2] <= radius2, 1, 0)
            last = ci[2] + ti.select(gap2 + high2[2] <= radius2, 1, 0)
            f0, l0, f1, l1 = row_pieces(first, last, grid.n[2])
            row = (wrap_cell(ci[0] + ox, grid.n[0]) * grid.n[1] + wrap_cell(ci[1] + oy, grid.n[1])) * grid.n[2]
            for piece in range(2):
                begin, end = piece_range(cells, r, row, f0, l0, f1, l1, piece)
                for a in range(begin, end):
                    j = cells.agents[r, a]
                    d = minimum_image(xi - positions[buffer, r, j], grid)
                    # Stored at once and counted where it belongs (a branch here mispredicts
                    # on every other agent); the field has one slot more than a list may
                    # hold, written over once the list is full.
                    candidates.index[r, i, ti.min(size, list_capacity)] = j
                    size += ti.select((d.dot(d) <= radius2) & (j != i), 1, 0)
    if size > list_capacity:
        size = -1
    # In index order (an insertion sort of a dozen entries, at a rebuild only), so that
    # the scans of the list need one comparison per slot (see insert_candidate).
    for a in range(1, ti.max(size, 0)):
        key = candidates.index[r, i, a]
        b = a - 1
        while b >= 0 and candidates.index[r, i, b] > key:
            candidates.index[r, i, b + 1] = candidates.index[r, i, b]
            b -= 1
        candidates.index[r, i, b + 1] = key
    candidates.size[r, i] = size
