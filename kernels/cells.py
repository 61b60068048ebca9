"""The cell list of each replica: a counting sort of its agents into the cells of the grid.

Rebuilt from scratch at every step start (and at every stage of a step run in exact mode,
see ``step.py``). On the CPU each replica is sorted serially by one thread
(:func:`bin_replica`: cheaper than waking the thread pool for each pass of a parallel
sort); on GPUs in parallel passes (:func:`build_cell_list`).
Both give the same cells: count agents per cell, prefix sum, scatter agent indices, each
cell's segment sorted by agent index, so every later sum runs in a fixed order and no
result depends on the thread count. There is no per-cell capacity, so no density can
overflow it.

Field shapes (``cells``, a ``CellFields`` of ``engine/state.py``): ``count`` (R, n_cells)
i32, zero between uses; ``start`` (R, n_cells + 1) i32, the segment of cell c is
``agents[r, start[r, c]:start[r, c + 1]]``; ``agents`` (R, N) i32 agent indices by cell
then index; ``agent_cell`` (R, N) i32; ``slab_offset`` (R, n_x) i32 (the GPU passes
only). ``positions`` is (B, R, N) vec3, B stage buffers; ``grid`` as in ``periodic.py``.
"""
import taichi as ti

from .periodic import cell_coordinates, cell_index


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
    """Counting-sort the agents of ``positions[buffer]`` into cells in six parallel passes
    (GPUs, where a thread per replica would be slow): the cells :func:`bin_replica` gives.

    Must be called at kernel top level, so that each pass is its own parallel loop.
    ``cells.count`` must be all zero on entry and is all zero again on exit. Unless
    ``everyone`` is nonzero, only the replicas r with ``selected[r] != 0`` are rebuilt;
    the others keep their cells.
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
