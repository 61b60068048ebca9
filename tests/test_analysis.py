"""Analysis library (taichi_school.analysis) on synthetic data with known answers."""
from __future__ import annotations

import io
import math

import numpy as np
import pytest

from taichi_school import analysis as an
from taichi_school import observables as ob
from taichi_school.analysis.averages import wilson_interval
from taichi_school.analysis.msd import MIN_FIT_POINTS


# --------------------------------------------------------------------------- averages, p_m
def test_window_mean_on_a_hand_made_table():
    t = np.array([2400.0, 2500.0, 2600.0, 2700.0, 2800.0, 2900.0, 3000.0, 3100.0])
    series = np.array([[100.0, 0.0], [1.0, 2.0], [2.0, 2.0], [3.0, 2.0], [4.0, 2.0], [5.0, 2.0], [6.0, 2.0],
                       [-50.0, 9.0]])
    mean, std = an.window_mean(t, series)  # default window [2500, 3000], inclusive
    np.testing.assert_allclose(mean, [3.5, 2.0])
    np.testing.assert_allclose(std, [np.std([1, 2, 3, 4, 5, 6]), 0.0])
    mean, _ = an.window_mean(t, series[:, 0], window=(2650, 2850))
    assert mean == pytest.approx(3.5)
    mean, _ = an.window_mean(t, series.T, window=None, axis=1)
    assert mean[1] == pytest.approx(21 / 8)
    with pytest.raises(ValueError):
        an.window_mean(t, series, window=(0, 10))


def test_ensemble_mean_ignores_nan():
    values = np.array([[1.0, 2.0], [3.0, np.nan], [5.0, 4.0]])
    mean, std, count = an.ensemble_mean(values)
    np.testing.assert_allclose(mean, [3.0, 3.0])
    np.testing.assert_allclose(std, [2.0, math.sqrt(2.0)])
    np.testing.assert_array_equal(count, [3, 2])
    mean, std, count = an.ensemble_mean(np.array([7.0]))
    assert mean == 7.0 and np.isnan(std) and count == 1


def test_rotating_fraction_on_a_hand_made_table():
    mean_M = np.array([0.6, 0.1, 0.7, 0.5, 0.2, 0.3])
    mean_P = np.array([0.2, 0.9, 0.1, 0.4, 0.8, 0.3])
    rotating = an.is_rotating(mean_M, mean_P)
    np.testing.assert_array_equal(rotating, [True, False, True, True, False, False])  # equal is not rotating
    n_clusters = np.array([[1, 1, 1, 1, 1, 1],
                           [1, 1, 2, 1, 1, 1],
                           [1, 1, 1, 1, 3, 1]])  # (T, samples)
    single = an.kept_single_cluster(n_clusters)
    np.testing.assert_array_equal(single, [True, True, False, True, False, True])
    out = an.rotating_fraction(rotating, single)
    assert out["p_m"] == pytest.approx(2 / 4)
    assert out["p_m_err"] == pytest.approx(math.sqrt(0.25 / 4))
    assert (out["n_used"], out["n_excluded"], out["n_rotating"]) == (4, 2, 2)
    assert out["excluded"] == [2, 4]
    assert sum(out["reasons"].values()) == 2
    # only later times count with `since`
    later = an.kept_single_cluster(n_clusters, t=np.array([0.0, 1.0, 2.0]), since=1.5)
    np.testing.assert_array_equal(later, [True, True, True, True, False, True])
    none = an.rotating_fraction([True], [False])
    assert np.isnan(none["p_m"]) and none["n_used"] == 0
    assert np.isnan(none["p_m_low"]) and np.isnan(none["p_m_high"])
    assert (out["p_m_low"], out["p_m_high"]) == wilson_interval(2, 4)


