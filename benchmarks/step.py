"""Agent-RK4-steps per second of the engine (R x N x RK4 steps / wall second).

    python benchmarks/step.py                   # the targets' table: both settled states, R = 1, 8, f64, f32
    python benchmarks/step.py --repeat 3        # each row 3 times (interleaved), min - max and median
    python benchmarks/step.py --quick           # R = 1, f64 only
    python benchmarks/step.py --arch cuda       # the same table on a GPU (R = 1, 8, 64)
    python benchmarks/step.py --scaling         # also N = 300 and 30000 from a fresh sphere

The states are two settled schools (N = 3000, box 40 x 40 x 50, from the sphere of
radius 8, settled for ``--settle`` = 100 time units in f64 on the CPU):

- ``ball``: a rotating ball, N_u = 1, lambda = 9, zeta = 0.1;
- ``school``: a polarized school, N_u = 3, lambda = 9, zeta = 2.

The settled states are kept in ``benchmarks/settled-<state>-N3000-t<settle>.npz``
(ignored by git) and made on first use (about a minute each). Every replica of a
batch starts from the same settled state. Each measurement runs in its own
process (Taichi's thread count, precision and arch are fixed per process), so
its figure includes nothing of the others; rows are interleaved when repeated.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: The two settled states: name -> (N_u, lambda, zeta, description).
STATES = {
    "ball": (1, 9.0, 0.1, "rotating ball"),
    "school": (3, 9.0, 2.0, "polarized school"),
}


def settled_path(state: str, t_settle: float) -> Path:
    return HERE / f"settled-{state}-N3000-t{t_settle:g}.npz"


def bench_config(state: str | None, N: int, replicas: int, threads, precision: str, arch: str = "cpu"):
    import taichi_school as ts
    N_u, lam, zeta, _ = STATES[state or "school"]
    scale = (N / 3000) ** (1 / 3)
    L = [40 * max(scale, 1.0), 40 * max(scale, 1.0), 50 * max(scale, 1.0)]
    return ts.load_config({
        "name": f"bench-{state or 'sphere'}-N{N}",
        "model": {"N": N, "N_u": N_u, "lambda": lam, "zeta": zeta},
        "box": {"L": L},
        "integrator": {"dt": 0.005, "steps": 1},
        "initial": {"kind": "sphere", "radius": 8.0 * scale},
        "ensemble": {"replicas": replicas, "seed": 1},
        "backend": {"arch": arch, "precision": precision, "threads": threads},
    })


def settle(state: str, t_settle: float, threads) -> None:
    """Run ``state`` from the sphere for ``t_settle`` and save it (CPU, f64)."""
    import taichi_school as ts
    cfg = bench_config(state, 3000, 1, threads, "f64")
    sim = ts.Simulation(cfg)
    steps = int(round(t_settle / cfg.integrator.dt))
    start = time.perf_counter()
    for done in range(0, steps, 2000):
        sim.step(min(2000, steps - done))
        print(f"  settling {state}: t = {sim.time:.0f} / {t_settle:g}", file=sys.stderr, flush=True)
    path = settled_path(state, t_settle)
    sim.save_state(path)
    print(f"settled {state} for t = {t_settle:g} in {time.perf_counter() - start:.0f} s -> {path}",
          file=sys.stderr)


def measure(state: str | None, N: int, replicas: int, threads, precision: str, arch: str,
            seconds: float, t_settle: float, parallel_over: str | None = None) -> dict:
    """One measurement (runs inside a child process). ``state`` None: a fresh sphere;
    ``parallel_over`` None: the engine's choice (Simulation.parallel_over)."""
    import numpy as np
    import taichi_school as ts
    from taichi_school.engine import launches
    # (The "agents" way) the step graph from the first step, as a long run has it (a
    # Simulation makes it once GRAPH_AFTER_STEPS steps have run; its making is counted in
    # first_step_s).
    launches.GRAPH_AFTER_STEPS = 0
    t0 = time.perf_counter()
    cfg = bench_config(state, N, replicas, threads, precision, arch)
    sim = ts.Simulation(cfg)
    if parallel_over:
        sim.parallel_over = parallel_over
    if state is not None:
        with np.load(settled_path(state, t_settle)) as data:
            sim.set_state(data["wrapped_positions"][0], data["velocities"][0], data["attraction"][0],
                          data["timer"][0], images=data["images"][0])
    sim.step(1)  # compile
    sim.state()
    first_step = time.perf_counter() - t0
    sim.step(20)  # warm up
    sim.state()
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        sim.step(20)
        steps += 20
    st = sim.state()  # waits for the device
    wall = time.perf_counter() - start
    return {"state": state or "sphere", "N": N, "R": replicas, "threads": threads, "precision": precision,
            "arch": arch, "steps": steps, "wall_s": wall, "agent_steps_per_s": replicas * N * steps / wall,
            "ms_per_step": 1e3 * wall / steps, "first_step_s": first_step,
            "attraction_on": float((st["attraction"] > 0).mean()), "parallel_over": sim.parallel_over,
            "exact_steps": sim.exact_steps_taken}


