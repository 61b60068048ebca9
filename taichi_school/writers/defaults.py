"""The writers a run makes by default: one list of factories ``f(cfg, folder) -> Writer | None``."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from .base import Writer
from .observables_h5 import ObservablesWriter
from .trajectory_gsd import TrajectoryWriter

#: Extra writers: factories ``f(cfg, folder) -> Writer | None`` called by
#: :func:`default_writers` after the observables and trajectory writers (the
#: movie writer of the renderer goes here).
WRITER_FACTORIES: list[Callable] = []


def _online_analysis_writer(cfg, folder):
    """The online measurements of the ``analysis`` config section (None when all are off)."""
    from .analysis_h5 import online_analysis_writer
    return online_analysis_writer(cfg, folder)


def _movie_writer(cfg, folder):
    """Movie, latest.png and snapshots of the ``render`` config section (None when off)."""
    from .movie import movie_writer
    return movie_writer(cfg, folder)


WRITER_FACTORIES.extend([_online_analysis_writer, _movie_writer])


def default_writers(cfg, folder) -> list[Writer]:
    """The writers of a run: observables, trajectory (unless
    ``output.trajectory_every`` is null), then those of :data:`WRITER_FACTORIES`."""
    folder = Path(folder)
    writers: list[Writer] = [ObservablesWriter(cfg, folder)]
    if cfg.trajectory_stride is not None:
        writers.append(TrajectoryWriter(cfg, folder))
    for factory in WRITER_FACTORIES:
        w = factory(cfg, folder)
        if w is not None:
            writers.append(w)
    names = [w.name for w in writers]
    if len(set(names)) != len(names):
        raise ValueError(f"writer names must be unique, got {names}")
    return writers
