"""``taichi-school export``: arguments and handler.

``taichi-school export RUN_OR_SWEEP [--format csv|parquet] [-o PATH]`` writes one tidy
table of the scalar observables, one row per (run, replica, record)
(:mod:`taichi_school.analysis.export`), and prints the path written and its row count on
stderr.
"""
from __future__ import annotations

import sys

from ..files import display_path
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
    """``taichi-school export``: write the table, print ``wrote PATH (K rows)`` on stderr."""
    from ..analysis.export import export
    path, rows = export(args.folder, args.format, args.output)
    print(f"{PROG}: wrote {display_path(path)} ({rows} row{'s' if rows != 1 else ''})",
          file=sys.stderr, flush=True)
    return 0
