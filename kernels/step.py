"""Kernels that advance the school, all replicas at once: one launch per RK4 stage with the
agents spread over the threads (:func:`rk4_stage_tasks`), or, on the CPU, whole steps with
a thread per replica (:func:`replica_steps_tasks`); the same per-agent code, the same bits.

Stage s reads the stage buffer s % 2 and writes the other one; buffer 0 holds
the state at the start of each step. The RK4 bookkeeping is in
``integrator.py``; this module only supplies the derivative (Eq. (1)).

Neighbour search (skin S = ``grid.skin``). Stage 0 bins the start-of-step
positions into cells of size h >= r_e + S. Every agent has a Verlet list of
all agents within r_e + S of where the list was built (found in the 27 cells
around it); a replica's lists are rebuilt at a step start once one of its
agents has moved S/4 since. A stage input that moves an agent S/4 or more from
its start-of-step position is recorded in ``violation[r]`` (the first
offending step of the chunk); the host then repeats that step for that replica
in exact mode (``exact[r] = 1``), where every stage bins its own positions.
Otherwise every agent stays within S/4 + S/4 = S/2 of its list origin, so
L_i (within r_e) at any stage is in the list, and A_i (within r_a) lies in the
cells that meet the ball of r_a + S/2 about the start-of-step position:
stages 1-3 neither bin nor scan cells. L_i is chosen by exact distance from
any valid superset, so when lists were built never changes a result (a run
continued from a file rebuilds them and stays bit-for-bit the same). Results
of the two modes agree up to the order of summation over A_i, and which mode
a step uses depends only on the state at that step, never on how the run is
split into calls or on the other replicas.
"""
from typing import NamedTuple

import taichi as ti

from .attraction_timer import attraction_timer_advance, attraction_timer_rule
from .cells import bin_replica, build_cell_list
from .forces import acceleration, attraction_shell, attraction_term, gravity, local_interactions, self_propulsion
from .integrator import rk4_stage
from .neighbours import ListSearch, nearest_in_candidates, nearest_in_cells
from .periodic import cell_coordinates, minimum_image
from .verlet import build_candidate_lists

#: Items per replica of the CPU loops over replicas: Taichi's CPU loops hand out their
#: items in chunks of some hundreds, so a loop of only R items ran on one thread.
BIN_LANES = 512


@ti.func
def wrap_into_box(x, images, grid: ti.template()):
    """Fold x into [0, L) per axis, moving whole box lengths into the image counters."""
    for k in ti.static(range(3)):
        shift = ti.cast(ti.floor(x[k] / grid.L[k]), ti.i32)
        x[k] -= shift * grid.L[k]
        # Rounding can leave x == L or a tiny negative x; fold once more.
        if x[k] >= grid.L[k]:
            x[k] -= grid.L[k]
            shift += 1
        if x[k] < 0:
            x[k] += grid.L[k]
            shift -= 1
        images[k] += shift
    return x, images


@ti.func
def shell_query(stage: ti.i32, r: ti.i32, i: ti.i32, x, state: ti.template(), replica: ti.template(),
                grid: ti.template(), model: ti.template()):
    """Centre and radius of the ball whose cells hold A_i at this stage: the start-of-step
    position, widened once agents have moved (each by less than skin/4 within the step);
    in exact mode the stage position itself, with the cells binned from it."""
    query = state.positions[r, i]
    query_radius = model.r_a + 0.5 * grid.skin
    if stage == 0:
        query_radius = model.r_a
    if (replica.exact[r] != 0) & (stage > 0):
        query = x
        query_radius = model.r_a
    return query, query_radius


@ti.func
def advance_agent(stage: ti.i32, step_index: ti.i32, r: ti.i32, i: ti.i32, acceleration,
                  state: ti.template(), work: ti.template(), replica: ti.template(),
                  grid: ti.template(), model: ti.template()):
    """RK4 bookkeeping of agent i for this stage, given dv/dt at the stage input."""
    source = stage % 2
    target = 1 - source
    v = work.velocities[source, r, i]
    # dr/dt = v, dv/dt = acceleration; y0 is the state at the start of the step.
    x0 = state.positions[r, i]
    x_next, x_sum = rk4_stage(stage, x0, v, work.position_sum[r, i], model.dt)
    v_next, v_sum = rk4_stage(stage, state.velocities[r, i], acceleration,
                              work.velocity_sum[r, i], model.dt)
    work.position_sum[r, i] = x_sum
    work.velocity_sum[r, i] = v_sum
    if stage < 3:
        work.positions[target, r, i] = x_next
        work.velocities[target, r, i] = v_next
        if replica.exact[r] == 0:
            moved = x_next - x0
            if moved.dot(moved) >= grid.move_limit2:
                ti.atomic_min(replica.violation[r], step_index)
    else:
        wrapped, images = wrap_into_box(x_next, state.images[r, i], grid)
        state.positions[r, i] = wrapped
        state.images[r, i] = images
        state.velocities[r, i] = v_next
        state.timer[r, i] = attraction_timer_advance(state.timer[r, i], model)
        work.positions[0, r, i] = wrapped
        work.velocities[0, r, i] = v_next


