"""Rotating-cylinder theory of the rotational order (Ito & Uchida, EPL).

A uniform cylinder of height h and radius a whose agents move horizontally
with radial and tangential speeds v_r, v_phi about its axis has

    M = w(v_r, v_phi) Psi(h / 2a),   w = |v_phi| / sqrt(v_r^2 + v_phi^2),

    Psi(b) = 1/(3b) { b sqrt(1+b^2) + 2 ln(b + sqrt(1+b^2))
                      + b^3 [ln b - ln(1 + sqrt(1+b^2))] },

because (c x v)/(|c||v|) averages to (v_phi/|v|) <rho/|c|> e_z over the
cylinder (rho the distance from the axis) and <rho/sqrt(rho^2+z^2)> = Psi(b).
Simulations are compared with h = 2 mean(S_3), a = mean(R_o) and w averaged
over the agents (docs/model.md §6.12).
"""
from __future__ import annotations

import numpy as np

from ..engine.geometry import batched, batched_vectors, unbatch
from ..observables import vortex_axis

__all__ = ["psi", "swirl_weight", "radial_tangential_velocities", "mean_swirl_weight", "predicted_M"]


def _g(u: np.ndarray) -> np.ndarray:
    """g(u) = [u sqrt(1+u^2) - asinh(u)] / u^3, for u > 0 (series below u = 1e-2)."""
    small = u < 1e-2
    us = np.where(small, u, 1.0)
    ub = np.where(small, 1.0, u)
    direct = (ub * np.sqrt(1.0 + ub * ub) - np.arcsinh(ub)) / ub**3
    u2 = us * us
    series = 2.0 / 3.0 - u2 / 5.0 + 3.0 * u2 * u2 / 28.0
    return np.where(small, series, direct)


def psi(b) -> np.ndarray:
    """Psi(b) of the rotating-cylinder theory, b = h / (2a) >= 0 (dimensionless).

    Evaluated as Psi(b) = [g(1/b) + 2 asinh(b)] / (3b) with
    g(u) = [u sqrt(1+u^2) - asinh u]/u^3, which equals docs/model.md §6.12's formula
    (ln b - ln(1 + sqrt(1+b^2)) = -asinh(1/b), ln(b + sqrt(1+b^2)) = asinh b)
    without its cancellations. Limits: Psi(b) = 1 + (b^2/3)(ln b + 1/6 - ln 2)
    + O(b^4 ln b) as b -> 0, so Psi(0) = 1 (a flat disc: c is perpendicular
    to the axis); Psi(b) ~ (2/3 + 2 ln 2b)/(3b) -> 0 as b -> infinity (a tall
    rod). Monotonically decreasing.

    Parameters
    ----------
    b : float or array_like
        h / (2a) [1], >= 0.

    Returns
    -------
    numpy.ndarray
        Psi(b) [1], the shape of ``b``.

    Raises
    ------
    ValueError
        When some b is negative or NaN.
    """
    b = np.asarray(b, dtype=np.float64)
    if np.any(b < 0) or np.any(np.isnan(b)):
        raise ValueError("psi(b) needs b = h/(2a) >= 0")
    tiny = b < 1e-6
    bs = np.where(tiny, 1.0, b)
    with np.errstate(over="ignore", divide="ignore"):
        value = (_g(1.0 / bs) + 2.0 * np.arcsinh(bs)) / (3.0 * bs)
    bt = np.where(tiny & (b > 0), b, 1.0)
    series = 1.0 + bt * bt * (np.log(bt) + 1.0 / 6.0 - np.log(2.0)) / 3.0
    series = np.where(b == 0, 1.0, series)
    return np.where(tiny, series, value)


