"""Per-snapshot measurements of a fish school, in NumPy (float64).

The definitions are those of S. Ito and N. Uchida, "Emergence of a giant
rotating cluster of fish in three dimensions by local interactions",
J. Phys. Soc. Jpn. 91, 064806 (2022), arXiv:2106.05892, and S. Ito and
N. Uchida, "Effect of gravitational field on collective motion of fish" (EPL);
see ``docs/model.md`` §6 "Measurements".

Units: lengths in r_e (1.5 body lengths), times in tau0, speeds in r_e/tau0.

Shapes: every function accepts one snapshot, positions ``(N, 3)``, or a batch
of R independent replicas, ``(R, N, 3)``, and returns its result with a
leading R axis only when it was given one. ``L`` is the periodic box
``(L_x, L_y, L_z)`` (a scalar means a cubic box). Positions may be wrapped in
the box or unwrapped (continuous); every measurement uses minimum-image
displacements, so both give the same answer.

Everything is vectorised over replicas; the run loop calls :func:`observe` on
host arrays at observe time.

Degenerate states never produce NaN: an agent with zero velocity (no heading)
or at zero distance from the centre contributes 0 to P and M, and when
M = 0 exactly the vortex axis is undefined and e_z is used in its place
(this affects R_o and Theta_z only).
"""
from __future__ import annotations

import math

import numpy as np

from .engine.geometry import (
    batched,
    batched_vectors,
    box_lengths,
    centre_and_relative,
    minimum_image,
    periodic_centre_of_mass,
    relative_positions,
    unbatch,
)

__all__ = [
    "THETA_0",
    "OBSERVABLE_METADATA",
    "minimum_image",
    "periodic_centre_of_mass",
    "relative_positions",
    "polar_order",
    "rotational_order",
    "vortex_axis",
    "outer_radius",
    "inertia_sizes",
    "vortex_axis_angle",
    "clusters",
    "cluster_labels",
    "observe",
]

#: Long-time mean of |Theta_z| for a vortex axis that wanders uniformly over
#: the sphere: E|theta_z/pi - 1/2| with cos(theta_z) uniform on [-1, 1],
#: = 1/2 - 1/pi (about 0.182). A vertical axis gives 1/2.
THETA_0 = 0.5 - 1.0 / math.pi

_E_Z = np.array([0.0, 0.0, 1.0])


def _safe_inverse(x: np.ndarray) -> np.ndarray:
    """1/x where x > 0, else 0 (a missing direction contributes nothing)."""
    return np.divide(1.0, x, out=np.zeros_like(x), where=x > 0)


def _unit_axes(M: np.ndarray) -> np.ndarray:
    """M/|M| for (R, 3) M, with e_z where |M| = 0."""
    norm = np.linalg.norm(M, axis=-1, keepdims=True)
    return np.where(norm > 0, M * _safe_inverse(norm), _E_Z)


# --------------------------------------------------------------------------- order parameters
def polar_order(velocities) -> np.ndarray:
    """Polar order vector P = (1/N) sum_i v_i/|v_i| (Ito & Uchida).

    velocities: (N, 3) or (R, N, 3) in r_e/tau0. Returns (3,) or (R, 3),
    dimensionless, |P| <= 1; |P| = 1 for an aligned school. An agent with
    v_i = 0 has no heading and contributes 0.
    """
    v, squeeze = batched(velocities, "velocities")
    inv_speed = _safe_inverse(np.sqrt(np.einsum("rni,rni->rn", v, v)))
    P = np.einsum("rni,rn->ri", v, inv_speed) / v.shape[1]
    return unbatch(P, squeeze)


def rotational_order(c, velocities) -> np.ndarray:
    """Rotational order vector M = (1/N) sum_i (c_i x v_i)/(|c_i| |v_i|) (Ito & Uchida).

    c: cluster-relative positions (N, 3) or (R, N, 3) in r_e (see
    :func:`relative_positions`); velocities: same shape, in r_e/tau0.
    Returns (3,) or (R, 3), dimensionless, |M| <= 1; a rigid ring rotating
    counter-clockwise about +e_z (seen from above) gives M = +e_z. Agents
    with c_i = 0 or v_i = 0 contribute 0.
    """
    c, squeeze = batched(c, "c")
    v, _ = batched(velocities, "velocities")
    if v.shape != c.shape:
        raise ValueError(f"c {c.shape} and velocities {v.shape} differ in shape")
    weight = _safe_inverse(np.sqrt(np.einsum("rni,rni->rn", c, c) * np.einsum("rni,rni->rn", v, v)))
    cx, cy, cz = c[..., 0], c[..., 1], c[..., 2]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    M = np.stack(
        [
            np.einsum("rn,rn->r", cy * vz - cz * vy, weight),
            np.einsum("rn,rn->r", cz * vx - cx * vz, weight),
            np.einsum("rn,rn->r", cx * vy - cy * vx, weight),
        ],
        axis=-1,
    ) / c.shape[1]
    return unbatch(M, squeeze)


