"""Initial conditions of docs/model.md §4, generated in NumPy (float64) per replica.

Each replica draws from its own generator seeded by ``cfg.replica_seeds()``,
so replica r starts the same whether it runs alone or inside a batch, on any
backend and thread count.
"""
from __future__ import annotations

import numpy as np


def uniform_ball(rng: np.random.Generator, n: int, radius: float) -> np.ndarray:
    """n points uniform in volume in a ball of ``radius`` about 0, shape (n, 3)."""
    direction = random_directions(rng, n)
    distance = radius * rng.random(n) ** (1.0 / 3.0)
    return direction * distance[:, None]


def random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """n unit vectors uniform on the sphere, shape (n, 3)."""
    d = rng.normal(size=(n, 3))
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    # A draw of exactly zero has probability zero, but never divide by it.
    d = np.where(norm > 0, d / np.where(norm > 0, norm, 1.0), np.array([1.0, 0.0, 0.0]))
    return d


def sphere(rng, n: int, radius: float, centre, heading, v0: float):
    """docs/model.md §4.1 "sphere": ``n`` agents uniform in the ball of ``radius`` about
    ``centre`` (3,), all moving along ``heading`` (3,) at speed ``v0``; lengths in r_e.
    Returns (positions, velocities), (n, 3) each."""
    positions = np.asarray(centre, dtype=np.float64) + uniform_ball(rng, n, radius)
    heading = np.asarray(heading, dtype=np.float64)
    velocities = np.broadcast_to(v0 * heading / np.linalg.norm(heading), (n, 3)).copy()
    return positions, velocities


def random_box(rng, n: int, L, v0: float):
    """docs/model.md §4.2 "random": ``n`` agents uniform in the box of sides ``L`` (3,),
    in uniformly random directions at speed ``v0``. Returns (positions, velocities),
    (n, 3) each."""
    positions = rng.random((n, 3)) * np.asarray(L, dtype=np.float64)
    return positions, v0 * random_directions(rng, n)


def initial_state(cfg) -> dict:
    """The initial positions and velocities of every replica for ``cfg.initial``.

    Replica r draws from its own generator, seeded by ``cfg.replica_seeds()[r]``. The
    kind "file" is loaded by :meth:`Simulation.from_state` instead.

    Parameters
    ----------
    cfg : taichi_school.config.RunConfig
        ``initial.kind`` "sphere" or "random".

    Returns
    -------
    dict
        ``positions`` (R, N, 3), in r_e, and ``velocities`` (R, N, 3), in r_e/tau0.

    Raises
    ------
    ValueError
        Another kind.
    """
    initial = cfg.initial
    N = cfg.model.N
    L = np.asarray(cfg.box.L, dtype=np.float64)
    positions, velocities = [], []
    for seed in cfg.replica_seeds():
        rng = np.random.default_rng(seed)
        if initial.kind == "sphere":
            centre = L / 2 if initial.centre is None else initial.centre
            p, v = sphere(rng, N, initial.sphere_radius(N, cfg.model.r_e), centre,
                          initial.heading, cfg.model.v0)
        elif initial.kind == "random":
            p, v = random_box(rng, N, L, cfg.model.v0)
        else:
            raise ValueError(f"initial.kind = {initial.kind!r} is not generated here")
        positions.append(p)
        velocities.append(v)
    return {"positions": np.stack(positions), "velocities": np.stack(velocities)}
