"""The fast paths of the stepping kernels give the bits of the plain ones.

- a held replica changes nothing in the others, with attraction on (``state()["held"]``
  marks it);
- the kernel cache lives in a folder of its own, per Taichi version.
"""
from __future__ import annotations

import numpy as np
import pytest

import taichi_school as ts
from taichi_school.engine import backend

#: A small school whose edge agents switch their attraction on within a few steps.
CFG = {
    "name": "speed-paths",
    "model": {"N": 120, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
    "box": {"L": [14.0, 14.0, 16.0]},
    "integrator": {"dt": 0.005, "steps": 1},
    "initial": {"kind": "sphere", "radius": 3.0},
    "ensemble": {"replicas": 3, "seed": 3},
    "backend": {"threads": 2},
}


def _run(steps: int, hold=None):
    sim = ts.Simulation(ts.load_config(CFG))
    if hold is not None:
        sim.step(5)
        sim.hold_replicas([hold])
        steps -= 5
    sim.step(steps)
    return sim


def test_a_held_replica_leaves_the_others_bit_for_bit():
    clean = _run(40).state()
    held = _run(40, hold=1).state()
    assert held["held"].tolist() == [False, True, False]
    for r in (0, 2):
        for key in ("positions", "velocities", "attraction", "timer"):
            assert np.array_equal(clean[key][r], held[key][r]), (r, key)


def test_kernel_cache_folder(monkeypatch, tmp_path):
    monkeypatch.delenv(backend.CACHE_VARIABLE, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert backend.kernel_cache_dir("1.7.4") == str(tmp_path / "taichi-school" / "taichi-1.7.4")
    monkeypatch.setenv(backend.CACHE_VARIABLE, str(tmp_path / "mine"))
    assert backend.kernel_cache_dir("1.7.4") == str(tmp_path / "mine")


def test_the_step_graph_gives_the_bits_of_python_launches(monkeypatch):
    """On the CPU a long run switches to a Taichi compute graph of the four stage launches:
    the same kernels, so the same bits as launching them from Python, with and without
    steps replayed in exact mode (a fast agent)."""
    from taichi_school.engine import launches
    results = {}
    for after in (0, 10**9):
        monkeypatch.setattr(launches, "GRAPH_AFTER_STEPS", after)
        sim = ts.Simulation(ts.load_config(CFG))
        sim.parallel_over = "agents"  # the graph is that path's
        st = sim.state()
        velocities = st["velocities"].copy()
        velocities[1, 0] *= 40.0 / np.linalg.norm(velocities[1, 0])  # outruns the skin: exact mode
        sim.set_state(st["positions"], velocities, attraction=st["attraction"], timer=st["timer"])
        sim.step(70)
        assert bool(sim._launches.graph) == (after == 0)
        assert sim.exact_steps_taken > 0
        results[after] = sim.state()
    for key in ("positions", "velocities", "attraction", "timer", "images"):
        assert np.array_equal(results[0][key], results[10**9][key]), key


@pytest.mark.parametrize("N", [120, 800])
def test_whole_steps_per_replica_give_the_bits_of_launches_per_stage(N):
    """A thread per replica running whole steps (the CPU's way for R >= threads) gives the
    bits of a launch per RK4 stage with the agents spread over the threads: with attraction
    on, a replica outrunning the skin (its steps replayed in exact mode, between runs of
    whole steps), a held replica, and steps split over calls; at N = 120 every loop on the
    launching thread (3 x 120 agents, below SERIAL_BELOW), at N = 800 on the pool."""
    from taichi_school.engine.grid import SERIAL_BELOW
    cfg = {**CFG, "model": {**CFG["model"], "N": N},
           "initial": {"kind": "sphere", "radius": 3.0 * (N / 120) ** (1 / 3)}}
    results = {}
    for path in ("replicas", "agents"):
        sim = ts.Simulation(ts.load_config(cfg))
        assert sim.grid.serial == (3 * N < SERIAL_BELOW)
        assert sim.parallel_over == "replicas"  # 3 replicas, 2 threads
        sim.parallel_over = path
        st = sim.state()
        velocities = st["velocities"].copy()
        velocities[1, 0] *= 40.0 / np.linalg.norm(velocities[1, 0])  # outruns the skin: exact mode
        sim.set_state(st["positions"], velocities, attraction=st["attraction"], timer=st["timer"])
        sim.step(30)
        sim.hold_replicas([2])
        sim.step(17)
        sim.step(53)
        assert sim.exact_steps_taken > 0
        results[path] = sim.state()
        assert results[path]["attraction"].any()
    for key in ("positions", "velocities", "attraction", "timer", "images", "held"):
        assert np.array_equal(results["replicas"][key], results["agents"][key]), key


def test_how_steps_spread_over_threads():
    from taichi_school.engine.grid import AGENTS_PARALLEL_FROM, parallel_over
    assert parallel_over("cpu", 8, 3000, 2) == "replicas"
    assert parallel_over("cpu", 2, 10**6, 2) == "replicas"
    assert parallel_over("cpu", 1, AGENTS_PARALLEL_FROM - 1, 2) == "replicas"
    assert parallel_over("cpu", 1, AGENTS_PARALLEL_FROM, 2) == "agents"
    assert parallel_over("cpu", 1, 10**6, 1) == "replicas"
    assert parallel_over("cpu", 2, 3000, 16) == "agents"  # the bound falls with more threads
    assert parallel_over("cpu", 2, 1000, 16) == "replicas"
    assert parallel_over("cuda", 64, 3000, None) == "agents"
    assert parallel_over("vulkan", 1, 300, None) == "agents"
    sim = ts.Simulation(ts.load_config(CFG))
    with pytest.raises(ValueError, match="'replicas', 'agents'"):
        sim.parallel_over = "threads"


def test_a_single_replica_on_the_launching_thread_gives_the_bits_of_launches_per_stage():
    """R = 1 above SERIAL_BELOW: the replica way runs its loop on the launching thread (a
    single replica), the agents way its stages on the pool; the same bits."""
    from taichi_school.engine.grid import SERIAL_BELOW
    N = 2100
    cfg = {**CFG, "model": {**CFG["model"], "N": N}, "ensemble": {"replicas": 1, "seed": 3},
           "box": {"L": [20.0, 20.0, 20.0]}, "initial": {"kind": "sphere", "radius": 3.0 * (N / 120) ** (1 / 3)}}
    results = {}
    for path in ("replicas", "agents"):
        sim = ts.Simulation(ts.load_config(cfg))
        assert N >= SERIAL_BELOW and not sim.grid.serial
        assert sim.parallel_over == "replicas"
        sim.parallel_over = path
        sim.step(40)
        results[path] = sim.state()
    for key in ("positions", "velocities", "attraction", "timer", "images"):
        assert np.array_equal(results["replicas"][key], results["agents"][key]), key