def vortex_axis(M) -> np.ndarray:
    """Unit vortex axis M/|M|, (3,) or (R, 3); e_z where |M| = 0 (axis undefined)."""
    Mb, squeeze = batched_vectors(M, "M")
    return unbatch(_unit_axes(Mb), squeeze)


def outer_radius(c, M) -> np.ndarray:
    """Outer radius R_o = max_i |c_i,perp|, c_i,perp the part of c_i perpendicular to M.

    |c_perp|^2 = |c|^2 - (c . m)^2 with m = M/|M| (m = e_z when |M| = 0).
    c: (N, 3) or (R, N, 3) in r_e; M: (3,) or (R, 3). Returns () or (R,) in
    r_e (Ito & Uchida).
    """
    c, squeeze = batched(c, "c")
    Mb, _ = batched_vectors(M, "M")
    m = _unit_axes(Mb)
    along = np.einsum("rni,ri->rn", c, m)
    perp2 = np.einsum("rni,rni->rn", c, c) - along * along
    R_o = np.sqrt(np.maximum(perp2.max(axis=1), 0.0))
    return unbatch(R_o, squeeze)


def inertia_sizes(c) -> tuple[np.ndarray, np.ndarray]:
    """Sizes along the principal axes of the inertia tensor (Ito & Uchida).

    I_{mu nu} = sum_i (|c_i|^2 delta_{mu nu} - c_{i,mu} c_{i,nu}), with
    eigenvalues I_1 >= I_2 >= I_3 and unit eigenvectors u_1, u_2, u_3;
    S_a = max_i |c_i . u_a|. S_3 is the semi-major axis of a rod and the
    outer radius of a torus.

    c: (N, 3) or (R, N, 3) in r_e. Returns ``(sizes, axes)``: sizes (3,) or
    (R, 3) = (S_1, S_2, S_3) in r_e, axes (3, 3) or (R, 3, 3) with
    ``axes[..., a, :] = u_a`` (rows). Each u_a's sign is fixed so that its
    component of largest magnitude is positive. Degenerate eigenvalues
    (e.g. a sphere) leave the axes within their eigenspace arbitrary.
    """
    c, squeeze = batched(c, "c")
    second = np.matmul(c.transpose(0, 2, 1), c)  # sum_i c_mu c_nu, (R, 3, 3)
    trace = np.trace(second, axis1=1, axis2=2)
    inertia = trace[:, None, None] * np.eye(3) - second
    _, vectors = np.linalg.eigh(inertia)  # ascending eigenvalues, columns
    axes = vectors[:, :, ::-1].transpose(0, 2, 1).copy()  # rows u_1 (largest I) .. u_3
    biggest = np.take_along_axis(axes, np.abs(axes).argmax(axis=2)[..., None], axis=2)
    axes *= np.where(biggest < 0, -1.0, 1.0)
    sizes = np.abs(np.matmul(c, axes.transpose(0, 2, 1))).max(axis=1)
    return unbatch(sizes, squeeze), unbatch(axes, squeeze)


def vortex_axis_angle(M) -> np.ndarray:
    """Vortex-axis angle Theta_z = theta_z/pi - 1/2, theta_z = arccos(M_z/|M|) (Ito & Uchida).

    theta_z in [0, pi] is the angle between M and e_z, so Theta_z is in
    [-1/2, 1/2]: -1/2 for M along +e_z (counter-clockwise rotation seen from
    above), +1/2 for M along -e_z (clockwise), 0 for a horizontal axis.
    For a randomly wandering axis the long-time mean of |Theta_z| is
    :data:`THETA_0`. When |M| = 0 the axis is taken as e_z (Theta_z = -1/2).

    M: (3,) or (R, 3). Returns () or (R,), dimensionless.
    """
    Mb, squeeze = batched_vectors(M, "M")
    cos_theta = np.clip(_unit_axes(Mb)[:, 2], -1.0, 1.0)
    Theta = np.arccos(cos_theta) / np.pi - 0.5
    return unbatch(Theta, squeeze)


# --------------------------------------------------------------------------- clusters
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
                delta = flat[agent_a] - flat[agent_b]
                delta -= L * np.round(delta / L)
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


def _check_link(link_distance) -> float:
    d = float(link_distance)
    if not (d > 0 and math.isfinite(d)):
        raise ValueError(f"link_distance must be positive and finite, got {link_distance}")
    return d


def _cluster_counts(x: np.ndarray, L: np.ndarray, d: float):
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
    n_clusters, fraction = _cluster_counts(x, box_lengths(L), _check_link(link_distance))
    return unbatch(n_clusters, squeeze), unbatch(fraction, squeeze)


def cluster_labels(positions, L, link_distance) -> np.ndarray:
    """Cluster label of every agent: 0 for the largest cluster, 1 for the next, ...

    Same clusters as :func:`clusters`; ties in size are ordered by the
    smallest member index. positions: (N, 3) or (R, N, 3). Returns int (N,)
    or (R, N).
    """
    x, squeeze = batched(positions, "positions")
    R, N, _ = x.shape
    agent_root, _, _ = _cluster_roots(x, box_lengths(L), _check_link(link_distance))
    labels = np.empty((R, N), dtype=np.int64)
    for r in range(R):
        roots, first, inverse, size = np.unique(agent_root[r], return_index=True, return_inverse=True,
                                                return_counts=True)
        rank = np.empty(roots.size, dtype=np.int64)
        rank[np.lexsort((first, -size))] = np.arange(roots.size)
        labels[r] = rank[inverse.ravel()]
    return unbatch(labels, squeeze)


