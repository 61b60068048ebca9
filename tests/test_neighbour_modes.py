"""The Verlet-list fast path and its exact-mode replay give the reference dynamics.

Agents faster than skin / (2 dt) outrun the Verlet skin within one step; those
steps are replayed in exact mode (binning at every stage). These tests drive
both paths against the NumPy reference and check that the mode choice never
depends on batching or on how the steps are split into calls.
"""
from __future__ import annotations

import numpy as np

import reference as ref
from conftest import get_sim, make_cfg

N = 48
FAST_SPEED = 30.0  # r_e / tau0: moves 0.15 r_e per step, far beyond skin/2


def _state(seed: int, fast: bool):
    rng = np.random.default_rng(seed)
    pos = 5.0 + rng.normal(scale=1.2, size=(N, 3))
    vel = rng.normal(size=(N, 3))
    if fast:
        vel[:5] *= FAST_SPEED / np.linalg.norm(vel[:5], axis=1, keepdims=True)
    return pos, vel


def test_fast_agents_replay_in_exact_mode_and_match_reference():
    h = get_sim(make_cfg(N, [3, 2], [9.0, 5.0], [0.5, 1.0]))
    pos, vel = _state(7, fast=True)
    h.sim.set_state(pos, vel)
    before = h.sim.exact_steps_taken
    n = 12
    h.sim.step(n)
    assert h.sim.exact_steps_taken > before, "the fast agents must trigger exact-mode steps"
    st = h.sim.state()
    for r, p in enumerate(h.params):
        x, v, la, ti = ref.integrate(pos, vel, 0.0, 0.0, p, h.dt, n)
        np.testing.assert_allclose(st["positions"][r], x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(st["velocities"][r], v, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(st["attraction"][r], la)


def test_slow_agents_stay_on_the_fast_path():
    h = get_sim(make_cfg(N, [3, 2], [9.0, 5.0], [0.5, 1.0]))
    pos, vel = _state(8, fast=False)
    h.sim.set_state(pos, vel)
    before = h.sim.exact_steps_taken
    h.sim.step(10)
    assert h.sim.exact_steps_taken == before


def test_mode_choice_independent_of_batch_and_of_call_split():
    """Replica 0 slow, replica 1 fast: batch == singles and step(12) == step(5)+step(7), bitwise."""
    batch = get_sim(make_cfg(N, [3, 3], [9.0, 9.0], [0.5, 0.5]))
    slow, fast = _state(9, fast=False), _state(9, fast=True)
    pos = np.stack([slow[0], fast[0]])
    vel = np.stack([slow[1], fast[1]])
    batch.sim.set_state(pos, vel)
    batch.sim.step(12)
    whole = batch.sim.state()
    batch.sim.set_state(pos, vel)
    batch.sim.step(5)
    batch.sim.step(7)
    split = batch.sim.state()
    single = get_sim(make_cfg(N, 3, 9.0, 0.5, R=1))
    for key in ("positions", "velocities", "attraction", "timer", "images"):
        np.testing.assert_array_equal(whole[key], split[key])
    for r in range(2):
        single.sim.set_state(pos[r], vel[r])
        single.sim.step(12)
        one = single.sim.state()
        for key in ("positions", "velocities", "attraction", "timer", "images"):
            np.testing.assert_array_equal(whole[key][r], one[key][0])


def test_dense_school_overflows_verlet_lists_without_losing_neighbours():
    """Far more than the list capacity within r_e + skin: those agents scan cells instead."""
    from taichi_school.simulation import CANDIDATE_CAPACITY
    n_dense = CANDIDATE_CAPACITY + 32
    h = get_sim(make_cfg(n_dense, [3, 1], [9.0, 5.0], [0.5, 1.0]))
    rng = np.random.default_rng(3)
    pos = 5.0 + rng.random((n_dense, 3)) * 0.6
    vel = rng.normal(size=(n_dense, 3))
    h.sim.set_state(pos, vel)
    h.sim.step(1)
    # White-box: the lists really overflowed (size -1) on this state.
    assert (h.sim._school.candidates.size.to_numpy() == -1).any()
    h.sim.set_state(pos, vel)
    h.sim.step(6)
    st = h.sim.state()
    for r, p in enumerate(h.params):
        x, v, la, ti = ref.integrate(pos, vel, 0.0, 0.0, p, h.dt, 6)
        np.testing.assert_allclose(st["positions"][r], x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(st["velocities"][r], v, rtol=0, atol=1e-9)
