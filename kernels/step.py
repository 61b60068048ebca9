"""Kernels that advance the school: one launch per RK4 stage, all replicas at once.

Stage s reads the stage buffer s % 2 and writes the other one; buffer 0 holds
the state at the start of each step. Each launch rebuilds the cell list from
its input positions (so L_i and A_i are recomputed at every stage), then
evaluates Eq. (1) per agent and does the RK4 bookkeeping. Stage 0 also applies
the attraction timer rule from the start-of-step neighbour counts; stage 3
writes the new state (wrapped into the box, image counters updated).
"""
import taichi as ti

from .attraction_timer import attraction_timer_advance, attraction_timer_rule
from .forces import (acceleration_from_terms, attraction_shell, gravity, local_interactions,
                     self_propulsion)
from .integrator import rk4_stage
from .neighbours import build_cell_list


@ti.func
def attraction_term(strength, positions: ti.template(), velocities: ti.template(), buffer: ti.i32,
                    r: ti.i32, i: ti.i32, grid: ti.template(), model: ti.template(),
                    cells: ti.template()):
    """Lambda_i/|A_i| sum_{A_i}(v_a r_ji/|r_ji| - v_i); the shell is only searched if Lambda_i != 0."""
    attraction = ti.Vector([0.0, 0.0, 0.0])
    if strength != 0:
        shell_sum, shell_size = attraction_shell(positions, velocities, buffer, r, i, grid, model,
                                                 cells.start, cells.agents)
        if shell_size > 0:
            attraction = strength / shell_size * shell_sum
    return attraction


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


@ti.kernel
def rk4_stage_kernel(stage: ti.i32, state: ti.template(), work: ti.template(), cells: ti.template(),
                     replica: ti.template(), grid: ti.template(), model: ti.template(),
                     capacity: ti.template()):
    """Stage ``stage`` (0..3) of one RK4 step for every replica and agent."""
    source = stage % 2
    target = 1 - source
    build_cell_list(work.positions, source, grid, cells.count, cells.start, cells.agents,
                    cells.agent_cell, cells.slab_offset)
    for r, i in state.positions:
        N_u = replica.N_u[r]
        x = work.positions[source, r, i]
        v = work.velocities[source, r, i]
        alignment, repulsion, count, _ = local_interactions(
            work.positions, work.velocities, source, r, i, N_u, grid, model,
            cells.start, cells.agents, capacity)
        if stage == 0:
            work.neighbour_count[r, i] = count
            strength, timer = attraction_timer_rule(count, N_u, replica.lambda_[r],
                                                    state.attraction[r, i], state.timer[r, i], model)
            state.attraction[r, i] = strength
            state.timer[r, i] = timer
        attraction = attraction_term(state.attraction[r, i], work.positions, work.velocities,
                                     source, r, i, grid, model, cells)
        acceleration = acceleration_from_terms(self_propulsion(v, model), alignment, repulsion,
                                               attraction, gravity(v, replica.zeta[r]), model)
        # dr/dt = v, dv/dt = acceleration; y0 is the state at the start of the step.
        x_next, x_sum = rk4_stage(stage, state.positions[r, i], v, work.position_sum[r, i], model.dt)
        v_next, v_sum = rk4_stage(stage, state.velocities[r, i], acceleration,
                                  work.velocity_sum[r, i], model.dt)
        work.position_sum[r, i] = x_sum
        work.velocity_sum[r, i] = v_sum
        if stage < 3:
            work.positions[target, r, i] = x_next
            work.velocities[target, r, i] = v_next
        else:
            wrapped, images = wrap_into_box(x_next, state.images[r, i], grid)
            state.positions[r, i] = wrapped
            state.images[r, i] = images
            state.velocities[r, i] = v_next
            state.timer[r, i] = attraction_timer_advance(state.timer[r, i], model)
            work.positions[0, r, i] = wrapped
            work.velocities[0, r, i] = v_next


@ti.kernel
def load_stage_buffer(state: ti.template(), work: ti.template()):
    """Copy the state into stage buffer 0 (after the host changed the state)."""
    for r, i in state.positions:
        work.positions[0, r, i] = state.positions[r, i]
        work.velocities[0, r, i] = state.velocities[r, i]


@ti.kernel
def diagnose(state: ti.template(), work: ti.template(), cells: ti.template(),
             replica: ti.template(), grid: ti.template(), model: ti.template(),
             capacity: ti.template(), diagnostics: ti.template()):
    """Every term of Eq. (1), L_i, |L_i| and |A_i| for the current state (no timer change).

    ``diagnostics.terms`` is (5, R, N) vec3 in the order self-propulsion,
    alignment, repulsion, attraction, gravity, each divided by tau0.
    """
    build_cell_list(work.positions, 0, grid, cells.count, cells.start, cells.agents,
                    cells.agent_cell, cells.slab_offset)
    for r, i in state.positions:
        v = work.velocities[0, r, i]
        alignment, repulsion, count, neighbours = local_interactions(
            work.positions, work.velocities, 0, r, i, replica.N_u[r], grid, model,
            cells.start, cells.agents, capacity)
        shell_sum, shell_size = attraction_shell(work.positions, work.velocities, 0, r, i, grid,
                                                 model, cells.start, cells.agents)
        strength = state.attraction[r, i]
        attraction = ti.Vector([0.0, 0.0, 0.0])
        if shell_size > 0 and strength != 0:
            attraction = strength / shell_size * shell_sum
        diagnostics.terms[0, r, i] = self_propulsion(v, model) / model.tau0
        diagnostics.terms[1, r, i] = alignment / model.tau0
        diagnostics.terms[2, r, i] = repulsion / model.tau0
        diagnostics.terms[3, r, i] = attraction / model.tau0
        diagnostics.terms[4, r, i] = gravity(v, replica.zeta[r]) / model.tau0
        diagnostics.neighbour_count[r, i] = count
        diagnostics.shell_size[r, i] = shell_size
        for s in ti.static(range(capacity)):
            diagnostics.neighbour_index[r, i, s] = neighbours[s]
