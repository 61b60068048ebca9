"""``taichi-school sweep`` and ``taichi-school status``: arguments and handlers."""
from __future__ import annotations

import argparse
import sys

from .common import PROG


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """``--executor`` (a registered executor's name) and, per executor, a group of its flags.

    A flag two executors declare is added once, in the first one's group; its value
    reaches both."""
    from ..sweep.registry import DEFAULT_EXECUTOR, executor_classes
    classes = executor_classes()
    p.add_argument("--executor", choices=[c.name for c in classes], default=DEFAULT_EXECUTOR,
                   help="; ".join(f"{c.name}: {c.help}" + (" (default)" if c.name == DEFAULT_EXECUTOR else "")
                                  for c in classes))
    added = set()
    for cls in classes:
        flags = [a for a in cls.arguments if a.flag not in added]
        if not flags:
            continue
        fields = cls.Options.model_fields if cls.Options is not None else {}
        over = [a.flag for a in cls.arguments if a.dest in fields]
        note = (f"; the sweep file's {cls.name}: section gives the defaults of {', '.join(over)}"
                if over else "")
        g = p.add_argument_group(f"{cls.name} executor", f"with --executor {cls.name}{note}")
        for a in flags:
            a.add_to(g)
            added.add(a.flag)


def executor_settings(args: argparse.Namespace) -> dict:
    """The values of the flags of the executor ``args.executor`` names, by setting name."""
    from ..sweep.registry import get_executor
    return {a.dest: getattr(args, a.dest) for a in get_executor(args.executor).arguments}


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="sweep file (YAML: base config, grid, samples ...)")
    p.add_argument("--out", metavar="DIR", help="the sweep's data space (default: renders/sweeps/<name>); "
                   "it may hold your own files: the tool's own are in DIR/.taichi-school/")
    p.add_argument("--scale", metavar="NAME", help="a named scale of the file (its scales: section)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the jobs, their agent-steps and the time estimate; run nothing")
    p.add_argument("--rate", type=float, metavar="AGENT_STEPS_PER_S",
                   help="the rate the --dry-run estimate uses (default: measured, else the benchmark)")
    add_executor_arguments(p)


def cmd_sweep(args: argparse.Namespace) -> int:
    from ..sweep import run_sweep
    result = run_sweep(args.file, args.out, executor=args.executor, dry_run=args.dry_run,
                       scale=args.scale, rate=args.rate, **executor_settings(args))
    if result.text:
        print(result.text)
        return result.exit_code
    if result.finished:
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
    p.add_argument("--dry-run", action="store_true", help="print the jobs, agent-steps and time estimate")
    add_executor_arguments(p)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ..reproduce import reproduce
    return reproduce(args.figure, args.scale, out=args.out, executor=args.executor,
                     dry_run=args.dry_run, **executor_settings(args))
