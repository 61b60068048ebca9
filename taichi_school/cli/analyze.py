"""``taichi-school analyze``: arguments and handler (and the pieces ``plot`` shares).

The handler parses, calls :mod:`taichi_school.analysis.table` (rows and groups) and
:mod:`taichi_school.analysis.report` (files and text), and prints: the tables on stdout,
warnings, exclusions, notes and the files written on stderr, each line ``taichi-school: ...``.
A run folder that cannot be read is skipped with a warning naming it and the reason; the
others are still tabulated and written, and the exit code is then 1 (:data:`EXIT_SKIPPED`).
"""
from __future__ import annotations

import sys

from ..analysis.report import format_groups, format_rows, write_outputs
from ..analysis.rundata import find_run_folders
from ..analysis.table import (
    DEFAULT_FIT_RANGE,
    DEFAULT_WINDOW,
    GROUP_KEYS,
    SHORT_WINDOW,
    SKIPPED,
    Analysis,
    analyze_runs,
    group_rows,
)
from ..errors import UsageError
from ..files import display_path
from .common import PROG

#: Exit code of ``analyze`` when some run folders could not be read (the others were written).
EXIT_SKIPPED = 1

# --------------------------------------------------------------------------- arguments

def _window_arg(values):
    return tuple(float(v) for v in values)


def add_common_arguments(p) -> None:
    """RUN_DIR..., --window, --strict-window, --fit-range, --msd-source (analyze and plot)."""
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR",
                   help="run folders (each with observables.h5), or folders of run folders")
    p.add_argument("--window", nargs=2, type=float, metavar=("A", "B"), default=list(DEFAULT_WINDOW),
                   help="averaging window [A, B] in tau0 (default: 2500 3000, the paper's); a run "
                        "that ends before B falls back to its last sixth, with a warning")
    p.add_argument("--strict-window", action="store_true",
                   help="a run shorter than the window is an error instead of falling back")
    p.add_argument("--fit-range", nargs=2, type=float, metavar=("A", "B"),
                   default=list(DEFAULT_FIT_RANGE),
                   help="lag range [A, B] in tau0 of the fit Delta_z = 2 D_z dt^gamma (default: 5 50)")
    p.add_argument("--single-since", type=float, default=None, metavar="T",
                   help="a sample counts for p_m if it was one cluster at every record from t = T "
                        "on (default: from the first record, i.e. it kept a single cluster for the "
                        "whole run; use a later T for runs that start from separate groups)")
    p.add_argument("--msd-source", choices=("auto", "online", "trajectory", "none"), default="auto",
                   help="MSD and swirl weight from analysis.h5 (online), the GSD trajectory, or "
                        "auto: online when recorded, else the trajectory (default)")


def add_analyze_arguments(p) -> None:
    """Arguments of ``taichi-school analyze``."""
    add_common_arguments(p)
    p.add_argument("--group-by", default=",".join(GROUP_KEYS), metavar="KEYS",
                   help="comma-separated control parameters to group replicas by, from N_u, lambda, "
                        "zeta (default: N_u,lambda,zeta); 'none' for no groups")
    p.add_argument("--out", default="analysis", metavar="PREFIX",
                   help="write PREFIX.csv (rows), PREFIX-groups.csv and PREFIX.json (default: analysis)")
    p.add_argument("--quiet", action="store_true", help="do not print the tables")


def parse_group_by(text: str | None) -> tuple[str, ...]:
    if text is None or text.strip().lower() in ("", "none"):
        return ()
    keys = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in keys if k not in GROUP_KEYS]
    if bad or len(set(keys)) != len(keys):
        raise UsageError(f"--group-by {text!r}: give distinct keys from {', '.join(GROUP_KEYS)} "
                         "separated by commas, or 'none'")
    return keys


def print_warning(message: str) -> None:
    """A warning of the analysis, on stderr: ``taichi-school: warning: ...``."""
    print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def print_notes(analysis: Analysis) -> None:
    """The analysis's notes on stderr, except those already printed as warnings (a run
    shorter than the window, a run skipped as unreadable)."""
    for note in analysis.notes:
        if SHORT_WINDOW not in note and SKIPPED not in note:
            print(f"{PROG}: note: {note}", file=sys.stderr)


def print_written(paths) -> None:
    """The files written, on stderr: ``taichi-school: wrote a.csv, b.json``."""
    print(f"{PROG}: wrote " + ", ".join(display_path(p) for p in paths), file=sys.stderr, flush=True)


def collect(args, want_density: bool = False, skip_unreadable: bool = False) -> Analysis:
    """Run folders and measurements for the parsed common arguments (``skip_unreadable``:
    see :func:`~taichi_school.analysis.table.analyze_runs`)."""
    window = _window_arg(args.window)
    fit_range = _window_arg(args.fit_range)
    if not fit_range[1] > fit_range[0] > 0:
        raise UsageError(f"--fit-range {fit_range[0]:g} {fit_range[1]:g}: needs 0 < A < B")
    folders = find_run_folders(args.run_dirs)
    return analyze_runs(folders, window=window, fit_range=fit_range, strict_window=args.strict_window,
                        msd_source=args.msd_source, want_density=want_density, warn=print_warning,
                        single_since=args.single_since, skip_unreadable=skip_unreadable)


def cmd_analyze(args) -> int:
    """``taichi-school analyze``: print the tables, write CSV and JSON. Returns 0, or
    :data:`EXIT_SKIPPED` when some run folders could not be read (the others are written)."""
    keys = parse_group_by(args.group_by)
    analysis = collect(args, skip_unreadable=True)
    groups = group_rows(analysis.rows, keys)
    paths = write_outputs(analysis, groups, keys, args.out)
    if not args.quiet:
        print(format_rows(analysis.rows))
        if keys:
            print()
            print(format_groups(groups, keys))
    excluded = [r for r in analysis.rows if not r["used"]]
    for r in excluded:
        print(f"{PROG}: excluded from p_m and the group means: {r['run']} replica {r['replica']}: "
              f"{r['excluded']}", file=sys.stderr)
    print_notes(analysis)
    print_written(paths)
    if analysis.skipped:
        n = len(analysis.skipped)
        print(f"{PROG}: {n} run folder{'s' if n != 1 else ''} skipped (unreadable, see the "
              f"warning{'s' if n != 1 else ''} above): "
              + ", ".join(s["run"] for s in analysis.skipped), file=sys.stderr, flush=True)
        return EXIT_SKIPPED
    return 0
