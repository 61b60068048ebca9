"""The compile-time geometry of a batch's periodic box and its cell and Verlet lists, and the
engine's neighbour-search constants (see kernels/neighbours.py and kernels/step.py)."""
from __future__ import annotations

import math
import os
from typing import NamedTuple


class Grid(NamedTuple):
    """Compile-time geometry of the periodic box and its cell list (see kernels/neighbours.py)."""
    L: tuple
    n: tuple
    h: tuple
    n_cells: int
    slab: int
    reach: tuple
    full: tuple
    n_agents: int
    shell_scan_all: bool
    skin: float
    candidate_radius2: float
    move_limit2: float
    shell_blocks: int
    interior_margin: float  # an agent this far from every face scans its list without wrapping
    step_list_reach: float  # r_e + S/2: beyond it at stage 0, an agent is beyond r_e all step
    cpu: bool = True   # bin serially per replica (CPU) or in parallel passes (GPUs)
    serial: bool = False  # CPU: run every loop on the launching thread (see SERIAL_BELOW)


#: Neighbour skin S, in r_e. Cells are at least r_e + S wide and Verlet lists hold
#: every agent within r_e + S of where they were built (a scan of the 27 cells
#: around the agent then finds them all). A replica's lists are rebuilt at a
#: step start once one of its agents has moved S/4 since the build, and a step
#: in which an agent moves S/4 or more from its start-of-step position is
#: replayed in exact mode; together no agent is ever S/2 from the list origin.
NEIGHBOUR_SKIN = 0.2
#: Verlet list length per agent; longer lists overflow to a cell scan.
CANDIDATE_CAPACITY = 64
#: Length of the part of a Verlet list that stages 1-3 of a step scan (the step list,
#: kernels/neighbours.py scan_candidates); a longer part overflows to the whole list.
STEP_LIST_CAPACITY = 16
#: On the CPU a batch of fewer agents (R x N) than this, or any batch with backend.threads
#: = 1, runs every loop of a step on the launching thread: Taichi 1.7 hands out a loop's
#: items to its thread pool in chunks of some hundreds, so such a loop ran on one pool
#: thread anyway, after waking it.
SERIAL_BELOW = 2048
#: On 2 CPU threads a batch of fewer replicas than threads spreads its agents over the
#: threads (a launch per RK4 stage) from this many agents per replica, and below it runs
#: each replica's whole steps on one thread (see :func:`parallel_over`; with more threads
#: the bound falls in proportion). Tuned on 2 cores (docs/performance.md).
AGENTS_PARALLEL_FROM = 10000


def parallel_over(arch: str, n_replicas: int, n_agents: int, threads: int | None) -> str:
    """How a batch's steps are spread over the CPU's threads; both ways give the same bits.

    ``"replicas"`` where there are at least as many replicas as threads, or fewer than
    :data:`AGENTS_PARALLEL_FROM` x 2 / threads agents each (that the agents' way gains with
    more threads, and so should take smaller schools there, is an assumption); otherwise
    ``"agents"``, and always on GPUs.

    Parameters
    ----------
    arch : str
        ``backend.arch``.
    n_replicas, n_agents : int
        R and N.
    threads : int or None
        ``backend.threads``; None: every core, as Taichi takes.

    Returns
    -------
    str
        ``"replicas"`` (each replica's whole steps on one thread, kernels/step.py
        ``replica_steps_tasks``) or ``"agents"`` (a launch per RK4 stage, its agents spread
        over the threads).
    """
    if arch != "cpu":
        return "agents"
    threads = threads or os.cpu_count() or 1
    if n_replicas >= threads or n_agents * threads < 2 * AGENTS_PARALLEL_FROM:
        return "replicas"
    return "agents"


def make_grid(L, r_e: float, r_a: float, n_agents: int, skin: float = NEIGHBOUR_SKIN) -> Grid:
    """The cell grid of the periodic box: cells of size h_k = L_k / floor(L_k / (r_e + skin))
    >= r_e + skin.

    The skin actually used is S = min(h_k) - r_e (at least the one asked for); a box too
    small for 3 such cells falls back to cells of r_e and S = 0, where every step runs in
    exact mode.

    Parameters
    ----------
    L : sequence of float
        The box lengths (3), in r_e.
    r_e, r_a : float
        The interaction and attraction radii, in r_e.
    n_agents : int
        N.
    skin : float, optional
        The Verlet skin asked for, in r_e (:data:`NEIGHBOUR_SKIN`).

    Returns
    -------
    Grid

    Raises
    ------
    ValueError
        The box holds fewer than 3 cells of r_e on some axis.
    """
    n = tuple(int(math.floor(Lk / (r_e + skin) * (1 + 1e-12))) for Lk in L)
    if min(n) < 3:
        n = tuple(int(math.floor(Lk / r_e * (1 + 1e-12))) for Lk in L)
    if min(n) < 3:
        raise ValueError(f"box.L = {list(L)} holds fewer than 3 cells of size r_e = {r_e} on some axis")
    h = tuple(Lk / nk for Lk, nk in zip(L, n))
    skin = max(min(h) - r_e, 0.0)
    reach = tuple(int(math.ceil((r_a + skin) / hk - 1e-12)) for hk in h)
    # One cell more than the ball needs, for the search margin.
    full = tuple(2 * m + 2 >= nk for m, nk in zip(reach, n))
    window = tuple(nk if f else 2 * m + 1 for m, nk, f in zip(reach, n, full))
    scan_all = window[0] * window[1] * window[2] > n_agents
    # Blocks of an attraction shell sum (kernels/forces.py): the x-slabs of the window
    # (one more than the ball can meet), or runs of agents where every agent is scanned.
    blocks = max(1, min(16, int(n_agents))) if scan_all else (n[0] if full[0] else 2 * reach[0] + 2)
    return Grid(L=tuple(float(x) for x in L), n=n, h=h, n_cells=n[0] * n[1] * n[2],
                slab=n[1] * n[2], reach=reach, full=full, n_agents=int(n_agents),
                shell_scan_all=scan_all, skin=skin, candidate_radius2=(r_e + skin) ** 2,
                move_limit2=(0.25 * skin) ** 2, shell_blocks=int(blocks),
                interior_margin=r_e + 3 * skin, step_list_reach=r_e + 0.5 * skin)
