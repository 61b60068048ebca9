"""Cluster detection (taichi_school.clusters, SciPy's periodic cKDTree + csgraph) against two
references kept here: the project's former hand-written implementation (cell grid, stencils,
vectorised union-find; :func:`old_cluster_roots`, copied unchanged apart from names) and a
brute-force O(N^2) minimum-image search (:func:`brute_force_labels`), on random, clustered,
unwrapped and wrap-around configurations, link distances on both sides of the box size, and
the labels' ordering convention (0 the largest cluster, ties by smallest member index).

``python tests/test_clusters.py`` prints the timings old vs new (N = 300, 3000; d = 1, 5).
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from taichi_school import clusters as cl
from taichi_school import observables as ob
from taichi_school.engine.geometry import minimum_image

BOX = np.array([40.0, 40.0, 50.0])


# --------------------------------------------------------------------------- reference 1: the old code
# The implementation clusters.py had before it used SciPy (taichi-school issue 12), kept as the
# reference its replacement must agree with. Lookup-table size and batch limits are parameters
# of old_cluster_roots so that both neighbour lookups (table, binary search) are exercised.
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


def old_cluster_roots(x: np.ndarray, L: np.ndarray, d: float):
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


def old_clusters(x, L, d):
    """(n_clusters (R,), largest fraction (R,), canonical labels (R, N)) of the old code."""
    roots, n, largest = old_cluster_roots(np.asarray(x, dtype=np.float64), np.asarray(L, dtype=np.float64), d)
    return n, largest / roots.shape[1], np.stack([canonical(r) for r in roots])


# --------------------------------------------------------------------------- reference 2: brute force
def brute_force_labels(x, L, d):
    """Component labels (N,) of one replica by brute force: every pair's minimum image
    (d_ij - L round(d_ij / L)), linked when |d_ij|^2 <= d^2, then labels spread as the
    smallest index reachable (min-label propagation until nothing changes)."""
    x = np.asarray(x, dtype=np.float64)
    delta = x[:, None, :] - x[None, :, :]
    delta -= L * np.round(delta / L)
    linked = np.einsum("ijk,ijk->ij", delta, delta) <= d * d
    label = np.arange(len(x))
    while True:
        new = np.where(linked, label[None, :], len(x)).min(axis=1)
        new = np.minimum(new, label)
        new = new[new]  # pointer jumping
        if np.array_equal(new, label):
            return label
        label = new


def canonical(raw):
    """Labels renumbered by the convention of cluster_labels: 0 the largest cluster, ties
    ordered by their smallest member index."""
    _, first, inverse, size = np.unique(raw, return_index=True, return_inverse=True, return_counts=True)
    rank = np.empty(first.size, dtype=np.int64)
    rank[np.lexsort((first, -size))] = np.arange(first.size)
    return rank[inverse.ravel()]


def ball(rng, n, radius, centre):
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return centre + u * radius * rng.random((n, 1)) ** (1 / 3)


def check_against_references(x, L, d, old=True):
    """cluster_labels and clusters of x (R, N, 3) equal the brute force's canonical labels
    exactly, and (``old``) the old code's; returns the labels."""
    x = np.asarray(x, dtype=np.float64)
    labels = ob.cluster_labels(x, L, d)
    n, frac = ob.clusters(x, L, d)
    for r in range(x.shape[0]):
        ref = canonical(brute_force_labels(x[r], L, d))
        np.testing.assert_array_equal(labels[r], ref)
        assert n[r] == ref.max() + 1
        assert frac[r] == np.bincount(ref).max() / x.shape[1]
    if old:
        n_old, frac_old, labels_old = old_clusters(x, L, d)
        np.testing.assert_array_equal(labels, labels_old)
        np.testing.assert_array_equal(n, n_old)
        np.testing.assert_array_equal(frac, frac_old)
    return labels


# --------------------------------------------------------------------------- tests
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 150), d=st.floats(0.3, 9.0),
       box=st.tuples(st.floats(2.0, 30.0), st.floats(2.0, 30.0), st.floats(2.0, 30.0)),
       kind=st.sampled_from(["uniform", "clumped", "faces"]), replicas=st.integers(1, 3),
       slow_path=st.booleans())