def test_wilson_interval_by_hand_and_against_scipy():
    # k = 1 of n = 2, z = 1.959963984540054: p = 1/2, z^2 = 3.841458820694124,
    # centre = (1/2 + z^2/4) / (1 + z^2/2) = 1/2, half = z/(1 + z^2/2) sqrt(1/8 + z^2/16)
    z = 1.959963984540054
    half = z / (1 + z * z / 2) * math.sqrt(1 / 8 + z * z / 16)
    low, high = wilson_interval(1, 2)
    assert low == pytest.approx(0.5 - half, rel=1e-14) and high == pytest.approx(0.5 + half, rel=1e-14)
    assert low == pytest.approx(0.0945312057342307, rel=1e-12)
    # k = 0 of n = 1 (the "0+-0" of a single sample): [0, z^2/(1 + z^2)] = [0, 0.7934...]
    assert wilson_interval(0, 1) == (0.0, pytest.approx(z * z / (1 + z * z), rel=1e-14))
    assert wilson_interval(1, 1) == (pytest.approx(1 / (1 + z * z), rel=1e-14), 1.0)
    stats = pytest.importorskip("scipy.stats")
    for k, n in [(0, 1), (1, 1), (1, 2), (3, 10), (7, 10), (0, 50), (50, 50), (17, 100), (99, 100)]:
        ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(ci.low, rel=1e-12, abs=1e-15), (k, n)
        assert hi == pytest.approx(ci.high, rel=1e-12, abs=1e-15), (k, n)
        assert 0 <= lo <= k / n <= hi <= 1 and hi > lo
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


# --------------------------------------------------------------------------- MSD
def brownian(rng, T, N, D, dt, R=None):
    shape = (T, N) if R is None else (T, R, N)
    steps = rng.normal(scale=math.sqrt(2 * D * dt), size=shape)
    steps[0] = rng.normal(size=shape[1:])  # arbitrary start
    return np.cumsum(steps, axis=0)


def naive_msd(x, lag, origins):
    total, n = 0.0, 0
    for t0 in origins:
        if t0 + lag < len(x):
            total += np.mean((x[t0 + lag] - x[t0]) ** 2)
            n += 1
    return total / n


def test_direct_msd_against_naive_loop():
    rng = np.random.default_rng(10)
    x = brownian(rng, 200, 30, 0.5, 0.1)
    lags = np.array([0, 1, 7, 50, 199, 250])
    origins = np.arange(0, 200, 10)
    got = an.direct_msd(x, lags, origins)
    for k, lag in enumerate(lags[:-1]):
        assert got[k] == pytest.approx(naive_msd(x, lag, origins), rel=1e-12, abs=1e-15)
    assert np.isnan(got[-1])  # no origin with t0 + lag inside
    batched = an.direct_msd(np.stack([x, 2 * x], axis=1), lags[:-1], origins)
    np.testing.assert_allclose(batched[1], 4 * got[:-1], rtol=1e-12)


def test_brownian_walkers_give_gamma_one_and_their_D():
    rng = np.random.default_rng(11)
    D, dt = 0.3, 0.1
    x = brownian(rng, 1000, 800, D, dt)  # t up to 100 tau0
    lags_t = np.arange(5.0, 50.1, 2.5)
    msd = an.direct_msd(x, np.round(lags_t / dt).astype(int), np.arange(0, 500, 10))
    fit = an.fit_power_law(lags_t, msd)
    assert fit.gamma == pytest.approx(1.0, abs=0.04)
    assert fit.D == pytest.approx(D, rel=0.06)
    assert fit.n_points == lags_t.size and fit.gamma_err > 0 and fit.D_err > 0


def test_ballistic_walkers_give_gamma_two():
    rng = np.random.default_rng(12)
    dt, v = 0.5, rng.normal(size=300)
    x = np.arange(400)[:, None] * dt * v + rng.normal(size=300)
    lags = np.arange(10, 101, 5)
    fit = an.fit_power_law(lags * dt, an.direct_msd(x, lags, np.arange(0, 200, 10)))
    assert fit.gamma == pytest.approx(2.0, abs=1e-10)
    assert fit.D == pytest.approx(np.mean(v**2) / 2, rel=1e-10)
    # online correlator: block averages of linear motion are exact
    corr = an.MultipleTauCorrelator(dt, 300)
    for row in x:
        corr.add(row)
    np.testing.assert_allclose(corr.msd(), np.mean(v**2) * corr.lags() ** 2, rtol=1e-9)
    fit = an.fit_power_law(corr.lags(), corr.msd())
    assert fit.gamma == pytest.approx(2.0, abs=1e-9)


