"""Replica batches, state files, unwrapped positions and thread-count independence."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import get_sim, make_cfg, random_state

KEYS = ("positions", "velocities", "attraction", "timer", "images")

#: Three replicas with different control parameters, and each on its own.
BATCH_N_U = [1, 2, 3]
BATCH_LAM = [9.0, 5.0, 0.5]
BATCH_ZETA = [0.0, 0.5, 2.0]
N_BATCH = 32


def _batch_state(h):
    rng = np.random.default_rng(2024)
    return random_state(rng, h)


def test_batch_equals_single_runs():
    """R = 3 in one batch == the same three runs done one at a time, bit for bit."""
    batch = get_sim(make_cfg(N_BATCH, BATCH_N_U, BATCH_LAM, BATCH_ZETA))
    pos, vel, lam, timer = _batch_state(batch)
    n = 15
    batch.sim.set_state(pos, vel, attraction=lam, timer=timer)
    acc_b = np.asarray(batch.sim.acceleration())
    idx_b, cnt_b = batch.sim.neighbour_lists()
    batch.sim.step(n)
    st_b = batch.sim.state()
    for r in range(3):
        single = get_sim(make_cfg(N_BATCH, BATCH_N_U[r], BATCH_LAM[r], BATCH_ZETA[r], R=1))
        single.sim.set_state(pos[r:r + 1], vel[r:r + 1], attraction=lam[r:r + 1],
                             timer=timer[r:r + 1])
        acc_s = np.asarray(single.sim.acceleration())
        assert np.array_equal(acc_s[0], acc_b[r]), f"acceleration, replica {r}"
        idx_s, cnt_s = single.sim.neighbour_lists()
        k = BATCH_N_U[r]
        assert np.array_equal(np.asarray(idx_s)[0, :, :k], np.asarray(idx_b)[r, :, :k])
        assert np.all(np.asarray(idx_b)[r, :, k:] == -1)
        assert np.array_equal(np.asarray(cnt_s)[0], np.asarray(cnt_b)[r])
        single.sim.step(n)
        st_s = single.sim.state()
        for key in KEYS:
            assert np.array_equal(st_s[key][0], st_b[key][r]), f"{key}, replica {r}"


def test_save_and_continue_bit_for_bit(sim_a, tmp_path):
    import taichi_school as ts
    h = sim_a
    rng = np.random.default_rng(77)
    pos, vel, lam, timer = random_state(rng, h)
    # uninterrupted
    h.sim.set_state(pos, vel, attraction=lam, timer=timer)
    h.sim.step(25)
    full = h.sim.state()
    # interrupted after 12 steps (mid-period for many timers)
    h.sim.set_state(pos, vel, attraction=lam, timer=timer)
    h.sim.step(12)
    path = tmp_path / "state.npz"
    h.sim.save_state(path)
    sim2 = ts.Simulation.from_state(path, h.cfg)
    assert sim2.state()["step"] == 12
    assert sim2.state()["time"] == pytest.approx(12 * h.dt, abs=1e-12)
    mid = h.sim.state()
    for key in KEYS:
        assert np.array_equal(sim2.state()[key], mid[key]), key
    sim2.step(13)
    cont = sim2.state()
    for key in KEYS:
        assert np.array_equal(cont[key], full[key]), key
    assert cont["step"] == full["step"] == 25
    assert cont["time"] == full["time"]
    # the original simulation continued in place agrees as well
    h.sim.step(13)
    for key in KEYS:
        assert np.array_equal(h.sim.state()[key], full[key]), key


def test_positions_unwrapped_across_boundaries(sim_p):
    h = sim_p
    L = h.L
    # four mutually isolated agents (min-image distances >= 7) hugging faces
    pos = np.array([[0, 0, 0], [5, 5, 0], [5, 0, 6], [0, 5, 6]], dtype=float) + [0.05, 0.04, 5.97]
    vel = np.zeros((h.N, 3))
    vel[0] = [-1.0, 0.0, 0.0]                 # crosses x = 0 going -x
    vel[1] = [0.0, 0.0, 1.0]                  # stays inside
    vel[2] = [0.0, 0.0, 1.0]                  # crosses z = L going +z
    vel[3] = [-1.0, 0.0, 0.0]                 # crosses x = 0 going -x
    h.sim.set_state(pos, vel)
    st0 = h.sim.state()
    assert np.all(st0["images"] == 0)
    prev = st0["positions"]
    for _ in range(12):
        h.sim.step(1)
        st = h.sim.state()
        x = st["positions"]
        # continuous: per-step displacement ~ |v| dt, never a jump of L
        assert np.abs(x - prev).max() < 0.05
        # unwrapped = wrapped + images * L with the wrapped part in [0, L)
        w = x - st["images"] * L
        assert np.all(w >= 0.0) and np.all(w < L)
        prev = x
    im = st["images"]
    for r in range(h.R):
        assert im[r, 0, 0] == -1 and im[r, 2, 2] == 1 and im[r, 3, 0] == -1, im[r]
        assert np.all(im[r, 1] == 0)
        assert np.count_nonzero(im[r]) == 3, im[r]
    assert np.all(x[:, 0, 0] < 0.0) and np.all(x[:, 2, 2] > L[2]) and np.all(x[:, 3, 0] < 0.0)
    # positions given far outside the box are kept as given
    h.sim.set_state(pos + L * np.array([3, -2, 1]), vel)
    st = h.sim.state()
    np.testing.assert_allclose(st["positions"], np.broadcast_to(pos + L * [3, -2, 1], (h.R, h.N, 3)),
                               rtol=0, atol=1e-12)
    assert np.all(st["images"][..., 0] >= 2) and np.all(st["images"][..., 1] <= -2)


_THREAD_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    import taichi_school as ts
    from conftest import make_cfg, random_state, params_for
    cfg_dict = json.loads({cfg!r})
    cfg = ts.load_config(cfg_dict)
    sim = ts.Simulation(cfg)
    import taichi as ti
    assert ti.lang.impl.current_cfg().cpu_max_num_threads == cfg_dict["backend"]["threads"]

    class H:
        pass
    h = H()
    h.R, h.N = cfg_dict["ensemble"]["replicas"], cfg_dict["model"]["N"]
    h.L = np.array(cfg_dict["box"]["L"]); h.dt = cfg_dict["integrator"]["dt"]
    h.params = params_for(cfg_dict)
    pos, vel, lam, timer = random_state(np.random.default_rng(5), h, blob=0.7)
    sim.set_state(pos, vel, attraction=lam, timer=timer)
    acc = sim.acceleration()
    sim.step(30)
    st = sim.state()
    np.savez(sys.argv[1], acc=acc, serial=sim.grid.serial, **{{k: st[k] for k in {keys!r}}})
    """
)


