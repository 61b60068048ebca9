"""Time averages, ensemble statistics and the rotating-cluster fraction p_m.

Following S. Ito and N. Uchida, "Effect of gravitational field on collective
motion of fish" (EPL) and J. Phys. Soc. Jpn. 91, 064806 (2022)
(arXiv:2106.05892): observables are averaged over the window t in
[2500, 3000] (tau0 units); a run is a rotating cluster when
mean(M) > mean(P) over that window; p_m is the fraction of rotating clusters
among the samples that kept a single cluster until the end of the run.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "DEFAULT_WINDOW",
    "WINDOW_RTOL",
    "window_mask",
    "window_mean",
    "ensemble_mean",
    "is_rotating",
    "kept_single_cluster",
    "rotating_fraction",
]

#: Averaging window [t_start, t_end] of the paper, in tau0.
DEFAULT_WINDOW = (2500.0, 3000.0)
#: Relative tolerance ``analyze`` gives the window's ends (:func:`window_mask`'s ``rtol``):
#: a record time t = t_0 + (step - step_0) dt carries rounding, an end should still count.
WINDOW_RTOL = 1e-9


def window_mask(t, window=DEFAULT_WINDOW, rtol: float = 0.0) -> np.ndarray:
    """Boolean mask (T,) of the samples with window[0] - tol <= t <= window[1] + tol.

    t: (T,) times in tau0. ``window=None`` selects every sample. tol =
    rtol * max(1, |window[1]|) widens both ends (0 by default; ``analyze`` uses 1e-9,
    so that a record time rounded below an end still counts).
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

    t: (T,) in tau0; series: any array whose ``axis`` has length T (e.g.
    (T,) or (T, R) or (T, R, 3)); window: (start, end) in tau0, or None for
    all samples. Returns (mean, std) with ``axis`` removed, in the series'
    units. Raises ValueError when no sample lies in the window.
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

    values: array with samples along ``axis``. Returns (mean, std, count)
    with ``axis`` removed; count is an int array.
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

    mean_M, mean_P: time averages of |M| and |P| over the window (see
    :func:`window_mean`), same shape. Returns a boolean array.
    """
    return np.asarray(mean_M, dtype=np.float64) > np.asarray(mean_P, dtype=np.float64)


def kept_single_cluster(n_clusters, t=None, since: float | None = None, axis: int = 0) -> np.ndarray:
    """Whether a sample stayed one cluster: n_clusters == 1 at every recorded time (>= since).

    n_clusters: recorded cluster counts with time along ``axis`` (e.g.
    (T,) or (T, R)); t: (T,) times, needed only with ``since`` (in tau0).
    Returns a boolean array with ``axis`` removed.
    """
    n_clusters = np.asarray(n_clusters)
    if since is not None:
        if t is None:
            raise ValueError("since needs the times t")
        mask = np.asarray(t, dtype=np.float64) >= since
        n_clusters = np.compress(mask, n_clusters, axis=axis)
    return np.all(n_clusters == 1, axis=axis)


def rotating_fraction(rotating, single_cluster) -> dict:
    """Fraction p_m of rotating clusters among the samples that kept a single cluster.

    p_m = #{s : rotating_s and single_s} / #{s : single_s} (Ito & Uchida),
    with the binomial standard error sqrt(p_m (1 - p_m) / n_used).

    rotating, single_cluster: boolean arrays over samples (same shape), from
    :func:`is_rotating` and :func:`kept_single_cluster`.

    Returns a dict: "p_m" (NaN when no sample is usable), "p_m_err",
    "n_rotating", "n_used", "n_excluded", "excluded" (flat indices of the
    excluded samples) and "reasons" (reason -> count, only reasons that
    occurred).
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
    reasons = {}
    if excluded.size:
        reasons["did not keep a single cluster until the end of the run"] = int(excluded.size)
    return {
        "p_m": p_m,
        "p_m_err": p_m_err,
        "n_rotating": n_rotating,
        "n_used": n_used,
        "n_excluded": int(excluded.size),
        "excluded": excluded.tolist(),
        "reasons": reasons,
    }