@ti.func
def rk4_stage_tasks(stage: ti.i32, step_index: ti.i32, state: ti.template(), work: ti.template(),
                    cells: ti.template(), candidates: ti.template(), replica: ti.template(),
                    grid: ti.template(), model: ti.template(), capacity: ti.template(),
                    with_cells: ti.template()):
    """The top-level loops of stage ``stage`` (0..3) of one RK4 step, every replica and agent.

    ``with_cells`` (compile-time) must be true at stage 0 and at any stage where some
    replica has ``exact[r] != 0``; ``step_index`` numbers the step within the host's
    chunk (for ``violation``). In order, each loop a barrier for the next:

    1. (with cells) bin each replica that needs it, serially per replica; at stage 0
       first flag the replicas whose lists are stale (an agent moved skin/4 since);
    2. every agent: (stage 0, a flagged replica) its Verlet list, rebuilt from the cells;
       L_i, alignment, repulsion, the timer rule (stage 0); an agent whose attraction is
       on (1-2 % of them) also sums its shell A_i, block by block
       (:func:`attraction_shell`); then it is advanced.

    An agent's list is read only by its own thread, so it is rebuilt in the main loop,
    just before it is scanned (still in cache), not in a loop of its own (one wake of the
    thread pool and one barrier fewer).

    The attracted agents' shells are summed by their own threads in the main loop: the
    range is handed out in chunks as threads free up, so a long item does not hold the
    others back, and no further loop (each a wake of the thread pool) is needed.
    """
    source = stage % 2
    R = state.positions.shape[0]
    N = state.positions.shape[1]
    # grid.serial: every loop on the launching thread (one CPU thread asked for, or a batch
    # too small for Taichi to split): no wake of the thread pool.
    serial = ti.static(grid.serial)
    lanes = ti.static(1 if serial else BIN_LANES)
    if ti.static(with_cells and grid.cpu):
        if ti.static(serial):
            ti.loop_config(serialize=True)
        # Each replica gets BIN_LANES items, of which the first bins it, so that the
        # replicas spread over the threads.
        for r, lane in ti.ndrange(R, lanes):
            if lane == 0:
                bin_replica_for_stage(stage, r, work, cells, candidates, replica, grid)
    if ti.static(with_cells and not grid.cpu):  # GPUs: parallel passes, the same cells
        for r, i in candidates.size:
            if (stage == 0) & list_is_stale(r, i, work, candidates, grid):
                ti.atomic_max(replica.rebuild[r], 1)
        build_cell_list(work.positions, source, grid, cells, replica.exact, stage == 0)
    if ti.static(serial):
        ti.loop_config(serialize=True)
        for r, i in ti.ndrange(R, N):
            agent_stage(stage, step_index, r, i, state, work, cells, candidates, replica, grid, model,
                        capacity, with_cells)
    else:
        for r, i in state.positions:
            agent_stage(stage, step_index, r, i, state, work, cells, candidates, replica, grid, model,
                        capacity, with_cells)


@ti.func
def bin_replica_for_stage(stage: ti.i32, r: ti.i32, work: ti.template(), cells: ti.template(),
                          candidates: ti.template(), replica: ti.template(), grid: ti.template()):
    """(CPU, serially) Replica r's cells from its positions at this stage, where the stage
    needs them (stage 0, or a replica in exact mode; a held replica never); at stage 0
    first flag its Verlet lists stale (``replica.rebuild``) once an agent has moved
    skin/4 since they were built."""
    if (replica.held[r] == 0) & ((stage == 0) | (replica.exact[r] != 0)):
        if stage == 0:
            for i in range(work.positions.shape[2]):  # N
                if list_is_stale(r, i, work, candidates, grid):
                    replica.rebuild[r] = 1
        bin_replica(work.positions, stage % 2, r, grid, cells)


