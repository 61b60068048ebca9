"""Taichi's kernel profiler on the settled states of benchmarks/step.py.

    python benchmarks/profile.py ball            # N = 3000, R = 1, f64, 2 threads, 200 steps
    python benchmarks/profile.py school --replicas 8 --steps 100 --precision f32

Prints Taichi's per-task table (``ti.profiler.print_kernel_profiler_info``) and a
summary per offloaded task per RK4 step, plus the wall clock of the same steps
without the profiler (run the benchmark for figures to quote: the profiler adds
its own cost to every task).
"""
from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import step as bench  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("state", choices=list(bench.STATES))
    parser.add_argument("--replicas", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--precision", default="f64", choices=("f64", "f32"))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--settle", type=float, default=100.0)
    parser.add_argument("--no-profiler", action="store_true", help="wall clock only")
    parser.add_argument("--lambda", dest="lambda_", type=float, help="override lambda (0: attraction never on)")
    parser.add_argument("--full", action="store_true", help="also Taichi's own table")
    parser.add_argument("--parallel-over", choices=("replicas", "agents"),
                        help="how steps spread over the threads (default: the engine's choice)")
    args = parser.parse_args()

    import os
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    import numpy as np
    import taichi as ti
    if not args.no_profiler:
        init = ti.init

        def profiled_init(*a, **kw):  # the engine calls ti.init in one place; add the profiler there
            kw["kernel_profiler"] = True
            return init(*a, **kw)
        ti.init = profiled_init
    import taichi_school as ts
    from taichi_school.engine import launches
    launches.GRAPH_AFTER_STEPS = 0  # (the "agents" way) the step graph from the first step, as a long run has it
    cfg = bench.bench_config(args.state, 3000, args.replicas, args.threads, args.precision)
    if args.lambda_ is not None:
        cfg = ts.load_config(cfg.model_dump(by_alias=True), overrides={"model.lambda": args.lambda_})
    sim = ts.Simulation(cfg)
    if args.parallel_over:
        sim.parallel_over = args.parallel_over
    with np.load(bench.settled_path(args.state, args.settle)) as data:
        attraction = data["attraction"][0] * (0 if args.lambda_ == 0 else 1)
        sim.set_state(data["wrapped_positions"][0], data["velocities"][0], attraction,
                      data["timer"][0], images=data["images"][0])
    sim.step(20)
    sim.state()
    if not args.no_profiler:
        ti.profiler.clear_kernel_profiler_info()
    start = time.perf_counter()
    sim.step(args.steps)
    sim.state()
    wall = time.perf_counter() - start
    st = sim.state()
    print(f"{args.state}: R = {args.replicas}, {args.precision}, {args.threads} threads, over {sim.parallel_over}, "
          f"{args.steps} steps: "
          f"{1e3 * wall / args.steps:.2f} ms/step wall, "
          f"{args.replicas * 3000 * args.steps / wall:,.0f} agent-RK4-steps/s, "
          f"attraction on {float((st['attraction'] > 0).mean()):.3f}, exact steps {sim.exact_steps_taken}")
    if args.no_profiler:
        return
    if args.full:
        ti.profiler.print_kernel_profiler_info("count")
    rows = collections.OrderedDict()
    # Public summary: the statistical records (name, count, total time).
    from taichi.profiler.kernel_profiler import get_default_kernel_profiler
    prof = get_default_kernel_profiler()
    prof._update_records()
    prof._count_statistics()
    for name, rec in prof._statistical_results.items():
        rows[name] = (rec.counter, rec.total_time)
    total = sum(t for _, t in rows.values())
    print(f"{'task':<60} {'calls/step':>10} {'ms/step':>9} {'share':>6}")
    for name, (count, t) in sorted(rows.items(), key=lambda kv: -kv[1][1]):
        if t < 0.002 * total:
            continue
        print(f"{name:<60} {count / args.steps:>10.2f} {t / args.steps:>9.3f} {t / total:>6.1%}")
    print(f"{'total in tasks':<60} {'':>10} {total / args.steps:>9.3f}")


if __name__ == "__main__":
    main()
