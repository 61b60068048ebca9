"""Offline counterparts of the online measurements, from a run's GSD trajectory.

The vertical MSD, the cross-section density map and the swirl weight that
:class:`~taichi_school.writers.analysis_h5.OnlineAnalysisWriter` measures during a run
(docs/model.md §6.10-6.12), computed afterwards from the frames of ``trajectory.gsd``.

Offline counterparts read the GSD trajectory of a run
(:func:`taichi_school.analysis.rundata.read_trajectory`)
and apply the same definitions: :func:`trajectory_msd` (direct over every
origin, or the same multiple-tau correlator), :func:`trajectory_density`,
:func:`trajectory_swirl`. With frames every ``msd_every`` from ``start``, the
multiple-tau MSD of the trajectory equals the online one up to the float32
rounding of GSD positions, and the direct MSD equals it exactly at the
first level's lags and within the documented block-averaging bias beyond.
"""
from __future__ import annotations

import numpy as np

from ..engine.geometry import relative_positions
from ..observables import polar_order, rotational_order
from .cylinder import mean_swirl_weight
from .density import DensityMapAccumulator
from .msd import MultipleTauCorrelator, direct_msd


def cluster_relative_heights(positions, L) -> np.ndarray:
    """c_z of every agent: (T, R, N) [r_e] for positions (T, R, N, 3) (the online writer's c_z).

    c_i = mi(r_i - r_G) per frame and replica (docs/model.md §6.1); L: (3,) box.
    """
    x = np.asarray(positions, dtype=np.float64)
    T, R, N, _ = x.shape
    return relative_positions(x.reshape(T * R, N, 3), L)[..., 2].reshape(T, R, N)


def default_lags(n_frames: int, per_decade: int = 20) -> np.ndarray:
    """Integer lags 1 .. n_frames-1: all of them up to 100 frames, log-spaced beyond."""
    if n_frames < 2:
        return np.zeros(0, dtype=np.int64)
    if n_frames <= 101:
        return np.arange(1, n_frames, dtype=np.int64)
    n = int(np.ceil(np.log10(n_frames - 1) * per_decade)) + 1
    lags = np.unique(np.round(np.logspace(0, np.log10(n_frames - 1), n)).astype(np.int64))
    return np.unique(np.concatenate([np.arange(1, 21, dtype=np.int64), lags]))


def _spacing(t) -> float:
    t = np.asarray(t, dtype=np.float64)
    if t.size < 2:
        raise ValueError("need at least two frames")
    d = np.diff(t)
    if not np.allclose(d, d[0], rtol=1e-6, atol=1e-9):
        raise ValueError("trajectory frames are not evenly spaced in time")
    return float(d[0])


def trajectory_msd(t, c_z, lags=None, method: str = "direct", origins_from: float | None = None,
                   n_per_level: int = 16, levels: int | None = None) -> dict:
    """Vertical MSD Delta_z from a stored series of c_z (offline counterpart of the online MSD).

    t: (T,) evenly spaced frame times [tau0]; c_z: (T, R, N) [r_e] (see
    :func:`cluster_relative_heights`); origins_from: only frames with
    t >= origins_from are used (None: all).

    method "direct": :func:`taichi_school.analysis.direct_msd` over every
    origin at integer frame lags ``lags`` (default :func:`default_lags`);
    "multiple-tau": the frames fed to the same :class:`MultipleTauCorrelator`
    as the online writer (``lags`` ignored).

    Returns {"lags": (n_lags,) tau0, "msd": (R, n_lags) r_e^2, "counts":
    (n_lags,) origins behind each lag, "dt_sample": frame spacing, "t_first"}.
    """
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(c_z, dtype=np.float64)
    if origins_from is not None:
        keep = t >= origins_from - 1e-9 * max(1.0, abs(origins_from))
        t, x = t[keep], x[keep]
    dt = _spacing(t)
    if method == "direct":
        lags = default_lags(t.size) if lags is None else np.asarray(lags, dtype=np.int64)
        msd = direct_msd(x, lags)
        counts = np.maximum(t.size - lags, 0)
        return {"lags": lags * dt, "msd": msd, "counts": counts, "dt_sample": dt, "t_first": float(t[0])}
    if method == "multiple-tau":
        corr = MultipleTauCorrelator(dt, x.shape[-1], n_per_level, levels)
        for sample in x:
            corr.add(sample)
        return {"lags": corr.lags(), "msd": corr.msd(), "counts": corr.counts(), "dt_sample": dt,
                "t_first": float(t[0])}
    raise ValueError(f"method must be 'direct' or 'multiple-tau', got {method!r}")


def trajectory_density(positions, velocities, L, x_range, z_range, bins, r_e: float = 1.0):
    """A :class:`DensityMapAccumulator` filled with every frame (docs/model.md §6.11).

    positions (T, R, N, 3) [r_e] and velocities (T, R, N, 3) [r_e/tau0] of T frames;
    x_range, z_range: (lo, hi) [r_e] about r_G; bins: (n_x, n_z); r_e: the slab's unit.
    Each frame adds its cluster-relative positions c_i in the frame of its polar order P.
    """
    acc = DensityMapAccumulator(x_range, z_range, bins, r_e=r_e)
    for x, v in zip(np.asarray(positions, dtype=np.float64), np.asarray(velocities, dtype=np.float64)):
        acc.add(relative_positions(x, L), polar_order(v))
    return acc


def trajectory_swirl(positions, velocities, L) -> np.ndarray:
    """Mean swirl weight w of every frame, (T, R), dimensionless, as recorded online.

    w = (1/N) sum_i |v_phi,i| / sqrt(v_rad,i^2 + v_phi,i^2) about the axis M/|M| through r_G
    (docs/model.md §6.12); positions, velocities (T, R, N, 3) in r_e and r_e/tau0.
    """
    out = []
    for x, v in zip(np.asarray(positions, dtype=np.float64), np.asarray(velocities, dtype=np.float64)):
        c = relative_positions(x, L)
        out.append(mean_swirl_weight(c, v, rotational_order(c, v)))
    return np.asarray(out).reshape(len(out), -1)