def test_fit_power_law_vectorised_and_degenerate():
    lags = np.array([1.0, 5.0, 10.0, 20.0, 50.0, 100.0])
    msd = np.stack([2 * 0.7 * lags**1.3, 2 * 2.0 * lags**0.5])
    fit = an.fit_power_law(lags, msd)
    np.testing.assert_allclose(fit.gamma, [1.3, 0.5], rtol=1e-12)
    np.testing.assert_allclose(fit.D, [0.7, 2.0], rtol=1e-12)
    np.testing.assert_allclose(fit.gamma_err, 0, atol=1e-10)
    # two points always lie on a line: the fit is refused (NaN everywhere), with its count
    two = an.fit_power_law(lags, msd, fit_range=(5, 10))
    np.testing.assert_array_equal(two.n_points, [2, 2])
    for value in (two.D, two.gamma, two.D_err, two.gamma_err):
        assert np.all(np.isnan(value))
    three = an.fit_power_law(lags, msd[0], fit_range=(5, 20))
    assert three.n_points == 3 == MIN_FIT_POINTS
    assert three.gamma == pytest.approx(1.3, rel=1e-12) and three.D == pytest.approx(0.7, rel=1e-12)
    assert three.gamma_err == pytest.approx(0, abs=1e-10)
    noisy = msd[0] * np.array([1.0, 1.1, 0.9, 1.05, 1.0, 1.0])  # one point off the line
    fit3 = an.fit_power_law(lags, noisy, fit_range=(5, 20))
    x, y = np.log(lags[1:4]), np.log(noisy[1:4])
    slope, intercept = np.polyfit(x, y, 1)
    resid = y - (slope * x + intercept)
    sxx = ((x - x.mean()) ** 2).sum()
    assert fit3.gamma == pytest.approx(slope, rel=1e-12)
    assert fit3.D == pytest.approx(math.exp(intercept) / 2, rel=1e-12)
    assert fit3.gamma_err == pytest.approx(math.sqrt((resid ** 2).sum() / 1 / sxx), rel=1e-10)


