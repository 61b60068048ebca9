"""Benchmark: milliseconds per frame of the arrow renderer (PNG/MP4 encoding excluded).

    python benchmarks/render.py                    # N = 300, 3000, 30000 at 1280x720, 1 and 2 threads
    python benchmarks/render.py --threads 2 --sizes 1920x1080 --supersample 2
    python benchmarks/render.py --arch cuda --precision f32

Each thread count runs in its own process (Taichi is one runtime per process).
The states are rotating rings (tori) whose volume grows with N, viewed by the
default auto-fitted perspective camera, with the legend and a label drawn.
"frame" is ``Renderer.render`` (unwrapping, camera fit, the kernel, legend
and label); "kernel" is the Taichi kernel alone (clear, rasterise, resolve).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def torus_state(N: int, seed: int = 0, L: float = 200.0):
    import numpy as np
    rng = np.random.default_rng(seed)
    s = (N / 3000.0) ** (1.0 / 3.0)
    R, r = 8.0 * s, 1.5 * s
    phi = rng.uniform(0, 2 * np.pi, N)
    rho = np.sqrt(rng.uniform(0, 1, N)) * r
    th = rng.uniform(0, 2 * np.pi, N)
    x = np.stack([(R + rho * np.cos(th)) * np.cos(phi), (R + rho * np.cos(th)) * np.sin(phi),
                  rho * np.sin(th)], axis=1)
    v = np.stack([-np.sin(phi), np.cos(phi), 0.15 * rng.normal(size=N)], axis=1)
    return np.mod(x + 0.5 * L, L), v, L


def worker(args) -> dict:
    import numpy as np
    from taichi_school.engine.backend import init_taichi
    init_taichi(args.arch, args.precision, threads=args.threads_one)
    import taichi as ti
    from taichi_school.render.renderer import Renderer

    out = {"threads": args.threads_one, "arch": args.arch, "results": []}
    for size in args.sizes:
        W, H = (int(t) for t in size.lower().split("x"))
        r = Renderer(W, H, supersample=args.supersample)
        t0 = time.perf_counter()
        x, v, L = torus_state(args.N[0])
        r.render(x, v, L)
        out.setdefault("compile_s", time.perf_counter() - t0)
        for N in args.N:
            x, v, L = torus_state(N)
            label = dict(t=123.4, N_u=8, lam=0.5, zeta=1.0, N=N)
            r.render(x, v, L, label=label)  # warm (capacity, caches)
            best = float("inf")
            for _ in range(args.repeat):
                t = time.perf_counter()
                for _ in range(args.frames):
                    r.render(x, v, L, label=label)
                ti.sync()
                best = min(best, (time.perf_counter() - t) / args.frames)
            # the kernel alone, with the arguments of the last frame
            captured = {}
            draw = r.raster.draw_frame
            r.raster.draw_frame = lambda *a: captured.setdefault("a", a)
            try:
                r.render(x, v, L, label=label)
            finally:
                r.raster.draw_frame = draw
            prims, words, frame, style, fields = captured["a"]
            kbest = float("inf")
            for _ in range(args.repeat):
                t = time.perf_counter()
                for _ in range(args.frames):
                    frame = frame._replace(half=1 - frame.half)  # alternate key halves, as render() does
                    draw(prims, words, frame, style, fields)
                ti.sync()
                kbest = min(kbest, (time.perf_counter() - t) / args.frames)
            r.raster.clear_keys(r.key, r.wide)  # both halves clean again for render()
            out["results"].append({"size": f"{W}x{H}", "N": N, "frame_ms": 1e3 * best,
                                   "kernel_ms": 1e3 * kbest})
        r.close()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--N", type=int, nargs="+", default=[300, 3000, 30000])
    p.add_argument("--sizes", nargs="+", default=["1280x720"])
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--arch", default="cpu")
    p.add_argument("--precision", default="f32")
    p.add_argument("--supersample", type=int, default=1)
    p.add_argument("--frames", type=int, default=10, help="frames per timing")
    p.add_argument("--repeat", type=int, default=5, help="timings per case (the best is kept)")
    p.add_argument("--threads-one", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--json", action="store_true", help="print JSON lines only")
    args = p.parse_args(argv)

    if args.threads_one is not None:
        print(json.dumps(worker(args)))
        return 0

    rows = []
    for t in args.threads:
        cmd = [sys.executable, os.path.abspath(__file__), "--threads-one", str(t),
               "--N", *map(str, args.N), "--sizes", *args.sizes, "--arch", args.arch,
               "--precision", args.precision, "--supersample", str(args.supersample),
               "--frames", str(args.frames), "--repeat", str(args.repeat)]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            sys.stderr.write(res.stderr)
            return res.returncode
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    print(f"arrow renderer, arch={args.arch}, precision={args.precision}, "
          f"supersample={args.supersample}, {os.cpu_count()} CPUs; best of {args.repeat} x {args.frames} frames")
    print(f"{'threads':>7} {'size':>10} {'N':>7} {'frame ms':>9} {'kernel ms':>10}")
    for r in rows:
        for q in r["results"]:
            print(f"{r['threads'] if r['threads'] is not None else '-':>7} {q['size']:>10} {q['N']:>7} "
                  f"{q['frame_ms']:9.2f} {q['kernel_ms']:10.2f}")
        print(f"        (first frame incl. compile: {r['compile_s']:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