@ti.func
def list_is_stale(r: ti.i32, i: ti.i32, work: ti.template(), candidates: ti.template(), grid: ti.template()):
    """Whether agent i of replica r has moved skin/4 or more (minimum image) from where its
    Verlet list was built, by its start-of-step position (stage buffer 0)."""
    moved = minimum_image(work.positions[0, r, i] - candidates.origin[r, i], grid)
    return moved.dot(moved) >= grid.move_limit2


@ti.func
def replica_stage(stage: ti.i32, step_index: ti.i32, r: ti.i32, state: ti.template(), work: ti.template(),
                  cells: ti.template(), candidates: ti.template(), replica: ti.template(),
                  grid: ti.template(), model: ti.template(), capacity: ti.template(),
                  with_cells: ti.template()):
    """Stage ``stage`` of one RK4 step of replica r alone, serially on the calling thread:
    the two loops of :func:`rk4_stage_tasks` restricted to r (``with_cells`` as there)."""
    if ti.static(with_cells):
        bin_replica_for_stage(stage, r, work, cells, candidates, replica, grid)
    for i in range(work.positions.shape[2]):  # N
        agent_stage(stage, step_index, r, i, state, work, cells, candidates, replica, grid, model,
                    capacity, with_cells)


@ti.func
def replica_steps_tasks(first_step: ti.i32, steps: ti.i32, stages: ti.i32, state: ti.template(),
                        work: ti.template(), cells: ti.template(), candidates: ti.template(),
                        replica: ti.template(), grid: ti.template(), model: ti.template(),
                        capacity: ti.template()):
    """Steps ``first_step .. first_step + steps - 1`` of the chunk (none with an exact
    replica), every replica on one thread from start to end: the CPU's way for a batch of
    at least as many replicas as threads, or of small replicas (engine.grid.parallel_over).

    Replicas are independent, so a thread that owns a replica needs no barrier between its
    stages: one launch runs many steps, and the replica's fields stay in the core's cache
    from stage to stage.

    ``stages`` must be 4, the stages of an RK4 step. The stage numbers are computed from
    it, not written as literals: with literals the compiler specialised :func:`agent_stage`
    for each stage, and its fast-math rounding then differed from the stage kernels' in
    the last bit; computed from an argument, the code and so the bits are those of
    :func:`rk4_stage_tasks` (tested)."""
    R = state.positions.shape[0]
    # BIN_LANES items a replica, as for the binning loop of rk4_stage_tasks, so that the
    # replicas spread over the threads; also where the loop is serialised (on the launching
    # thread: grid.serial, as the stage kernels' loops, or a single replica, which one pool
    # thread would run alone), because a loop of R items there made a batch of 3 replicas
    # round differently from single ones (the compiler knew the replica counter's range).
    if ti.static(grid.serial or state.positions.shape[0] == 1):
        ti.loop_config(serialize=True)
    for r, lane in ti.ndrange(R, BIN_LANES):
        if lane == 0:
            for k in range(first_step, first_step + steps):
                replica_stage(stages - 4, k, r, state, work, cells, candidates, replica, grid, model,
                              capacity, True)
                for stage in range(stages - 3, stages):
                    replica_stage(stage, k, r, state, work, cells, candidates, replica, grid,
                                  model, capacity, False)


@ti.func
def rebuild_agent_list(stage: ti.i32, r: ti.i32, i: ti.i32, work: ti.template(), cells: ti.template(),
                       candidates: ti.template(), replica: ti.template(), grid: ti.template()):
    """Agent i's Verlet list at stage 0 of a step where replica r's lists are stale."""
    if (stage == 0) & (replica.rebuild[r] != 0) & (replica.held[r] == 0):
        build_candidate_lists(work.positions, stage % 2, r, i, grid.candidate_radius2, grid, cells,
                              candidates)
        candidates.origin[r, i] = work.positions[0, r, i]


