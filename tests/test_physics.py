"""Physics of the integrated model: relaxation, gravity, RK4 order, repulsion,
the attraction timer, translation invariance and a multi-step trajectory."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import reference as ref
from conftest import random_state

#: Four agents mutually farther apart than r_a = 5 in the (10, 10, 12) box
#: (minimum-image distances >= 7.07): each has empty L_i and A_i.
ISOLATED = np.array([[0, 0, 0], [5, 5, 0], [5, 0, 6], [0, 5, 6]], dtype=float) + [2.5, 2.5, 3.0]


def min_image_dist(a, b, L):
    d = a - b
    d -= L * np.round(d / L)
    return np.linalg.norm(d, axis=-1)


# ----------------------------------------------------------------- isolated agents

def test_isolated_speed_relaxes_exponentially(sim_p):
    """zeta = 0: d|v|/dt = (v0 - |v|)/tau0 along a fixed heading, so
    |v(t)| = v0 + (|v(0)| - v0) exp(-t/tau0)."""
    h = sim_p
    r = 0
    p = h.params[r]
    assert p.zeta == 0.0
    v_init = np.array([0.2, -0.1, 0.15])          # slow: speeds up
    vel = np.broadcast_to(v_init, (h.R, h.N, 3)).copy()
    vel[1] = [1.6, 0.9, 0.0]                       # replica 1: horizontal, fast, slows down
    h.sim.set_state(ISOLATED, vel)
    nsteps = int(round(2.0 / h.dt))
    h.sim.step(nsteps)
    st = h.sim.state()
    t = nsteps * h.dt
    assert st["time"] == pytest.approx(t, abs=1e-12)
    assert st["step"] == nsteps
    for rr, v0vec in ((0, v_init), (1, vel[1, 0])):
        s0 = np.linalg.norm(v0vec)
        s_exact = p.v0 + (s0 - p.v0) * np.exp(-t / p.tau0)
        # position: r(t) = r0 + e (v0 t + (s0 - v0) tau0 (1 - exp(-t/tau0)))
        x_exact = p.v0 * t + (s0 - p.v0) * p.tau0 * (1 - np.exp(-t / p.tau0))
        e = v0vec / s0
        v = st["velocities"][rr]
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), s_exact, rtol=0, atol=1e-9)
        np.testing.assert_allclose(v, np.outer(np.ones(h.N), e * s_exact), rtol=0, atol=1e-9)
        # (replica 1 has zeta = 1 but v_z = 0, so the same law holds there)
        np.testing.assert_allclose(st["positions"][rr], ISOLATED + e * x_exact, rtol=0, atol=1e-9)
    # it was alone all along
    _, cnt = h.sim.neighbour_lists()
    assert np.all(cnt == 0)


def test_isolated_vertical_velocity_decays_with_gravity(sim_p):
    """zeta = 1: (v_h, v_z) obey dv_h/dt = (v0 - s) v_h/s, dv_z/dt = (v0 - s) v_z/s - zeta v_z
    (s = sqrt(v_h^2 + v_z^2), tau0 = 1), with a fixed horizontal heading."""
    h = sim_p
    r = 1
    p = h.params[r]
    assert p.zeta > 0
    v_init = np.array([0.3, 0.4, 0.9])            # v_h = 0.5, v_z = 0.9
    h.sim.set_state(ISOLATED, np.broadcast_to(v_init, (h.N, 3)))
    nsteps = int(round(2.0 / h.dt))
    h.sim.step(nsteps)
    st = h.sim.state()

    def rhs(t, y):
        vh, vz, xh, z = y
        s = np.hypot(vh, vz)
        f = (p.v0 - s) / s / p.tau0
        return [f * vh, f * vz - p.zeta * vz / p.tau0, vh, vz]

    sol = solve_ivp(rhs, (0.0, nsteps * h.dt), [0.5, 0.9, 0.0, 0.0], method="DOP853",
                    rtol=1e-12, atol=1e-14)
    vh, vz, xh, z = sol.y[:, -1]
    eh = np.array([0.6, 0.8, 0.0])
    v = st["velocities"][r]
    np.testing.assert_allclose(v, np.outer(np.ones(h.N), eh * vh + [0, 0, vz]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(st["positions"][r], ISOLATED + eh * xh + [0, 0, z], rtol=0, atol=1e-9)
    assert abs(vz) < 0.9 * np.exp(-1.0)   # it did decay, faster than without gravity
    # replica 0 (zeta = 0) keeps its vertical share of the velocity
    v0r = st["velocities"][0, 0]
    assert v0r[2] / np.linalg.norm(v0r) == pytest.approx(0.9 / np.linalg.norm(v_init), rel=1e-12)


# ----------------------------------------------------------------- RK4 order

def _pairs_state():
    """Two pairs (N_u = 1 partners at 0.4 < r_b, g = r_b/r) 3.5 apart (each sees the
    other pair in its attraction shell)."""
    c1 = np.array([3.0, 4.0, 5.0])
    c2 = c1 + np.array([3.5, 0.0, 0.0])
    pos = np.array([c1, c1 + [0.0, 0.4, 0.0], c2, c2 + [0.0, 0.0, 0.4]])
    vel = np.array([[0.8, 0.2, 0.1], [0.7, -0.3, 0.2], [-0.6, 0.1, 0.4], [-0.5, 0.3, -0.2]])
    return pos, vel


def _engine_run(h, pos, vel, t_end):
    h.sim.set_state(pos, vel)
    n = int(round(t_end / h.dt))
    h.sim.step(n)
    st = h.sim.state()
    return st


def test_rk4_fourth_order(sim_p, sim_p2):
    """Global error at t = 0.1 falls ~16x when dt halves (0.02 -> 0.01); reference:
    solve_ivp (DOP853, rtol 1e-12) of the same ODE with Lambda fixed. Replica 0
    (N_u = 3): |L_i| = 1 < N_u, so Lambda = lambda all the time (renewed each
    period), attraction active; replica 1 (N_u = 1): |L_i| = N_u, Lambda = 0."""
    t_end = 0.1
    pos, vel = _pairs_state()
    N = len(pos)
    truth = []
    for r, p in enumerate(sim_p.params):
        lam_fixed = np.full(N, p.lam if r == 0 else 0.0)

        def f(t, y):
            x, v = y[:3 * N].reshape(N, 3), y[3 * N:].reshape(N, 3)
            return np.concatenate([v.ravel(), ref.acceleration(x, v, lam_fixed, p).ravel()])

        sol = solve_ivp(f, (0.0, t_end), np.concatenate([pos.ravel(), vel.ravel()]),
                        method="DOP853", rtol=1e-12, atol=1e-13, dense_output=True)
        # the design assumption: the sets never change along the way
        for tt in np.linspace(0, t_end, 41):
            x = sol.sol(tt)[:3 * N].reshape(N, 3)
            idx, cnt = ref.neighbour_lists(x, p)
            assert list(cnt) == [1, 1, 1, 1]
            assert list(idx[:, 0]) == [1, 0, 3, 2]
            assert list(ref.shell_sizes(x, p)) == [2, 2, 2, 2]
            _, d = ref.pair_vectors(x, p.L)
            assert d[0, 1] < p.r_b and d[2, 3] < p.r_b
        truth.append(sol.y[:, -1])
    errs = []
    for h in (sim_p2, sim_p):
        st = _engine_run(h, pos, vel, t_end)
        assert np.all(st["attraction"][0] == sim_p.params[0].lam)
        assert np.all(st["attraction"][1] == 0.0)
        e = 0.0
        for r in range(2):
            y = np.concatenate([st["positions"][r].ravel(), st["velocities"][r].ravel()])
            e = max(e, np.abs(y - truth[r]).max())
        errs.append(e)
    ratio = errs[0] / errs[1]
    print(f"RK4 global errors dt=0.02: {errs[0]:.3e}, dt=0.01: {errs[1]:.3e}, ratio {ratio:.2f}")
    assert errs[1] > 1e-11, errs                      # well above the reference's error
    assert 12.0 < ratio < 20.0, (errs, ratio)


# ----------------------------------------------------------------- repulsion

def test_agents_closer_than_rb_repel(sim_p):
    h = sim_p
    pos = ISOLATED.copy()
    pos[1] = pos[0] + [0.3, 0.0, 0.0]
    vel = np.broadcast_to([0.0, 1.0, 0.0], (h.N, 3))
    h.sim.set_state(pos, vel)
    prev = np.full(h.R, 0.3)
    for _ in range(20):
        h.sim.step(1)
        x = h.sim.state()["positions"]
        d = min_image_dist(x[:, 0], x[:, 1], h.L)
        assert np.all(d > prev), (d, prev)
        prev = d
    assert np.all(prev > 0.3 + 0.01)


# ----------------------------------------------------------------- attraction timer

def test_timer_switches_on_renews_and_switches_off(sim_p):
    h = sim_p
    dt = h.dt
    period = int(round(h.params[0].tau / dt))
    assert period == 10
    lam = np.array([p.lam for p in h.params])[:, None]
    vel = np.broadcast_to([1.0, 0.0, 0.0], (h.N, 3))
    h.sim.set_state(ISOLATED, vel)
    st = h.sim.state()
    assert np.all(st["attraction"] == 0.0) and np.all(st["timer"] == 0.0)
    # alone: on at the first step, then renewed at the end of every period
    for k in range(1, 3 * period + 6):
        h.sim.step(1)
        st = h.sim.state()
        assert np.all(st["attraction"] == lam), k
        expect_timer = h.params[0].tau - dt * ((k - 1) % period + 1)
        np.testing.assert_allclose(st["timer"], expect_timer, rtol=0, atol=1e-12,
                                   err_msg=f"step {k}")
    # after 3 periods + 5 steps: timer = tau - 5 dt (5 steps of the period left)
    left = int(round(st["timer"][0, 0] / dt))
    assert left == 5
    # give every agent N_u (= 3, and >= 1) neighbours: a regular tetrahedron, edge 0.8
    a = 0.8 / np.sqrt(8.0)
    tetra = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) * a + [5.0, 5.0, 6.0]
    h.sim.set_state(tetra, st["velocities"], attraction=st["attraction"], timer=st["timer"])
    idx, cnt = h.sim.neighbour_lists()
    assert np.all(cnt[0] == 3) and np.all(cnt[1] == 1)
    # the running period is finished with Lambda = lambda ...
    for k in range(left):
        h.sim.step(1)
        st = h.sim.state()
        assert np.all(st["attraction"] == lam), k
    np.testing.assert_allclose(st["timer"], 0.0, atol=1e-12)
    # ... and at its end, with |L_i| = N_u, the agents switch off and stay off
    for k in range(8):
        h.sim.step(1)
        st = h.sim.state()
        assert np.all(st["attraction"] == 0.0), k
        assert np.all(st["timer"] == 0.0), k
    _, cnt = h.sim.neighbour_lists()
    assert np.all(cnt[0] == 3) and np.all(cnt[1] == 1)
    # split them apart again: they switch on at the next step
    h.sim.set_state(ISOLATED, st["velocities"], attraction=st["attraction"], timer=st["timer"])
    h.sim.step(1)
    st = h.sim.state()
    assert np.all(st["attraction"] == lam)
    np.testing.assert_allclose(st["timer"], h.params[0].tau - dt, atol=1e-12)


def test_timer_matches_reference_with_partial_lists(sim_p):
    """Agents with 0 < |L_i| < N_u in replica 0 stay on; the reference timer agrees."""
    h = sim_p
    pos = ISOLATED.copy()
    pos[1] = pos[0] + [0.0, 0.7, 0.0]
    vel = np.broadcast_to([0.0, 0.0, 0.5], (h.N, 3))
    h.sim.set_state(pos, vel)
    n = 25
    h.sim.step(n)
    st = h.sim.state()
    for r, p in enumerate(h.params):
        x, v, la, ti = ref.integrate(pos, vel, 0.0, 0.0, p, h.dt, n)
        np.testing.assert_allclose(st["positions"][r], x, atol=1e-10)
        np.testing.assert_allclose(st["velocities"][r], v, atol=1e-10)
        np.testing.assert_array_equal(st["attraction"][r], la)
        np.testing.assert_allclose(st["timer"][r], ti, atol=1e-12)
    # N_u = 1: the pair is off, the lone agents on
    assert list(st["attraction"][1]) == [0.0, 0.0, 5.0, 5.0]
    assert list(st["attraction"][0]) == [9.0] * 4


# ----------------------------------------------------------------- invariance

def test_translation_by_box_vector_and_arbitrary_vector(sim_a):
    h = sim_a
    rng = np.random.default_rng(5)
    pos, vel, lam, timer = random_state(rng, h)
    n = 10

    def run(p):
        h.sim.set_state(p, vel, attraction=lam, timer=timer)
        acc = np.asarray(h.sim.acceleration())
        idx, cnt = h.sim.neighbour_lists()
        h.sim.step(n)
        return acc, idx, cnt, h.sim.state()

    acc0, idx0, cnt0, st0 = run(pos)
    for shift in (h.L * np.array([1, -2, 3]), np.array([3.7, -1.23, 8.91]),
                  np.array([1e-3, 0.0, -1e-3])):
        acc1, idx1, cnt1, st1 = run(pos + shift)
        np.testing.assert_allclose(acc1, acc0, rtol=1e-12, atol=1e-12)
        assert np.array_equal(idx1, idx0) and np.array_equal(cnt1, cnt0)
        np.testing.assert_allclose(st1["positions"] - shift, st0["positions"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(st1["velocities"], st0["velocities"], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(st1["attraction"], st0["attraction"])
        np.testing.assert_allclose(st1["timer"], st0["timer"], atol=1e-15)


# ----------------------------------------------------------------- trajectory

@pytest.mark.parametrize("seed", [21, 22])
def test_trajectory_matches_reference(sim_a, seed):
    """64 agents, 20 steps, mixed running timers: engine vs reference integrator."""
    h = sim_a
    rng = np.random.default_rng(seed)
    pos, vel, lam, timer = random_state(rng, h)
    n = 20
    h.sim.set_state(pos, vel, attraction=lam, timer=timer)
    h.sim.step(n)
    st = h.sim.state()
    switched = 0
    for r, p in enumerate(h.params):
        hist = ref.integrate(pos[r], vel[r], lam[r], timer[r], p, h.dt, n, record=True)
        x, v, la, ti = hist[-1]
        np.testing.assert_allclose(st["positions"][r], x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(st["velocities"][r], v, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(st["attraction"][r], la)
        np.testing.assert_allclose(st["timer"][r], ti, rtol=0, atol=1e-12)
        # timer events really happened: some on->off and some off->on
        lams = np.array([s[2] for s in hist])
        switched += int(((lams[1:] > 0) != (lams[:-1] > 0)).sum())
    assert switched > 0
    assert st["step"] == n and st["time"] == pytest.approx(n * h.dt, abs=1e-12)


def test_trajectory_step_split_is_irrelevant(sim_a):
    """step(20) == 20 x step(1) == step(7) + step(13), bit for bit."""
    h = sim_a
    rng = np.random.default_rng(31)
    pos, vel, lam, timer = random_state(rng, h)
    outs = []
    for split in ([20], [1] * 20, [7, 13]):
        h.sim.set_state(pos, vel, attraction=lam, timer=timer)
        for s in split:
            h.sim.step(s)
        outs.append(h.sim.state())
    for o in outs[1:]:
        for k in ("positions", "velocities", "attraction", "timer", "images"):
            assert np.array_equal(o[k], outs[0][k]), k
