"""The state container: every field that defines a school, for R replicas of N agents.

Host-side shapes (what :meth:`SchoolState.to_numpy` returns and
``set_state`` accepts):

- ``positions`` (R, N, 3): continuous (unwrapped) positions, in r_e;
- ``velocities`` (R, N, 3), in r_e / tau0;
- ``attraction`` (R, N): Lambda_i, the current attraction strength;
- ``timer`` (R, N): time left in the running attraction period, in tau0;
- ``images`` (R, N, 3) int: periodic image counters, so that
  unwrapped = wrapped + images * L;
- ``time`` (float) and ``step`` (int), shared by all replicas.

On the device positions are held wrapped into [0, L) (``positions`` field)
next to ``images``; the wrapped values and the counters together are saved
to state files, so a run continued from a file is bit-for-bit the same.
"""
from __future__ import annotations

from typing import NamedTuple

import taichi as ti


class StateFields(NamedTuple):
    """Taichi fields of the state, each shaped (R, N) (vec3 where noted)."""
    positions: object   # vec3, wrapped into [0, L)
    velocities: object  # vec3
    attraction: object  # Lambda_i
    timer: object       # time left in the attraction period
    images: object      # ivec3 periodic image counters


class WorkFields(NamedTuple):
    """Scratch fields of the RK4 stages: stage buffers (2, R, N) and weighted sums (R, N)."""
    positions: object       # (2, R, N) vec3 stage inputs
    velocities: object      # (2, R, N) vec3
    position_sum: object    # (R, N) vec3: sum of w_s k_s for r
    velocity_sum: object    # (R, N) vec3: sum of w_s k_s for v
    neighbour_count: object  # (R, N) i32: |L_i| at the start of the last step


class CellFields(NamedTuple):
    """Cell list by counting sort (see kernels/neighbours.py)."""
    count: object        # (R, n_cells) i32, zero between uses
    start: object        # (R, n_cells + 1) i32
    agents: object       # (R, N) i32 agent indices sorted by cell, then index
    agent_cell: object   # (R, N) i32
    slab_offset: object  # (R, n_x) i32


class CandidateFields(NamedTuple):
    """Verlet lists: every agent within r_e + skin of where the list was built."""
    index: object   # (R, N, C) i32
    size: object    # (R, N) i32; -1 where the list overflowed C (then cells are scanned)
    origin: object  # (R, N) vec3: wrapped position at the last build


class ReplicaFields(NamedTuple):
    """Per-replica values, shape (R,): the control parameters and the neighbour-search mode."""
    N_u: object
    lambda_: object
    zeta: object
    exact: object      # i32: 1 = bin at every stage this step (set by the host)
    violation: object  # i32: first step of the chunk where an agent moved skin/4 or more
    rebuild: object    # i32: 1 = rebuild the Verlet lists at the next step start


class DiagnosticFields(NamedTuple):
    terms: object            # (5, R, N) vec3
    neighbour_index: object  # (R, N, K) i32
    neighbour_count: object  # (R, N) i32
    shell_size: object       # (R, N) i32


class SchoolState:
    """Owns the Taichi fields of one batch of R replicas x N agents (see module doc)."""

    def __init__(self, n_replicas: int, n_agents: int, n_cells: int, n_slabs: int,
                 capacity: int, candidate_capacity: int, real):
        R, N = n_replicas, n_agents
        vec = ti.types.vector(3, real)
        ivec = ti.types.vector(3, ti.i32)
        self.n_replicas, self.n_agents, self.capacity = R, N, capacity
        def state_fields():
            return StateFields(
                positions=ti.field(vec, shape=(R, N)),
                velocities=ti.field(vec, shape=(R, N)),
                attraction=ti.field(real, shape=(R, N)),
                timer=ti.field(real, shape=(R, N)),
                images=ti.field(ivec, shape=(R, N)),
            )
        self.fields = state_fields()
        #: A copy of the state at the start of a chunk, to replay it (see Simulation.step).
        self.backup = state_fields()
        self.candidates = CandidateFields(
            index=ti.field(ti.i32, shape=(R, N, candidate_capacity)),
            size=ti.field(ti.i32, shape=(R, N)),
            origin=ti.field(vec, shape=(R, N)),
        )
        self.work = WorkFields(
            positions=ti.field(vec, shape=(2, R, N)),
            velocities=ti.field(vec, shape=(2, R, N)),
            position_sum=ti.field(vec, shape=(R, N)),
            velocity_sum=ti.field(vec, shape=(R, N)),
            neighbour_count=ti.field(ti.i32, shape=(R, N)),
        )
        self.cells = CellFields(
            count=ti.field(ti.i32, shape=(R, n_cells)),
            start=ti.field(ti.i32, shape=(R, n_cells + 1)),
            agents=ti.field(ti.i32, shape=(R, N)),
            agent_cell=ti.field(ti.i32, shape=(R, N)),
            slab_offset=ti.field(ti.i32, shape=(R, n_slabs)),
        )
        self.replica = ReplicaFields(
            N_u=ti.field(ti.i32, shape=R),
            lambda_=ti.field(real, shape=R),
            zeta=ti.field(real, shape=R),
            exact=ti.field(ti.i32, shape=R),
            violation=ti.field(ti.i32, shape=R),
            rebuild=ti.field(ti.i32, shape=R),
        )
        self._diagnostics: DiagnosticFields | None = None

    @property
    def diagnostics(self) -> DiagnosticFields:
        """Fields for acceleration()/neighbour_lists(), allocated on first use."""
        if self._diagnostics is None:
            R, N, K = self.n_replicas, self.n_agents, self.capacity
            real = self.fields.attraction.dtype
            self._diagnostics = DiagnosticFields(
                terms=ti.field(ti.types.vector(3, real), shape=(5, R, N)),
                neighbour_index=ti.field(ti.i32, shape=(R, N, K)),
                neighbour_count=ti.field(ti.i32, shape=(R, N)),
                shell_size=ti.field(ti.i32, shape=(R, N)),
            )
        return self._diagnostics
