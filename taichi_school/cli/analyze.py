"""``taichi-school analyze``: arguments and handler (and the pieces ``plot`` shares).

The handler parses, calls :mod:`taichi_school.analysis.table` (rows and groups) and
:mod:`taichi_school.analysis.report` (files and text), and prints: the tables on stdout,
warnings, exclusions, notes and the files written on stderr, each line ``taichi-school: ...``.
A run folder that cannot be read is skipped with a warning naming it and the reason; the
others are still tabulated and written, and the exit code is then 1 (:data:`EXIT_SKIPPED`).
Groups are never pooled across unlike runs (:func:`taichi_school.analysis.table.group_rows`);
each split the ``--group-by`` keys did not ask for is a warning naming the key, its values
and the runs; so is a set of run folders that are copies of one run
(:mod:`taichi_school.analysis.duplicates`). The formats of the tables and files:
:mod:`taichi_school.analysis.report`.
"""
from __future__ import annotations

import sys

from ..analysis.report import format_groups, format_rows, split_notes, write_outputs
from ..analysis.rundata import find_run_folders
from ..analysis.table import (
    DEFAULT_FIT_RANGE,
    DEFAULT_WINDOW,
    CONTROL_PARAMETERS,
    DUPLICATES,
    GROUP_KEYS,
    SHORT_WINDOW,
    SKIPPED,
    Analysis,
    analyze_runs,
    group_rows,
    grouping_keys,
)
from ..config.schema import InitialConfig, ModelConfig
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
                   help=f"comma-separated state-point keys to group replicas by: {', '.join(GROUP_KEYS)}, N, "
                        "any model.* key (short or dotted: zeta, model.zeta, r_a), box.L, "
                        "integrator.dt, initial.* keys, ensemble.seed, seed, precision (default: "
                        f"{','.join(GROUP_KEYS)}); 'none' for no groups. Groups are always split by N, box, "
                        "dt and window too, and by any other state-point key the runs differ in")
    p.add_argument("--out", default="analysis", metavar="PREFIX",
                   help="write PREFIX.csv (rows), PREFIX-groups.csv and PREFIX.json (default: analysis)")
    p.add_argument("--quiet", action="store_true", help="do not print the tables")


def group_key_names() -> dict:
    """Every name ``--group-by`` accepts -> the group column it stands for.

    The control parameters (``N_u``, ``lambda``, ``zeta``, also ``model.zeta`` ...), ``N`` /
    ``model.N``, ``L`` / ``box.L`` (the box), ``dt`` / ``integrator.dt`` and ``seed`` (the
    replica's seed) are row columns; every other ``model.*`` key (also by its short name,
    ``r_a``), the ``initial.*`` keys, ``ensemble.seed`` (the run's base seed) and ``precision`` /
    ``backend.precision`` are keys of a row's ``state``
    (:func:`taichi_school.analysis.table.state_point`), named by their dotted key.
    """
    names = {"N": "N", "model.N": "N", "L": "L", "box.L": "L", "dt": "dt", "integrator.dt": "dt",
             "seed": "seed", "ensemble.seed": "ensemble.seed", "precision": "precision",
             "backend.precision": "precision"}
    for p in CONTROL_PARAMETERS:
        names[p.key] = names["model." + p.key] = p.key
    for attr, f in ModelConfig.model_fields.items():
        key = f.alias or attr
        names.setdefault(key, "model." + key)
        names.setdefault("model." + key, "model." + key)
    for attr, f in InitialConfig.model_fields.items():
        names["initial." + (f.alias or attr)] = "initial." + (f.alias or attr)
    return names


def parse_group_by(text: str | None) -> tuple[str, ...]:
    """The group columns of a ``--group-by`` text: comma-separated names of
    :func:`group_key_names` (``none`` or empty: no groups). Raises
    :class:`~taichi_school.errors.UsageError` naming an unknown or repeated key and listing the
    allowed ones."""
    if text is None or text.strip().lower() in ("", "none"):
        return ()
    names = group_key_names()
    given = [k.strip() for k in text.split(",") if k.strip()]
    unknown = [k for k in given if k not in names]
    if unknown:
        raise UsageError(f"--group-by: unknown key{'s' if len(unknown) > 1 else ''} "
                         f"{', '.join(repr(k) for k in unknown)}; allowed: {', '.join(names)} "
                         "(separated by commas), or 'none'")
    keys = [names[k] for k in given]
    if len(set(keys)) != len(keys):
        raise UsageError(f"--group-by {text!r}: a key is given twice (also under another name)")
    return tuple(keys)


def print_warning(message: str) -> None:
    """A warning of the analysis, on stderr: ``taichi-school: warning: ...``."""
    print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def print_notes(analysis: Analysis) -> None:
    """The analysis's notes on stderr, except those already printed as warnings (a run
    shorter than the window, a run skipped as unreadable, copies of one run)."""
    for note in analysis.notes:
        if not any(w in note for w in (SHORT_WINDOW, SKIPPED, DUPLICATES, "not pooled, grouped by")):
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
    requested = parse_group_by(args.group_by)
    analysis = collect(args, skip_unreadable=True)
    keys = grouping_keys(analysis.rows, requested)
    for note in split_notes(analysis.rows, requested, keys):
        print_warning(note)
        analysis.notes.append(note)
    groups = group_rows(analysis.rows, requested)
    paths = write_outputs(analysis, groups, keys, args.out, requested=requested)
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
        print_skipped(analysis.skipped)
        return EXIT_SKIPPED
    return 0


def print_skipped(skipped) -> None:
    """The closing line naming the run folders left out as unreadable (``skipped``: dicts
    with their ``run``), on stderr."""
    n = len(skipped)
    print(f"{PROG}: {n} run folder{'s' if n != 1 else ''} skipped (unreadable, see the "
          f"warning{'s' if n != 1 else ''} above): " + ", ".join(s["run"] for s in skipped),
          file=sys.stderr, flush=True)
