"""The state container: every field that defines a school, for R replicas of N agents.

Host-side shapes (what :meth:`SchoolState.to_numpy` returns and
``set_state`` accepts):

- ``positions`` (R, N, 3): continuous (unwrapped) positions, in r_e;
- ``velocities`` (R, N, 3), in r_e / tau0;
- ``attraction`` (R, N): Lambda_i, the current attraction strength;
- ``timer`` (R, N): time left in the running attraction period, in tau0;
- ``images`` (R, N, 3) int: periodic image counters, so that
  unwrapped = wrapped + images * L;
- ``time`` (float) and ``step`` (int), shared by all replicas;
- ``held`` (R,) bool: the held replicas, kept where they are and out of the stepping
  after they failed (``Simulation.hold_replicas``; state files store them under
  :data:`~taichi_school.engine.statefile.HELD_KEY`).

On the device positions are held wrapped into [0, L) (``positions`` field)
next to ``images``; the wrapped values and the counters together are saved
to state files, so a run continued from a file is bit-for-bit the same.
"""
from __future__ import annotations

import collections
import functools
from typing import Mapping, NamedTuple

import numpy as np
import taichi as ti

from .model import replica_field_name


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
    slab_offset: object  # (R, n_x) i32 (the parallel sort on GPUs)


class CandidateFields(NamedTuple):
    """Verlet lists: every agent within r_e + skin of where the list was built."""
    index: object   # (R, N, C + 1) i32 (the last a scratch slot)
    size: object    # (R, N) i32; -1 where the list overflowed C (then cells are scanned)
    origin: object  # (R, N) vec3: wrapped position at the last build
    step_index: object  # (R, N, C_step + 1) i32: the part of the list that stages 1-3 of this step scan
    step_size: object   # (R, N) i32; -1 where it overflowed C_step (then the whole list is scanned)
    members: object     # (R, N, K) i32: L_i at stage 0 of this step (-1 in unused slots)
    member_count: object  # (R, N) i32: |L_i| at stage 0


class FieldTrees:
    """Places fields in two Taichi SNode trees by the width of their scalars.

    Taichi's SPIR-V backends (Vulkan, Metal) lay out the fields of one tree back to back,
    sorted by size, with no alignment, and address a 64-bit scalar by its byte offset // 8:
    a float64 field placed after an odd number of 32-bit words is read and written 4 bytes
    early, over the last 32-bit word of the field before it (e.g. ``cells.start[r, n_cells]``
    and ``work.velocities[0, 0, 0]``). In a tree of only 64-bit scalars, or only 32-bit ones,
    every offset is aligned. Call :meth:`finalize` before any kernel uses the fields.
    """

    def __init__(self):
        self._builders = {}
        self.trees = []

    def field(self, dtype, shape):
        f = ti.field(dtype)
        scalar = getattr(dtype, "dtype", dtype)
        wide = scalar in (ti.f64, ti.i64, ti.u64)
        if wide not in self._builders:
            self._builders[wide] = ti.FieldsBuilder()
        builder = self._builders[wide]
        shape = tuple(int(n) for n in (shape if isinstance(shape, tuple) else (shape,)))
        if shape:
            builder.dense(ti.axes(*range(len(shape))), shape).place(f)
        else:
            builder.place(f)
        return f

    def finalize(self):
        self.trees += [builder.finalize() for builder in self._builders.values()]
        self._builders = {}


#: Per-replica fields the engine keeps besides the control parameters: i32, shape (R,).
#: ``exact``: 1 = bin at every stage this step (set by the host); ``violation``: first step
#: of the chunk where an agent moved skin/4 or more; ``rebuild``: 1 = rebuild the Verlet
#: lists at the next step start; ``held``: 1 = the replica is held (it failed: its state
#: blew up): the stepping kernels skip it, so it cannot touch the others.
ENGINE_REPLICA_FIELDS = ("exact", "violation", "rebuild", "held")


@functools.lru_cache(maxsize=None)
def _replica_fields_type(names: tuple):
    return collections.namedtuple("ReplicaFields", names)


def replica_fields(parameters: Mapping[str, np.ndarray], n_replicas: int, real,
                   trees: FieldTrees | None = None, fills: list | None = None):
    """Per-replica Taichi fields, shape (R,), filled from ``parameters``.

    ``parameters`` is ``cfg.replica_parameters()`` (name -> (R,) array): one field
    per entry, in its order, named by :func:`replica_field_name`; an integer array
    becomes ``ti.i32``, a float array the real type ``real``. The engine's own
    fields (:data:`ENGINE_REPLICA_FIELDS`) follow. Returns a ``ReplicaFields``
    named tuple, passed to the kernels as a template (they read
    ``replica.<name>[r]``), so a new control parameter needs no edit here.
    """
    R = int(n_replicas)
    own = trees is None
    if own:
        trees = FieldTrees()
    names, fields, hosts = [], [], []
    for parameter, values in parameters.items():
        name = replica_field_name(parameter)
        if not name.isidentifier() or name in ENGINE_REPLICA_FIELDS or name in names:
            raise ValueError(f"replica parameter {parameter!r} cannot be a field name "
                             f"(reserved or not an identifier)")
        a = np.asarray(values)
        if a.shape != (R,):
            raise ValueError(f"replica parameter {parameter!r} has shape {a.shape}; expected ({R},)")
        if a.dtype.kind in "iu":
            if a.size and (a.min() < np.iinfo(np.int32).min or a.max() > np.iinfo(np.int32).max):
                raise ValueError(f"replica parameter {parameter!r} does not fit in int32")
            field, host = trees.field(ti.i32, shape=R), a.astype(np.int32)
        elif a.dtype.kind == "f":
            field, host = trees.field(real, shape=R), a.astype(np.float64 if real == ti.f64 else np.float32)
        else:
            raise TypeError(f"replica parameter {parameter!r} has dtype {a.dtype}; "
                            "expected an integer or float array")
        hosts.append((field, host))
        names.append(name)
        fields.append(field)
    for name in ENGINE_REPLICA_FIELDS:
        names.append(name)
        fields.append(trees.field(ti.i32, shape=R))
    if own:
        trees.finalize()
        for field, host in hosts:
            field.from_numpy(np.ascontiguousarray(host))
    else:  # the caller fills them once it has finalized ``trees``
        fills.extend(hosts)
    return _replica_fields_type(tuple(names))(*fields)


