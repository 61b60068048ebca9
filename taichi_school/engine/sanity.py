"""The engine's guards: a state that is finite (:func:`check_state`, used after the steps
of :meth:`Simulation.step` and of the run loop) and a batch that fits (:func:`field_bytes`,
:func:`check_fields_fit`, asked before any Taichi field is allocated). Plain NumPy and
Python, importable without Taichi; :func:`count_nonfinite` is the one Taichi kernel here
(built on first use), the cheap device-side test behind ``Simulation.step(check=True)``.
"""
# No ``from __future__ import annotations``: Taichi reads the kernel's annotations as objects.
import functools
import os

import numpy as np

from ..errors import ConfigError

__all__ = ["SPEED_LIMIT", "NonFiniteStateError", "FieldsTooLargeError", "check_state", "check_replicas",
           "count_nonfinite", "field_bytes", "machine_memory", "check_fields_fit", "TAICHI_INDEX_LIMIT"]

#: A speed above SPEED_LIMIT * v0 is far beyond any the model reaches: the run stops.
SPEED_LIMIT = 100.0
#: Taichi indexes a field's elements with int32: a field must hold fewer than 2**31.
TAICHI_INDEX_LIMIT = 2**31 - 1


class NonFiniteStateError(FloatingPointError):
    """``Simulation.step(check=True)`` met a state that is not finite. The message names
    the replica, the agent and the time; they are also ``replica``, ``agent``, ``time``
    and ``step`` (the first check that saw it)."""

    def __init__(self, message: str, replica: int, agent: int, time: float, step: int):
        super().__init__(message)
        self.replica, self.agent, self.time, self.step = replica, agent, time, step


class FieldsTooLargeError(ConfigError, MemoryError):
    """The Taichi fields of R x N agents would not fit (the machine's memory, or Taichi's
    int32 indexing): raised before anything is allocated. A config mistake (one line,
    exit 2 on the command line) and a :class:`MemoryError`; ``estimate`` holds the bytes."""

    def __init__(self, message: str, estimate: int):
        super().__init__(message)
        self.estimate = estimate


def check_state(state: dict, v0: float, limit: float | None = SPEED_LIMIT):
    """The first agent whose state is not finite, or too fast.

    Parameters
    ----------
    state : dict
        ``velocities`` and ``wrapped_positions`` (R, N, 3), ``attraction`` and ``timer``
        (R, N); ``held`` (R,) marks held replicas, which are not checked.
    v0 : float
        The preferred speed, in r_e/tau0.
    limit : float or None, optional
        Speeds above ``limit * v0`` fail (None: no speed test).

    Returns
    -------
    tuple or None
        ``(replica, agent, description)`` of the first failing agent (see
        :func:`check_replicas`), None when every replica passes.
    """
    bad = check_replicas(state, v0, limit)
    return bad[0] if bad else None


def check_replicas(state: dict, v0: float, limit: float | None = SPEED_LIMIT) -> list:
    """Every replica that fails :func:`check_state` (same parameters).

    Returns
    -------
    list of tuple
        ``(replica, agent, description)`` in replica order: the replica's first
        non-finite agent, or when all are finite its first agent faster than ``limit *
        v0``; empty when all pass. Held replicas (``state["held"]``) are not checked.
    """
    v = state["velocities"]
    bad_v = ~np.all(np.isfinite(v), axis=-1)
    bad_x = ~np.all(np.isfinite(state["wrapped_positions"]), axis=-1)
    bad_a = ~(np.isfinite(state["attraction"]) & np.isfinite(state["timer"]))
    bad = bad_v | bad_x | bad_a
    fast = np.zeros_like(bad)
    if limit is not None:
        speed = np.sqrt(np.sum(np.asarray(v, dtype=np.float64) ** 2, axis=-1))
        with np.errstate(invalid="ignore"):
            fast = speed > limit * v0
    held = np.asarray(state.get("held", np.zeros(bad.shape[0], dtype=bool)), dtype=bool)
    found = []
    for r in range(bad.shape[0]):
        if held[r]:
            continue
        if np.any(bad[r]):
            i = int(np.argmax(bad[r]))
            if bad_v[r, i]:
                what = f"velocity {tuple(float(x) for x in v[r, i])} is not finite"
            elif bad_x[r, i]:
                what = f"position {tuple(float(x) for x in state['wrapped_positions'][r, i])} is not finite"
            else:
                what = (f"attraction {float(state['attraction'][r, i])} / timer "
                        f"{float(state['timer'][r, i])} is not finite")
            found.append((r, i, what))
        elif np.any(fast[r]):
            i = int(np.argmax(fast[r]))
            found.append((r, i, f"speed {float(speed[r, i]):.6g} exceeds {limit:g} v0 = {limit * v0:g}"))
    return found


def count_nonfinite(fields, precision: str) -> int:
    """The number of agents whose position, velocity, Lambda_i or timer is NaN or infinite,
    counted on the device: one kernel launch and one int back, where :func:`check_state`
    needs the state copied to the host. The test reads the exponent bits, so fast math
    cannot fold it away.

    Parameters
    ----------
    fields : taichi_school.engine.state.StateFields
        The state's Taichi fields.
    precision : str
        "f64" or "f32", their real type.

    Returns
    -------
    int
    """
    return int(_nonfinite_kernel()(fields, precision == "f64"))


