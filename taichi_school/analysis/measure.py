"""The measurements of one run folder behind ``taichi-school analyze``, before its rows are made.

:func:`measure_run` takes one loaded run (a :class:`~taichi_school.analysis.rundata.RunData`)
and the options of :func:`~taichi_school.analysis.table.analyze_runs` (:class:`AnalyzeOptions`)
and returns what every row of that run is built from (:class:`RunMeasures`): the averaging
window used, the MSD (and the notes on its fits), the swirl weight, the density maps, the window
means and the single-cluster record. What it notices goes to ``run.notes`` and, where a user
should act on it, to ``warn``. Lengths in r_e, times in tau0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .averages import (
    DEFAULT_WINDOW,
    WINDOW_RTOL,
    is_rotating,
    kept_single_cluster,
    observable_window_means,
    resolve_window,
    used_window_exact,
    window_mask,
    window_means,
)
from .sources import RunSources

__all__ = ["AnalyzeOptions", "RunMeasures", "measure_run", "DEFAULT_FIT_RANGE", "NO_MSD"]

DEFAULT_FIT_RANGE = (5.0, 50.0)
#: The note of a run with neither source of the MSD.
NO_MSD = "no MSD: neither analysis.h5 (analysis.msd_every) nor a trajectory with 3+ frames"


@dataclass(frozen=True)
class AnalyzeOptions:
    """How :func:`~taichi_school.analysis.table.analyze_runs` measures every run folder.

    Parameters
    ----------
    window : (float, float)
        The averaging window (start, end) [tau0]; a run shorter than it is averaged over its
        last sixth (see :func:`~taichi_school.analysis.averages.resolve_window`).
    fit_range : (float, float)
        The lags (min, max) [tau0] of the power-law fit of the MSD.
    strict_window : bool
        A run shorter than the window is an error instead of a note.
    msd_source : str
        Where D_z, gamma and w come from: ``"auto"``, ``"online"``, ``"trajectory"`` or
        ``"none"`` (:class:`~taichi_school.analysis.sources.RunSources`).
    want_density : bool
        Also collect the density maps (for the plots).
    single_since : float or None
        The single-cluster condition is checked from this time [tau0] on (None: every record).
    """
    window: tuple = DEFAULT_WINDOW
    fit_range: tuple = DEFAULT_FIT_RANGE
    strict_window: bool = False
    msd_source: str = "auto"
    want_density: bool = False
    single_since: float | None = None

    def settings(self) -> dict:
        """The options as :attr:`~taichi_school.analysis.table.Analysis.settings` records them."""
        return {"window": [float(x) for x in self.window], "fit_range": [float(x) for x in self.fit_range],
                "strict_window": bool(self.strict_window), "msd_source": self.msd_source}


@dataclass
class RunMeasures:
    """What the rows of one run are made from (:func:`measure_run`).

    Attributes
    ----------
    window : (float, float)
        The averaging window used [tau0]; ``window_note`` says why it is not the one asked
        for (None when it is).
    mask : (T,) bool
        The records in ``window``.
    msd : dict or None
        ``lags`` (n_lags,) [tau0], ``msd`` (R, n_lags) [r_e^2], ``origins_from`` [tau0] and
        ``source``; None without one. ``msd_note`` says why there is none; ``fit_notes`` (R,)
        says, per replica, why its fit was refused (None when it was not).
    w : (R,) float
        The swirl weight (NaN without a source), from ``w_source``.
    density : dict or None
        The density maps (``counts`` (R, n_x, n_z), ``x_edges``, ``z_edges`` [r_e], ``source``,
        ``t_first``, ``t_last``), None unless asked for.
    means : dict
        Column -> (R,) window mean of every
        :data:`~taichi_school.observables.OBSERVABLES` entry's ``analyze``.
    finite_columns : list of str
        The columns of ``means`` with a series in observables.h5: a replica with a
        non-finite one is excluded.
    rotating, single : (R,) bool
        The rotating criterion and whether the replica kept a single cluster.
    n_clusters : (T, R) int
        The cluster count of every record; ``checked`` (T,) bool, the records the
        single-cluster condition is judged on.
    """
    window: tuple
    window_note: str | None
    mask: np.ndarray
    msd: dict | None
    msd_note: str | None
    fit_notes: list
    w: np.ndarray
    w_source: str
    density: dict | None
    means: dict
    finite_columns: list
    rotating: np.ndarray
    n_clusters: np.ndarray
    checked: np.ndarray
    single: np.ndarray


def measure_run(run, failed: dict, options: AnalyzeOptions, warn) -> RunMeasures:
    """The window, sources, MSD fit notes, window means and cluster record of ``run``.

    Parameters
    ----------
    run : RunData
        One loaded run folder (:func:`~taichi_school.analysis.rundata.load_run`); notes are
        appended to ``run.notes``.
    failed : dict
        {replica index: reason} of the replicas run.json marks as failed (each gets a note).
    options : AnalyzeOptions
        The window, fit range, MSD source, density and single-cluster options.
    warn : callable
        ``warn(message)`` receives the notes a user should act on: a shortened window, an MSD
        fit refused for too few points, MSD origins that differ from the window's start.

    Returns
    -------
    RunMeasures

    Raises
    ------
    UsageError
        For a window without records, or a run shorter than the window with
        ``options.strict_window``.
    """
    window, window_note = resolve_window(run.t, options.window, options.strict_window, run.label)
    if window_note:
        warn(window_note)
        run.notes.append(window_note)
    mask = window_mask(run.t, window, rtol=WINDOW_RTOL)
    sources = RunSources(run, window)
    source = options.msd_source
    msd = sources.msd(source) if source != "none" else None
    w, w_source = sources.swirl(source) if source != "none" else (np.full(run.R, np.nan), "none")
    density = sources.density(source) if options.want_density else None
    msd_note, fit_notes, refused = _fit_notes(run, msd, options.fit_range)
    if refused:
        warn(refused)
    if msd_note and source != "none":
        run.notes.append(f"D_z and gamma are NaN: {msd_note}")
    for r, reason in failed.items():
        run.notes.append(f"replica {r} failed ({reason}): excluded from p_m and the group means")
    means, missing = observable_window_means(run.t, run.obs, used_window_exact(run.t, mask), run.R)
    for column in missing:
        run.notes.append(f"{column} is NaN: observables.h5 has no series for it")
    t, n_clusters = run.t, np.asarray(run.obs["n_clusters"])
    since = options.single_since
    checked = np.ones(t.shape, dtype=bool) if since is None else t >= since
    measures = RunMeasures(
        window=window, window_note=window_note, mask=mask, msd=msd, msd_note=msd_note,
        fit_notes=fit_notes, w=w, w_source=w_source, density=density, means=means,
        finite_columns=[m.column for _, m in window_means() if m.column not in missing],
        rotating=is_rotating(means["M"], means["P"]), n_clusters=n_clusters, checked=checked,
        single=kept_single_cluster(n_clusters, t, since=since))
    origins = _origins_note(msd, window)
    if origins:
        warn(f"{run.label}: {origins}")
        run.notes.append(origins)
    return measures


def _fit_notes(run, msd, fit_range) -> tuple[str | None, list, str | None]:
    """(why there is no MSD or None, per replica why its fit was refused or None, the warning
    of the run's refused fits or None)."""
    from .msd import MIN_FIT_POINTS, fit_power_law
    fit_notes = [None] * run.R
    if msd is None:
        return NO_MSD, fit_notes, None
    fit = fit_power_law(msd["lags"], msd["msd"], fit_range)
    points = np.broadcast_to(np.asarray(fit.n_points), (run.R,))
    short = np.flatnonzero(points < MIN_FIT_POINTS)
    lags = (f"lags {msd['lags'].min():.3g} .. {msd['lags'].max():.3g}" if msd["lags"].size
            else "no lag recorded")
    for r in short:
        fit_notes[r] = (f"fit refused: {int(points[r])} MSD point{'s' if points[r] != 1 else ''} in "
                        f"the fit range [{fit_range[0]:g}, {fit_range[1]:g}] ({lags}), at least "
                        f"{MIN_FIT_POINTS} needed")
    if not short.size:
        return None, fit_notes, None
    which = "every replica" if short.size == run.R else "replica " + ", ".join(map(str, short))
    return None, fit_notes, (f"{run.label}: D_z and gamma are NaN for {which}: {fit_notes[short[0]]}; "
                             "widen --fit-range or record the MSD at more lags")


def _origins_note(msd, window) -> str | None:
    """The note that the MSD's time origins do not start at the window's start, or None."""
    if msd is None or msd.get("origins_from") is None:
        return None
    if not abs(float(msd["origins_from"]) - window[0]) > 1e-9 * max(1.0, window[0]):  # NaN: no note
        return None
    return (f"MSD origins start at t = {float(msd['origins_from']):.6g} "
            f"({msd['source']}), not at the window start {window[0]:.6g}")