@pytest.mark.parametrize("N", [128, 1100])
def test_results_independent_of_thread_count(tmp_path, N):
    """One thread and two give the same bits; at N = 1100 (2 x 1100 agents, above
    SERIAL_BELOW) one thread runs every loop on the launching thread, two on the pool."""
    from taichi_school.engine.simulation import SERIAL_BELOW
    tests = os.path.dirname(os.path.abspath(__file__))
    outs, procs = [], []
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(tests), env.get("PYTHONPATH", "")])
    for threads in (1, 2):
        cfg = make_cfg(N, [3, 1], [9.0, 5.0], [1.0, 0.2], threads=threads)
        script = _THREAD_SCRIPT.format(tests=tests, cfg=json.dumps(cfg), keys=KEYS)
        out = tmp_path / f"threads{threads}.npz"
        outs.append(out)
        procs.append(subprocess.Popen([sys.executable, "-c", script, str(out)], env=env,
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT))
    for p in procs:
        log, _ = p.communicate(timeout=600)
        assert p.returncode == 0, log.decode(errors="replace")[-4000:]
    a, b = (np.load(o) for o in outs)
    assert bool(a["serial"]) and bool(b["serial"]) == (2 * N < SERIAL_BELOW)
    for key in ("acc",) + KEYS:
        assert np.array_equal(a[key], b[key]), key
