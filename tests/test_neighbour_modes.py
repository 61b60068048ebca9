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
    from taichi_school.engine.simulation import CANDIDATE_CAPACITY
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


def test_pairs_closing_fast_from_beyond_the_list_radius():
    """Pairs starting just beyond r_e + skin (often two cells apart) and closing at up to
    10 r_e/tau0: the lists and cells must still give the exact L_i at every stage."""
    from taichi_school.engine.simulation import make_grid
    h = get_sim(make_cfg(2, 3, 0.5, 0.0, R=1))
    grid = make_grid(tuple(h.L), 1.0, 5.0, 2)
    list_radius = 1.0 + grid.skin
    worst = 0.0
    for sep in np.linspace(list_radius - 0.1, list_radius + 0.1, 9):
        for speed in (2.0, 3.5, 5.0):
            pos = np.array([[0.001 - sep + h.L[0], 5.5, 6.5], [0.001, 5.5, 6.5]])
            vel = np.array([[speed, 0.0, 0.0], [-speed, 0.0, 0.0]])
            h.sim.set_state(pos, vel)
            h.sim.step(30)
            x, v, _, _ = ref.integrate(pos, vel, 0.0, 0.0, h.params[0], h.dt, 30)
            st = h.sim.state()
            worst = max(worst, np.abs(st["velocities"][0] - v).max(),
                        np.abs(st["positions"][0] - x).max())
    assert worst < 1e-9


def test_no_exact_flag_survives_a_call():
    """A call that ends with an exact-mode step must not leave the next call in exact mode:
    stepping the same state twice on one Simulation gives the reference both times, and
    step(5) + step(7) counts the same exact steps as step(12)."""
    h = get_sim(make_cfg(N, [3, 2], [9.0, 5.0], [0.5, 1.0]))
    pos, vel = _state(11, fast=True)
    counts = []
    for split in ((12,), (5, 7), (12,)):
        h.sim.set_state(pos, vel)
        before = h.sim.exact_steps_taken
        for n in split:
            h.sim.step(n)
        counts.append(h.sim.exact_steps_taken - before)
        st = h.sim.state()
        for r, p in enumerate(h.params):
            x, v, _, _ = ref.integrate(pos, vel, 0.0, 0.0, p, h.dt, 12)
            np.testing.assert_allclose(st["velocities"][r], v, rtol=0, atol=1e-9)
            np.testing.assert_allclose(st["positions"][r], x, rtol=0, atol=1e-9)
    assert counts[0] == counts[1] == counts[2] > 0


def test_a_neighbour_that_overtakes_within_a_step_is_taken():
    """Stages 1-3 reuse L_i of stage 0 when the list confirms it; an agent that comes
    nearer than a stage-0 neighbour between stages (here within one step, slower than
    the skin allows, so on the fast path) must replace it, at every N_u."""
    for N_u in (1, 2, 3):
        h = get_sim(make_cfg(5, N_u, 0.0, 0.0, R=1))
        worst = 0.0
        for gap in (0.002, 0.004, 0.008):
            # Agent 0 at the centre; 1..3 still at 0.5, 0.6, 0.7; agent 4 at 0.5 + gap,
            # closing at 2 r_e/tau0 (0.01 a stage input at dt = 0.01): it passes agent 1,
            # and with it the others, during the step.
            pos = np.array([[5.0, 5.0, 5.0], [5.5, 5.0, 5.0], [5.0, 5.6, 5.0], [5.0, 5.0, 5.7],
                            [5.0, 5.0, 4.5 - gap]])
            vel = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0],
                            [1.0, 0.0, 2.0]])
            h.sim.set_state(pos, vel)
            h.sim.step(3)
            assert h.sim.exact_steps_taken == 0  # the fast path, not the exact replay
            x, v, _, _ = ref.integrate(pos, vel, 0.0, 0.0, h.params[0], h.dt, 3)
            st = h.sim.state()
            worst = max(worst, np.abs(st["velocities"][0] - v).max(), np.abs(st["positions"][0] - x).max())
        assert worst < 1e-12, (N_u, worst)


def test_the_last_steps_neighbours_are_only_a_guess():
    """Nothing a Simulation remembers from earlier steps (lists, step lists, the L_i that
    stages 1-3 confirm) may change a result: one whose state was replaced by a slightly
    moved copy (its remembered neighbours still near, often no longer the nearest) must
    step bit for bit as a new one from the same state, which remembers nothing."""
    import taichi_school as ts
    cfg = make_cfg(400, 3, 9.0, 0.5, R=2, L=(12.0, 12.0, 12.0))
    rng = np.random.default_rng(5)
    used = get_sim(cfg)
    used.sim.set_state(6.0 + rng.normal(scale=1.5, size=(400, 3)), rng.normal(size=(400, 3)))
    used.sim.step(20)
    # Each agent moved a little: its remembered neighbours are still near, but often no
    # longer its N_u nearest.
    before = used.sim.state()
    pos = before["wrapped_positions"][1] + rng.normal(scale=0.05, size=(400, 3))
    vel = before["velocities"][1]
    used.sim.set_state(pos, vel)
    used.sim.step(20)
    fresh = ts.Simulation(ts.load_config(cfg))
    fresh.set_state(pos, vel)
    fresh.step(20)
    a, b = used.sim.state(), fresh.state()
    for key in ("positions", "velocities", "attraction", "timer", "neighbour_count"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
