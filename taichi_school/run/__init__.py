"""Runs: one config, one folder, nothing lost.

- :mod:`.loop`: :func:`run` and the loop that steps the simulation and calls the writers;
- :mod:`.folder`: the run folder (default name, lock, preparing it for a new run or a resume);
- :mod:`.meta`: ``run.json`` and ``config.yaml``;
- :mod:`.checkpoint`: ``checkpoint.npz`` (state plus each writer's record count);
- :mod:`.progress`: the progress bar or log lines.

The loop knows writers only through :class:`taichi_school.writers.base.Writer` and the
default list in :mod:`taichi_school.writers.defaults`.
"""
from .folder import default_run_folder
from .loop import RunResult, check_state, run

__all__ = ["run", "RunResult", "check_state", "default_run_folder"]
