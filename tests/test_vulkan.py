"""The GPU code path on Taichi's Vulkan backend (CI: Mesa's software device, lavapipe).

Every term of Eq. (1) against the NumPy reference (f64 to 1e-10 where the device has
float64, f32 to 1e-5), L_i and |A_i|, 100 RK4 steps against the CPU trajectory (the
attraction timer and two replicas with their own N_u included), and the rasteriser
against the CPU picture. Vulkan runs in a child process (``tests/vulkan_worker.py``):
Taichi holds one arch per process. Without a Vulkan device these tests skip with the
reason; with ``CI=true`` they fail.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import reference as ref
from conftest import params_for

HERE = Path(__file__).resolve().parent
CONFIG = {
    "model": {"N": 64, "N_u": [1, 3], "lambda": [9.0, 5.0], "zeta": [0.5, 2.0]},
    "box": {"L": [10.0, 10.0, 12.0]},
    "integrator": {"dt": 0.005, "steps": 100},
    "initial": {"kind": "random"},
    "ensemble": {"replicas": 2, "seed": 5},
}
STEPS = 100
#: Tolerances (relative and absolute): float64 on both sides; float32 on the device.
TOLERANCE = {"f64": 1e-10, "f32": 1e-5}
#: 100 steps of float32 against float64 diverge by rounding (about 1e-7 per step, grown
#: by the dynamics); f64 on the device and the CPU differ only in the order of operations.
TRAJECTORY_TOLERANCE = {"f64": 1e-9, "f32": 2e-3}


def _vulkan_problem() -> str | None:
    from taichi_school.engine.devices import vulkan_capabilities
    if vulkan_capabilities() is None:
        return ("no Vulkan device (install a driver, e.g. Mesa's lavapipe: apt-get install "
                "mesa-vulkan-drivers)")
    return None


@pytest.fixture(scope="module")
def vulkan():
    from conftest import require_part
    require_part(_vulkan_problem())
    from taichi_school.engine.devices import vulkan_has_float64
    return {"f64": vulkan_has_float64()}


def _state(seed: int = 11):
    rng = np.random.default_rng(seed)
    R, N = 2, CONFIG["model"]["N"]
    L = np.array(CONFIG["box"]["L"])
    centre = L / 2
    pos = centre + rng.normal(scale=1.6, size=(R, N, 3))
    vel = rng.normal(size=(R, N, 3))
    vel *= rng.uniform(0.5, 1.5, (R, N, 1)) / np.linalg.norm(vel, axis=-1, keepdims=True)
    on = rng.random((R, N)) < 0.3
    lam = np.where(on, np.array(CONFIG["model"]["lambda"])[:, None], 0.0)
    timer = np.where(on, rng.integers(1, 20, (R, N)) * CONFIG["integrator"]["dt"], 0.0)
    return pos, vel, lam, timer


@pytest.fixture(scope="module", params=["f64", "f32"])
def device_run(request, vulkan, tmp_path_factory):
    precision = request.param
    if precision == "f64" and not vulkan["f64"]:
        pytest.skip("the Vulkan device has no float64 (spirv_has_float64 = 0)")
    folder = tmp_path_factory.mktemp(f"vulkan-{precision}")
    pos, vel, lam, timer = _state()
    picture = (np.random.default_rng(3).normal(scale=1.5, size=(80, 3)) + 5.0,
               np.random.default_rng(4).normal(size=(80, 3)))
    src, dst = folder / "in.npz", folder / "out.npz"
    np.savez(src, config=np.array(json.dumps(CONFIG)), positions=pos, velocities=vel, attraction=lam,
             timer=timer, steps=np.array(STEPS), size=np.array([160, 120]),
             picture_positions=picture[0], picture_velocities=picture[1], box=np.array(10.0))
    p = subprocess.run([sys.executable, str(HERE / "vulkan_worker.py"), str(src), str(dst), precision],
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    with np.load(dst) as out:
        result = {k: out[k] for k in out.files}
    assert str(result["arch"]).endswith("vulkan"), f"ran on {result['arch']}, not Vulkan"
    return precision, (pos, vel, lam, timer), picture, result


def test_every_term_of_eq1_matches_the_reference(device_run):
    precision, (pos, vel, lam, timer), _, out = device_run
    tol = TOLERANCE[precision]
    for r, p in enumerate(params_for(CONFIG)):
        expected = ref.acceleration_terms(pos[r] % p.L, vel[r], lam[r], p)
        for k in ref.TERMS:
            got = out[f"term_{k}"][r].astype(np.float64)
            scale = max(1.0, float(np.abs(expected[k]).max()))
            np.testing.assert_allclose(got, expected[k], rtol=tol, atol=tol * scale,
                                       err_msg=f"replica {r}, term {k}, {precision}")
            assert np.abs(expected[k]).max() > 1e-3, f"term {k} not exercised"


def test_neighbour_lists_and_shells_match_the_reference(device_run):
    precision, (pos, vel, lam, timer), _, out = device_run
    for r, p in enumerate(params_for(CONFIG)):
        idx, count = ref.neighbour_lists(pos[r] % p.L, p, K=out["neighbour_index"].shape[-1])
        assert np.array_equal(out["neighbour_count"][r], count)
        assert np.array_equal(out["neighbour_index"][r], idx)
        assert np.array_equal(out["shell_size"][r], ref.shell_sizes(pos[r] % p.L, p))


def test_100_steps_follow_the_cpu_trajectory(device_run):
    import taichi_school as ts
    precision, (pos, vel, lam, timer), _, out = device_run
    cfg = ts.load_config({**CONFIG, "backend": {"arch": "cpu", "precision": "f64"}})
    sim = ts.Simulation(cfg)
    sim.set_state(pos, vel, attraction=lam, timer=timer)
    sim.step(STEPS)
    st = sim.state()
    tol = TRAJECTORY_TOLERANCE[precision]
    np.testing.assert_allclose(out["positions"], st["positions"], rtol=0, atol=tol * 10)
    np.testing.assert_allclose(out["velocities"], st["velocities"], rtol=0, atol=tol * 10)
    # the attraction timer: the same agents on, with the same time left
    assert np.array_equal(out["attraction"] > 0, st["attraction"] > 0)
    np.testing.assert_allclose(out["timer"], st["timer"], rtol=0, atol=1e-5)
    assert (st["attraction"] > 0).any() and not np.array_equal(st["attraction"], lam)


def test_the_rasteriser_draws_the_cpu_picture(device_run):
    from taichi_school.engine import backend
    from taichi_school.render.renderer import Renderer
    precision, _, (positions, velocities), out = device_run
    backend.init_taichi("cpu", "f64")  # the test session's arch (already so when others ran)
    cpu = Renderer(160, 120, legend=False).render(positions, velocities, 10.0)
    gpu = out["image"]
    assert gpu.shape == cpu.shape == (120, 160, 3)
    np.save(Path(os.environ.get("TS_VULKAN_DEBUG", "/nonexistent")) / f"{precision}.npy",
            np.stack([cpu, gpu])) if os.environ.get("TS_VULKAN_DEBUG") else None
    differ = np.any(np.abs(gpu.astype(int) - cpu.astype(int)) > 8, axis=-1)
    # edge pixels of an arrow may fall either way by rounding: at most 1 % of the picture
    assert differ.mean() <= 0.01, f"{differ.mean():.2%} of the pixels differ"
    assert (cpu != cpu[0, 0]).any(axis=-1).mean() > 0.02  # the picture shows arrows