def test_random_and_clustered_configurations_match_both_references(seed, n, d, box, kind, replicas,
                                                                    slow_path):
    rng = np.random.default_rng(seed)
    L = np.array(box)
    if kind == "uniform":
        x = rng.random((replicas, n, 3)) * L
    elif kind == "clumped":  # a few tight groups, coordinates unwrapped by up to two boxes
        centres = rng.random((replicas, 4, 3)) * L
        pick = rng.integers(0, 4, (replicas, n))
        x = (np.take_along_axis(centres, pick[..., None], axis=1) + rng.normal(scale=0.4 * d, size=(replicas, n, 3))
             + L * rng.integers(-2, 3, (replicas, n, 3)))
    else:  # groups on the faces and corners: clusters that wrap around
        x = rng.normal(scale=0.3 * d, size=(replicas, n, 3)) + L * rng.integers(0, 2, (replicas, 1, 3))
    old_table = globals()["_MAX_TABLE"]
    globals()["_MAX_TABLE"] = 0 if slow_path else old_table  # the old code's binary-search lookup
    try:
        check_against_references(x, L, d)
    finally:
        globals()["_MAX_TABLE"] = old_table


def test_dense_school_and_gas_at_run_sizes_match_both_references():
    rng = np.random.default_rng(8)
    school = np.mod(ball(rng, 600, 6.0, np.array([39.0, 1.0, 25.0])), BOX)  # across two faces
    gas = rng.random((600, 3)) * BOX
    for d in (1.0, 2.5, 5.0):
        check_against_references(np.stack([school, gas]), BOX, d)
    big = np.stack([np.mod(ball(rng, 2500, 8.0, np.array([0.0, 20.0, 49.0])), BOX), rng.random((2500, 3)) * BOX])
    for d in (1.0, 5.0):  # too big for the brute force here: the old code is the reference
        n_old, frac_old, labels_old = old_clusters(big, BOX, d)
        np.testing.assert_array_equal(ob.cluster_labels(big, BOX, d), labels_old)
        n, frac = ob.clusters(big, BOX, d)
        np.testing.assert_array_equal(n, n_old)
        np.testing.assert_array_equal(frac, frac_old)


def test_a_cluster_wrapped_over_a_corner_is_one_cluster():
    rng = np.random.default_rng(7)
    a = np.mod(ball(rng, 300, 3.0, np.array([0.0, 39.5, 49.8])), BOX)  # split over a corner in 8 parts
    b = ball(rng, 200, 3.0, np.array([20.0, 20.0, 25.0]))
    labels = check_against_references(np.concatenate([a, b])[None], BOX, 2.0)[0]
    assert labels.max() == 1 and np.all(labels[:300] == 0) and np.all(labels[300:] == 1)
    assert ob.clusters(a, BOX, 2.0) == (1, 1.0)
    # the same agents unwrapped (continuous coordinates, several box lengths away) give the same
    shifted = a + BOX * rng.integers(-3, 4, a.shape)
    assert ob.clusters(shifted, BOX, 2.0) == (1, 1.0)


def test_link_rule_is_at_most_d_also_across_the_boundary():
    L = np.array([10.0, 10.0, 10.0])
    chain = np.zeros((8, 3))
    chain[:, 0] = np.arange(8) * 0.5 + 7.0  # 7.0 .. 10.5: spacing exactly 0.5, crossing x = L
    chain[:, 1] = 3.0
    assert ob.clusters(chain, L, 0.5) == (1, 1.0)  # distance exactly d: linked
    assert ob.clusters(chain, L, math.nextafter(0.5, 0.0)) == (8, 1 / 8)  # just below: nothing
    pair = np.array([[0.0, 5.0, 5.0], [9.5, 5.0, 5.0]])  # 0.5 apart through the face x = 0
    assert ob.clusters(pair, L, 0.5) == (1, 1.0)
    assert ob.clusters(pair, L, 0.49) == (2, 0.5)
    for d in (0.5, math.nextafter(0.5, 0.0)):
        check_against_references(chain[None], L, d)


