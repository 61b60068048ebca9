"""The writers a run makes by default: one declarative list of factories.

Each entry is a factory ``f(cfg, folder) -> Writer | None`` defined beside its writer
(None: that output is off for this config). Adding a writer to every run is one new
module plus one entry here; a single run can also get extra writers through
``taichi_school.run.run(cfg, out, writers=default_writers(cfg, out) + [mine])``.
"""
from __future__ import annotations

from pathlib import Path

from .analysis_h5 import online_analysis_writer
from .base import Writer, check_names
from .movie import movie_writer
from .observables_h5 import observables_writer
from .trajectory_gsd import trajectory_writer

#: In this order: ``observables.h5``, the GSD trajectory (unless ``output.trajectory_every``
#: is null), ``analysis.h5`` (when the ``analysis`` section switches a measurement on) and
#: the movie, ``latest.png`` and snapshots (when ``render.every`` or
#: ``render.snapshot_times`` is set).
DEFAULT_WRITERS = (
    observables_writer,
    trajectory_writer,
    online_analysis_writer,
    movie_writer,
)


def default_writers(cfg, folder, factories=DEFAULT_WRITERS) -> list[Writer]:
    """The writers the ``factories`` make for ``cfg`` in ``folder``.

    Parameters
    ----------
    cfg : RunConfig
        The run's config.
    folder : str or os.PathLike
        The run folder.
    factories : sequence of callable, optional
        ``f(cfg, folder) -> Writer | None``; default :data:`DEFAULT_WRITERS`.

    Returns
    -------
    list of Writer
        In order, without the None ones.

    Raises
    ------
    ValueError
        When two writers share a name.
    """
    folder = Path(folder)
    writers = [w for w in (factory(cfg, folder) for factory in factories) if w is not None]
    check_names(writers)
    return writers
