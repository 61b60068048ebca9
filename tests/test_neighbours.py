"""Neighbour sets L_i and attraction-shell sizes |A_i| against a brute-force search."""
from __future__ import annotations

import numpy as np

import reference as ref
from conftest import random_velocities


def expected_lists(h, pos):
    """Reference (idx (R,N,K), cnt (R,N), shell (R,N)) for positions (R,N,3)."""
    idx = np.full((h.R, h.N, h.K), -1, dtype=np.int64)
    cnt = np.zeros((h.R, h.N), dtype=np.int64)
    shell = np.zeros((h.R, h.N), dtype=np.int64)
    for r, p in enumerate(h.params):
        idx[r], cnt[r] = ref.neighbour_lists(pos[r], p, K=h.K)
        shell[r] = ref.shell_sizes(pos[r], p)
    return idx, cnt, shell


def check_lists(h, pos, vel=None):
    pos = np.broadcast_to(pos, (h.R, h.N, 3)).astype(np.float64)
    if vel is None:
        vel = random_velocities(np.random.default_rng(0), h.N)
    h.sim.set_state(pos, vel)
    idx, cnt = h.sim.neighbour_lists()
    shell = h.sim.attraction_shell_sizes()
    e_idx, e_cnt, e_shell = expected_lists(h, pos)
    idx = np.asarray(idx)
    assert idx.shape == (h.R, h.N, h.K)
    assert np.asarray(cnt).shape == (h.R, h.N)
    assert np.asarray(shell).shape == (h.R, h.N)
    np.testing.assert_array_equal(np.asarray(cnt), e_cnt, err_msg="|L_i|")
    bad = np.argwhere((idx != e_idx).any(axis=-1))
    assert len(bad) == 0, (
        f"{len(bad)} agents with wrong L_i, first (replica, agent) = {tuple(bad[0])}: "
        f"engine {idx[tuple(bad[0])]}, reference {e_idx[tuple(bad[0])]}")
    np.testing.assert_array_equal(np.asarray(shell), e_shell, err_msg="|A_i|")
    return e_idx, e_cnt, e_shell


def test_random_points(sim_a):
    rng = np.random.default_rng(11)
    for _ in range(3):
        pos = rng.uniform(-0.5, 1.5, (sim_a.R, sim_a.N, 3)) * sim_a.L
        check_lists(sim_a, pos)


def test_clustered_points(sim_a):
    """Dense blob: many candidates within r_e, the N_u nearest must be chosen."""
    rng = np.random.default_rng(12)
    pos = np.stack([np.array([3.3, 7.1, 5.0]) + 0.6 * rng.normal(size=(sim_a.N, 3))
                    for _ in range(sim_a.R)])
    _, cnt, shell = check_lists(sim_a, pos)
    # the test is only meaningful if most lists are full
    for r, p in enumerate(sim_a.params):
        assert (cnt[r] == p.N_u).mean() > 0.8


def test_points_near_every_face_and_corner(sim_a):
    """Agents hugging every periodic face, edge and corner (and some beyond it)."""
    rng = np.random.default_rng(13)
    L = sim_a.L
    choices = np.array([0.01, -0.01, 0.0])            # offset from the face at 0 (== L)
    pos = []
    while len(pos) < sim_a.N:
        p = rng.uniform(0, 1, 3) * L
        for ax in range(3):
            if rng.random() < 0.7:
                side = rng.integers(0, 2)             # near 0 or near L
                off = rng.choice(choices) + rng.uniform(-0.2, 0.2)
                p[ax] = side * L[ax] + off
        pos.append(p)
    pos = np.array(pos)
    # exact corners and faces too (0 and L are the same plane)
    pos[0] = [0.0, 0.0, 0.0]
    pos[1] = L
    pos[2] = [L[0], 0.0, L[2]]
    pos[3] = [0.01, L[1] - 0.01, 0.01]
    pos[4] = [L[0] - 0.02, 0.015, L[2] - 0.011]   # (distinct from pos[3]: no rounding-level tie)
    pos[5] = [-0.3, L[1] + 0.2, 0.5 * L[2]]
    e_idx, e_cnt, _ = check_lists(sim_a, pos)
    # agents 0, 1, 2 are the same point of the torus: mutual neighbours
    for r in range(sim_a.R):
        assert e_cnt[r, 0] >= 2
    # replica-wise different data too
    pos2 = np.stack([pos, pos[::-1] + np.array([L[0], 0, -L[2]])])
    check_lists(sim_a, pos2)


def _tie_state(h, rng, dists, centre=(5.0, 5.0, 6.0)):
    """Agent c at ``centre``; len(dists) candidates at those distances along
    exactly representable directions, with shuffled indices; the others far."""
    N = h.N
    centre = np.asarray(centre)
    pos = np.empty((N, 3))
    # park everybody else on a dyadic lattice (exact arithmetic, so its many equal
    # distances are exact ties) far (> r_e) from the centre
    lattice = 0.25 + 0.625 * np.array([[a, b, c] for a in range(4) for b in range(4)
                                       for c in range(4)], dtype=float)
    perm = rng.permutation(N)
    c = perm[0]
    cand = perm[1:1 + len(dists)]
    rest = perm[1 + len(dists):]
    pos[c] = centre
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                     [0.6, 0.8, 0], [0.8, -0.6, 0], [0, 0.6, -0.8], [-0.8, 0, 0.6],
                     [0.6, 0, 0.8], [0, -0.8, -0.6]])
    assert len(dists) <= len(dirs)
    for a, (j, dd) in enumerate(zip(cand, dists)):
        pos[j] = centre + dd * dirs[a]
    pos[rest] = lattice[:len(rest)]
    return pos, c, cand