@functools.lru_cache(maxsize=None)
def _nonfinite_kernel():
    import taichi as ti

    @ti.func
    def bad64(x):
        return ti.i32((ti.bit_cast(x, ti.u64) >> ti.u64(52)) & ti.u64(0x7FF) == ti.u64(0x7FF))

    @ti.func
    def bad32(x):
        return ti.i32((ti.bit_cast(x, ti.u32) >> ti.u32(23)) & ti.u32(0xFF) == ti.u32(0xFF))

    @ti.kernel
    def kernel(state: ti.template(), wide: ti.template()) -> ti.i32:
        n = 0
        for r, i in state.velocities:
            bad = ti.static(bad64 if wide else bad32)
            b = bad(state.attraction[r, i]) | bad(state.timer[r, i])
            for k in ti.static(range(3)):
                b |= bad(state.velocities[r, i][k]) | bad(state.positions[r, i][k])
            n += b
        return n

    return kernel


# --------------------------------------------------------------------------- memory

def field_bytes(n_replicas: int, n_agents: int, n_cells: int, n_slabs: int, capacity: int,
                candidate_capacity: int, precision: str, n_parameters: int = 3,
                step_capacity: int = 16) -> dict:
    """Bytes of the Taichi fields of :class:`~taichi_school.engine.state.SchoolState` for
    R = ``n_replicas`` x N = ``n_agents`` (the shapes there, in the same groups): ``state``
    and its ``backup`` (positions, velocities, Lambda_i, timer, images), ``candidates``
    (Verlet lists of ``candidate_capacity`` and their parts of ``step_capacity`` that the
    later stages of a step scan), ``work`` (RK4 stage buffers and sums, |L_i|),
    ``cells`` (the cell list), ``replica`` (the
    per-replica fields; an upper bound),
    ``total`` (their sum), and ``diagnostics`` (allocated on the first
    ``acceleration()``, ``acceleration_terms()`` or ``neighbour_lists()``, not in ``total``). Render buffers are the
    renderer's. Also ``largest_field``: the element count of the largest field."""
    R, N, C, K = int(n_replicas), int(n_agents), int(candidate_capacity), int(capacity)
    real = 8 if precision == "f64" else 4
    vec, ivec, i32 = 3 * real, 12, 4
    agents = R * N
    out = {
        "state": agents * (2 * vec + 2 * real + ivec),
        "candidates": agents * ((C + 1 + int(step_capacity) + 1 + K) * i32 + 3 * i32 + vec),
        "work": agents * (6 * vec + i32),
        "cells": R * (2 * int(n_cells) + 1 + int(n_slabs)) * i32 + agents * 2 * i32,
        "replica": R * (int(n_parameters) + 4) * 8,
    }
    out["backup"] = out["state"]
    out["total"] = sum(out.values())
    out["diagnostics"] = agents * (6 * vec + K * i32 + 2 * i32)  # 5 terms and their sum
    out["largest_field"] = max(agents * (C + 1), agents * K, 5 * agents, R * (int(n_cells) + 1))
    return out


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as handle:
            text = handle.read().strip()
        return int(text)
    except (OSError, ValueError):
        return None


def machine_memory() -> tuple[int | None, int | None]:
    """(available, physical) bytes of this machine's memory, None where unknown.

    available: /proc/meminfo's MemAvailable, capped by a cgroup v2 ``memory.max`` (less
    what the cgroup uses) when the process runs under one; physical:
    ``SC_PHYS_PAGES * SC_PAGE_SIZE``."""
    physical = available = None
    try:
        physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        pass
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    available = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    limit = _read_int("/sys/fs/cgroup/memory.max")  # "max" (no limit) reads as None
    if limit is not None:
        room = max(limit - (_read_int("/sys/fs/cgroup/memory.current") or 0), 0)
        available = room if available is None else min(available, room)
    return available, physical


def format_bytes(n: float) -> str:
    """``n`` bytes as a short size: 592 GB, 1.2 MB."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def check_fields_fit(sizes: dict, n_replicas: int, n_agents: int, arch: str = "cpu",
                     memory: tuple | None = None) -> None:
    """Refuse a batch whose fields will not fit.

    Parameters
    ----------
    sizes : dict
        :func:`field_bytes`'s.
    n_replicas, n_agents : int
        R and N, for the message.
    arch : str, optional
        ``backend.arch``: only on the CPU is the memory checked (a GPU's own memory is
        not known here).
    memory : tuple, optional
        (available, physical) bytes; default :func:`machine_memory`.

    Raises
    ------
    FieldsTooLargeError
        On the CPU, the total is over the available memory; on every arch, a field holds
        more elements than Taichi's int32 indexing allows.
    """
    total = sizes["total"]
    who = f"{int(n_replicas)} x {int(n_agents)} agents (ensemble.replicas x model.N)"
    parts = ", ".join(f"{name} {format_bytes(n)}" for name, n in (
        ("state and its backup", sizes["state"] + sizes["backup"]),
        ("Verlet lists", sizes["candidates"]), ("RK4 work", sizes["work"]), ("cells", sizes["cells"])))
    if arch == "cpu":
        available, physical = machine_memory() if memory is None else memory
        room = available if available is not None else physical
        if room is not None and total > room:
            machine = (f"the {format_bytes(room)} of memory available on this machine"
                       + (f" ({format_bytes(physical)} physical)" if physical and available else ""))
            raise FieldsTooLargeError(
                f"the Taichi fields of {who} need about {format_bytes(total)} ({parts}), "
                f"more than {machine}; lower model.N or ensemble.replicas", total)
    if sizes["largest_field"] > TAICHI_INDEX_LIMIT:
        raise FieldsTooLargeError(
            f"{who} is too many for one batch: its largest Taichi field would hold "
            f"{sizes['largest_field']} elements, over Taichi's int32 index limit of "
            f"{TAICHI_INDEX_LIMIT} (the fields need about {format_bytes(total)}); lower model.N "
            "or ensemble.replicas", total)
