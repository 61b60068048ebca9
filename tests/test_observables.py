"""Per-snapshot observables (Ito & Uchida; docs/model.md §6) against
naive loop implementations and states with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, HealthCheck
from hypothesis import strategies as st

from taichi_school import observables as ob

BOX = np.array([40.0, 40.0, 50.0])


# --------------------------------------------------------------------------- naive references
def naive_minimum_image(d, L):
    d = np.array(d, dtype=float)
    for a in range(3):
        while d[a] > L[a] / 2:
            d[a] -= L[a]
        while d[a] < -L[a] / 2:
            d[a] += L[a]
    return d


def naive_polar(v):
    total = np.zeros(3)
    for vi in v:
        s = math.sqrt(sum(x * x for x in vi))
        if s > 0:
            total += vi / s
    return total / len(v)


def naive_rotational(c, v):
    total = np.zeros(3)
    for ci, vi in zip(c, v):
        nc, nv = np.linalg.norm(ci), np.linalg.norm(vi)
        if nc > 0 and nv > 0:
            total += np.cross(ci, vi) / (nc * nv)
    return total / len(c)


def naive_outer_radius(c, M):
    m = M / np.linalg.norm(M)
    return max(np.linalg.norm(ci - np.dot(ci, m) * m) for ci in c)


def naive_inertia(c):
    inertia = np.zeros((3, 3))
    for ci in c:
        for mu in range(3):
            for nu in range(3):
                inertia[mu, nu] += (mu == nu) * np.dot(ci, ci) - ci[mu] * ci[nu]
    values, vectors = np.linalg.eig(inertia)
    order = np.argsort(values)[::-1]
    axes = vectors[:, order].T
    sizes = np.array([max(abs(np.dot(ci, u)) for ci in c) for u in axes])
    return values[order], sizes, axes


def naive_clusters(x, L, d):
    n = len(x)
    label = [-1] * n
    k = 0
    for i in range(n):
        if label[i] >= 0:
            continue
        label[i] = k
        stack = [i]
        while stack:
            j = stack.pop()
            delta = x - x[j]
            delta -= L * np.round(delta / L)
            for m in np.flatnonzero(np.einsum("ni,ni->n", delta, delta) <= d * d):
                if label[m] < 0:
                    label[m] = k
                    stack.append(m)
        k += 1
    sizes = np.bincount(label)
    return k, sizes.max() / n, np.array(label)


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def ball(rng, n, radius, centre):
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return centre + u * radius * rng.random((n, 1)) ** (1 / 3)


# --------------------------------------------------------------------------- known answers
def test_aligned_school_has_unit_polar_order():
    rng = np.random.default_rng(1)
    v = np.zeros((500, 3))
    v[:, 1] = rng.uniform(0.2, 3.0, 500)  # any speeds, one heading
    P = ob.polar_order(v)
    np.testing.assert_allclose(P, [0, 1, 0], atol=1e-14)
    out = ob.observe(rng.random((500, 3)) * BOX, v, BOX, 5.0)
    assert out["P_abs"] == pytest.approx(1.0, abs=1e-14)


def ring(n, radius, centre, sense=+1.0, speed=1.0):
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rel = radius * np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=1)
    vel = sense * speed * np.stack([-np.sin(phi), np.cos(phi), np.zeros(n)], axis=1)
    return rel + centre, vel


@pytest.mark.parametrize("sense, theta", [(+1.0, -0.5), (-1.0, +0.5)])
def test_rigid_ring_rotating_about_z(sense, theta):
    # Counter-clockwise seen from +z (sense +1) has c x v along +e_z, so
    # theta_z = arccos(+1) = 0 and Theta_z = 0/pi - 1/2 = -1/2 by docs/model.md §6.6's
    # formula; clockwise gives +1/2. The ring straddles the x and y faces.
    x, v = ring(400, 6.0, centre=np.array([39.0, 0.5, 20.0]), sense=sense)
    x = np.mod(x, BOX)
    out = ob.observe(x, v, BOX, 2.0)
    np.testing.assert_allclose(out["M"], [0, 0, sense], atol=1e-12)
    assert out["M_abs"] == pytest.approx(1.0, abs=1e-12)
    assert out["Theta_z"] == pytest.approx(theta, abs=1e-12)
    assert out["P_abs"] == pytest.approx(0.0, abs=1e-12)
    assert out["R_o"] == pytest.approx(6.0, rel=1e-12)
    np.testing.assert_allclose(out["centre_of_mass"], [39.0, 0.5, 20.0], atol=1e-10)
    assert out["n_clusters"] == 1 and out["largest_cluster_fraction"] == 1.0
    # a ring is a flat torus: S_3 (smallest inertia, in-plane axis) is its outer radius
    assert out["S"][2] == pytest.approx(6.0, rel=1e-3)
    assert abs(out["axes"][0][2]) == pytest.approx(1.0)  # largest inertia about the ring's axis


@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 0, 1), (1, 2, -2)])
def test_rod_has_S3_equal_to_half_length(direction):
    u = np.array(direction, float) / np.linalg.norm(direction)
    s = np.linspace(-7.5, 7.5, 301)
    x = np.mod(np.array([39.5, 20.0, 49.0]) + s[:, None] * u, BOX)  # straddles faces
    c = ob.relative_positions(x, BOX)
    np.testing.assert_allclose(c, s[:, None] * u, atol=1e-10)
    sizes, axes = ob.inertia_sizes(c)
    assert sizes[2] == pytest.approx(7.5, rel=1e-12)
    np.testing.assert_allclose(sizes[:2], 0, atol=1e-9)
    assert abs(np.dot(axes[2], u)) == pytest.approx(1.0, abs=1e-12)
    # sign convention: each axis' largest-magnitude component is positive
    assert np.all(axes[np.arange(3), np.abs(axes).argmax(axis=1)] > 0)
    np.testing.assert_allclose(axes @ axes.T, np.eye(3), atol=1e-12)


def test_centre_of_a_cluster_straddling_the_boundary():
    rng = np.random.default_rng(2)
    true_centre = np.array([0.3, 39.6, 0.1])
    blob = rng.normal(scale=2.0, size=(800, 3))
    blob -= blob.mean(axis=0)  # its centre is exactly true_centre
    wrapped = np.mod(true_centre + blob, BOX)
    assert (wrapped[:, 0] > 30).any() and (wrapped[:, 0] < 10).any()
    centre = ob.periodic_centre_of_mass(wrapped, BOX)
    # wrapped input -> centre wrapped into [0, L)
    np.testing.assert_allclose(centre, np.mod(true_centre, BOX), atol=1e-10)
    assert np.all((centre >= 0) & (centre < BOX))
    c = ob.relative_positions(wrapped, BOX)
    np.testing.assert_allclose(c, blob, atol=1e-10)
    # naive check of the defining property: sum_i mi(r_i - r_G) = 0
    total = sum(naive_minimum_image(xi - centre, BOX) for xi in wrapped)
    np.testing.assert_allclose(total / len(wrapped), 0, atol=1e-10)


def test_centre_of_a_lopsided_wrapped_cluster_is_wrapped_into_the_box():
    # min-image offsets from x = 39.8: +0.7 (three agents at 0.5) and -2.1 (one at 37.7), mean 0;
    # the plain mean of the wrapped x is 9.8, nearer the image -0.2 than 39.8
    x = np.array([[0.5, 5.0, 5.0]] * 3 + [[37.7, 5.0, 5.0]])
    centre = ob.periodic_centre_of_mass(x, BOX)
    np.testing.assert_allclose(centre, [39.8, 5.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(ob.relative_positions(x, BOX)[:, 0], [0.7, 0.7, 0.7, -2.1], atol=1e-12)


def test_centre_of_unwrapped_positions_stays_in_their_frame():
    rng = np.random.default_rng(3)
    blob = rng.normal(scale=2.0, size=(300, 3))
    unwrapped = blob + np.array([-95.0, 123.0, 260.0])  # several boxes away, continuous
    centre = ob.periodic_centre_of_mass(unwrapped, BOX)
    np.testing.assert_allclose(centre, unwrapped.mean(axis=0), atol=1e-10)
    # wrapping the same positions only moves r_G by box vectors
    centre_wrapped = ob.periodic_centre_of_mass(np.mod(unwrapped, BOX), BOX)
    shift = (centre - centre_wrapped) / BOX
    np.testing.assert_allclose(shift, np.round(shift), atol=1e-10)
    np.testing.assert_allclose(ob.relative_positions(unwrapped, BOX), blob - blob.mean(axis=0), atol=1e-10)


def test_batched_shapes_and_consistency_with_single_replicas():
    rng = np.random.default_rng(4)
    x = np.stack([np.mod(ball(rng, 200, 6.0, rng.random(3) * BOX), BOX) for _ in range(3)])
    v = rng.normal(size=x.shape)
    lam = (rng.random((3, 200)) < 0.3) * 5.0
    counts = rng.integers(0, 4, size=(3, 200))
    batch = ob.observe(x, v, BOX, 5.0, attraction=lam, neighbour_counts=counts)
    shapes = {"P": (3, 3), "P_abs": (3,), "M": (3, 3), "M_abs": (3,), "R_o": (3,), "S": (3, 3),
              "axes": (3, 3, 3), "Theta_z": (3,), "centre_of_mass": (3, 3), "n_clusters": (3,),
              "largest_cluster_fraction": (3,), "attraction_on_fraction": (3,), "mean_neighbour_count": (3,)}
    assert {k: batch[k].shape for k in batch} == shapes
    assert set(batch) <= set(ob.OBSERVABLE_METADATA)
    for meta in ob.OBSERVABLE_METADATA.values():
        assert meta["units"] and meta["formula"]
    for r in range(3):
        single = ob.observe(x[r], v[r], BOX, 5.0, attraction=lam[r], neighbour_counts=counts[r])
        for key, value in single.items():
            assert value.shape == shapes[key][1:]
            np.testing.assert_allclose(value, batch[key][r], atol=1e-12, err_msg=key)
        assert single["attraction_on_fraction"] == pytest.approx(np.mean(lam[r] > 0))
        assert single["mean_neighbour_count"] == pytest.approx(counts[r].mean())


def test_against_naive_loops():
    rng = np.random.default_rng(5)
    x = np.mod(ball(rng, 150, 5.0, np.array([1.0, 38.0, 25.0])), BOX)
    v = rng.normal(size=x.shape)
    v[::7] *= 0.0  # zero velocities contribute nothing
    c = ob.relative_positions(x, BOX)
    np.testing.assert_allclose(ob.polar_order(v), naive_polar(v), atol=1e-13)
    M = ob.rotational_order(c, v)
    np.testing.assert_allclose(M, naive_rotational(c, v), atol=1e-13)
    assert ob.outer_radius(c, M) == pytest.approx(naive_outer_radius(c, M), rel=1e-12)
    _, sizes_ref, axes_ref = naive_inertia(c)
    sizes, axes = ob.inertia_sizes(c)
    np.testing.assert_allclose(sizes, sizes_ref, rtol=1e-10)
    np.testing.assert_allclose(np.abs(np.einsum("ai,ai->a", axes, axes_ref)), 1.0, atol=1e-10)
    assert ob.vortex_axis_angle(M) == pytest.approx(
        math.acos(M[2] / np.linalg.norm(M)) / math.pi - 0.5, abs=1e-14)


def test_zero_velocities_and_agents_at_the_centre_give_no_nan():
    x = np.array([[1.0, 1.0, 1.0], [3.0, 1.0, 1.0], [2.0, 1.0, 1.0]])  # agent 2 sits at r_G
    v = np.zeros_like(x)
    with np.errstate(all="raise"):
        out = ob.observe(x, v, BOX, 5.0, attraction=np.zeros(3), neighbour_counts=np.zeros(3))
    for key, value in out.items():
        assert np.all(np.isfinite(value)), key
    np.testing.assert_array_equal(out["P"], 0)
    np.testing.assert_array_equal(out["M"], 0)
    assert out["Theta_z"] == -0.5  # |M| = 0: axis taken as e_z
    assert out["R_o"] == pytest.approx(1.0)  # perpendicular to e_z
    assert ob.THETA_0 == pytest.approx(0.5 - 1 / math.pi)


# --------------------------------------------------------------------------- clusters
def test_two_separated_groups_are_two_clusters():
    rng = np.random.default_rng(6)
    a = ball(rng, 300, 3.0, np.array([10.0, 10.0, 10.0]))
    b = ball(rng, 100, 3.0, np.array([30.0, 30.0, 35.0]))
    n, frac = ob.clusters(np.concatenate([a, b]), BOX, 5.0)
    assert n == 2 and frac == pytest.approx(0.75)
    labels = ob.cluster_labels(np.concatenate([a, b]), BOX, 5.0)
    assert np.all(labels[:300] == 0) and np.all(labels[300:] == 1)


def test_a_group_straddling_the_boundary_is_one_cluster():
    rng = np.random.default_rng(7)
    a = np.mod(ball(rng, 300, 3.0, np.array([0.0, 39.5, 49.8])), BOX)  # split over a corner
    b = ball(rng, 200, 3.0, np.array([20.0, 20.0, 25.0]))
    n, frac = ob.clusters(np.concatenate([a, b]), BOX, 2.0)
    assert n == 2 and frac == pytest.approx(0.6)
    # and the same group alone, which without minimum image would fall into up to 8 parts
    assert ob.clusters(a, BOX, 2.0) == (1, 1.0)


def test_clusters_on_a_dense_school_and_a_gas_match_brute_force():
    rng = np.random.default_rng(8)
    school = np.mod(ball(rng, 600, 6.0, np.array([39.0, 1.0, 25.0])), BOX)
    gas = rng.random((600, 3)) * BOX
    x = np.stack([school, gas])
    n, frac = ob.clusters(x, BOX, 5.0)
    for r in range(2):
        k, f, _ = naive_clusters(x[r], BOX, 5.0)
        assert (n[r], frac[r]) == (k, pytest.approx(f))
    k, f, _ = naive_clusters(gas, BOX, 2.5)
    assert ob.clusters(gas, BOX, 2.5) == (k, pytest.approx(f))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 120), d=st.floats(0.3, 9.0),
       box=st.tuples(st.floats(2.0, 30.0), st.floats(2.0, 30.0), st.floats(2.0, 30.0)),
       clumped=st.booleans())
def test_clusters_match_brute_force(seed, n, d, box, clumped):
    rng = np.random.default_rng(seed)
    L = np.array(box)
    if clumped:  # a few tight groups, some near faces, coordinates unwrapped
        centres = rng.random((4, 3)) * L
        x = centres[rng.integers(0, 4, n)] + rng.normal(scale=0.4 * d, size=(n, 3)) + L * rng.integers(-2, 3, (n, 3))
    else:
        x = rng.random((n, 3)) * L
    got = ob.clusters(x, L, d)
    labels = ob.cluster_labels(x, L, d)
    k, frac, ref_labels = naive_clusters(x, L, d)
    assert got[0] == k
    assert got[1] == pytest.approx(frac)
    # same partition
    pairs = {(int(a), int(b)) for a, b in zip(labels, ref_labels)}
    assert len(pairs) == k
    assert np.bincount(labels).max() / n == pytest.approx(frac)


def test_clusters_reject_bad_link_distance():
    with pytest.raises(ValueError):
        ob.clusters(np.zeros((3, 3)), BOX, 0.0)


# --------------------------------------------------------------------------- symmetries
compact_cluster = st.integers(0, 2**32 - 1)


@settings(max_examples=40, deadline=None)
@given(seed=compact_cluster,
       shift=st.tuples(*[st.floats(-200.0, 200.0, allow_nan=False)] * 3),
       images=st.tuples(*[st.integers(-3, 3)] * 3))
def test_translations_leave_order_and_sizes_unchanged(seed, shift, images):
    rng = np.random.default_rng(seed)
    x = ball(rng, 80, 8.0, rng.random(3) * BOX)
    v = rng.normal(size=x.shape)
    base = ob.observe(x, v, BOX, 5.0)
    for moved in (x + np.array(shift), x + np.array(images) * BOX, np.mod(x + np.array(shift), BOX)):
        out = ob.observe(moved, v, BOX, 5.0)
        for key in ("P", "M", "R_o", "S", "Theta_z", "n_clusters", "largest_cluster_fraction"):
            np.testing.assert_allclose(out[key], base[key], atol=1e-9, err_msg=key)
    # the centre moves with the cluster (up to box vectors)
    moved_centre = ob.periodic_centre_of_mass(x + np.array(shift), BOX)
    delta = (moved_centre - base["centre_of_mass"] - np.array(shift)) / BOX
    np.testing.assert_allclose(delta, np.round(delta), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=compact_cluster)
def test_rotating_the_system_rotates_P_and_M(seed):
    rng = np.random.default_rng(seed)
    Q = random_rotation(rng)
    big = np.array([1000.0, 1000.0, 1000.0])  # no periodic image within reach
    x = ball(rng, 80, 8.0, big / 2)
    v = rng.normal(size=x.shape) + rng.normal(size=3)
    base = ob.observe(x, v, big, 5.0)
    rot = ob.observe((x - big / 2) @ Q.T + big / 2, v @ Q.T, big, 5.0)
    np.testing.assert_allclose(rot["P"], Q @ base["P"], atol=1e-12)
    np.testing.assert_allclose(rot["M"], Q @ base["M"], atol=1e-12)
    for key in ("P_abs", "M_abs", "R_o", "S"):
        np.testing.assert_allclose(rot[key], base[key], rtol=1e-9, err_msg=key)


def test_observe_follows_the_table():
    """observe() returns one entry per OBSERVABLES row, in its order (optional inputs only
    when given), and OBSERVABLE_METADATA is the table's units and formulas."""
    rng = np.random.default_rng(8)
    x = np.mod(ball(rng, 60, 3.0, BOX / 2), BOX)
    v = rng.normal(size=x.shape)
    names = [o.name for o in ob.OBSERVABLES]
    full = ob.observe(x, v, BOX, 5.0, attraction=np.ones(60), neighbour_counts=np.zeros(60))
    assert list(full) == names
    assert list(ob.observe(x, v, BOX, 5.0)) == [o.name for o in ob.OBSERVABLES if o.needs is None]
    assert list(ob.observe(x, v, BOX, 5.0, neighbour_counts=np.zeros(60)))[-1] == "mean_neighbour_count"
    assert ob.OBSERVABLE_METADATA == {o.name: {"units": o.units, "formula": o.formula} for o in ob.OBSERVABLES}
    for o in ob.OBSERVABLES:
        assert np.ndim(full[o.name]) == len(o.dims), o.name
        assert o.dataset_dims.startswith("t, replica")
    with pytest.raises(ValueError):
        ob.WindowMean("x", "y", of="square")


def test_clusters_link_across_a_split_of_the_far_stencil():
    """A link whose cell offset k and -k fell into different shells of the far stencil was
    missed (hypothesis found it: two clusters reported for one)."""
    rng = np.random.default_rng(370)
    L, d = np.array([18.0, 8.0, 9.0]), 5.25
    centres = rng.random((4, 3)) * L
    x = centres[rng.integers(0, 4, 6)] + rng.normal(scale=0.4 * d, size=(6, 3)) + L * rng.integers(-2, 3, (6, 3))
    k, frac, _ = naive_clusters(x, L, d)
    assert k == 1
    assert ob.clusters(x, L, d) == (1, 1.0)
    assert np.all(ob.cluster_labels(x, L, d) == 0)
