"""The engine: Taichi set-up, the state container and the simulation, plus NumPy geometry.

- :mod:`.backend`: ``ti.init`` in one place (arch, precision, threads) and versions;
- :mod:`.state`: the Taichi fields of one batch, shapes (R, N, 3) for R replicas of N agents;
- :mod:`.grid`: the cell grid of the box and the neighbour-search constants (no Taichi);
- :mod:`.simulation`: :class:`~taichi_school.engine.simulation.Simulation` (set state, step, read back);
- :mod:`.initial`: initial conditions; :mod:`.geometry`: periodic geometry in NumPy.

Importing this package imports no Taichi; ``simulation`` and ``state`` do.
"""
