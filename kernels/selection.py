"""Bounded-k selection of nearest neighbours, kept in registers (Taichi functions).

A search keeps ``capacity`` slots (squared distances, indices), sorted by squared distance
with ties to the smaller index (:func:`precedes`), so the agents chosen and their order
never depend on the order the candidates are offered in. ``capacity`` is compile-time
(the largest N_u of the batch, at most ``limits.MAX_INTERACTION_CAPACITY``); a search may
use fewer slots (``capacity_used``, the replica's N_u), see :func:`finish_slots`.
"""
import taichi as ti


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