def test_points_at_L_and_tiny_negatives_are_wrapped_into_the_box():
    L = np.array([10.0, 12.0, 14.0])
    x = np.array([[10.0, 12.0, 14.0], [-1e-17, -1e-300, 0.0], [0.3, 11.9, 13.9], [5.0, 6.0, 7.0]])
    w = cl.wrap_into_box(x, L)
    assert np.all((w >= 0) & (w < L))
    np.testing.assert_array_equal(w[0], 0.0)
    np.testing.assert_allclose(w[2], x[2], rtol=1e-15)
    labels = ob.cluster_labels(x, L, 0.5)
    np.testing.assert_array_equal(labels, [0, 0, 0, 1])  # the first three are one corner cluster
    check_against_references(x[None], L, 0.5)


def test_label_order_largest_first_and_ties_by_smallest_index():
    L = np.array([100.0, 100.0, 100.0])
    x = np.zeros((9, 3))
    x[[4, 7]] = [10.0, 10.0, 10.0]  # a pair, smallest member 4
    x[[1, 3, 8]] = [50.0, 50.0, 50.0]  # the largest cluster (three agents), smallest member 1
    x[[2, 6]] = [80.0, 80.0, 80.0]  # a pair, smallest member 2: before the pair of 4 and 7
    x[0] = [30.0, 70.0, 20.0]  # singletons 0 and 5, 0 first
    x[5] = [70.0, 30.0, 20.0]
    x += np.random.default_rng(3).normal(scale=0.1, size=x.shape)
    np.testing.assert_array_equal(ob.cluster_labels(x, L, 1.0), [3, 0, 1, 0, 2, 4, 1, 2, 0])
    assert ob.clusters(x, L, 1.0) == (5, pytest.approx(3 / 9, rel=1e-15))


def test_link_distance_beyond_half_the_box_and_a_single_agent():
    rng = np.random.default_rng(2)
    L = np.array([4.0, 5.0, 6.0])
    x = rng.random((50, 3)) * L
    assert ob.clusters(x, L, float(np.linalg.norm(L / 2))) == (1, 1.0)  # any two agents within reach
    check_against_references(x[None], L, 2.6)  # d > L_x/2
    assert ob.clusters(np.array([[1.0, 2.0, 3.0]]), L, 1.0) == (1, 1.0)
    np.testing.assert_array_equal(ob.cluster_labels(np.array([[1.0, 2.0, 3.0]]), L, 1.0), [0])


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="link_distance"):
        ob.clusters(np.zeros((3, 3)), BOX, 0.0)
    with pytest.raises(ValueError, match="link_distance"):
        ob.clusters(np.zeros((3, 3)), BOX, float("inf"))
    x = np.zeros((3, 3))
    x[1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ob.clusters(x, BOX, 1.0)


# --------------------------------------------------------------------------- timings
def timings(repeat: int = 5) -> list[tuple[int, float, float, float]]:
    """(N, d, old ms, new ms), the best of ``repeat``, for a school (half the agents in a ball at
    density 1, half a gas) in the paper's box 40 x 40 x 50."""
    rng = np.random.default_rng(0)
    out = []
    for N in (300, 3000):
        radius = (3 * (N // 2) / (4 * math.pi)) ** (1 / 3)
        x = np.concatenate([np.mod(ball(rng, N // 2, radius, np.array([1.0, 20.0, 25.0])), BOX),
                            rng.random((N - N // 2, 3)) * BOX])[None]
        for d in (1.0, 5.0):
            best = []
            for f in (lambda: old_cluster_roots(x, BOX, d), lambda: cl.cluster_counts(x, BOX, d)):
                f()
                ts = []
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    f()
                    ts.append(time.perf_counter() - t0)
                best.append(1e3 * min(ts))
            out.append((N, d, *best))
    return out


if __name__ == "__main__":
    for N, d, old_ms, new_ms in timings():
        print(f"N = {N:5d}  d = {d:g}:  old {old_ms:8.2f} ms   new {new_ms:7.2f} ms   x{old_ms / new_ms:5.1f}")