def test_exact_ties_broken_by_index(sim_a):
    """Six candidates at exactly the same distance: the N_u smallest indices win."""
    rng = np.random.default_rng(14)
    for trial in range(3):
        pos, c, cand = _tie_state(sim_a, rng, [0.5] * 6)
        e_idx, e_cnt, _ = check_lists(sim_a, pos)
        for r, p in enumerate(sim_a.params):
            assert e_cnt[r, c] == p.N_u
            assert list(e_idx[r, c, :p.N_u]) == sorted(cand)[:p.N_u]


def test_nearly_equal_distances(sim_a):
    """More than N_u candidates at distances differing by 1e-9: order by distance,
    never by index or scan order."""
    rng = np.random.default_rng(15)
    for trial in range(3):
        base = rng.uniform(0.3, 0.95)
        d = base + 1e-9 * rng.permutation(10)
        pos, c, cand = _tie_state(sim_a, rng, list(d))
        e_idx, e_cnt, _ = check_lists(sim_a, pos)
        order = cand[np.argsort(d)]
        for r, p in enumerate(sim_a.params):
            assert list(e_idx[r, c, :p.N_u]) == list(order[:p.N_u])


def test_mixed_ties_and_near_ties(sim_a):
    """Exact ties among the nearest, nearly equal beyond."""
    rng = np.random.default_rng(16)
    d = [0.75, 0.75, 0.5, 0.75, 0.75 + 1e-12, 0.75 - 1e-12, 0.9, 0.6]
    pos, c, cand = _tie_state(sim_a, rng, d)
    check_lists(sim_a, pos)


def test_boundaries_of_the_sets_are_inclusive(sim_a):
    """|r_ij| = r_e exactly belongs to L_i; |r_ij| = r_a exactly belongs to A_i."""
    rng = np.random.default_rng(17)
    pos, c, cand = _tie_state(sim_a, rng, [1.0, 5.0])
    # cand[1] was placed along -x at distance 5 = L_x/2 (ambiguous image): move it to z
    pos[cand[1]] = pos[c] + np.array([0.0, 0.0, 5.0])
    e_idx, e_cnt, e_shell = check_lists(sim_a, pos)
    for r in range(sim_a.R):
        assert cand[0] in e_idx[r, c]
        assert e_shell[r, c] >= 1


def test_dense_unit_cube(sim_b):
    """200 agents in a unit cube: every cell far over any small per-cell capacity."""
    rng = np.random.default_rng(18)
    pos = np.stack([np.array([4.0, 4.0, 4.0]) + rng.uniform(0, 1, (sim_b.N, 3)),
                    np.array([9.5, 9.5, 11.5]) + rng.uniform(0, 1, (sim_b.N, 3))])
    _, cnt, shell = check_lists(sim_b, pos)
    for r, p in enumerate(sim_b.params):
        assert (cnt[r] == p.N_u).all()


def test_dense_mixed(sim_b):
    """A dense core plus a sparse halo, several draws."""
    rng = np.random.default_rng(19)
    for _ in range(2):
        core = np.array([2.0, 8.0, 0.5]) + 0.3 * rng.normal(size=(120, 3))
        halo = rng.uniform(0, 1, (80, 3)) * sim_b.L
        pos = np.concatenate([core, halo])[rng.permutation(200)]
        check_lists(sim_b, np.stack([pos, pos[::-1]]))


def test_coincident_agents_are_neighbours(sim_a):
    """Agents at exactly the same point (also given as another image) are at
    distance 0 <= r_e, and every other agent sees them as an exact tie."""
    rng = np.random.default_rng(20)
    pos = rng.uniform(0, 1, (sim_a.N, 3)) * sim_a.L
    pos[3] = [2.5, 3.25, 4.75]                          # exactly representable
    pos[7] = pos[3]
    pos[9] = pos[3] + sim_a.L * np.array([1, 0, -1])   # same point, other image
    pos[11] = pos[3] + [0.375, 0.0, -0.25]
    e_idx, e_cnt, _ = check_lists(sim_a, pos)
    for r, p in enumerate(sim_a.params):
        assert list(e_idx[r, 3, :min(p.N_u, 2)]) == [7, 9][:p.N_u]
        assert list(e_idx[r, 11, :p.N_u]) == [3, 7, 9][:p.N_u]


def test_dyadic_lattice_across_the_corner(sim_a):
    """A 4x4x4 lattice (spacing 1/2) straddling the corner of the box, with
    shuffled indices and some points given as other images: every distance is
    computed exactly, so the N_u chosen among 6 equidistant lattice neighbours
    must be the smallest indices."""
    rng = np.random.default_rng(21)
    L = sim_a.L
    offs = np.array([-1.0, -0.5, 0.0, 0.5])
    pts = np.array([[a, b, c] for a in offs for b in offs for c in offs])
    pts = np.where(pts < 0, pts + L, pts)
    pts = pts[rng.permutation(len(pts))]
    shift = rng.integers(-1, 2, size=pts.shape) * L
    e_idx, e_cnt, e_shell = check_lists(sim_a, pts + shift)
    # an interior lattice point has 6 neighbours at 1/2: its list is the smallest indices
    _, d = ref.pair_vectors(pts, L)
    for i in range(len(pts)):
        near = np.nonzero(np.abs(d[i] - 0.5) < 1e-12)[0]
        if len(near) == 6:
            for r, p in enumerate(sim_a.params):
                assert list(e_idx[r, i, :p.N_u]) == sorted(near)[:p.N_u]
