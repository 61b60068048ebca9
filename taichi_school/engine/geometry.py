"""The periodic box in NumPy: minimum image, wrap/unwrap, periodic centre of mass.

The one NumPy home of this geometry (docs/model.md §6, "centre of mass on a
periodic box"); the Taichi kernels keep their own ``ti.func`` minimum image
for the force sums. Lengths are in r_e; ``L`` is the (3,) box.

Shapes: functions that take ``positions`` accept (N, 3) for one replica or
(R, N, 3) for R replicas and return the matching shape.
"""
from __future__ import annotations

import numpy as np

__all__ = ["batched", "batched_vectors", "box_lengths", "unbatch", "minimum_image",
           "periodic_centre_of_mass", "relative_positions", "unwrap_cluster", "wrap_positions"]


# --------------------------------------------------------------------------- helpers
def batched(a, name: str, last: int | None = 3) -> tuple[np.ndarray, bool]:
    """``a`` as float64 with a leading replica axis, and whether one was added.

    Parameters
    ----------
    a : array_like
        (N, last) or (R, N, last).
    name : str
        Its name, for the error message.
    last : int or None, optional
        The length the last axis must have (None: any).

    Returns
    -------
    (numpy.ndarray, bool)
        (R, N, last) float64, and True where a (N, last) array got an R axis of 1.

    Raises
    ------
    ValueError
        Another shape.
    """
    a = np.asarray(a, dtype=np.float64)
    if last is not None and a.shape[-1:] != (last,):
        raise ValueError(f"{name} must end with an axis of length {last}, got shape {a.shape}")
    if a.ndim == 2:
        return a[None], True
    if a.ndim == 3:
        return a, False
    raise ValueError(f"{name} must have shape (N, 3) or (R, N, 3), got {a.shape}")


