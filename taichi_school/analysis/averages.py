"""Time averages, ensemble statistics and the rotating-cluster fraction p_m.

Following S. Ito and N. Uchida, "Effect of gravitational field on collective
motion of fish" (EPL) and J. Phys. Soc. Jpn. 91, 064806 (2022)
(arXiv:2106.05892): observables are averaged over the window t in
[2500, 3000] (tau0 units); a run is a rotating cluster when
mean(M) > mean(P) over that window; p_m is the fraction of rotating clusters
among the samples that kept a single cluster until the end of the run, with its
Wilson score interval (:func:`wilson_interval`).

Also the window rules of ``taichi-school analyze`` (:func:`resolve_window`: the fallback
to the last sixth of a run shorter than the window) and the catalogue of the quantities it
averages (:class:`Quantity`, :func:`quantities`: the window means of
:data:`taichi_school.observables.OBSERVABLES`, the MSD fit, the swirl weight).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import UsageError

__all__ = [
    "DEFAULT_WINDOW",
    "WINDOW_RTOL",
    "window_mask",
    "window_mean",
    "ensemble_mean",
    "is_rotating",
    "kept_single_cluster",
    "rotating_fraction",
    "wilson_interval",
    "WILSON_Z",
    "SHORT_WINDOW",
    "resolve_window",
    "used_window_exact",
    "window_means",
    "observable_window_means",
    "Quantity",
    "MSD_QUANTITIES",
    "SWIRL_QUANTITIES",
    "quantity_blocks",
    "quantities",
    "mean_columns",
]

#: Averaging window [t_start, t_end] of the paper, in tau0.
DEFAULT_WINDOW = (2500.0, 3000.0)
#: Relative tolerance ``analyze`` gives the window's ends (:func:`window_mask`'s ``rtol``):
#: a record time t = t_0 + (step - step_0) dt carries rounding, an end should still count.
WINDOW_RTOL = 1e-9
#: The words in a note that says a run is shorter than the averaging window (its fallback).
SHORT_WINDOW = "shorter than the window"
#: z = Phi^-1(0.975) of the two-sided 95 % Wilson score interval of p_m.
WILSON_Z = 1.959963984540054


def window_mask(t, window=DEFAULT_WINDOW, rtol: float = 0.0) -> np.ndarray:
    """Boolean mask of the samples with window[0] - tol <= t <= window[1] + tol.

    tol = rtol * max(1, |window[1]|) widens both ends.

    Parameters
    ----------
    t : array_like, shape (T,)
        Record times [tau0].
    window : tuple of float (start, end) or None, optional
        Averaging window [tau0]; None selects every sample. Default
        :data:`DEFAULT_WINDOW`.
    rtol : float, optional
        Relative tolerance of both ends [1]; 0 by default (``analyze`` uses
        :data:`WINDOW_RTOL`, so that a record time rounded below an end still counts).

    Returns
    -------
    numpy.ndarray of bool, shape (T,)
        True for the samples inside the window.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"t must be one-dimensional, got shape {t.shape}")
    if window is None:
        return np.ones(t.shape, dtype=bool)
    start, end = (float(w) for w in window)
    if end < start:
        raise ValueError(f"window end {end} is before its start {start}")
    tol = rtol * max(1.0, abs(end))
    return (t >= start - tol) & (t <= end + tol)


