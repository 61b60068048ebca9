"""The engine: Taichi set-up, the state container and the simulation, plus NumPy geometry.

- :mod:`.backend`: ``ti.init`` in one place (arch, precision, threads) and versions;
- :mod:`.state`: the Taichi fields of one batch, shapes (R, N, 3) for R replicas of N agents;
- :mod:`.grid`: the cell grid of the box and the neighbour-search constants (no Taichi);
- :mod:`.simulation`: :class:`~taichi_school.engine.simulation.Simulation` (set state, step, read back);
  :mod:`.diagnostics`: its evaluation of Eq. (1) and of the neighbour sets of a state;
- :mod:`.model`: the compile-time constants of Eq. (1) the kernels are built with;
- :mod:`.launches`: which stepping kernel runs which steps; :mod:`.sanity`: memory and
  finiteness checks; :mod:`.statefile`: the reader of state files; :mod:`.devices`: what
  the GPUs offer;
- :mod:`.initial`: initial conditions; :mod:`.geometry`: periodic geometry in NumPy.

Importing this package imports no Taichi; ``simulation`` and ``state`` do.
"""
