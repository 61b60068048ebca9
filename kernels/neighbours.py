"""L_i: the up-to-N_u nearest agents within r_e, found from the cells or the Verlet lists.

Every search returns (indices ivec[capacity], squared distances, count): the chosen agents
by squared distance, ties to the smaller index (``selection.py``), unused slots -1. Which
candidates a search looks at never changes the result, only its cost: each holds every
agent the stage can choose. How a list is searched is a :class:`ListSearch`.

``positions`` is (B, R, N) vec3 (B stage buffers) read at ``buffer``; ``grid`` as in
``periodic.py``; ``cells`` as in ``cells.py``; ``candidates`` as in ``verlet.py``, plus
``step_index`` (R, N, C_step + 1) i32 and ``step_size`` (R, N) i32 (the step list, see
:func:`scan_candidates`), ``members`` (R, N, K) i32 and ``member_count`` (R, N) i32 (L_i at
stage 0 of this step).
"""
import enum

import taichi as ti

from .cells import piece_range, row_pieces
from .periodic import minimum_image, unflatten_cell, wrap_cell
from .selection import EMPTY_D2, EMPTY_INDEX, empty_slots, finish_slots, insert_candidate, offer_candidate


class ListSearch(enum.IntEnum):
    """How :func:`nearest_in_candidates` finds L_i from an agent's lists (compile-time).

    - ``VERLET_LIST``: scan the Verlet list (stages 1-3 of a step with a replica in exact
      mode, for the replicas not in it);
    - ``BUILD_STEP_LIST``: stage 0: scan the Verlet list, and keep the agents that can be
      in L_i at a later stage of this step (the step list, :func:`scan_candidates`) and
      L_i itself (``candidates.members``);
    - ``STEP_LIST``: stages 1-3 of a step without exact replicas: L_i from the step list
      (:func:`again_in_step_list`, confirming stage 0's), or from the Verlet list where
      the step list overflowed.
    """
    VERLET_LIST = 0
    BUILD_STEP_LIST = 1
    STEP_LIST = 2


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
def nearest_in_candidates(positions: ti.template(), buffer: ti.i32, r: ti.i32, i: ti.i32,
                          capacity_used: ti.i32, radius2, grid: ti.template(),
                          cells: ti.template(), candidates: ti.template(), capacity: ti.template(),
                          search: ti.template()):
    """As :func:`nearest_in_cells`, from i's Verlet list (all j within r_e + skin of where
    the list was built); an agent whose list overflowed scans its 27 cells instead.

    ``search`` (compile-time): a :class:`ListSearch`. The Verlet list and the step list
    both hold every agent that the stage can choose, so L_i is the same either way."""
    best_index = ti.Vector([-1] * capacity)
    best_d2 = ti.Vector([0.0] * capacity)
    count = 0
    size = candidates.size[r, i]
    if size < 0:
        best_index, best_d2, count = nearest_in_cells(
            positions, buffer, r, i, unflatten_cell(cells.agent_cell[r, i], grid), capacity_used,
            radius2, grid, cells, capacity)
        if ti.static(search == ListSearch.BUILD_STEP_LIST):
            candidates.step_size[r, i] = -1
    elif ti.static(search == ListSearch.STEP_LIST):
        if candidates.step_size[r, i] >= 0:
            best_index, best_d2, count = again_in_step_list(positions, buffer, r, i, capacity_used, radius2,
                                                            grid, candidates, capacity)
        else:
            best_index, best_d2, count = scan_list(positions, buffer, r, i, capacity_used, radius2, grid,
                                                   candidates, candidates.index, size, False, capacity)
    else:
        best_index, best_d2, count = scan_list(positions, buffer, r, i, capacity_used, radius2, grid,
                                               candidates, candidates.index, size,
                                               ti.static(search == ListSearch.BUILD_STEP_LIST), capacity)
    if ti.static(search == ListSearch.BUILD_STEP_LIST):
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
