"""``taichi-school sweep`` and ``taichi-school status``: arguments and handlers."""
from __future__ import annotations

import argparse
import sys

from .common import PROG


SLURM_OPTIONS = ("partition", "time_min", "cpus_per_task", "mem_gb", "account")


def add_slurm_options(p: argparse.ArgumentParser) -> None:
    """The flags that override a sweep file's ``slurm:`` section (:data:`SLURM_OPTIONS`)."""
    g = p.add_argument_group("slurm options (override the sweep file's slurm: section)")
    g.add_argument("--partition")
    g.add_argument("--time-min", type=int, dest="time_min", metavar="MIN")
    g.add_argument("--cpus-per-task", type=int, dest="cpus_per_task", metavar="N")
    g.add_argument("--mem-gb", type=float, dest="mem_gb", metavar="GB")
    g.add_argument("--account")


def slurm_options(args: argparse.Namespace) -> dict:
    return {k: getattr(args, k) for k in SLURM_OPTIONS}


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="sweep file (YAML: base config, grid, samples ...)")
    p.add_argument("--out", metavar="DIR", help="the sweep's data space (default: renders/sweeps/<name>)")
    p.add_argument("--executor", choices=("local", "slurm"), default="local",
                   help="local: worker processes on this machine (default); slurm: a SLURM job array")
    p.add_argument("--jobs", type=int, metavar="K",
                   help="local: jobs run at once (default: the file's local.jobs, else one per core); "
                        "the cores are split between them")
    p.add_argument("--scale", metavar="NAME", help="a named scale of the file (its scales: section)")
    p.add_argument("--wait", action="store_true",
                   help="slurm: block until every job has ended, then print the status table")
    p.add_argument("--dry-run", action="store_true",
                   help="print the jobs, their agent-steps and the time estimate; run nothing")
    p.add_argument("--rate", type=float, metavar="AGENT_STEPS_PER_S",
                   help="the rate the --dry-run estimate uses (default: measured, else the benchmark)")
    p.add_argument("--progress", choices=("auto", "bar", "log", "none"), default="auto",
                   help="progress display of the local executor (default: auto)")
    add_slurm_options(p)


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..errors import UsageError
    from ..sweep import run_sweep
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be >= 1")
    options = slurm_options(args)
    result = run_sweep(args.file, args.out, executor=args.executor, jobs=args.jobs, wait=args.wait,
                       dry_run=args.dry_run, scale=args.scale, progress=args.progress,
                       rate=args.rate, slurm_options=options)
    if result.text:
        print(result.text)
        return result.exit_code
    if args.executor == "local" or args.wait:
        return _print_status(result.plan.folder) if result.exit_code == 0 else result.exit_code
    return result.exit_code


def _print_status(folder) -> int:
    from ..sweep.status import format_status, sweep_status
    rows = sweep_status(folder)
    print(format_status(rows))
    complete = all(r.counts["completed"] == r.samples for r in rows)
    return 0 if complete else 1


def add_status_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("folder", metavar="SWEEP_DIR", help="a sweep's data space (renders/sweeps/<name>)")


def cmd_status(args: argparse.Namespace) -> int:
    code = _print_status(args.folder)
    if code:
        print(f"{PROG}: not every sample is completed; run the sweep command again to go on",
              file=sys.stderr)
    return code


def add_job_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("folder", metavar="JOB_FOLDER")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--progress", choices=("auto", "bar", "log", "none"), default="log")


def cmd_job(args: argparse.Namespace) -> int:
    """The hidden ``sweep-job`` command: one job of a sweep (the executors start it)."""
    from ..run.signals import take_early
    from ..sweep.worker import run_job
    return run_job(args.folder, args.threads, args.progress, signals=take_early())


def add_reproduce_arguments(p: argparse.ArgumentParser) -> None:
    from ..reproduce import FIGURES, SCALES
    p.add_argument("figure", metavar="FIG", help=f"{', '.join(FIGURES)} or all")
    p.add_argument("--scale", choices=SCALES, default="smoke",
                   help="smoke (minutes, proves the pipeline; default), laptop (N = 3000, hours on 2 "
                        "cores) or paper (the paper's sweep)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: renders/reproduce/<fig>-<scale>; the runs go to DIR/sweep; with all, DIR/<fig>-<scale>)")
    p.add_argument("--executor", choices=("local", "slurm"), default="local")
    p.add_argument("--jobs", type=int, metavar="K",
                   help="local: jobs run at once (default: one per core; the cores are split between them)")
    p.add_argument("--wait", action="store_true", help="slurm: wait for the jobs, then draw")
    p.add_argument("--dry-run", action="store_true", help="print the jobs, agent-steps and time estimate")
    p.add_argument("--progress", choices=("auto", "bar", "log", "none"), default="auto")
    add_slurm_options(p)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ..reproduce import reproduce
    options = slurm_options(args)
    return reproduce(args.figure, args.scale, out=args.out, executor=args.executor, jobs=args.jobs,
                     wait=args.wait, dry_run=args.dry_run, progress=args.progress, slurm_options=options)