def batched_vectors(a, name: str) -> tuple[np.ndarray, bool]:
    """A (3,) or (R, 3) array as (R, 3) float64, and whether the R axis was added
    (a ValueError, naming ``name``, for another shape)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1 and a.shape == (3,):
        return a[None], True
    if a.ndim == 2 and a.shape[1] == 3:
        return a, False
    raise ValueError(f"{name} must have shape (3,) or (R, 3), got {a.shape}")


def box_lengths(L) -> np.ndarray:
    """The box lengths ``L`` (a number or 3) as a (3,) float64 array, in r_e (a ValueError
    unless positive and finite)."""
    L = np.broadcast_to(np.asarray(L, dtype=np.float64), (3,)).copy()
    if not np.all(np.isfinite(L)) or np.any(L <= 0):
        raise ValueError(f"box lengths must be positive and finite, got {L}")
    return L


def unbatch(a: np.ndarray, squeeze: bool) -> np.ndarray:
    """``a`` without the replica axis that :func:`batched` added (``squeeze``)."""
    return a[0] if squeeze else a


def minimum_image(displacement, L) -> np.ndarray:
    """Minimum-image form of displacements, d - L round(d / L), componentwise.

    Parameters
    ----------
    displacement : array_like
        (..., 3), in r_e.
    L : array_like
        The box lengths, (3,) or a number, in r_e.

    Returns
    -------
    numpy.ndarray
        The shape of ``displacement``, each component in [-L_a/2, L_a/2].
    """
    L = box_lengths(L)
    d = np.asarray(displacement, dtype=np.float64)
    return d - L * np.round(d / L)


# --------------------------------------------------------------------------- centre of mass
def centre_and_relative(x: np.ndarray, L: np.ndarray, max_refinements: int = 8):
    """Centre r_G (R, 3) and c_i (R, N, 3) for batched positions x (R, N, 3), in r_e (see
    :func:`periodic_centre_of_mass`)."""
    # 1. Circular mean per axis (L. Bai and D. Breen, J. Graphics Tools 13, 53
    #    (2008)): map x_a to an angle on a circle of circumference L_a.
    theta = x * (2.0 * np.pi / L)
    xi = np.cos(theta).mean(axis=1)
    zeta = np.sin(theta).mean(axis=1)
    centre = (np.arctan2(-zeta, -xi) + np.pi) * (L / (2.0 * np.pi))
    # 2. Refine to the arithmetic mean of the minimum-image-connected cluster:
    #    c_i = mi(r_i - r_G), r_G += mean_i c_i until mean_i c_i = 0.
    tol = 1e-12 * L
    for _ in range(max_refinements):
        c = minimum_image(x - centre[:, None, :], L)
        shift = c.mean(axis=1)
        centre = centre + shift
        if np.all(np.abs(shift) <= tol):
            break
    c = minimum_image(x - centre[:, None, :], L)  # independent of the image of r_G
    # 3. Put r_G in the frame of the given coordinates: the image nearest to
    #    their arithmetic mean (for continuous, unwrapped coordinates of a
    #    compact cluster this is the cluster's plain mean in that frame), and
    #    inside [0, L_a) along every axis where all positions are inside it.
    plain = x.mean(axis=1)
    centre = centre + L * np.round((plain - centre) / L)
    inside = np.all((x >= 0) & (x < L), axis=1)
    wrapped = np.mod(centre, L)
    wrapped = np.where(wrapped >= L, wrapped - L, wrapped)
    centre = np.where(inside, wrapped, centre)
    return centre, c


def periodic_centre_of_mass(positions, L) -> np.ndarray:
    """Centre of mass r_G of the cluster across the periodic boundary.

    r_G is the point with sum_i mi(r_i - r_G) = 0, mi the minimum image, so
    a cluster that straddles a face of the box is centred correctly (Ito &
    Uchida, docs/model.md §6.1). It is found with the circular mean per
    axis (Bai & Breen 2008: angle 2 pi x_a/L_a, r_G,a = L_a/(2 pi)
    [atan2(-<sin>, -<cos>) + pi]), then refined by r_G += mean_i mi(r_i - r_G)
    until the shift vanishes.

    Frame: the returned r_G is the periodic image nearest to the arithmetic
    mean of the given coordinates, so for unwrapped, continuous coordinates of
    a compact cluster it equals their plain mean (continuous in time); along
    an axis where all given coordinates lie in [0, L_a) it is wrapped into
    [0, L_a).

    For a compact cluster (extent below half the box) r_G is unique; for a
    state spread over the box (a gas, several clusters) it is one of the
    fixed points and c_i should be read with care.

    Parameters
    ----------
    positions : array_like
        (N, 3) or (R, N, 3), in r_e.
    L : array_like
        The box lengths, (3,), in r_e.

    Returns
    -------
    numpy.ndarray
        (3,) or (R, 3), in r_e.
    """
    x, squeeze = batched(positions, "positions")
    centre, _ = centre_and_relative(x, box_lengths(L))
    return unbatch(centre, squeeze)


def relative_positions(positions, L) -> np.ndarray:
    """Cluster-relative positions c_i = mi(r_i - r_G), r_G the periodic centre of mass
    (:func:`periodic_centre_of_mass`; docs/model.md §6.1).

    Parameters
    ----------
    positions : array_like
        (N, 3) or (R, N, 3), in r_e.
    L : array_like
        The box lengths, (3,), in r_e.

    Returns
    -------
    numpy.ndarray
        The shape of ``positions``, in r_e, with mean_i c_i = 0.
    """
    x, squeeze = batched(positions, "positions")
    _, c = centre_and_relative(x, box_lengths(L))
    return unbatch(c, squeeze)


def unwrap_cluster(positions, L) -> np.ndarray:
    """The positions of the cluster made whole across the periodic box, centred near 0.

    With a box this is :func:`relative_positions`; without one the positions are only
    shifted by their mean.

    Parameters
    ----------
    positions : array_like
        (N, 3), in r_e, wrapped into the box or unwrapped.
    L : float, array_like or None
        The box side (a number or 3 sides), in r_e; None (or not finite): no periodicity.

    Returns
    -------
    numpy.ndarray
        (N, 3) float64, in r_e.
    """
    if L is not None and np.all(np.isfinite(L)):
        return np.asarray(relative_positions(np.asarray(positions, dtype=np.float64), L),
                          dtype=np.float64)
    x = np.asarray(positions, dtype=np.float64)
    return x - x.mean(axis=0)


def wrap_positions(positions: np.ndarray, L: np.ndarray):
    """Split continuous positions into wrapped values and integer images.

    Parameters
    ----------
    positions : array_like
        (..., 3), in r_e.
    L : array_like
        The box lengths, (3,), in r_e.

    Returns
    -------
    wrapped : numpy.ndarray
        (..., 3) float64 in [0, L).
    images : numpy.ndarray
        (..., 3) int32, with positions = wrapped + images L.
    """
    positions = np.asarray(positions, dtype=np.float64)
    images = np.floor(positions / L).astype(np.int64)
    wrapped = positions - images * L
    # Rounding may give exactly L (or a hair below 0); fold once more.
    over = wrapped >= L
    wrapped = np.where(over, wrapped - L, wrapped)
    images = images + over
    under = wrapped < 0
    wrapped = np.where(under, wrapped + L, wrapped)
    images = images - under
    return wrapped, images.astype(np.int32)
