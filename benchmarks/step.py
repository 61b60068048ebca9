"""Agent-steps per second of the engine (R x N x RK4 steps / wall second).

    python benchmarks/step.py                 # the full table (several minutes)
    python benchmarks/step.py --quick         # R=1, both thread counts, f64 only
    python benchmarks/step.py --settle 100    # settle the N=3000 school for longer

The N = 3000 school is measured settled: the first call runs the paper's
parameters (N_u = 3, lambda = 9, zeta = 0.5, box 40x40x50, sphere of radius 8)
for ``--settle`` time units and keeps the state in
``benchmarks/settled-N3000.npz`` (ignored by git); later calls load it. Each
measurement runs in its own process, since Taichi's thread count and
precision are fixed per process. The N scaling rows (300, 3000, 30000) start
from a fresh sphere at the same density in a box scaled with N^(1/3).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SETTLED = HERE / "settled-N3000.npz"


def paper_config(N: int, replicas: int, threads: int, precision: str, kind: str = "sphere"):
    import taichi_school as ts
    scale = (N / 3000) ** (1 / 3)
    L = [40 * max(scale, 1.0), 40 * max(scale, 1.0), 50 * max(scale, 1.0)]
    return ts.load_config({
        "name": f"bench-N{N}",
        "model": {"N": N, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
        "box": {"L": L},
        "integrator": {"dt": 0.005, "steps": 1},
        "initial": {"kind": kind, "radius": 8.0 * scale} if kind == "sphere" else {"kind": kind},
        "ensemble": {"replicas": replicas, "seed": 1},
        "backend": {"arch": "cpu", "precision": precision, "threads": threads},
    })


def settle(t_settle: float):
    import taichi_school as ts
    cfg = paper_config(3000, 1, 2, "f64")
    sim = ts.Simulation(cfg)
    steps = int(round(t_settle / cfg.integrator.dt))
    start = time.perf_counter()
    chunk = 1000
    for done in range(0, steps, chunk):
        sim.step(min(chunk, steps - done))
        print(f"  settling: t = {sim.time:.0f} / {t_settle:.0f}", file=sys.stderr, flush=True)
    sim.save_state(SETTLED)
    print(f"settled N=3000 for t = {t_settle} in {time.perf_counter() - start:.0f} s -> {SETTLED}",
          file=sys.stderr)


def measure(N: int, replicas: int, threads: int, precision: str, seconds: float) -> dict:
    """One measurement (runs inside a child process)."""
    import numpy as np
    import taichi_school as ts
    cfg = paper_config(N, replicas, threads, precision)
    sim = ts.Simulation(cfg)
    if N == 3000 and SETTLED.exists():
        with np.load(SETTLED) as data:
            sim.set_state(data["positions"][0], data["velocities"][0], data["attraction"][0],
                          data["timer"][0])
    sim.step(5)  # compile and warm up
    sim.state()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        sim.step(20)
        steps += 20
    sim.state()  # waits for the device
    wall = time.perf_counter() - start
    st = sim.state()
    return {"N": N, "R": replicas, "threads": threads, "precision": precision, "steps": steps,
            "wall_s": wall, "agent_steps_per_s": replicas * N * steps / wall,
            "attraction_on": float((st["attraction"] > 0).mean()),
            "settled": bool(N == 3000 and SETTLED.exists())}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--settle", type=float, default=50.0, help="time units to settle N=3000 (default 50)")
    parser.add_argument("--seconds", type=float, default=4.0, help="timed seconds per row")
    parser.add_argument("--quick", action="store_true", help="only R=1, f64, threads 1 and 2")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(**json.loads(args.child), seconds=args.seconds)))
        return
    if not SETTLED.exists():
        settle(args.settle)
    rows = [(3000, 1, 1, "f64"), (3000, 1, 2, "f64")]
    if not args.quick:
        rows += [(3000, 8, 2, "f64"), (3000, 1, 2, "f32"), (3000, 8, 2, "f32"), (3000, 8, 1, "f64"),
                 (300, 1, 2, "f64"), (30000, 1, 2, "f64")]
    print(f"{'N':>6} {'R':>3} {'threads':>7} {'prec':>4} {'agent-steps/s':>14} {'attraction on':>13}  start")
    for N, R, threads, precision in rows:
        spec = json.dumps({"N": N, "replicas": R, "threads": threads, "precision": precision})
        out = subprocess.run([sys.executable, __file__, "--child", spec, "--seconds", str(args.seconds)],
                             capture_output=True, text=True)
        if out.returncode != 0:
            print(f"{N:>6} {R:>3} {threads:>7} {precision:>4}  failed: {out.stderr.strip()[-300:]}")
            continue
        row = json.loads(out.stdout.strip().splitlines()[-1])
        start = "settled" if row["settled"] else "fresh sphere"
        print(f"{N:>6} {R:>3} {threads:>7} {precision:>4} {row['agent_steps_per_s']:>14,.0f} "
              f"{row['attraction_on']:>13.3f}  {start}", flush=True)


if __name__ == "__main__":
    main()
