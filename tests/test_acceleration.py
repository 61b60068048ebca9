"""acceleration_terms() and acceleration() against the NumPy reference of Eq. (1)."""
from __future__ import annotations

import numpy as np
import pytest

import reference as ref
from conftest import random_state

ATOL = 1e-10
RTOL = 1e-10


def expected_terms(h, pos, vel, lam):
    out = {k: np.zeros((h.R, h.N, 3)) for k in ref.TERMS}
    for r, p in enumerate(h.params):
        t = ref.acceleration_terms(pos[r], vel[r], lam[r], p)
        for k in ref.TERMS:
            out[k][r] = t[k]
    return out


def check_terms(h, pos, vel, lam, timer=None):
    pos = np.broadcast_to(pos, (h.R, h.N, 3)).astype(np.float64)
    vel = np.broadcast_to(vel, (h.R, h.N, 3)).astype(np.float64)
    lam = np.broadcast_to(lam, (h.R, h.N)).astype(np.float64)
    h.sim.set_state(pos, vel, attraction=lam, timer=timer)
    terms = h.sim.acceleration_terms()
    acc = np.asarray(h.sim.acceleration())
    exp = expected_terms(h, pos, vel, lam)
    assert set(terms) == set(ref.TERMS)
    for k in ref.TERMS:
        got = np.asarray(terms[k])
        assert got.shape == (h.R, h.N, 3), k
        assert np.isfinite(got).all(), k
        np.testing.assert_allclose(got, exp[k], rtol=RTOL, atol=ATOL, err_msg=f"term {k}")
    total = sum(exp[k] for k in ref.TERMS)
    assert acc.shape == (h.R, h.N, 3)
    np.testing.assert_allclose(acc, total, rtol=RTOL, atol=ATOL, err_msg="acceleration()")
    np.testing.assert_allclose(sum(np.asarray(terms[k]) for k in ref.TERMS), acc,
                               rtol=1e-12, atol=1e-12, err_msg="sum of terms != acceleration()")
    return terms, acc, exp


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_states_mixed_lambda(sim_a, seed):
    rng = np.random.default_rng(100 + seed)
    pos, vel, lam, timer = random_state(rng, sim_a)
    # every term must actually be exercised
    _, _, exp = check_terms(sim_a, pos, vel, lam, timer)
    for k in ref.TERMS:
        assert np.abs(exp[k]).max() > 1e-3, k
    assert (lam == 0).any() and (lam > 0).any()


def test_same_state_both_replicas(sim_a):
    """Identical positions and velocities: replicas differ only by N_u, lambda, zeta."""
    rng = np.random.default_rng(7)
    pos, vel, lam, timer = random_state(rng, sim_a)
    lam_same = np.stack([np.where(lam[0] > 0, p.lam, 0.0) for p in sim_a.params])
    check_terms(sim_a, pos[0], vel[0], lam_same)


def test_dense_states(sim_b):
    rng = np.random.default_rng(8)
    pos = np.stack([np.array([5.0, 5.0, 6.0]) + 0.7 * rng.normal(size=(sim_b.N, 3)),
                    np.array([0.2, 9.8, 0.1]) + rng.uniform(0, 1.2, (sim_b.N, 3))])
    vel = rng.normal(size=(2, sim_b.N, 3))
    lam = np.stack([np.where(rng.random(sim_b.N) < 0.5, p.lam, 0.0) for p in sim_b.params])
    check_terms(sim_b, pos, vel, lam)


def test_all_lambda_on_and_all_off(sim_a):
    rng = np.random.default_rng(9)
    pos, vel, _, _ = random_state(rng, sim_a)
    on = np.stack([np.full(sim_a.N, p.lam) for p in sim_a.params])
    check_terms(sim_a, pos, vel, on)
    t, _, _ = check_terms(sim_a, pos, vel, np.zeros((sim_a.R, sim_a.N)))
    assert np.all(np.asarray(t["attraction"]) == 0.0)


def test_zero_velocity_is_finite(sim_a):
    rng = np.random.default_rng(10)
    pos, vel, lam, timer = random_state(rng, sim_a)
    vel[:, 5] = 0.0
    vel[1, 17] = 0.0
    terms, acc, _ = check_terms(sim_a, pos, vel, lam, timer)
    assert np.isfinite(acc).all()
    sp = np.asarray(terms["self_propulsion"])
    assert np.all(sp[:, 5] == 0.0) and np.all(sp[1, 17] == 0.0)
    # all velocities zero
    terms, acc, _ = check_terms(sim_a, pos, np.zeros_like(vel), lam, timer)
    assert np.isfinite(acc).all()
    sim_a.sim.step(2)
    st = sim_a.sim.state()
    assert np.isfinite(st["positions"]).all() and np.isfinite(st["velocities"]).all()


def test_coincident_agents(sim_a):
    """|r_ij| = 0: direction 0, g = 1 for that pair; finite output."""
    rng = np.random.default_rng(11)
    pos, vel, lam, timer = random_state(rng, sim_a)
    pos[:, 4] = pos[:, 2]
    pos[:, 6] = pos[:, 2]
    terms, acc, _ = check_terms(sim_a, pos, vel, lam, timer)
    assert np.isfinite(acc).all()


def test_isolated_agent_has_only_self_propulsion_and_gravity(sim_p):
    """Empty L_i and A_i: alignment, repulsion and attraction vanish exactly."""
    h = sim_p
    pos = np.array([[0, 0, 0], [5, 5, 0], [5, 0, 6], [0, 5, 6]], dtype=float) + [2.5, 2.5, 3.0]
    vel = np.array([[0.3, -0.2, 0.9], [0.0, 0.0, 0.0], [2.0, 1.0, -1.0], [0.1, 0.0, 0.0]])
    lam = np.stack([np.full(h.N, p.lam) for p in h.params])   # attraction on, but A_i empty
    terms, acc, exp = check_terms(h, pos, vel, lam)
    for k in ("alignment", "repulsion", "attraction"):
        assert np.all(np.asarray(terms[k]) == 0.0), k
    for r, p in enumerate(h.params):
        s = np.linalg.norm(vel, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            hd = np.where(s[:, None] > 0, vel / s[:, None], 0.0)
        want = (p.v0 - s)[:, None] * hd / p.tau0
        want[:, 2] -= p.zeta * vel[:, 2] / p.tau0
        np.testing.assert_allclose(acc[r], want, rtol=1e-13, atol=1e-14)
    idx, cnt = h.sim.neighbour_lists()
    assert np.all(np.asarray(cnt) == 0) and np.all(np.asarray(idx) == -1)
    assert np.all(np.asarray(h.sim.attraction_shell_sizes()) == 0)


def test_acceleration_does_not_change_state(sim_a):
    rng = np.random.default_rng(12)
    pos, vel, lam, timer = random_state(rng, sim_a)
    sim_a.sim.set_state(pos, vel, attraction=lam, timer=timer)
    before = sim_a.sim.state()
    a1 = np.asarray(sim_a.sim.acceleration())
    sim_a.sim.acceleration_terms()
    sim_a.sim.neighbour_lists()
    a2 = np.asarray(sim_a.sim.acceleration())
    after = sim_a.sim.state()
    assert np.array_equal(a1, a2)
    for k in ("positions", "velocities", "attraction", "timer", "images"):
        assert np.array_equal(np.asarray(before[k]), np.asarray(after[k])), k
    np.testing.assert_allclose(after["positions"], pos, rtol=0, atol=1e-12)
