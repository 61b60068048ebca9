"""``taichi-school export``: arguments and handler.

``taichi-school export RUN_OR_SWEEP [--format csv|parquet] [-o PATH]`` writes one tidy
table of the scalar observables, one row per (run, replica, record)
(:mod:`taichi_school.analysis.export`), and prints the path written and its row count on
stderr. As in ``analyze``, a run folder among several that cannot be read is skipped with a
warning naming it and the reason; the others are written, and the exit code is then 1
(:data:`~taichi_school.cli.analyze.EXIT_SKIPPED`).
"""
from __future__ import annotations

import sys

from ..files import display_path
from .analyze import EXIT_SKIPPED, print_skipped, print_warning
from .common import PROG

FORMATS = ("csv", "parquet")


def add_export_arguments(p) -> None:
    """Arguments of ``taichi-school export``."""
    p.add_argument("folder", metavar="RUN_OR_SWEEP",
                   help="a run folder, or a folder of run folders (a sweep; a signac project's "
                        "jobs under workspace/ count)")
    p.add_argument("--format", choices=FORMATS, default="csv",
                   help="csv (default) or parquet (needs pyarrow)")
    p.add_argument("-o", "--output", default=None, metavar="PATH",
                   help="the file to write (default: RUN_OR_SWEEP/observables.csv or .parquet)")


def cmd_export(args) -> int:
    """``taichi-school export``: write the table, print ``wrote PATH (K rows)`` on stderr.
    Returns 0, or :data:`~taichi_school.cli.analyze.EXIT_SKIPPED` when some run folders could
    not be read (each named in a warning; the others are written)."""
    from ..analysis.export import export
    skipped: list = []
    path, rows = export(args.folder, args.format, args.output, warn=print_warning, skipped=skipped)
    print(f"{PROG}: wrote {display_path(path)} ({rows} row{'s' if rows != 1 else ''})",
          file=sys.stderr, flush=True)
    if skipped:
        print_skipped(skipped)
        return EXIT_SKIPPED
    return 0