def machine() -> str:
    """CPU model and the cores this process may use (and the GPU, where Taichi runs on one)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{model}, {cores} cores ({os.cpu_count()} online), {platform.system()} {platform.release()}"


def gpu_name(arch: str) -> str:
    if arch == "cuda":
        try:
            out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                                 capture_output=True, text=True, timeout=20)
            return out.stdout.strip().splitlines()[0]
        except (OSError, IndexError, subprocess.SubprocessError):
            return "unknown CUDA device"
    return "" if arch == "cpu" else f"{arch} device"


def run_child(spec: dict, args) -> dict | str:
    out = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec), "--seconds", str(args.seconds),
                          "--settle", str(args.settle)], capture_output=True, text=True)
    if out.returncode != 0:
        return "failed: " + out.stderr.strip()[-300:].replace("\n", " | ")
    return json.loads(out.stdout.strip().splitlines()[-1])


def span(values, fmt="{:,.0f}") -> str:
    if len(values) == 1:
        return fmt.format(values[0])
    return f"{fmt.format(min(values))} - {fmt.format(max(values))} (median {fmt.format(statistics.median(values))})"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arch", default="cpu", choices=("cpu", "cuda", "vulkan"))
    parser.add_argument("--threads", type=int, default=2, help="CPU threads (default 2; ignored on GPUs)")
    parser.add_argument("--replicas", type=int, nargs="+", help="batch sizes (default 1 8; GPUs 1 8 64)")
    parser.add_argument("--precision", nargs="+", default=["f64", "f32"], choices=("f64", "f32"))
    parser.add_argument("--states", nargs="+", default=list(STATES), choices=list(STATES))
    parser.add_argument("--settle", type=float, default=100.0, help="time units the states settle (default 100)")
    parser.add_argument("--seconds", type=float, default=4.0, help="timed seconds per measurement")
    parser.add_argument("--repeat", type=int, default=1, help="measurements per row, interleaved (default 1)")
    parser.add_argument("--quick", action="store_true", help="only R = 1, f64")
    parser.add_argument("--scaling", action="store_true", help="also N = 300 and 30000 from a fresh sphere")
    parser.add_argument("--parallel-over", choices=("replicas", "agents"),
                        help="how steps spread over the threads (default: the engine's choice per row)")
    parser.add_argument("--json", help="also write every measurement to this JSON file")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        spec = json.loads(args.child)
        print(json.dumps(measure(**spec, seconds=args.seconds, t_settle=args.settle)))
        return
    threads = args.threads if args.arch == "cpu" else None
    for state in args.states:
        if not settled_path(state, args.settle).exists():
            subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(HERE)!r}); import step; "
                            f"step.settle({state!r}, {args.settle!r}, {args.threads!r})"], check=True)
    replicas = args.replicas or ([1, 8] if args.arch == "cpu" else [1, 8, 64])
    precisions = args.precision
    if args.quick:
        replicas, precisions = [1], ["f64"]
    rows = [(s, 3000, R, p) for s in args.states for R in replicas for p in precisions]
    if args.scaling:
        rows += [(None, 300, 1, "f64"), (None, 30000, 1, "f64")]
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    import taichi
    print(f"taichi-school step benchmark, {time.strftime('%Y-%m-%d')}; Taichi {'.'.join(map(str, taichi.__version__))}"
          f", arch {args.arch}" + (f", {threads} threads" if threads else f", {gpu_name(args.arch)}"))
    print(f"machine: {machine()}")
    print(f"states: N = 3000, box 40x40x50, settled t = {args.settle:g} from the sphere of radius 8; "
          f"{args.seconds:g} s per measurement, {args.repeat} measurement(s) per row, each in its own process")
    results: dict = {row: [] for row in rows}
    for _ in range(args.repeat):
        for row in rows:
            state, N, R, precision = row
            results[row].append(run_child({"state": state, "N": N, "replicas": R, "threads": threads,
                                           "precision": precision, "arch": args.arch,
                                           "parallel_over": args.parallel_over}, args))
    header = (f"{'state':<17} {'N':>6} {'R':>3} {'prec':>4} {'agent-RK4-steps/s':>40} {'ms/step':>14} "
              f"{'attr on':>7} {'1st step s':>10}  parallel over")
    print(header)
    for row in rows:
        state, N, R, precision = row
        good = [m for m in results[row] if isinstance(m, dict)]
        label = f"{STATES[state][3]}" if state else "fresh sphere"
        if not good:
            print(f"{label:<17} {N:>6} {R:>3} {precision:>4}  {results[row][0]}")
            continue
        rate = span([m["agent_steps_per_s"] for m in good])
        ms = span([m["ms_per_step"] for m in good], "{:.2f}")
        if len(good) > 1:
            ms = f"{min(m['ms_per_step'] for m in good):.2f}-{max(m['ms_per_step'] for m in good):.2f}"
        attraction = statistics.median(m["attraction_on"] for m in good)
        first = statistics.median(m["first_step_s"] for m in good)
        way = "/".join(sorted({m.get("parallel_over", "agents") for m in good}))
        print(f"{label:<17} {N:>6} {R:>3} {precision:>4} {rate:>40} {ms:>14} {attraction:>7.3f} {first:>10.1f}"
              f"  {way}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({" ".join(map(str, k)): v for k, v in results.items()}, indent=1))


if __name__ == "__main__":
    main()
