"""The one reader of state files: ``.npz`` files with positions and velocities.

:meth:`Simulation.save_state <taichi_school.engine.simulation.Simulation.save_state>`
writes them (a run's ``checkpoint.npz`` is one, with the run's record counts and the
writers' states beside the state arrays); ``initial.kind: file`` starts from one; and
``taichi-school render --state`` draws one. Every reader goes through
:func:`read_state_file`.

The arrays, (R, N, ...) for R replicas of N agents (a plain state file may give
(N, 3) positions and velocities, meant for every replica):

- ``positions`` (continuous) and/or ``wrapped_positions`` (in [0, L)) with
  ``images`` (int), ``velocities``; ``attraction`` and ``timer`` (R, N);
- ``time``, ``time_origin``, ``step_origin``, ``step``, ``box`` (3,), ``precision``,
  ``config`` (canonical JSON), ``versions`` and ``format``, as save_state writes them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UsageError

#: The vectors of a state, each (N, 3) or (R, N, 3).
#: The key of a state file that marks the held replicas ((R,) bool); the files keep the
#: name they had before the engine said "held", so that every state file written loads.
HELD_KEY = "frozen"

VECTORS = ("positions", "wrapped_positions", "velocities", "images")


class StateArrays(dict):
    """Every array of a state file by name (a dict). Like NumPy's ``NpzFile`` it is
    also a context manager (``with read_state_file(p) as data:``), with nothing to
    close: the arrays are already read."""

    @property
    def files(self) -> list[str]:
        return list(self)

    def __enter__(self) -> "StateArrays":
        return self

    def __exit__(self, *exc) -> None:
        return None


def open_npz(path):
    """``np.load(path, allow_pickle=False)``: the one place a state file is opened (a pickle
    inside a state file could run code, so it is refused). Raises what ``np.load`` raises."""
    return np.load(path, allow_pickle=False)


def read_state_file(path) -> StateArrays:
    """Every array of the state file ``path``, checked.

    Parameters
    ----------
    path : str or os.PathLike
        A readable ``.npz`` (no pickles) with ``velocities`` and ``positions`` or
        ``wrapped_positions``, its vectors (N, 3) or (R, N, 3) with one N.

    Returns
    -------
    StateArrays
        Name -> array (see the module).

    Raises
    ------
    taichi_school.errors.UsageError
        Naming the file, when it is not such a file (for an unreadable file with the
        original exception as ``__cause__``).
    """
    path = Path(path)
    what = "not a readable state file with positions and velocities"
    try:
        with open_npz(path) as npz:
            data = StateArrays((key, npz[key]) for key in npz.files)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same mistake
        raise UsageError(f"{path}: {what} ({exc})") from exc
    if "velocities" not in data or not ({"positions", "wrapped_positions"} & set(data)):
        raise UsageError(f"{path}: {what} (it holds: {', '.join(data) or 'nothing'})")
    shapes = {key: data[key].shape for key in VECTORS if key in data}
    if any(len(s) not in (2, 3) or s[-1] != 3 for s in shapes.values()) or \
            len({s[-2] for s in shapes.values()}) != 1:
        listed = ", ".join(f"{key} {shape}" for key, shape in shapes.items())
        raise UsageError(f"{path}: {listed} are not (N, 3) or (R, N, 3) arrays of one N")
    return data
