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
default list in :mod:`taichi_school.writers.defaults`. The names below are loaded on
first use, so that :mod:`.signals` can be imported (by ``python -m taichi_school``,
first of all) without the rest.
"""

__all__ = ["run", "RunResult", "check_state", "default_run_folder"]


def __getattr__(name):
    if name in ("run", "RunResult"):
        from . import loop
        return getattr(loop, name)
    if name == "check_state":
        from .sanity import check_state
        return check_state
    if name == "default_run_folder":
        from .folder import default_run_folder
        return default_run_folder
    raise AttributeError(f"module 'taichi_school.run' has no attribute {name!r}")
