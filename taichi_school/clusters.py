"""Clusters of a school on a periodic box: connected components of the link graph.

Two agents are linked when |mi(r_i - r_j)| <= d (minimum image in the box L; docs/model.md
§6.7, the link distance of a run is ``output.cluster_link_distance``, r_a by default).
Pure NumPy: a cell grid and vectorised union-find (see :func:`_cluster_roots_chunk`).
:func:`clusters` and :func:`cluster_labels` are re-exported by
:mod:`taichi_school.observables`, whose ``n_clusters`` and ``largest_cluster_fraction``
come from :func:`cluster_counts`.

Shapes: positions (N, 3) or (R, N, 3) in r_e (wrapped or not); ``L`` the (3,) box.
"""
from __future__ import annotations

import math

import numpy as np

from .engine.geometry import batched, box_lengths, minimum_image, unbatch

__all__ = ["clusters", "cluster_labels", "cluster_counts", "check_link_distance"]

_SQRT12 = math.sqrt(12.0)
_MAX_TABLE = 1 << 22  # entries of the padded cell lookup tables handled at once (int32, 16 MiB)
_MAX_PAIRS = 1 << 19  # agent pairs checked per batch
_FAR_GROUPS = 4  # the far stencil is searched in this many shells, nearest first


def _star_roots(parent: np.ndarray) -> np.ndarray:
    """Pointer jumping until every node points at its root."""
    while True:
        grand = parent[parent]
        if np.array_equal(grand, parent):
            return parent
        parent = grand