@ti.func
def agent_stage(stage: ti.i32, step_index: ti.i32, r: ti.i32, i: ti.i32, state: ti.template(),
                work: ti.template(), cells: ti.template(), candidates: ti.template(),
                replica: ti.template(), grid: ti.template(), model: ti.template(),
                capacity: ti.template(), with_cells: ti.template()):
    """Loop 2 of :func:`rk4_stage_tasks` (and of :func:`replica_stage`) for agent i of replica r."""
    source = stage % 2
    if (stage == 1) & (i == 0):
        replica.rebuild[r] = 0  # the lists are fresh (or, held, never needed); stage 0 read the flag
    if replica.held[r] == 0:  # a held replica stays where it is
        if ti.static(with_cells):
            rebuild_agent_list(stage, r, i, work, cells, candidates, replica, grid)
        N_u = replica.N_u[r]
        x = work.positions[source, r, i]
        v = work.velocities[source, r, i]
        exact = (replica.exact[r] != 0) & (stage > 0)
        neighbours = ti.Vector([-1] * capacity)
        count = 0
        if ti.static(with_cells):
            if exact:
                neighbours, _, count = nearest_in_cells(work.positions, source, r, i,
                                                        cell_coordinates(x, grid), N_u,
                                                        model.r_e * model.r_e, grid, cells, capacity)
            elif stage == 0:
                neighbours, _, count = nearest_in_candidates(work.positions, source, r, i, N_u,
                                                             model.r_e * model.r_e, grid, cells,
                                                             candidates, capacity,
                                                             ListSearch.BUILD_STEP_LIST)
            else:
                neighbours, _, count = nearest_in_candidates(work.positions, source, r, i, N_u,
                                                             model.r_e * model.r_e, grid, cells,
                                                             candidates, capacity, ListSearch.VERLET_LIST)
        else:  # stages 1-3 of a step without exact replicas
            neighbours, _, count = nearest_in_candidates(work.positions, source, r, i, N_u,
                                                         model.r_e * model.r_e, grid, cells,
                                                         candidates, capacity, ListSearch.STEP_LIST)
        alignment, repulsion = local_interactions(work.positions, work.velocities, source, r, i,
                                                  neighbours, count, grid, model, capacity)
        if stage == 0:
            work.neighbour_count[r, i] = count
            strength, timer = attraction_timer_rule(count, N_u, replica.lambda_[r],
                                                    state.attraction[r, i], state.timer[r, i], model)
            state.attraction[r, i] = strength
            state.timer[r, i] = timer
        attraction = ti.Vector([0.0, 0.0, 0.0])
        if state.attraction[r, i] != 0:  # A_i is searched only while the attraction is on
            query, query_radius = shell_query(stage, r, i, x, state, replica, grid, model)
            shell_sum, shell_size = attraction_shell(work.positions, work.velocities, source, r, i,
                                                     query, query_radius, grid, model, cells)
            attraction = attraction_term(state.attraction[r, i], shell_sum, shell_size)
        dv_dt = acceleration(self_propulsion(v, model), alignment, repulsion, attraction,
                             gravity(v, replica.zeta[r]), model)
        advance_agent(stage, step_index, r, i, dv_dt, state, work, replica, grid, model)


class StageKernels(NamedTuple):
    """One batch's stepping kernels (see :func:`bind_stage_kernels`)."""
    fast: object
    with_cells: object
    replica_steps: object


def bind_stage_kernels(state, work, cells, candidates, replica, grid, model, capacity) -> StageKernels:
    """The stepping kernels for one batch's fields, bound once: ``fast(stage, step_index)``
    (stages 1-3 of a step without exact replicas) and ``with_cells(stage, step_index)``
    (stage 0, and every stage of a step with exact replicas; see :func:`rk4_stage_tasks`),
    and ``replica_steps(first_step, steps, 4)`` (whole steps without exact replicas, a
    thread per replica, CPU only; see :func:`replica_steps_tasks`).

    Binding the fields, geometry and constants in a closure instead of passing them as
    ``ti.template()`` arguments saves Taichi's per-call walk of the template arguments,
    which cost as much as a small school's stage."""

    @ti.kernel
    def fast(stage: ti.i32, step_index: ti.i32):
        rk4_stage_tasks(stage, step_index, state, work, cells, candidates, replica, grid, model,
                        capacity, False)

    @ti.kernel
    def with_cells(stage: ti.i32, step_index: ti.i32):
        rk4_stage_tasks(stage, step_index, state, work, cells, candidates, replica, grid, model,
                        capacity, True)

    @ti.kernel
    def replica_steps(first_step: ti.i32, steps: ti.i32, stages: ti.i32):
        replica_steps_tasks(first_step, steps, stages, state, work, cells, candidates, replica, grid,
                            model, capacity)

    return StageKernels(fast, with_cells, replica_steps)


@ti.kernel
def load_stage_buffer(state: ti.template(), work: ti.template()):
    """Copy the state into stage buffer 0 (after the host changed the state)."""
    for r, i in state.positions:
        work.positions[0, r, i] = state.positions[r, i]
        work.velocities[0, r, i] = state.velocities[r, i]


@ti.kernel
def copy_state(source: ti.template(), target: ti.template()):
    """target <- source, field by field (a StateFields pair, for replaying a chunk)."""
    for r, i in source.positions:
        target.positions[r, i] = source.positions[r, i]
        target.velocities[r, i] = source.velocities[r, i]
        target.attraction[r, i] = source.attraction[r, i]
        target.timer[r, i] = source.timer[r, i]
        target.images[r, i] = source.images[r, i]


