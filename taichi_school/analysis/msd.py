"""Vertical mean-square displacement of the cluster-relative positions and its power-law fit.

Ito & Uchida (EPL; docs/model.md §6.10):

    Delta_z(dt) = (1/N) sum_i (c_{z,i}(t0 + dt) - c_{z,i}(t0))^2,

averaged over many time origins t0, and fitted as Delta_z = 2 D_z dt^gamma
on dt in [5, 50] (tau0 units; c_z in r_e, so Delta_z is in r_e^2 and D_z in
r_e^2 / tau0^gamma).

Two estimators:

- :func:`direct_msd`, offline, from a stored series of c_z over given
  origins (exact);
- :class:`MultipleTauCorrelator`, online during a run with fixed memory and
  log-spaced lags (J. Ramirez, S. K. Sukumaran, B. Vorselaars and
  A. E. Likhtman, J. Chem. Phys. 133, 154103 (2010)).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["MultipleTauCorrelator", "direct_msd", "fit_power_law", "PowerLawFit", "MIN_FIT_POINTS"]

#: The fewest MSD points :func:`fit_power_law` fits: two points always lie on a line (no
#: residual, no error estimate), so a fit needs at least three.
MIN_FIT_POINTS = 3


class MultipleTauCorrelator:
    """Online multiple-tau estimator of the vertical MSD, Delta_z(dt).

    Level 0 holds the last p = ``n_per_level`` samples c_z(t) (spacing
    dt_sample); level k >= 1 holds the last p block averages of m^k
    consecutive samples (m = ``block_factor`` = 2: every m values that reach
    level k-1 are averaged into one value of level k), spacing m^k dt_sample.
    Each value arriving at level k is correlated with the values stored j
    places before it:

        level 0:      lags j dt_sample,            j = 1 .. p-1,
        level k >= 1: lags j m^k dt_sample,        j = p/m .. p-1,

    accumulating (1/N) sum_i (x_i(new) - x_i(j before))^2 and a count per
    lag; :meth:`msd` is sum / count. Every sample is a time origin (for
    origins every 10 tau0 from t = 2500, as in the paper, feed the
    correlator from t = 2500: all origins in between are included, which
    only lowers the noise).

    Memory is fixed per level: p x (R, N) float64 values, i.e.
    8 p R N bytes per level (N = 3000, R = 1, p = 16: 384 kB). When
    ``levels`` is None, levels are added as data reaches them, about
    log_m(t / dt_sample) + 1 of them (22 for t = 21500 sampled every 0.01,
    i.e. 8.4 MB per replica at N = 3000); otherwise there are ``levels``
    levels and the largest lag is (p-1) m^(levels-1) dt_sample (19 levels
    reach 21500 at dt_sample = 0.01). Lag j m^k dt_sample has data once
    (j + 1) m^k samples have arrived. Cost per sample: about
    (p - 1) + (p - p/m)/(m - 1) squared differences of (R, N) arrays
    (23 for p = 16, m = 2).

    Error (block averaging). Level k correlates block averages
    Xbar(t) = (1/n) sum_{a<n} x(t + a delta) over n = m^k samples
    (delta = dt_sample, block width n delta) instead of positions, which
    biases the MSD at lags comparable to the block width. For diffusive
    motion, Delta(tau) = 2 D tau, a lag tau = j n delta (j >= p/m) gives

        E[(Xbar(t+tau) - Xbar(t))^2] = 2 D [tau - delta (n^2 - 1) / (3 n)],

    a relative bias of -(1 - 1/n^2) / (3 j), at most 1/(3 p/m) in
    magnitude (p = 16, m = 2: 4.2 %, shrinking with j across a level); see
    :meth:`diffusive_relative_bias`. Ballistic motion (x linear in t) has
    no bias; in general the bias is that of a smoothing over one block
    width and vanishes at level 0, which is exact (it equals
    :func:`direct_msd` with every origin).

    Parameters
    ----------
    dt_sample : float
        Time between calls to :meth:`add` [tau0].
    n_agents : int
        N, the agents per sample.
    n_per_level : int, optional
        p, values stored per level: a multiple of m, >= 2 m.
    levels : int or None, optional
        Number of levels; None grows them as needed.
    block_factor : int, optional
        m (>= 2), samples averaged into one value of the next level.

    Raises
    ------
    ValueError
        When a parameter is out of its range.
    """

    def __init__(self, dt_sample: float, n_agents: int, n_per_level: int = 16,
                 levels: int | None = None, block_factor: int = 2):
        if not dt_sample > 0:
            raise ValueError(f"dt_sample must be positive, got {dt_sample}")
        if block_factor < 2:
            raise ValueError(f"block_factor must be >= 2, got {block_factor}")
        if n_per_level < 2 * block_factor or n_per_level % block_factor:
            raise ValueError(f"n_per_level must be a multiple of block_factor and >= {2 * block_factor}, "
                             f"got {n_per_level}")
        if levels is not None and levels < 1:
            raise ValueError(f"levels must be >= 1 or None, got {levels}")
        if n_agents < 1:
            raise ValueError(f"n_agents must be >= 1, got {n_agents}")
        self.dt_sample = float(dt_sample)
        self.n_agents = int(n_agents)
        self.n_per_level = int(n_per_level)
        self.levels = None if levels is None else int(levels)
        self.block_factor = int(block_factor)
        self.n_samples = 0
        self._shape: tuple[int, ...] | None = None  # (N,) or (R, N)
        self._buffer: list[np.ndarray] = []  # per level (p, *shape)
        self._n_in: list[int] = []  # values that reached each level
        self._block: list[np.ndarray] = []  # running sums of the open block, (*shape)
        self._sum: list[np.ndarray] = []  # (p, *lead) accumulated squared displacements
        self._count: list[np.ndarray] = []  # (p,) ints

    # ---------------------------------------------------------------- feeding
    def _new_level(self) -> None:
        p, shape = self.n_per_level, self._shape
        self._buffer.append(np.zeros((p, *shape)))
        self._n_in.append(0)
        self._block.append(np.zeros(shape))
        self._sum.append(np.zeros((p, *shape[:-1])))
        self._count.append(np.zeros(p, dtype=np.int64))

    def _j_min(self, level: int) -> int:
        return 1 if level == 0 else self.n_per_level // self.block_factor

    def add(self, c_z) -> None:
        """Feed one sample c_z(t), taken dt_sample after the previous one.

        Parameters
        ----------
        c_z : array_like, shape (N,) or (R, N)
            Cluster-relative heights [r_e]; the same shape at every call.

        Raises
        ------
        ValueError
            When the shape is not (N,) or (R, N), or differs from earlier samples'.
        """
        x = np.asarray(c_z, dtype=np.float64)
        if self._shape is None:
            if x.ndim not in (1, 2) or x.shape[-1] != self.n_agents:
                raise ValueError(f"c_z must have shape ({self.n_agents},) or (R, {self.n_agents}), got {x.shape}")
            self._shape = x.shape
            self._new_level()
        elif x.shape != self._shape:
            raise ValueError(f"c_z has shape {x.shape}, earlier samples had {self._shape}")
        self.n_samples += 1
        level = 0
        while True:
            pushed = self._add_to_level(level, x)
            if pushed is None:
                return
            level += 1
            if self.levels is not None and level >= self.levels:
                return
            if level == len(self._buffer):
                self._new_level()
            x = pushed

    def _add_to_level(self, level: int, x: np.ndarray) -> np.ndarray | None:
        p = self.n_per_level
        buffer, n_in = self._buffer[level], self._n_in[level]
        buffer[n_in % p] = x
        n_in += 1
        self._n_in[level] = n_in
        j_max = min(n_in - 1, p - 1)
        scratch = None
        for j in range(self._j_min(level), j_max + 1):
            scratch = np.subtract(x, buffer[(n_in - 1 - j) % p], out=scratch)
            np.square(scratch, out=scratch)
            self._sum[level][j] += scratch.mean(axis=-1)
            self._count[level][j] += 1
        block = self._block[level]
        block += x
        if n_in % self.block_factor == 0:
            pushed = block / self.block_factor
            block[...] = 0.0
            return pushed
        return None

    # ---------------------------------------------------------------- results
    def _table(self):
        """(level, j) of every lag that has data, in increasing lag order."""
        rows = []
        for level in range(len(self._buffer)):
            for j in range(self._j_min(level), self.n_per_level):
                if self._count[level][j] > 0:
                    rows.append((level, j))
        return rows

    def lags(self) -> np.ndarray:
        """Lags dt = j m^k dt_sample that have data.

        Returns
        -------
        numpy.ndarray, shape (n_lags,)
            The lags, increasing [tau0].
        """
        m = self.block_factor
        return np.array([j * m**k * self.dt_sample for k, j in self._table()], dtype=np.float64)

    def counts(self) -> np.ndarray:
        """Number of (origin, lag) pairs behind each lag of :meth:`lags`.

        Returns
        -------
        numpy.ndarray of int64, shape (n_lags,)
        """
        return np.array([self._count[k][j] for k, j in self._table()], dtype=np.int64)

    def msd(self) -> np.ndarray:
        """Delta_z at :meth:`lags`.

        Returns
        -------
        numpy.ndarray, shape (n_lags,) or (R, n_lags)
            Delta_z [r_e^2]: (n_lags,) for (N,) samples, (R, n_lags) for (R, N) samples.
        """
        rows = self._table()
        if not rows:
            lead = () if self._shape is None else self._shape[:-1]
            return np.zeros((*lead, 0))
        values = np.stack([self._sum[k][j] / self._count[k][j] for k, j in rows], axis=-1)
        return values

    def block_widths(self) -> np.ndarray:
        """Block width n = m^k behind each lag of :meth:`lags`.

        Returns
        -------
        numpy.ndarray of int64, shape (n_lags,)
            The widths [samples].
        """
        return np.array([self.block_factor**k for k, _ in self._table()], dtype=np.int64)

    def diffusive_relative_bias(self) -> np.ndarray:
        """Relative bias of :meth:`msd` for diffusive motion, -(1 - 1/n^2)/(3 j), at each lag.

        n = m^k is the block width in samples and j = lag / (n dt_sample).

        Returns
        -------
        numpy.ndarray, shape (n_lags,)
            The bias [1]; zero at level 0.
        """
        rows = self._table()
        n = np.array([self.block_factor**k for k, _ in rows], dtype=np.float64)
        j = np.array([jj for _, jj in rows], dtype=np.float64)
        return -(1.0 - 1.0 / n**2) / (3.0 * j)

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, np.ndarray]:
        """Complete state as a flat dict of arrays (for an .npz checkpoint).

        Returns
        -------
        dict of str to numpy.ndarray
            What :meth:`from_state_dict` takes.
        """
        state = {
            "config": np.array([self.dt_sample, self.n_agents, self.n_per_level,
                                -1 if self.levels is None else self.levels, self.block_factor, self.n_samples],
                               dtype=np.float64),
            "shape": np.array(self._shape if self._shape is not None else (), dtype=np.int64),
        }
        if self._shape is not None:
            state.update(
                buffer=np.stack(self._buffer), n_in=np.array(self._n_in, dtype=np.int64),
                block=np.stack(self._block), sum=np.stack(self._sum), count=np.stack(self._count))
        return state

    @classmethod
    def from_state_dict(cls, state) -> "MultipleTauCorrelator":
        """Rebuild a correlator from :meth:`state_dict`'s output.

        Parameters
        ----------
        state : mapping of str to array_like
            A :meth:`state_dict` (e.g. the arrays of an .npz checkpoint).

        Returns
        -------
        MultipleTauCorrelator
            In the state it was saved in.
        """
        dt, n_agents, p, levels, m, n_samples = np.asarray(state["config"]).tolist()
        obj = cls(dt, int(n_agents), int(p), None if levels < 0 else int(levels), int(m))
        obj.n_samples = int(n_samples)
        shape = tuple(int(s) for s in np.asarray(state["shape"]))
        if shape:
            obj._shape = shape
            obj._buffer = [np.array(a) for a in state["buffer"]]
            obj._n_in = [int(a) for a in state["n_in"]]
            obj._block = [np.array(a) for a in state["block"]]
            obj._sum = [np.array(a) for a in state["sum"]]
            obj._count = [np.array(a, dtype=np.int64) for a in state["count"]]
        return obj


def direct_msd(c_z_series, lags, origins=None) -> np.ndarray:
    """Direct (offline) vertical MSD over given time origins.

    Delta_z(lag) = < (1/N) sum_i (c_{z,i}(t0 + lag) - c_{z,i}(t0))^2 >_{t0},
    averaged over the origins t0 with t0 + lag inside the series (NaN where
    there is none).

    Parameters
    ----------
    c_z_series : array_like, shape (T, N) or (T, R, N)
        c_z [r_e] at T equally spaced times.
    lags : array_like of int, shape (n_lags,)
        Sample offsets (a lag dt in tau0 is round(dt / sample spacing)), >= 0.
    origins : array_like of int, optional
        Sample indices of the time origins; None uses every sample.

    Returns
    -------
    numpy.ndarray, shape (n_lags,) or (R, n_lags)
        Delta_z [r_e^2].

    Raises
    ------
    ValueError
        When the series is not (T, N) or (T, R, N), or lags or origins are not
        integers inside the series.
    """
    x = np.asarray(c_z_series, dtype=np.float64)
    if x.ndim not in (2, 3):
        raise ValueError(f"c_z_series must be (T, N) or (T, R, N), got {x.shape}")
    T = x.shape[0]
    lags = np.asarray(lags)
    if not np.issubdtype(lags.dtype, np.integer) or np.any(lags < 0):
        raise ValueError("lags must be non-negative integers (sample offsets)")
    origins = np.arange(T) if origins is None else np.asarray(origins)
    if not np.issubdtype(origins.dtype, np.integer) or np.any(origins < 0) or np.any(origins >= T):
        raise ValueError("origins must be integer sample indices inside the series")
    out = np.full((*x.shape[1:-1], lags.size), np.nan)
    for k, lag in enumerate(lags.ravel()):
        t0 = origins[origins + lag < T]
        if t0.size:
            diff = x[t0 + lag] - x[t0]
            out[..., k] = np.mean(diff * diff, axis=(0, -1))
    return out


class PowerLawFit(NamedTuple):
    """Fit of Delta = 2 D dt^gamma, arrays shaped like the MSD without its lag axis.

    Parameters
    ----------
    D : numpy.ndarray
        Diffusion coefficient [r_e^2/tau0^gamma].
    gamma : numpy.ndarray
        Exponent [1].
    D_err, gamma_err : numpy.ndarray
        Their standard errors.
    n_points : numpy.ndarray of int
        Points used; the other fields are NaN when it is below :data:`MIN_FIT_POINTS`.
    """

    D: np.ndarray
    gamma: np.ndarray
    D_err: np.ndarray
    gamma_err: np.ndarray
    n_points: np.ndarray


def fit_power_law(lags, msd, fit_range=(5.0, 50.0)) -> PowerLawFit:
    """Least-squares fit of log Delta = log(2 D) + gamma log dt on fit_range (Ito & Uchida).

    Ordinary least squares in (log dt, log Delta) over the lags with
    fit_range[0] <= dt <= fit_range[1] and a finite, positive Delta.
    Errors are the usual OLS standard errors from the residual variance,
    s^2 = sum r^2 / (n - 2): se(gamma) = s / sqrt(Sxx), se(log 2D) =
    s sqrt(1/n + xbar^2/Sxx), se(D) = D se(log 2D). They treat the MSD
    points as independent, which they are not (all share the same
    trajectories), so they understate the spread over runs; use the spread
    of D and gamma over replicas for error bars. The fit is refused (D, gamma and
    their errors NaN) where fewer than :data:`MIN_FIT_POINTS` = 3 points remain;
    ``n_points`` always says how many there were.

    Parameters
    ----------
    lags : array_like, shape (n_lags,)
        Lags [tau0].
    msd : array_like, shape (..., n_lags)
        Delta_z [r_e^2].
    fit_range : tuple of float (low, high), optional
        Lags fitted [tau0].

    Returns
    -------
    PowerLawFit
        Arrays shaped like ``msd`` without its last axis.

    Raises
    ------
    ValueError
        When ``msd`` and ``lags`` differ in length.
    """
    lags = np.asarray(lags, dtype=np.float64)
    y_all = np.asarray(msd, dtype=np.float64)
    if y_all.shape[-1] != lags.size:
        raise ValueError(f"msd has {y_all.shape[-1]} lags, lags has {lags.size}")
    lo, hi = fit_range
    with np.errstate(divide="ignore", invalid="ignore"):
        use = (lags >= lo) & (lags <= hi) & (lags > 0) & np.isfinite(y_all) & (y_all > 0)
        x = np.where(use, np.log(np.where(lags > 0, lags, 1.0)), 0.0)
        y = np.where(use, np.log(np.where(use, y_all, 1.0)), 0.0)
        n = use.sum(axis=-1)
        x_mean = x.sum(axis=-1) / n
        y_mean = y.sum(axis=-1) / n
        dx = np.where(use, x - x_mean[..., None], 0.0)
        dy = np.where(use, y - y_mean[..., None], 0.0)
        sxx = (dx * dx).sum(axis=-1)
        gamma = (dx * dy).sum(axis=-1) / sxx
        intercept = y_mean - gamma * x_mean
        resid = np.where(use, dy - gamma[..., None] * dx, 0.0)
        s2 = (resid * resid).sum(axis=-1) / (n - 2)
        gamma_err = np.sqrt(s2 / sxx)
        intercept_err = np.sqrt(s2 * (1.0 / n + x_mean**2 / sxx))
    ok = n >= MIN_FIT_POINTS
    D = np.where(ok, np.exp(intercept) / 2.0, np.nan)
    gamma = np.where(ok, gamma, np.nan)
    return PowerLawFit(
        D=D[()], gamma=gamma[()],
        D_err=np.where(ok, D * intercept_err, np.nan)[()],
        gamma_err=np.where(ok, gamma_err, np.nan)[()],
        n_points=n[()],
    )