# --------------------------------------------------------------------------- everything at once
OBSERVABLE_METADATA: dict[str, dict[str, str]] = {
    "P": {"units": "1", "formula": "P = (1/N) sum_i v_i/|v_i| (polar order vector; v_i = 0 contributes 0)"},
    "P_abs": {"units": "1", "formula": "P = |P|"},
    "M": {"units": "1",
          "formula": "M = (1/N) sum_i (c_i x v_i)/(|c_i| |v_i|), c_i = mi(r_i - r_G) (rotational order vector)"},
    "M_abs": {"units": "1", "formula": "M = |M|"},
    "R_o": {"units": "r_e", "formula": "R_o = max_i |c_i - (c_i . m) m|, m = M/|M| (e_z if M = 0)"},
    "S": {"units": "r_e",
          "formula": "S_a = max_i |c_i . u_a|, u_a eigenvectors of I = sum_i (|c_i|^2 1 - c_i c_i^T), I_1 >= I_2 >= I_3"},
    "axes": {"units": "1",
             "formula": "axes[a] = u_a, unit eigenvectors of the inertia tensor for I_1 >= I_2 >= I_3 "
                        "(sign: largest-magnitude component positive)"},
    "Theta_z": {"units": "1",
                "formula": "Theta_z = arccos(M_z/|M|)/pi - 1/2 in [-1/2, 1/2] (M = 0: axis e_z)"},
    "centre_of_mass": {"units": "r_e",
                       "formula": "r_G with sum_i mi(r_i - r_G) = 0 (circular mean, refined), image nearest "
                                  "the mean of the given coordinates"},
    "n_clusters": {"units": "1",
                   "formula": "number of connected components of the graph linking |mi(r_i - r_j)| <= link_distance"},
    "largest_cluster_fraction": {"units": "1",
                                 "formula": "(agents in the largest cluster)/N"},
    "attraction_on_fraction": {"units": "1", "formula": "(1/N) #{i : Lambda_i > 0}"},
    "mean_neighbour_count": {"units": "1", "formula": "(1/N) sum_i |L_i|"},
}
"""Units and formula of every key of :func:`observe`, for HDF5 attributes.

Lengths are in r_e, times in tau0 (Ito & Uchida's units)."""


def observe(positions, velocities, L, link_distance, attraction=None,
            neighbour_counts=None) -> dict[str, np.ndarray]:
    """Every per-snapshot observable at once (Ito & Uchida; docs/model.md §6).

    positions: (N, 3) or (R, N, 3) in r_e, wrapped or unwrapped;
    velocities: same shape, r_e/tau0; L: (3,); link_distance for
    :func:`clusters` (r_a by default in a run); attraction: optional
    Lambda_i, (N,) or (R, N); neighbour_counts: optional |L_i|, (N,) or (R, N).

    Returns a dict (see :data:`OBSERVABLE_METADATA` for units and formulas),
    with a leading R axis only when one was given:
    "P" (R, 3), "P_abs" (R,), "M" (R, 3), "M_abs" (R,), "R_o" (R,),
    "S" (R, 3), "axes" (R, 3, 3), "Theta_z" (R,), "centre_of_mass" (R, 3),
    "n_clusters" (R,) int, "largest_cluster_fraction" (R,), and when given
    "attraction_on_fraction" (R,) and "mean_neighbour_count" (R,).
    """
    x, squeeze = batched(positions, "positions")
    v, _ = batched(velocities, "velocities")
    if v.shape != x.shape:
        raise ValueError(f"positions {x.shape} and velocities {v.shape} differ in shape")
    L = box_lengths(L)
    d = _check_link(link_distance)
    R, N, _ = x.shape

    centre, c = centre_and_relative(x, L)
    P = polar_order(v)
    M = rotational_order(c, v)
    sizes, axes = inertia_sizes(c)
    n_clusters, largest = _cluster_counts(x, L, d)
    result = {
        "P": P,
        "P_abs": np.linalg.norm(P, axis=-1),
        "M": M,
        "M_abs": np.linalg.norm(M, axis=-1),
        "R_o": outer_radius(c, M),
        "S": sizes,
        "axes": axes,
        "Theta_z": vortex_axis_angle(M),
        "centre_of_mass": centre,
        "n_clusters": n_clusters,
        "largest_cluster_fraction": largest,
    }
    if attraction is not None:
        a = np.asarray(attraction, dtype=np.float64).reshape(R, N)
        result["attraction_on_fraction"] = np.count_nonzero(a > 0, axis=1) / N
    if neighbour_counts is not None:
        k = np.asarray(neighbour_counts, dtype=np.float64).reshape(R, N)
        result["mean_neighbour_count"] = k.mean(axis=1)
    if squeeze:
        result = {key: value[0] for key, value in result.items()}
    return result