@ti.func
def bin_current_state(state: ti.template(), work: ti.template(), cells: ti.template(), replica: ti.template(),
                      grid: ti.template()):
    """Every replica's cells from stage buffer 0 (the current state). Must be called at
    kernel top level (its loops are parallel)."""
    if ti.static(grid.cpu):
        for r in range(state.positions.shape[0]):
            bin_replica(work.positions, 0, r, grid, cells)
    else:
        build_cell_list(work.positions, 0, grid, cells, replica.exact, 1)


@ti.func
def current_terms(r: ti.i32, i: ti.i32, state: ti.template(), work: ti.template(), cells: ti.template(),
                  replica: ti.template(), grid: ti.template(), model: ti.template(), capacity: ti.template()):
    """The five terms of Eq. (1) (vec3 each, r_e/tau0, not divided by tau0) for agent i of
    replica r in the current state, with the current Lambda_i, from the cells of
    :func:`bin_current_state`; then L_i (ivec[capacity], -1 padded), |L_i| and |A_i|."""
    x = work.positions[0, r, i]
    v = work.velocities[0, r, i]
    neighbours, _, count = nearest_in_cells(work.positions, 0, r, i, cell_coordinates(x, grid),
                                            replica.N_u[r], model.r_e * model.r_e, grid, cells,
                                            capacity)
    alignment, repulsion = local_interactions(work.positions, work.velocities, 0, r, i,
                                              neighbours, count, grid, model, capacity)
    shell_sum, shell_size = attraction_shell(work.positions, work.velocities, 0, r, i, x,
                                             model.r_a, grid, model, cells)
    attraction = attraction_term(state.attraction[r, i], shell_sum, shell_size)
    return (self_propulsion(v, model), alignment, repulsion, attraction, gravity(v, replica.zeta[r]),
            neighbours, count, shell_size)


@ti.kernel
def diagnose(state: ti.template(), work: ti.template(), cells: ti.template(),
             replica: ti.template(), grid: ti.template(), model: ti.template(),
             capacity: ti.template(), diagnostics: ti.template()):
    """Every term of Eq. (1), L_i, |L_i| and |A_i| for the current state, with the current
    Lambda_i (no timer change).

    ``diagnostics`` (a ``DiagnosticFields`` of ``engine/state.py``): ``terms`` (5, R, N)
    vec3, self-propulsion, alignment, repulsion, attraction, gravity, each divided by tau0
    (r_e/tau0^2); ``neighbour_index`` (R, N, K) i32, L_i by distance then index, -1 padded;
    ``neighbour_count`` (R, N) i32, |L_i|; ``shell_size`` (R, N) i32, |A_i|.
    """
    bin_current_state(state, work, cells, replica, grid)
    for r, i in state.positions:
        propulsion, alignment, repulsion, attraction, damping, neighbours, count, shell_size = \
            current_terms(r, i, state, work, cells, replica, grid, model, capacity)
        diagnostics.terms[0, r, i] = propulsion / model.tau0
        diagnostics.terms[1, r, i] = alignment / model.tau0
        diagnostics.terms[2, r, i] = repulsion / model.tau0
        diagnostics.terms[3, r, i] = attraction / model.tau0
        diagnostics.terms[4, r, i] = damping / model.tau0
        diagnostics.neighbour_count[r, i] = count
        diagnostics.shell_size[r, i] = shell_size
        for s in ti.static(range(capacity)):
            diagnostics.neighbour_index[r, i, s] = neighbours[s]


@ti.kernel
def diagnose_acceleration(state: ti.template(), work: ti.template(), cells: ti.template(),
                          replica: ti.template(), grid: ti.template(), model: ti.template(),
                          capacity: ti.template(), diagnostics: ti.template()):
    """dv/dt of Eq. (1) for the current state into ``diagnostics.acceleration`` ((R, N)
    vec3, r_e/tau0^2): the terms of :func:`diagnose` summed by :func:`acceleration`, the
    function the stepping stages sum them with (a kernel of its own, so that the terms
    :func:`diagnose` stores are computed for themselves alone)."""
    bin_current_state(state, work, cells, replica, grid)
    for r, i in state.positions:
        propulsion, alignment, repulsion, attraction, damping, _, _, _ = \
            current_terms(r, i, state, work, cells, replica, grid, model, capacity)
        diagnostics.acceleration[r, i] = acceleration(propulsion, alignment, repulsion, attraction,
                                                      damping, model)
