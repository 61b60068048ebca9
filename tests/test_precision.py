"""float32 is an option: it runs the same model, close to the float64 result."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import taichi_school as ts
    precision, out = sys.argv[1], sys.argv[2]
    cfg = ts.load_config({"model": {"N": 60, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
                          "box": {"L": [10, 10, 12]}, "integrator": {"dt": 0.005, "steps": 1},
                          "initial": {"kind": "sphere", "radius": 2.0},
                          "ensemble": {"replicas": 2, "seed": 3},
                          "backend": {"arch": "cpu", "precision": precision}})
    sim = ts.Simulation(cfg)
    sim.step(40)
    st = sim.state()
    np.savez(out, positions=st["positions"], velocities=st["velocities"],
             attraction=st["attraction"], dtype=str(st["velocities"].dtype))
""")


def _run(tmp_path, precision):
    out = tmp_path / f"{precision}.npz"
    subprocess.run([sys.executable, "-c", SCRIPT, precision, str(out)], check=True,
                   capture_output=True, text=True)
    return np.load(out)


def test_float32_tracks_float64(tmp_path):
    f64, f32 = _run(tmp_path, "f64"), _run(tmp_path, "f32")
    assert str(f64["dtype"]) == "float64" and str(f32["dtype"]) == "float32"
    # 40 steps from the same start: rounding differences stay far below the model's scales.
    np.testing.assert_allclose(f32["positions"], f64["positions"], atol=1e-4)
    np.testing.assert_allclose(f32["velocities"], f64["velocities"], atol=1e-4)
    assert np.isfinite(f32["positions"]).all()