def window_mean(t, series, window=DEFAULT_WINDOW, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Time average and time standard deviation of a recorded series over a window.

    mean = (1/T_w) sum_{t_k in window} X(t_k),
    std = sqrt((1/T_w) sum_{t_k in window} (X(t_k) - mean)^2)  (ddof = 0),
    over the T_w samples with window[0] <= t_k <= window[1] (inclusive).
    Samples are weighted equally, so ``t`` should be evenly spaced.

    Parameters
    ----------
    t : array_like, shape (T,)
        Record times [tau0].
    series : array_like
        Recorded values whose ``axis`` has length T, e.g. shape (T,), (T, R) or
        (T, R, 3); any units.
    window : tuple of float (start, end) or None, optional
        Averaging window [tau0]; None averages over all samples.
    axis : int, optional
        The time axis of ``series``.

    Returns
    -------
    mean, std : numpy.ndarray
        Shape of ``series`` with ``axis`` removed, in the series' units.

    Raises
    ------
    ValueError
        When ``series`` and ``t`` differ in length or no sample lies in the window.
    """
    series = np.asarray(series, dtype=np.float64)
    mask = window_mask(t, window)
    if series.shape[axis] != mask.size:
        raise ValueError(f"series has {series.shape[axis]} samples along axis {axis}, t has {mask.size}")
    if not mask.any():
        raise ValueError(f"no sample in the window {window} (t from {np.min(t)} to {np.max(t)})")
    selected = np.compress(mask, series, axis=axis)
    return selected.mean(axis=axis), selected.std(axis=axis)


def ensemble_mean(values, axis: int = 0, ddof: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard deviation and count over replicas or runs, ignoring NaN.

    mean = (1/n) sum_s x_s, std = sqrt(sum_s (x_s - mean)^2 / (n - ddof)),
    over the n finite entries along ``axis`` (the sample standard deviation
    for ddof = 1; NaN where n <= ddof). For the standard error of the mean
    use std / sqrt(count).

    Parameters
    ----------
    values : array_like
        Samples along ``axis``, e.g. shape (S,) or (S, ...); any units.
    axis : int, optional
        The sample axis.
    ddof : int, optional
        Delta degrees of freedom of the standard deviation.

    Returns
    -------
    mean, std : numpy.ndarray of float
        Shape of ``values`` with ``axis`` removed, in the units of ``values``; NaN
        where there are too few finite samples.
    count : numpy.ndarray of int
        The number of finite samples, same shape.
    """
    values = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    count = finite.sum(axis=axis)
    zeroed = np.where(finite, values, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = zeroed.sum(axis=axis) / count
        dev = np.where(finite, values - np.expand_dims(mean, axis), 0.0)
        var = (dev * dev).sum(axis=axis) / (count - ddof)
    mean = np.where(count > 0, mean, np.nan)
    std = np.where(count > ddof, np.sqrt(np.maximum(var, 0.0)), np.nan)
    return mean, std, count


def is_rotating(mean_M, mean_P) -> np.ndarray:
    """Rotating-cluster criterion of Ito & Uchida: mean(M) > mean(P).

    Parameters
    ----------
    mean_M, mean_P : array_like, same shape (e.g. (R,))
        Time averages of |M| and |P| over the window (see :func:`window_mean`) [1].

    Returns
    -------
    numpy.ndarray of bool
        True where the sample is a rotating cluster, same shape.
    """
    return np.asarray(mean_M, dtype=np.float64) > np.asarray(mean_P, dtype=np.float64)


def kept_single_cluster(n_clusters, t=None, since: float | None = None, axis: int = 0) -> np.ndarray:
    """Whether a sample stayed one cluster: n_clusters == 1 at every recorded time (>= since).

    Parameters
    ----------
    n_clusters : array_like of int
        Recorded cluster counts with time along ``axis``, e.g. shape (T,) or (T, R).
    t : array_like, shape (T,), optional
        Record times [tau0]; needed only with ``since``.
    since : float, optional
        Only the records with t >= since count [tau0]; None counts every record.
    axis : int, optional
        The time axis of ``n_clusters``.

    Returns
    -------
    numpy.ndarray of bool
        Shape of ``n_clusters`` with ``axis`` removed.
    """
    n_clusters = np.asarray(n_clusters)
    if since is not None:
        if t is None:
            raise ValueError("since needs the times t")
        mask = np.asarray(t, dtype=np.float64) >= since
        n_clusters = np.compress(mask, n_clusters, axis=axis)
    return np.all(n_clusters == 1, axis=axis)


def wilson_interval(k, n, z: float = WILSON_Z) -> tuple[float, float]:
    """Wilson score interval (low, high) of a proportion: k successes out of n trials.

    With p = k/n: centre = (p + z^2/(2n)) / (1 + z^2/n), half width =
    z / (1 + z^2/n) sqrt(p (1 - p)/n + z^2/(4 n^2)); (centre - half, centre + half),
    inside [0, 1] and never of zero width (n = 1, k = 0 gives [0, 0.793]). z = 1.96 (the
    default, :data:`WILSON_Z`) is the 95 % interval, the same as
    ``scipy.stats.binomtest(k, n).proportion_ci(0.95, method="wilson")``.

    Parameters
    ----------
    k : int
        Successes, 0 <= k <= n.
    n : int
        Trials.
    z : float, optional
        Standard normal quantile of the interval's confidence.

    Returns
    -------
    low, high : float
        The interval [1]; (NaN, NaN) for n = 0.
    """
    k, n = int(k), int(n)
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k = {k}, n = {n}")
    if n == 0:
        return float("nan"), float("nan")
    p, z2 = k / n, z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # the ends are exactly 0 for k = 0 and 1 for k = n (centre = half there), not rounded
    return (0.0 if k == 0 else centre - half), (1.0 if k == n else centre + half)


def rotating_fraction(rotating, single_cluster) -> dict:
    """Fraction p_m of rotating clusters among the samples that kept a single cluster.

    p_m = #{s : rotating_s and single_s} / #{s : single_s} (Ito & Uchida),
    with the binomial standard error sqrt(p_m (1 - p_m) / n_used) and the 95 % Wilson
    score interval (:func:`wilson_interval` of n_rotating out of n_used). The standard
    error is 0 for p_m = 0 or 1 whatever n_used; quote the interval.

    Parameters
    ----------
    rotating : array_like of bool, shape (S,) or any shape
        Rotating samples, from :func:`is_rotating`.
    single_cluster : array_like of bool, same shape as ``rotating``
        Samples that kept a single cluster, from :func:`kept_single_cluster` (a sample
        excluded for another reason is passed with single_cluster False).

    Returns
    -------
    dict
        "p_m" (NaN when no sample is usable), "p_m_err", "p_m_low" and "p_m_high" (the
        interval; NaN when no sample is usable), "n_rotating", "n_used", "n_excluded",
        "excluded" (flat indices of the excluded samples) and "reasons" (reason -> count,
        only reasons that occurred).
    """
    rotating = np.asarray(rotating, dtype=bool).ravel()
    single = np.asarray(single_cluster, dtype=bool).ravel()
    if rotating.shape != single.shape:
        raise ValueError(f"rotating {rotating.shape} and single_cluster {single.shape} differ in shape")
    n_used = int(single.sum())
    n_rotating = int((rotating & single).sum())
    excluded = np.flatnonzero(~single)
    p_m = n_rotating / n_used if n_used else float("nan")
    p_m_err = float(np.sqrt(p_m * (1 - p_m) / n_used)) if n_used else float("nan")
    low, high = wilson_interval(n_rotating, n_used)
    reasons = {}
    if excluded.size:
        reasons["did not keep a single cluster until the end of the run"] = int(excluded.size)
    return {
        "p_m": p_m,
        "p_m_err": p_m_err,
        "p_m_low": low,
        "p_m_high": high,
        "n_rotating": n_rotating,
        "n_used": n_used,
        "n_excluded": int(excluded.size),
        "excluded": excluded.tolist(),
        "reasons": reasons,
    }


# --------------------------------------------------------------------------- the window of analyze

def resolve_window(t, window=DEFAULT_WINDOW, strict: bool = False, label: str = "the run"):
    """The averaging window for a run recorded at times ``t``: (window, note).

    When the run is shorter than the window, the last sixth of the recorded run,
    [t_first + 5/6 (t_last - t_first), t_last], with a note saying so (docs/model.md
    §6.9). The records counted are those :func:`window_mask` selects with
    :data:`WINDOW_RTOL` (both ends included).

    Parameters
    ----------
    t : array_like, shape (T,)
        Record times [tau0].
    window : tuple of float (start, end), optional
        The requested window [tau0].
    strict : bool, optional
        Refuse the fallback to the last sixth.
    label : str, optional
        The run's name in messages.

    Returns
    -------
    window : tuple of float (start, end)
        The window used [tau0].
    note : str or None
        None when the run reaches the end of ``window``; else what the fallback did.

    Raises
    ------
    UsageError
        When the window ends before it starts, the run is shorter than it with
        ``strict``, the window holds no record, or its fallback only one.
    """
    t = np.asarray(t, dtype=np.float64)
    a, b = (float(x) for x in window)
    if not b > a:
        raise UsageError(f"--window {a:g} {b:g}: the end must come after the start")
    t_first, t_last = float(t[0]), float(t[-1])
    tol = 1e-9 * max(1.0, abs(b))
    note = None
    if t_last + tol < b:
        what = (f"{label} ends at t = {t_last:g}, before the end of the averaging window "
                f"[{a:g}, {b:g}] (the run is {SHORT_WINDOW})")
        if strict:
            raise UsageError(what + "; give a --window inside the run or drop --strict-window")
        a = t_first + 5.0 / 6.0 * (t_last - t_first)
        b = t_last
        note = what + f"; averaging over its last sixth [{a:.6g}, {b:.6g}] instead"
    inside = window_mask(t, (a, b), rtol=WINDOW_RTOL)  # the records averaged: both ends included
    n = int(inside.sum())
    if n < 1:
        raise UsageError(f"{label}: no record in the averaging window [{a:.6g}, {b:.6g}] (records "
                         f"from t = {t_first:g} to {t_last:g}); choose another --window")
    if note is not None and n < 2:
        raise UsageError(f"{what}, and its last sixth [{a:.6g}, {b:.6g}] holds only one "
                         f"record (t = {float(t[inside][0]):.6g}; records from t = {t_first:g} to "
                         f"{t_last:g}), too few to average over; give a --window inside the run")
    return (a, b), note


def used_window_exact(t, mask):
    """A (start, end) window selecting exactly the records of ``mask`` (for window_mean).

    t: (T,) [tau0]; mask: (T,) bool with at least one True. Returns (t of the first
    selected record, t of the last)."""
    sel = np.asarray(t, dtype=np.float64)[mask]
    return (float(sel[0]), float(sel[-1]))


def window_means(after_msd: bool | None = None) -> list:
    """(observable, :class:`~taichi_school.observables.WindowMean`) pairs of
    :data:`taichi_school.observables.OBSERVABLES`, in its order (all, or those with the given
    ``after_msd``). Read from the table when called."""
    from .. import observables
    return [(o, m) for o in observables.OBSERVABLES for m in o.analyze
            if after_msd is None or m.after_msd == after_msd]


def observable_window_means(t, obs: dict, window, R: int) -> tuple[dict, list]:
    """The window means of every :class:`~taichi_school.observables.WindowMean` of the table.

    Each series is averaged once (:func:`~taichi_school.analysis.window_mean` over the
    whole (T, R, ...) array) and its component taken after.

    Parameters
    ----------
    t : array_like, shape (T,)
        Record times [tau0].
    obs : dict of str to array_like, each shape (T, R, ...)
        observables.h5 series by name.
    window : tuple of float (start, end)
        Selects the records averaged [tau0] (see :func:`used_window_exact`).
    R : int
        Replicas.

    Returns
    -------
    means : dict of str to numpy.ndarray, each shape (R,)
        column -> mean, and column + "_std" -> time standard deviation where the
        WindowMean has ``std``; in the observable's units.
    missing : list of str
        Columns whose series ``obs`` lacks (their means are NaN).
    """
    out, missing, done = {}, [], {}
    for o, m in window_means():
        if o.name not in obs:
            missing.append(m.column)
            mean = std = np.full(R, np.nan)
        else:
            if (o.name, m.of) not in done:
                series = np.asarray(obs[o.name], dtype=np.float64)
                done[o.name, m.of] = window_mean(t, np.abs(series) if m.of == "abs" else series, window)
            mean, std = done[o.name, m.of]
            if m.component is not None:
                mean, std = mean[..., m.component], std[..., m.component]
        out[m.column] = mean
        if m.std:
            out[m.column + "_std"] = std
    return out, missing


# --------------------------------------------------------------------------- the quantities of analyze

@dataclass(frozen=True)
class Quantity:
    """One averaged quantity of ``analyze``: a column of the rows and of the groups.

    ``key``: the column; ``description`` and ``units``: the JSON's ``descriptions`` and
    ``units`` entries; ``label``: header in the printed tables; ``in_group_table``: shown
    in the printed group table; ``group_stats``: groups carry ``key``, ``key_std`` and
    ``key_n`` (mean, standard deviation with ddof = 1 and count over the used samples;
    False for ``M_cylinder``, which a group predicts from its own means).
    """
    key: str
    description: str
    units: str
    label: str
    in_group_table: bool = True
    group_stats: bool = True


#: Quantities of the MSD fit Delta_z = 2 D_z dt^gamma (docs/model.md §6.10).
MSD_QUANTITIES = (
    Quantity("D_z", "vertical diffusion coefficient D_z (Delta_z = 2 D_z dt^gamma)", "r_e^2/tau0^gamma", "D_z"),
    Quantity("gamma", "MSD exponent gamma", "1", "gamma"),
)
#: The swirl weight and the rotating-cylinder prediction (docs/model.md §6.12).
SWIRL_QUANTITIES = (
    Quantity("w", "mean swirl weight w = |v_phi|/sqrt(v_r^2 + v_phi^2)", "1", "w", in_group_table=False),
    Quantity("M_cylinder", "rotating-cylinder prediction w Psi(S_3/R_o)", "1", "M_cyl", group_stats=False),
)


def _mean_quantity(observable, mean) -> Quantity:
    return Quantity(mean.column, mean.description, mean.units or observable.units, mean.label or mean.column,
                    mean.in_group_table)


def quantity_blocks() -> tuple[list[Quantity], list[Quantity], list[Quantity], list[Quantity]]:
    """The averaged quantities in four blocks, in the order of every output: window means
    before the MSD fit (P, M, R_o, S_1..S_3), the MSD fit (D_z, gamma), window means after
    it (|Theta_z|), the swirl weight and cylinder prediction (w, M_cylinder)."""
    return ([_mean_quantity(o, m) for o, m in window_means(after_msd=False)], list(MSD_QUANTITIES),
            [_mean_quantity(o, m) for o, m in window_means(after_msd=True)], list(SWIRL_QUANTITIES))


def quantities() -> list[Quantity]:
    """Every averaged quantity, in column order.

    Returns
    -------
    list of Quantity
        In the order of the JSON's ``units`` and ``descriptions`` and of the group columns.
    """
    return [q for block in quantity_blocks() for q in block]


def mean_columns(after_msd: bool) -> list[str]:
    """The row columns of the window means before (False) or after (True) the MSD fit, each
    followed by its ``_std`` where its WindowMean says so."""
    cols = []
    for _, m in window_means(after_msd):
        cols += [m.column, m.column + "_std"] if m.std else [m.column]
    return cols
