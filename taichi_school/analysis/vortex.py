"""Vortex-axis statistics (Ito & Uchida, EPL; docs/model.md §6.6, §6.13).

Theta_z(t) = theta_z/pi - 1/2 with theta_z = arccos(M_z/|M|) in [0, pi] (see
:func:`taichi_school.observables.vortex_axis_angle`). The long-time mean of
|Theta_z| is 1/2 for a vertical axis and THETA_0 = 1/2 - 1/pi (about 0.182)
for an axis that wanders uniformly over the sphere: with cos(theta_z)
uniform on [-1, 1], E|theta_z - pi/2| = pi/2 - 1.
"""
from __future__ import annotations

import numpy as np

from ..observables import THETA_0, vortex_axis_angle
from .averages import window_mean

__all__ = ["THETA_0", "vortex_axis_angle", "mean_abs_theta"]


def mean_abs_theta(t, theta_z, window=None, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Long-time mean of |Theta_z| and its time standard deviation.

    <|Theta_z|> = (1/T_w) sum_{t_k in window} |Theta_z(t_k)| (dimensionless,
    in [0, 1/2]; compare with THETA_0). Samples are weighted equally.

    Parameters
    ----------
    t : array_like, shape (T,)
        Record times [tau0].
    theta_z : array_like
        Theta_z [1] with time along ``axis``, e.g. shape (T,) or (T, R).
    window : tuple of float (start, end) or None, optional
        Averaging window [tau0]; None for every sample.
    axis : int, optional
        The time axis of ``theta_z``.

    Returns
    -------
    mean, std : numpy.ndarray
        Shape of ``theta_z`` with ``axis`` removed [1]. The spread over runs is
        :func:`taichi_school.analysis.ensemble_mean` of the returned means.

    Raises
    ------
    ValueError
        When no sample lies in the window.
    """
    return window_mean(t, np.abs(np.asarray(theta_z, dtype=np.float64)), window, axis=axis)
