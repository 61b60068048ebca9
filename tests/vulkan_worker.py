"""The Vulkan half of tests/test_vulkan.py, in its own process (Taichi runs one arch per
process): ``python tests/vulkan_worker.py INPUT.npz OUTPUT.npz PRECISION``.

INPUT holds a config (JSON), a state (positions, velocities, attraction, timer, each
(R, N, ...)), a step count and a picture to draw; OUTPUT gets the acceleration terms of
that state, the state after the steps and the picture, all computed on arch vulkan."""
from __future__ import annotations

import json
import sys

import numpy as np


def main(src: str, dst: str, precision: str) -> None:
    import taichi as ti

    import taichi_school as ts
    from taichi_school.render.renderer import Renderer
    with np.load(src) as data:
        inp = {k: data[k] for k in data.files}
    cfg = json.loads(str(inp["config"]))
    cfg["backend"] = {"arch": "vulkan", "precision": precision}
    sim = ts.Simulation(ts.load_config(cfg))
    arch = str(ti.lang.impl.current_cfg().arch)
    sim.set_state(inp["positions"], inp["velocities"], attraction=inp["attraction"], timer=inp["timer"])
    terms = sim.acceleration_terms()
    idx, count = sim.neighbour_lists()
    shells = sim.attraction_shell_sizes()
    sim.step(int(inp["steps"]))
    st = sim.state()
    renderer = Renderer(int(inp["size"][0]), int(inp["size"][1]), legend=False)
    image = renderer.render(inp["picture_positions"], inp["picture_velocities"], inp["box"])
    np.savez(dst, arch=np.array(arch), **{f"term_{k}": np.asarray(v) for k, v in terms.items()},
             neighbour_index=idx, neighbour_count=count, shell_size=shells,
             positions=st["positions"], velocities=st["velocities"], attraction=st["attraction"],
             timer=st["timer"], image=image)


if __name__ == "__main__":
    main(*sys.argv[1:4])