def swirl_weight(v_r, v_phi) -> np.ndarray:
    """Swirl weight w = |v_phi| / sqrt(v_r^2 + v_phi^2) in [0, 1] (0 where both vanish).

    Parameters
    ----------
    v_r, v_phi : array_like, broadcastable shapes (e.g. (N,) or (R, N))
        Radial and tangential speeds [r_e/tau0].

    Returns
    -------
    numpy.ndarray
        w [1], the broadcast shape.
    """
    v_r = np.asarray(v_r, dtype=np.float64)
    v_phi = np.asarray(v_phi, dtype=np.float64)
    norm = np.hypot(v_r, v_phi)
    return np.divide(np.abs(v_phi), norm, out=np.zeros(np.broadcast(v_r, v_phi).shape), where=norm > 0)


def radial_tangential_velocities(c, v, axis) -> tuple[np.ndarray, np.ndarray]:
    """Radial and tangential velocity components about the vortex axis through r_G.

    With a = axis/|axis|, rho_i = c_i - (c_i . a) a, e_r = rho_i/|rho_i| and
    e_phi = a x e_r: v_r = v_i . e_r, v_phi = v_i . e_phi (positive for a
    counter-clockwise turn about a). Agents on the axis (rho_i = 0) get 0.

    Parameters
    ----------
    c : array_like, shape (N, 3) or (R, N, 3)
        Cluster-relative positions [r_e].
    v : array_like, same shape as ``c``
        Velocities [r_e/tau0].
    axis : array_like, shape (3,) or (R, 3)
        The vortex axis, e.g. M (e_z where it is zero); any length.

    Returns
    -------
    v_r, v_phi : numpy.ndarray, shape (N,) or (R, N)
        Radial and tangential components [r_e/tau0].
    """
    c, squeeze = batched(c, "c")
    v, _ = batched(v, "v")
    ax, _ = batched_vectors(axis, "axis")
    a = vortex_axis(ax)[:, None, :]  # (R, 1, 3) unit axes, e_z where |axis| = 0
    rho = c - np.einsum("rni,rni->rn", c, np.broadcast_to(a, c.shape))[..., None] * a
    norm = np.linalg.norm(rho, axis=-1, keepdims=True)
    e_r = np.divide(rho, norm, out=np.zeros_like(rho), where=norm > 0)
    e_phi = np.cross(np.broadcast_to(a, e_r.shape), e_r)
    v_r = np.einsum("rni,rni->rn", v, e_r)
    v_phi = np.einsum("rni,rni->rn", v, e_phi)
    return unbatch(v_r, squeeze), unbatch(v_phi, squeeze)


def mean_swirl_weight(c, v, axis) -> np.ndarray:
    """Agent average of w(v_r, v_phi) about the vortex axis.

    Parameters
    ----------
    c : array_like, shape (N, 3) or (R, N, 3)
        Cluster-relative positions [r_e].
    v : array_like, same shape as ``c``
        Velocities [r_e/tau0].
    axis : array_like, shape (3,) or (R, 3)
        The vortex axis, e.g. M (e_z where it is zero).

    Returns
    -------
    numpy.ndarray, shape () or (R,)
        Mean swirl weight [1].
    """
    v_r, v_phi = radial_tangential_velocities(c, v, axis)
    return swirl_weight(v_r, v_phi).mean(axis=-1)


def predicted_M(w, S3_mean, Ro_mean) -> np.ndarray:
    """Rotating-cylinder prediction M = w Psi(h / 2a) with h = 2 mean(S_3), a = mean(R_o).

    So b = h/(2a) = S3_mean / Ro_mean.

    Parameters
    ----------
    w : float or array_like
        Mean swirl weight [1].
    S3_mean : float or array_like
        Mean S_3 [r_e].
    Ro_mean : float or array_like
        Mean R_o [r_e], > 0.

    Returns
    -------
    numpy.ndarray
        M [1], the broadcast shape of the three.

    Raises
    ------
    ValueError
        When some Ro_mean <= 0.
    """
    S3_mean = np.asarray(S3_mean, dtype=np.float64)
    Ro_mean = np.asarray(Ro_mean, dtype=np.float64)
    if np.any(Ro_mean <= 0):
        raise ValueError("predicted_M needs mean(R_o) > 0")
    return np.asarray(w, dtype=np.float64) * psi((2.0 * S3_mean) / (2.0 * Ro_mean))