class DiagnosticFields(NamedTuple):
    """Fields of the diagnostic kernel (kernels/step.py ``diagnose``)."""
    terms: object            # (5, R, N) vec3: the terms of Eq. (1) / tau0
    acceleration: object     # (R, N) vec3: dv/dt, their sum
    neighbour_index: object  # (R, N, K) i32: L_i
    neighbour_count: object  # (R, N) i32: |L_i|
    shell_size: object       # (R, N) i32: |A_i|


class SchoolState:
    """Owns the Taichi fields of one batch of R replicas x N agents (see module doc)."""

    def __init__(self, n_replicas: int, n_agents: int, n_cells: int, n_slabs: int,
                 capacity: int, candidate_capacity: int, real,
                 parameters: Mapping[str, np.ndarray], step_capacity: int = 16):
        R, N = n_replicas, n_agents
        vec = ti.types.vector(3, real)
        ivec = ti.types.vector(3, ti.i32)
        self.n_replicas, self.n_agents, self.capacity = R, N, capacity
        trees = self._trees = FieldTrees()
        def state_fields():
            return StateFields(
                positions=trees.field(vec, shape=(R, N)),
                velocities=trees.field(vec, shape=(R, N)),
                attraction=trees.field(real, shape=(R, N)),
                timer=trees.field(real, shape=(R, N)),
                images=trees.field(ivec, shape=(R, N)),
            )
        self.fields = state_fields()
        #: A copy of the state at the start of a chunk, to replay it (see Simulation.step).
        self.backup = state_fields()
        self.candidates = CandidateFields(
            index=trees.field(ti.i32, shape=(R, N, candidate_capacity + 1)),  # + a scratch slot
            size=trees.field(ti.i32, shape=(R, N)),
            origin=trees.field(vec, shape=(R, N)),
            step_index=trees.field(ti.i32, shape=(R, N, step_capacity + 1)),  # + a scratch slot
            step_size=trees.field(ti.i32, shape=(R, N)),
            members=trees.field(ti.i32, shape=(R, N, capacity)),
            member_count=trees.field(ti.i32, shape=(R, N)),
        )
        self.work = WorkFields(
            positions=trees.field(vec, shape=(2, R, N)),
            velocities=trees.field(vec, shape=(2, R, N)),
            position_sum=trees.field(vec, shape=(R, N)),
            velocity_sum=trees.field(vec, shape=(R, N)),
            neighbour_count=trees.field(ti.i32, shape=(R, N)),
        )
        self.cells = CellFields(
            count=trees.field(ti.i32, shape=(R, n_cells)),
            start=trees.field(ti.i32, shape=(R, n_cells + 1)),
            agents=trees.field(ti.i32, shape=(R, N)),
            agent_cell=trees.field(ti.i32, shape=(R, N)),
            slab_offset=trees.field(ti.i32, shape=(R, n_slabs)),
        )
        #: Control parameters (one field per entry of ``parameters``) and the engine's flags.
        fills = []
        self.replica = replica_fields(parameters, R, real, trees, fills)
        trees.finalize()
        for field, host in fills:
            field.from_numpy(np.ascontiguousarray(host))
        self._diagnostics: DiagnosticFields | None = None

    @property
    def diagnostics(self) -> DiagnosticFields:
        """Fields for acceleration(), acceleration_terms(), neighbour_lists() and
        attraction_shell_sizes(), allocated on first use."""
        if self._diagnostics is None:
            R, N, K = self.n_replicas, self.n_agents, self.capacity
            real = self.fields.attraction.dtype
            trees = FieldTrees()
            self._diagnostics = DiagnosticFields(
                terms=trees.field(ti.types.vector(3, real), shape=(5, R, N)),
                acceleration=trees.field(ti.types.vector(3, real), shape=(R, N)),
                neighbour_index=trees.field(ti.i32, shape=(R, N, K)),
                neighbour_count=trees.field(ti.i32, shape=(R, N)),
                shell_size=trees.field(ti.i32, shape=(R, N)),
            )
            trees.finalize()
            self._diagnostic_trees = trees
        return self._diagnostics
