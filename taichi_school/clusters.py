"""Clusters of a school on a periodic box: connected components of the link graph.

Two agents are linked when |mi(r_i - r_j)| <= d (minimum image in the box L; docs/model.md
§6.7, the link distance of a run is ``output.cluster_link_distance``, r_a by default).
The pairs come from SciPy's periodic k-d tree (:class:`scipy.spatial.cKDTree` with
``boxsize=L``, :meth:`~scipy.spatial.cKDTree.query_pairs`, which keeps the pairs at a
periodic distance *at most* d, the same ``<=`` rule), the components from
:func:`scipy.sparse.csgraph.connected_components`. :func:`clusters` and
:func:`cluster_labels` are re-exported by :mod:`taichi_school.observables`, whose
``n_clusters`` and ``largest_cluster_fraction`` come from :func:`cluster_counts`.

Shapes: positions (N, 3) or (R, N, 3) in r_e (wrapped or not); ``L`` the (3,) box.
"""
from __future__ import annotations

import math

import numpy as np

from .engine.geometry import batched, box_lengths, unbatch

__all__ = ["clusters", "cluster_labels", "cluster_counts", "check_link_distance", "wrap_into_box"]


def wrap_into_box(x: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Positions wrapped into [0, L_a) componentwise, as ``cKDTree(boxsize=L)`` requires.

    x - L floor(x / L), and a coordinate that rounds to exactly L_a (a tiny negative x, e.g.
    -1e-17 mod 10 = 10.0) is put at 0, its periodic image.

    Parameters
    ----------
    x : numpy.ndarray
        Positions (..., 3), in r_e.
    L : numpy.ndarray
        The box lengths (3,), in r_e.

    Returns
    -------
    numpy.ndarray
        The shape of ``x``, every component in [0, L_a), in r_e.
    """
    w = np.mod(x, L)
    return np.where(w >= L, w - L, w)


def _components(x: np.ndarray, L: np.ndarray, d: float) -> tuple[int, np.ndarray]:
    """(number of clusters, component label (N,) int) of one replica's positions x (N, 3).

    Labels are those of :func:`scipy.sparse.csgraph.connected_components` on the undirected
    graph of the pairs with periodic distance <= d (0 .. n-1; order not relied on).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    N = x.shape[0]
    pairs = cKDTree(wrap_into_box(x, L), boxsize=L).query_pairs(d, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(N, N))
    n, labels = connected_components(graph, directed=False)
    return int(n), labels.astype(np.int64, copy=False)


def _cluster_labels_raw(x: np.ndarray, L: np.ndarray, d: float):
    """Per replica of x (R, N, 3): (labels (R, N) int, unique per cluster within a replica,
    n_clusters (R,) int, largest cluster size (R,) int). ValueError for non-finite positions."""
    R, N, _ = x.shape
    if not np.all(np.isfinite(x)):
        raise ValueError("positions must be finite to find clusters")
    labels = np.empty((R, N), dtype=np.int64)
    n_clusters = np.empty(R, dtype=np.int64)
    largest = np.empty(R, dtype=np.int64)
    for r in range(R):
        n, lab = _components(x[r], L, d)
        labels[r], n_clusters[r] = lab, n
        largest[r] = np.bincount(lab).max() if N else 0
    return labels, n_clusters, largest


def check_link_distance(link_distance) -> float:
    """The link distance of a cluster search, checked.

    Parameters
    ----------
    link_distance : float
        The link distance, in r_e.

    Returns
    -------
    float
        ``link_distance`` as a float.

    Raises
    ------
    ValueError
        Unless it is positive and finite.
    """
    d = float(link_distance)
    if not (d > 0 and math.isfinite(d)):
        raise ValueError(f"link_distance must be positive and finite, got {link_distance}")
    return d


def cluster_counts(x: np.ndarray, L: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Cluster counts of batched positions, without the checks of :func:`clusters`.

    Parameters
    ----------
    x : numpy.ndarray
        Positions (R, N, 3), in r_e, finite.
    L : numpy.ndarray
        The box lengths (3,), in r_e (as :func:`~taichi_school.engine.geometry.box_lengths`
        gives them).
    d : float
        The link distance, in r_e, checked (:func:`check_link_distance`).

    Returns
    -------
    n_clusters : numpy.ndarray
        (R,) int, the number of clusters of each replica.
    largest_fraction : numpy.ndarray
        (R,) float64 in (0, 1], the largest cluster's share of agents.

    Raises
    ------
    ValueError
        Positions that are not finite.
    """
    _, n_clusters, largest = _cluster_labels_raw(x, L, d)
    return n_clusters, largest / x.shape[1]


def clusters(positions, L, link_distance) -> tuple[np.ndarray, np.ndarray]:
    """Number of clusters and the largest cluster's share of agents.

    Clusters are the connected components of the graph that links agents i, j
    with |mi(r_i - r_j)| <= link_distance (minimum image in the box L; docs/model.md
    §6.7); the default link distance of a run is r_a (Ito & Uchida's attraction
    range). SciPy's periodic cKDTree + csgraph (see the module docstring).

    Parameters
    ----------
    positions : array_like
        (N, 3) or (R, N, 3), in r_e, wrapped or not.
    L : array_like
        The box lengths, (3,) or a number, in r_e.
    link_distance : float
        The link distance, in r_e, positive and finite.

    Returns
    -------
    n_clusters : numpy.ndarray
        int, () or (R,).
    largest_fraction : numpy.ndarray
        float64, () or (R,), in (0, 1].

    Raises
    ------
    ValueError
        Positions of another shape or not finite, a box or link distance that is not
        positive and finite.
    """
    x, squeeze = batched(positions, "positions")
    n_clusters, fraction = cluster_counts(x, box_lengths(L), check_link_distance(link_distance))
    return unbatch(n_clusters, squeeze), unbatch(fraction, squeeze)


def cluster_labels(positions, L, link_distance) -> np.ndarray:
    """Cluster label of every agent: 0 for the largest cluster, 1 for the next, ...

    Same clusters as :func:`clusters`; ties in size are ordered by the
    smallest member index.

    Parameters
    ----------
    positions : array_like
        (N, 3) or (R, N, 3), in r_e, wrapped or not.
    L : array_like
        The box lengths, (3,) or a number, in r_e.
    link_distance : float
        The link distance, in r_e, positive and finite.

    Returns
    -------
    numpy.ndarray
        int64, (N,) or (R, N).

    Raises
    ------
    ValueError
        As :func:`clusters`.
    """
    x, squeeze = batched(positions, "positions")
    R, N, _ = x.shape
    raw, _, _ = _cluster_labels_raw(x, box_lengths(L), check_link_distance(link_distance))
    labels = np.empty((R, N), dtype=np.int64)
    for r in range(R):
        _, first, inverse, size = np.unique(raw[r], return_index=True, return_inverse=True,
                                            return_counts=True)
        rank = np.empty(first.size, dtype=np.int64)
        rank[np.lexsort((first, -size))] = np.arange(first.size)
        labels[r] = rank[inverse.ravel()]
    return unbatch(labels, squeeze)