def test_multiple_tau_equals_direct_msd_within_its_documented_error():
    rng = np.random.default_rng(13)
    D, dt, T, N = 0.5, 0.01, 4096, 500
    x = brownian(rng, T, N, D, dt)
    corr = an.MultipleTauCorrelator(dt, N, n_per_level=16)
    for row in x:
        corr.add(row)
    lags = corr.lags()
    steps = np.round(lags / dt).astype(int)
    keep = steps <= T // 8  # enough origins for both estimators
    direct = an.direct_msd(x, steps[keep], None)
    online = corr.msd()[keep]
    level0 = corr.block_widths()[keep] == 1
    # level 0 is exact
    np.testing.assert_allclose(online[level0], direct[level0], rtol=1e-12)
    ratio = online / direct
    bias = corr.diffusive_relative_bias()[keep]
    bound = 1.0 / (3 * (16 // 2))  # documented: at most 1/(3 p/m)
    assert np.all(np.abs(bias) <= bound + 1e-15)
    assert np.all(np.abs(ratio - 1) <= bound + 0.003)
    # and the bias follows the documented diffusive formula
    np.testing.assert_allclose(ratio[~level0], 1 + bias[~level0], atol=0.003)
    assert np.mean(ratio[~level0] - 1 - bias[~level0]) == pytest.approx(0, abs=0.001)
    assert bias.min() < -0.03  # the bias is real and resolved, not hidden in the tolerance
    # lags: log-spaced from dt to beyond T dt / 8, strictly increasing
    assert lags[0] == pytest.approx(dt) and np.all(np.diff(lags) > 0)


def test_multiple_tau_batches_levels_and_checkpoints():
    rng = np.random.default_rng(14)
    x = brownian(rng, 700, 40, 0.2, 0.1, R=3)  # (T, R, N)
    whole = an.MultipleTauCorrelator(0.1, 40, n_per_level=8, levels=4)
    for row in x:
        whole.add(row)
    assert whole.msd().shape == (3, whole.lags().size)
    assert whole.lags()[-1] == pytest.approx(7 * 2**3 * 0.1)  # largest lag (p-1) m^(levels-1) dt
    for r in range(3):
        single = an.MultipleTauCorrelator(0.1, 40, n_per_level=8, levels=4)
        for row in x[:, r]:
            single.add(row)
        np.testing.assert_allclose(single.msd(), whole.msd()[r], rtol=1e-13)
    first = an.MultipleTauCorrelator(0.1, 40, n_per_level=8, levels=4)
    for row in x[:333]:
        first.add(row)
    buffer = io.BytesIO()
    np.savez(buffer, **first.state_dict())
    buffer.seek(0)
    resumed = an.MultipleTauCorrelator.from_state_dict(dict(np.load(buffer)))
    for row in x[333:]:
        resumed.add(row)
    np.testing.assert_array_equal(resumed.msd(), whole.msd())
    np.testing.assert_array_equal(resumed.counts(), whole.counts())
    assert resumed.n_samples == 700
    with pytest.raises(ValueError):
        resumed.add(np.zeros(40))


# --------------------------------------------------------------------------- vortex axis
def test_uniformly_wandering_axis_gives_theta_0():
    rng = np.random.default_rng(15)
    axis = rng.normal(size=(64, 3))  # start from the stationary (uniform) distribution
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    theta = []
    for _ in range(3000):  # rotational random walk on the sphere
        axis += rng.normal(scale=0.3, size=axis.shape)
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        theta.append(ob.vortex_axis_angle(0.4 * axis))  # any |M|
    theta = np.array(theta)  # (T, 64)
    t = np.arange(theta.shape[0], dtype=float)
    mean, _ = an.mean_abs_theta(t, theta)
    run_mean, run_std, n = an.ensemble_mean(mean)
    assert run_mean == pytest.approx(an.THETA_0, abs=0.01)
    assert an.THETA_0 == pytest.approx(0.5 - 1 / math.pi)
    vertical, _ = an.mean_abs_theta(t, np.full_like(t, -0.5), window=(10, 20))
    assert vertical == pytest.approx(0.5)


# --------------------------------------------------------------------------- density map
def test_density_map_of_a_uniform_slab_school():
    rng = np.random.default_rng(16)
    acc = an.DensityMapAccumulator(x_range=(-6, 6), z_range=(-3, 5), bins=(24, 16), r_e=1.0)
    n, snapshots = 20000, 5
    for _ in range(snapshots):
        heading = rng.uniform(0, 2 * np.pi)
        e_x = np.array([np.cos(heading), np.sin(heading), 0.0])
        e_y = np.cross([0.0, 0.0, 1.0], e_x)
        frame = np.stack([rng.uniform(-4, 4, n), rng.uniform(-2, 2, n), rng.uniform(-1, 3, n)], axis=1)
        c = frame[:, :1] * e_x + frame[:, 1:2] * e_y + frame[:, 2:] * np.array([0, 0, 1.0])
        P = 0.8 * e_x + np.array([0, 0, 0.5])  # vertical part of P is ignored
        acc.add(c, P)
    acc.add(np.zeros((n, 3)), np.array([0.0, 0.0, 1.0]))  # no horizontal P: skipped
    assert (acc.n_snapshots, acc.n_skipped) == (snapshots, 1)
    f = acc.result()
    assert f.shape == (24, 16)
    assert f.sum() * acc.cell_area == pytest.approx(1.0)
    xc = 0.5 * (acc.x_edges[1:] + acc.x_edges[:-1])
    zc = 0.5 * (acc.z_edges[1:] + acc.z_edges[:-1])
    inside = (np.abs(xc)[:, None] < 4) & (zc[None, :] > -1) & (zc[None, :] < 3)
    assert np.all(f[~inside] == 0)
    expected = 1 / (8 * 4)  # uniform on x_P in [-4, 4], z in [-1, 3]
    selected_per_cell = n * snapshots / 4 * (acc.cell_area / 32)  # a quarter of the agents are in the slab
    assert np.allclose(f[inside], expected, rtol=5 / math.sqrt(selected_per_cell))
    density = acc.result("number_density")
    assert np.allclose(density[inside], n / (8 * 4 * 4), rtol=5 / math.sqrt(selected_per_cell))
    assert acc.n_selected == pytest.approx(n * snapshots / 4, rel=0.03)


def test_density_map_frame_and_batches():
    acc = an.DensityMapAccumulator((-3, 3), (-3, 3), bins=6)
    P = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # replica 0 heads +y, replica 1 heads -x
    c = np.array([[[0.0, 2.5, 1.5], [0.4, 0.0, 0.0], [1.0, 2.0, 0.0]],
                  [[-2.5, 0.0, -1.5], [0.0, 0.6, 0.0], [0.0, 0.0, 3.0]]])
    acc.add(c, P)
    counts = acc.counts
    assert counts.shape == (2, 6, 6)
    # replica 0: x_P = c_y, y_P = -c_x; agent 0 at (2.5, 1.5) -> bins (5, 4); agent 1 in slab at (0, 0);
    # agent 2 has |y_P| = 1 -> out of the slab
    assert counts[0, 5, 4] == 1 and counts[0, 3, 3] == 1 and counts[0].sum() == 2
    # replica 1: x_P = -c_x -> agent 0 at (2.5, -1.5); agent 1 |y_P| = 0.6 out; agent 2 at z = 3 (last edge) in
    assert counts[1, 5, 1] == 1 and counts[1, 3, 5] == 1 and counts[1].sum() == 2
    restored = an.DensityMapAccumulator.from_state_dict(acc.state_dict())
    np.testing.assert_array_equal(restored.result(), acc.result())
    with pytest.raises(ValueError):
        acc.add(c[0], P[0])


# --------------------------------------------------------------------------- rotating cylinder
def mean_rho_over_c(b, nodes=400):
    """<rho/|c|> over a uniform cylinder of radius 1, height 2b, by Gauss-Legendre quadrature."""
    s, w = np.polynomial.legendre.leggauss(nodes)
    rho = 0.5 * (s + 1)  # [0, 1]
    z = 0.5 * b * (s + 1)  # [0, b] (symmetric in z)
    R, Z = np.meshgrid(rho, z, indexing="ij")
    W = np.outer(w * 0.5, w * 0.5 * b)
    integrand = R * R / np.sqrt(R * R + Z * Z)  # rho dA weight = 2 rho / a^2 per unit area; times rho/|c|
    return 2 * np.sum(W * integrand) / b


def test_psi_matches_quadrature_and_its_limits():
    for b in (0.05, 0.3, 1.0, 3.0, 10.0):
        assert an.psi(b) == pytest.approx(mean_rho_over_c(b), rel=1e-6)
    assert an.psi(0.0) == 1.0
    small = np.array([1e-12, 1e-7, 1e-6, 1e-5, 1e-3])
    series = 1 + small**2 * (np.log(small) + 1 / 6 - np.log(2)) / 3
    np.testing.assert_allclose(an.psi(small), series, rtol=1e-12)
    big = np.array([1e3, 1e6])
    np.testing.assert_allclose(an.psi(big), (2 / 3 + 2 * np.arcsinh(big)) / (3 * big), rtol=1e-6)
    values = an.psi(np.logspace(-6, 6, 2001))
    assert np.all(np.diff(values) < 0) and np.all(values > 0)
    with pytest.raises(ValueError):
        an.psi(-1.0)


@pytest.mark.parametrize("b", [0.25, 1.0, 3.0])
def test_uniform_rotating_cylinder_gives_M_equal_w_psi(b):
    rng = np.random.default_rng(int(100 * b))
    n, a = 40000, 4.0
    h = 2 * a * b
    rho = a * np.sqrt(rng.random(n))
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-h / 2, h / 2, n)
    e_r = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=1)
    e_phi = np.stack([-np.sin(phi), np.cos(phi), np.zeros(n)], axis=1)
    x = rho[:, None] * e_r + z[:, None] * np.array([0, 0, 1.0]) + np.array([20.0, 20.0, 25.0])
    v_r, v_phi = 0.4, 1.0
    v = v_r * e_r + v_phi * e_phi
    box = np.array([200.0, 200.0, 200.0])
    c = ob.relative_positions(x, box)
    M = ob.rotational_order(c, v)
    w = an.swirl_weight(v_r, v_phi)
    assert w == pytest.approx(1 / math.sqrt(1.16))
    per_agent = w * rho / np.sqrt(rho**2 + z**2)
    sigma = per_agent.std() / math.sqrt(n)
    assert M[2] == pytest.approx(w * an.psi(h / (2 * a)), abs=5 * sigma + 2e-3 * w)
    assert abs(M[0]) < 0.02 and abs(M[1]) < 0.02
    vr, vphi = an.radial_tangential_velocities(c, v, M)
    assert np.median(np.abs(vr - v_r)) < 1e-2 and np.median(np.abs(vphi - v_phi)) < 1e-2
    assert an.mean_swirl_weight(c, v, M) == pytest.approx(w, rel=1e-2)
    if b >= 1.0:  # tall enough that u_3 is the axis: h = 2 S_3, a = R_o
        sizes, _ = ob.inertia_sizes(c)
        R_o = ob.outer_radius(c, M)
        predicted = an.predicted_M(an.mean_swirl_weight(c, v, M), sizes[2], R_o)
        assert predicted == pytest.approx(np.linalg.norm(M), rel=0.02)


def test_swirl_weight_edge_cases():
    np.testing.assert_array_equal(an.swirl_weight([0.0, 1.0, 0.0], [0.0, 0.0, -2.0]), [0.0, 0.0, 1.0])
    c = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # first agent on the axis
    v = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    vr, vphi = an.radial_tangential_velocities(c, v, np.zeros(3))  # M = 0 -> e_z
    np.testing.assert_array_equal(vr, [0.0, 0.0])
    np.testing.assert_array_equal(vphi, [0.0, -1.0])  # clockwise
