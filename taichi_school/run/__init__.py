"""Runs: one config, one folder, nothing lost.

- :mod:`.loop`: :func:`run` and the loop that steps the simulation and calls the writers
  (its docstring gives the order of operations);
- :mod:`.folder`: the run folder (default name, lock, preparing it for a new run, a resume
  or ``--force``);
- :mod:`.meta`: ``run.json`` (sessions, status, timing) and ``config.yaml``;
- :mod:`.checkpoint`: ``checkpoint.npz`` (state plus each writer's record count and state);
- :mod:`.sanity`: the check of the state after every chunk;
- :mod:`.signals`: SIGINT/SIGTERM handling;
- :mod:`.progress`: the progress bar or log lines.

The loop knows writers only through :class:`taichi_school.writers.base.Writer` and the
default list in :mod:`taichi_school.writers.defaults`.
"""
from .folder import default_run_folder
from .loop import RunResult, run
from .sanity import check_state

__all__ = ["run", "RunResult", "check_state", "default_run_folder"]
