"""The names of the files a run folder holds, and the format ids written into them.

Every module that writes or reads a run folder takes the names from here, so that a
renamed or added file is one edit.
"""
from __future__ import annotations

from pathlib import Path

#: The run's record of itself (:mod:`.runjson`).
RUN_JSON = "run.json"
#: The resolved config, the same text as run.json's ``config_yaml``.
CONFIG_YAML = "config.yaml"
#: The last checkpoint: the state plus every writer's record count and accumulator state.
CHECKPOINT = "checkpoint.npz"
#: The lock a running run holds on its folder (removed when the run ends).
LOCK = ".lock"
#: The time series of the observables (the observables writer).
OBSERVABLES_H5 = "observables.h5"
#: The online measurements (MSD, density map, swirl), when the ``analysis`` section asks for one.
ANALYSIS_H5 = "analysis.h5"
#: The space kept beside run.json while a run goes on, named like the temporary files of
#: :func:`~taichi_school.files.atomic_write` so that a ``--force`` removes one left by a
#: run killed with SIGKILL.
RUN_JSON_RESERVE = ".run.json.reserve.tmp"
#: The files every run writes, whatever its writers (``--force`` removes them with the
#: files its run.json lists).
RUN_FILES = (RUN_JSON, CONFIG_YAML, CHECKPOINT)
#: Files a run folder may hold that are not the run's: a sweep job's signac state point
#: and document (``signac_statepoint.json``, ``signac_job_document.json``), which a run
#: leaves alone (``--force`` too).
SIGNAC_PREFIX = "signac_"

#: The format of run.json written now: a run's ``hash`` is that of its identity (its
#: physics, :mod:`taichi_school.config.identity`). Format 1 (taichi-school 0.1) hashed the
#: whole config: its runs are read and analysed, not resumed or extended.
RUN_FORMAT = "taichi-school-run-2"
OLD_RUN_FORMATS = ("taichi-school-run-1",)
#: Every run.json format this version reads.
RUN_FORMATS = OLD_RUN_FORMATS + (RUN_FORMAT,)
#: The ``format`` attribute of observables.h5.
OBSERVABLES_FORMAT = "taichi-school-observables-1"
#: The ``format`` attribute of analysis.h5.
ANALYSIS_FORMAT = "taichi-school-analysis-1"
#: The measurements, each a group of analysis.h5 and a stride ``analysis.<name>_every``.
MEASUREMENTS = ("msd", "density", "swirl")


def trajectory_paths(folder, n_replicas: int) -> list[Path]:
    """The GSD trajectory files of a run folder, one per replica.

    Parameters
    ----------
    folder : str or Path
        The run folder.
    n_replicas : int
        R, the replicas of the run.

    Returns
    -------
    list of Path
        ``[folder / "trajectory.gsd"]`` for R = 1, else ``trajectory-r000.gsd`` ...
        ``trajectory-r<R-1>.gsd`` (R paths, in replica order).
    """
    folder = Path(folder)
    if n_replicas == 1:
        return [folder / "trajectory.gsd"]
    return [folder / f"trajectory-r{r:03d}.gsd" for r in range(n_replicas)]


def time_text(t: float) -> str:
    """A time for a file name: ``10``, ``0.5``, ``2500.25`` (no exponent, no trailing zeros).

    Parameters
    ----------
    t : float
        A time [tau0].

    Returns
    -------
    str
        ``t`` with at most six decimals, trailing zeros dropped (``"0"`` for zero).
    """
    text = f"{float(t):.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def picture_names(replica: int, suffixed: bool) -> dict:
    """File names of one replica's pictures in a run folder.

    Parameters
    ----------
    replica : int
        The replica's index.
    suffixed : bool
        Whether the names carry the replica (``-r000``), as they do when a run draws
        several replicas.

    Returns
    -------
    dict
        ``movie`` (``movie.mp4``), ``latest`` (``latest.png``), ``final``
        (``snapshot-final.png``), each with the suffix before the extension, and
        ``snapshot``: a function of the time ``t`` [tau0] giving ``snapshot-t<t>.png``
        (:func:`time_text`).
    """
    sfx = f"-r{int(replica):03d}" if suffixed else ""
    return {
        "movie": f"movie{sfx}.mp4",
        "latest": f"latest{sfx}.png",
        "final": f"snapshot-final{sfx}.png",
        "snapshot": lambda t: f"snapshot-t{time_text(t)}{sfx}.png",
    }
