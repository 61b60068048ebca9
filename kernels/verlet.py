"""Verlet lists: for each agent, every agent within r_e + skin of where the list was built.

Built from the cell list of the same positions (``cells.py``) at a step start where the
replica's lists are stale (``step.py``); sorted by agent index, which the scans of
``neighbours.py`` rely on. ``candidates`` is a ``CandidateFields`` of ``engine/state.py``:
``index`` (R, N, C + 1) i32 (slot C a scratch slot), ``size`` (R, N) i32, -1 where the list
overflowed C (its agent then scans cells instead: nothing is dropped), ``origin`` (R, N)
vec3, the wrapped position at the build.
"""
import taichi as ti

from .cells import piece_range, row_pieces
from .periodic import minimum_image, unflatten_cell, wrap_cell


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
