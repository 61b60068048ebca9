"""How a batch's RK4 steps reach the stepping kernels (kernels/step.py): which kernel runs
which steps of a chunk, and how the work spreads over the threads.

:class:`StepLaunches` runs the steps of one chunk of :meth:`Simulation.step
<taichi_school.engine.simulation.Simulation.step>` (the replays of steps in exact mode
stay there). Two ways, the same bits (tested):

- ``"replicas"`` (CPU): each replica's whole steps on one thread, every run of steps
  without an exact replica in one launch (``replica_steps``);
- ``"agents"``: a launch per RK4 stage with the agents spread over the threads (``fast``
  and ``with_cells``); on the CPU the four launches of a step become one Taichi compute
  graph once :data:`GRAPH_AFTER_STEPS` steps have run.

A step with an exact replica always runs the second way.
"""
from __future__ import annotations

import numpy as np

from .grid import parallel_over

#: Steps launched from Python before a batch makes its step graph (CPU, the "agents" way):
#: making the graph takes about a second, which few steps repay.
GRAPH_AFTER_STEPS = 2048
#: The ways a batch's steps can spread over the threads (see the module).
WAYS = ("replicas", "agents")
#: Stages of an RK4 step, as the replica kernel is told them (kernels/step.py).
RK4_STAGES = 4


class StepLaunches:
    """The stepping kernels of one batch and the way its steps use them.

    ``kernels``: kernels/step.py ``StageKernels`` bound to the batch's fields; ``arch``,
    ``threads``: ``cfg.backend``'s; ``n_replicas``, ``n_agents``: R and N."""

    def __init__(self, kernels, arch: str, threads: int | None, n_replicas: int, n_agents: int):
        self.kernels = kernels
        self.arch = arch
        self.n_replicas = n_replicas
        self._way = parallel_over(arch, n_replicas, n_agents, threads)
        #: The step as a compute graph (see _build_graph), made once GRAPH_AFTER_STEPS steps
        #: have run a launch per stage: making it costs about a second, which few steps repay.
        self.graph = None
        self.python_steps = 0

    @property
    def way(self) -> str:
        """``"replicas"`` or ``"agents"`` (see the module); chosen by
        :func:`engine.grid.parallel_over <taichi_school.engine.grid.parallel_over>`."""
        return self._way

    @way.setter
    def way(self, value: str) -> None:
        allowed = WAYS if self.arch == "cpu" else ("agents",)
        if value not in allowed:
            raise ValueError(f"Simulation.parallel_over = {value!r} is not one of "
                             f"{', '.join(map(repr, allowed))} (backend.arch = {self.arch!r})")
        self._way = value

    def run(self, replica, steps: int, exact_steps: dict) -> None:
        """Steps 0 .. steps - 1 of a chunk; ``exact_steps``: step -> replicas in exact mode;
        ``replica``: the batch's per-replica fields (its ``exact`` flags are set here and
        are all 0 again on return)."""
        if self._way != "replicas":
            self._stage_launches(replica, range(steps), exact_steps)
            return
        k = 0
        while k < steps:  # runs of steps without exact replicas, each one launch
            end = k
            while end < steps and not exact_steps.get(end):
                end += 1
            if end > k:
                self.kernels.replica_steps(k, end - k, RK4_STAGES)
            if end < steps:
                self._stage_launches(replica, [end], exact_steps)
            k = end + 1

    def _stage_launches(self, replica, step_indices, exact_steps: dict) -> None:
        """The given steps of a chunk, a launch per RK4 stage. The graph is made only on the
        "agents" way, whose steps it runs (on the other, only exact steps come here)."""
        fast, with_cells = self.kernels.fast, self.kernels.with_cells
        flagged = None  # replicas whose exact flag is set on the device; None = unknown
        try:
            for k in step_indices:
                exact = exact_steps.get(k, set())
                if exact != flagged:
                    flags = np.zeros(self.n_replicas, dtype=np.int32)
                    flags[sorted(exact)] = 1
                    replica.exact.from_numpy(flags)
                    flagged = exact
                if self.graph is None and self._way == "agents" and self.python_steps >= GRAPH_AFTER_STEPS:
                    self.graph = self._build_graph() or False
                if not exact and self.graph:
                    graph, args = self.graph
                    args["step"] = k
                    graph.run(args)
                else:
                    with_cells(0, k)
                    later = with_cells if exact else fast
                    for stage in (1, 2, 3):
                        later(stage, k)
                    self.python_steps += 1
        finally:
            if flagged:
                # Never leave a flag behind, not even after an error or Ctrl-C: the replica
                # kernel and the next call take every replica to be on the fast path.
                replica.exact.fill(0)

    def _build_graph(self):
        """A step without exact replicas (its four stage launches) as a Taichi compute graph,
        dispatched from C++ (CPU only; GPUs launch asynchronously anyway): a launch from
        Python costs as much as a small school's step. Returns (graph, args) or None;
        ``args["step"]`` is the step's index in the chunk, as for the kernels. The graph
        runs the same compiled kernels, so the results are the same bits either way
        (tested)."""
        import taichi as ti
        if self.arch != "cpu":
            return None
        fast, with_cells = self.kernels.fast, self.kernels.with_cells
        stages = [ti.graph.Arg(ti.graph.ArgKind.SCALAR, f"stage{s}", ti.i32) for s in range(4)]
        step = ti.graph.Arg(ti.graph.ArgKind.SCALAR, "step", ti.i32)
        builder = ti.graph.GraphBuilder()
        builder.dispatch(with_cells, stages[0], step)
        for s in (1, 2, 3):
            builder.dispatch(fast, stages[s], step)
        return builder.compile(), {**{f"stage{s}": s for s in range(4)}, "step": 0}