def _union(parent: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Merge the components joined by edges (u, v) of a star forest.

    ``parent`` is a star forest with parent[i] <= i (roots point at
    themselves). Every round hooks the larger root of each cross edge onto
    the smaller one (parent stays below the index, so no cycles can form),
    then flattens by pointer jumping. Returns the new star forest; each root
    is its component's smallest node.
    """
    while u.size:
        pu, pv = parent[u], parent[v]
        cross = pu != pv
        if not cross.any():
            break
        u, v, pu, pv = u[cross], v[cross], pu[cross], pv[cross]
        parent[np.maximum(pu, pv)] = np.minimum(pu, pv)
        parent = _star_roots(parent)
    return parent


def _stencils(spacing: np.ndarray, d: float):
    """Cell offsets: half of the 26 touching neighbours, and the farther ones that can hold a link.

    Far offsets k (Chebyshev distance >= 2) are kept when the smallest
    possible distance between points of the two cells,
    |max(|k_a| - 1, 0) s_a|, is <= d; they come sorted by that distance.
    """
    reach = int(math.ceil(d / spacing.min())) + 1
    r = np.arange(-reach, reach + 1)
    k = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    chebyshev = np.abs(k).max(axis=1)
    gap = np.maximum(np.abs(k) - 1, 0) * spacing
    gap2 = np.einsum("ki,ki->k", gap, gap)
    touching = k[chebyshev == 1]
    half_touching = touching[(touching[:, 0] > 0) | ((touching[:, 0] == 0) & (touching[:, 1] > 0))
                             | ((touching[:, 0] == 0) & (touching[:, 1] == 0) & (touching[:, 2] > 0))]
    far_mask = (chebyshev >= 2) & (gap2 <= d * d * (1 + 1e-9))
    far = k[far_mask][np.argsort(gap2[far_mask], kind="stable")]
    return half_touching, far, reach


def _cluster_roots_chunk(x: np.ndarray, L: np.ndarray, d: float):
    """Component of every agent for batched positions x (R, N, 3).

    Returns (agent_root (R*N,), cell_replica (K,), cell_root (K,)): roots are
    compact cell indices, unique across the R replicas.

    Method: a cell grid of spacing s_a = L_a/n_a <= d/sqrt(12). Two agents in
    the same cell or in touching cells (26 neighbours) are at most
    2 |s| <= d apart, so those occupied cells are joined without looking at
    agents. Cells farther apart but within reach (smallest gap <= d) are
    checked agent by agent (minimum image), nearest shells first, and only
    where the two cells still lie in different components and one of them is
    outside its replica's biggest component (any cross pair has such an
    end). Components are merged by vectorised union-find (hooking + pointer
    jumping). Neighbour cells are found in a lookup table padded with
    periodic images, so a neighbour's key is the cell's key plus a constant
    (by binary search among the occupied cells when that table would be
    too big, i.e. for a link distance far below the box size).
    """
    R, N, _ = x.shape
    n = np.maximum(np.ceil(L * _SQRT12 / d * (1 + 1e-9)), 1).astype(np.int64)
    spacing = L / n
    half_touching, far, pad = _stencils(spacing, d)
    m = n + 2 * pad  # padded grid
    wrapped = np.mod(x, L)
    index = np.clip(np.floor(wrapped / spacing).astype(np.int64), 0, n - 1)  # (R, N, 3)
    replica = np.arange(R, dtype=np.int64)[:, None]
    key = ((replica * n[0] + index[..., 0]) * n[1] + index[..., 1]) * n[2] + index[..., 2]
    cells, cell_of_agent = np.unique(key.ravel(), return_inverse=True)
    cell_of_agent = cell_of_agent.ravel()
    K = cells.size
    rest, i2 = np.divmod(cells, n[2])
    rest, i1 = np.divmod(rest, n[1])
    cell_replica, i0 = np.divmod(rest, n[0])
    padded_key = ((cell_replica * m[0] + i0 + pad) * m[1] + i1 + pad) * m[2] + i2 + pad

    if R * int(np.prod(m)) <= _MAX_TABLE:
        table = np.full((R, n[0], n[1], n[2]), -1, dtype=np.int32)
        table.reshape(-1)[cells] = np.arange(K, dtype=np.int32)
        wrap = [(np.arange(m[a]) - pad) % n[a] for a in range(3)]
        table = table[:, wrap[0]][:, :, wrap[1]][:, :, :, wrap[2]].reshape(-1)  # periodic padding
        stride = np.array([m[1] * m[2], m[2], 1], dtype=np.int64)

        def lookup(sources, offsets):
            return table[padded_key[sources][:, None] + (offsets @ stride)[None, :]].astype(np.int64)
    else:  # a grid too fine for a table (link distance << box): binary search in the occupied cells
        cell_index = np.stack([i0, i1, i2], axis=-1)

        def lookup(sources, offsets):
            nb = (cell_index[sources][:, None, :] + offsets[None, :, :]) % n
            nb_key = ((cell_replica[sources][:, None] * n[0] + nb[..., 0]) * n[1] + nb[..., 1]) * n[2] + nb[..., 2]
            pos = np.minimum(np.searchsorted(cells, nb_key), K - 1)
            return np.where(cells[pos] == nb_key, pos, -1)

    def neighbours(sources, offsets):
        """(source, neighbour) pairs of occupied cells at the given offsets."""
        nb = lookup(sources, offsets)
        src = np.broadcast_to(sources[:, None], nb.shape)
        found = (nb >= 0) & (nb != src)  # tiny grids: an offset may wrap onto the cell itself
        return src[found], nb[found]

    parent = np.arange(K, dtype=np.int64)
    u, v = neighbours(np.arange(K), half_touching)
    parent = _union(parent, u, v)
    if not far.size or K == 1:
        return parent[cell_of_agent], cell_replica, parent

    count = np.bincount(cell_of_agent, minlength=K)
    order = np.argsort(cell_of_agent, kind="stable")
    start = np.concatenate(([0], np.cumsum(count)[:-1]))
    flat = wrapped.reshape(-1, 3)
    for shell in np.array_split(far, min(_FAR_GROUPS, len(far))):
        # Every shell holds -k with k: a cross pair is searched from its source end only, so
        # both directions must be in the same shell (a split of the sorted stencil can fall
        # between k and -k, which have the same gap).
        shell = np.unique(np.concatenate([shell, -shell]), axis=0)
        # Sources: cells outside their replica's biggest component (by cells).
        size = np.bincount(parent, minlength=K)[parent]
        biggest = np.zeros(R, dtype=np.int64)
        np.maximum.at(biggest, cell_replica, size)
        chosen = np.full(R, K, dtype=np.int64)
        np.minimum.at(chosen, cell_replica, np.where(size == biggest[cell_replica], parent, K))
        sources = np.flatnonzero(parent != chosen[cell_replica])
        if not sources.size:
            break
        edges_u, edges_v = [], []
        per_batch = max(1, _MAX_PAIRS // len(shell))
        for lo in range(0, sources.size, per_batch):
            a, b = neighbours(sources[lo:lo + per_batch], shell)
            keep = parent[a] != parent[b]
            a, b = a[keep], b[keep]
            if not a.size:
                continue
            pairs = count[a] * count[b]
            bounds = np.cumsum(pairs)
            cuts = np.searchsorted(bounds, np.arange(_MAX_PAIRS, bounds[-1], _MAX_PAIRS), side="right")
            for part in np.split(np.arange(a.size), cuts):
                if not part.size:
                    continue
                pa, pb, pp = a[part], b[part], pairs[part]
                pair_id = np.repeat(np.arange(part.size), pp)
                local = np.arange(pair_id.size) - np.repeat(np.cumsum(pp) - pp, pp)
                nb_count = count[pb][pair_id]
                agent_a = order[start[pa][pair_id] + local // nb_count]
                agent_b = order[start[pb][pair_id] + local % nb_count]
                delta = minimum_image(flat[agent_a] - flat[agent_b], L)
                linked = np.einsum("pi,pi->p", delta, delta) <= d * d
                hit = np.unique(pair_id[linked])
                edges_u.append(pa[hit])
                edges_v.append(pb[hit])
        if edges_u:
            parent = _union(parent, np.concatenate(edges_u), np.concatenate(edges_v))
    return parent[cell_of_agent], cell_replica, parent


def _cluster_roots(x: np.ndarray, L: np.ndarray, d: float):
    """:func:`_cluster_roots_chunk` over replicas in chunks that keep the lookup table small.

    Returns (agent_root (R, N), n_clusters (R,), largest cluster size (R,)),
    agent_root unique per cluster within a replica.
    """
    R, N, _ = x.shape
    if not np.all(np.isfinite(x)):
        raise ValueError("positions must be finite to find clusters")
    n = np.maximum(np.ceil(L * _SQRT12 / d * (1 + 1e-9)), 1).astype(np.int64)
    pad = int(math.ceil(d / (L / n).min())) + 1
    per_replica = int(np.prod(n + 2 * pad))
    if float(np.prod(n.astype(float))) * R >= 2.0**62:
        raise ValueError(f"link_distance {d} is too small for a box {L}")
    chunk = max(1, _MAX_TABLE // per_replica)
    agent_root = np.empty((R, N), dtype=np.int64)
    n_clusters = np.empty(R, dtype=np.int64)
    largest = np.empty(R, dtype=np.int64)
    for lo in range(0, R, chunk):
        hi = min(R, lo + chunk)
        roots, cell_replica, cell_root = _cluster_roots_chunk(x[lo:hi], L, d)
        K = cell_root.size
        n_clusters[lo:hi] = np.bincount(cell_replica[cell_root == np.arange(K)], minlength=hi - lo)
        members = np.bincount(roots, minlength=K)
        big = np.zeros(hi - lo, dtype=np.int64)
        np.maximum.at(big, cell_replica, members)
        largest[lo:hi] = big
        agent_root[lo:hi] = roots.reshape(hi - lo, N)
    return agent_root, n_clusters, largest


def check_link_distance(link_distance) -> float:
    """``link_distance`` as a float; ValueError unless it is positive and finite."""
    d = float(link_distance)
    if not (d > 0 and math.isfinite(d)):
        raise ValueError(f"link_distance must be positive and finite, got {link_distance}")
    return d


def cluster_counts(x: np.ndarray, L: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """(n_clusters (R,) int, largest cluster's share of agents (R,)) for batched positions
    x (R, N, 3) [r_e], box L (3,) and a checked link distance d [r_e]."""
    _, n_clusters, largest = _cluster_roots(x, L, d)
    return n_clusters, largest / x.shape[1]


def clusters(positions, L, link_distance) -> tuple[np.ndarray, np.ndarray]:
    """Number of clusters and the largest cluster's share of agents.

    Clusters are the connected components of the graph that links agents i, j
    with |mi(r_i - r_j)| <= link_distance (minimum image in the box L); the
    default link distance of a run is r_a (Ito & Uchida's attraction range).
    Pure NumPy: cell grid + vectorised union-find (see
    :func:`_cluster_roots_chunk`); about 2 ms per replica for a school of
    N = 3000 and 5 ms for a gas at link distance r_a = 5 in the paper's box.

    positions: (N, 3) or (R, N, 3) in r_e (wrapped or not); L: (3,);
    link_distance in r_e. Returns ``(n_clusters, largest_fraction)``:
    int () or (R,), and float () or (R,) in (0, 1].
    """
    x, squeeze = batched(positions, "positions")
    n_clusters, fraction = cluster_counts(x, box_lengths(L), check_link_distance(link_distance))
    return unbatch(n_clusters, squeeze), unbatch(fraction, squeeze)


def cluster_labels(positions, L, link_distance) -> np.ndarray:
    """Cluster label of every agent: 0 for the largest cluster, 1 for the next, ...

    Same clusters as :func:`clusters`; ties in size are ordered by the
    smallest member index. positions: (N, 3) or (R, N, 3). Returns int (N,)
    or (R, N).
    """
    x, squeeze = batched(positions, "positions")
    R, N, _ = x.shape
    agent_root, _, _ = _cluster_roots(x, box_lengths(L), check_link_distance(link_distance))
    labels = np.empty((R, N), dtype=np.int64)
    for r in range(R):
        roots, first, inverse, size = np.unique(agent_root[r], return_index=True, return_inverse=True,
                                                return_counts=True)
        rank = np.empty(roots.size, dtype=np.int64)
        rank[np.lexsort((first, -size))] = np.arange(roots.size)
        labels[r] = rank[inverse.ravel()]
    return unbatch(labels, squeeze)
