"""The ``taichi-school`` command table and entry point.

Every subcommand is one module of this package (``run``, ``configs``, ``analyze``,
``plot``, ``pictures`` for ``render`` and ``figure``) that defines its arguments
and its handler; this module lists them in one table, :data:`COMMANDS`, in the
order ``taichi-school --help`` shows them. :func:`register` adds one (its handler
may also be a ``"module:function"`` string, imported only when it runs)::

    register("render", "render pictures of a run", add_render_arguments, cmd_render)

A handler takes the parsed ``argparse.Namespace`` and returns the exit code.
Library code raises the types of :mod:`taichi_school.errors` for a user's
mistake (a missing file, a bad ``--set`` key or value, an existing run folder);
:func:`main` is the one place that prints them, as a ``taichi-school: error: ...``
line on stderr (a config error: one line per problem), returning 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from dataclasses import dataclass
from typing import Callable, Union

from ..errors import ConfigError, TaichiSchoolError
from ..run.signals import EarlyStop, early_stop_line, install_early
from .analyze import add_analyze_arguments, cmd_analyze
from .common import PROG
from .configs import add_configs_arguments, cmd_configs
from .export import add_export_arguments, cmd_export
from .pictures import add_figure_arguments, add_render_arguments, cmd_figure, cmd_render
from .plot import add_plot_arguments, cmd_plot
from .run import add_run_arguments, cmd_run


@dataclass
class Command:
    """One subcommand: ``name``, one-line ``help``, ``add_arguments(parser)``
    and ``handler(args) -> int``; both may be callables or ``"module:function"``
    strings (argument modules are imported when the parser is built, so keep
    them light: no Taichi or matplotlib at their import)."""
    name: str
    help: str
    add_arguments: Union[Callable[[argparse.ArgumentParser], None], str, None]
    handler: Union[Callable[[argparse.Namespace], int], str]
    description: str | None = None

    def resolve(self) -> Callable[[argparse.Namespace], int]:
        return _resolve(self.handler)

    def add_to(self, parser: argparse.ArgumentParser):
        if self.add_arguments is not None:
            _resolve(self.add_arguments)(parser)


def _resolve(target):
    """A callable, or the object named by ``"module:function"`` (imported now)."""
    if callable(target):
        return target
    module, _, func = target.partition(":")
    return getattr(importlib.import_module(module), func)


#: The commands that run a simulation: the early signal handlers pass to the run.
RUN_COMMANDS = ("run", "sweep-job")
#: Every subcommand, in the order ``taichi-school --help`` lists them.
COMMANDS: dict[str, Command] = {}


def register(name: str, help: str, add_arguments=None, handler=None, description: str | None = None):
    """Add a subcommand to :data:`COMMANDS`; usable as a decorator of the handler."""
    def put(h):
        COMMANDS[name] = Command(name, help, add_arguments, h, description)
        return h
    if handler is not None:
        return put(handler)
    return put


register("run", "run a simulation into its run folder", add_run_arguments, cmd_run,
         description="Run a config to its end, recording observables.h5, trajectory GSD files, "
                     "checkpoint.npz and run.json in one folder. Ctrl-C (or SIGTERM) stops cleanly "
                     "with a checkpoint; --resume continues.")


register("configs", "list the shipped configs (or print one)", add_configs_arguments, cmd_configs,
         description="List the configs shipped in the package; each name is accepted wherever a "
                     "config path is (taichi-school run NAME).")


register("analyze", "tabulate the paper's measurements of run folders (CSV and JSON)",
         add_analyze_arguments, cmd_analyze)
register("plot", "draw the paper's figure types from run folders (needs the plot extra)",
         add_plot_arguments, cmd_plot)

register("sweep", "run a parameter sweep (state points x samples) locally or on SLURM",
         "taichi_school.cli.sweep:add_sweep_arguments", "taichi_school.cli.sweep:cmd_sweep",
         description="Create or update a sweep's signac data space (default renders/sweeps/<name>/) "
                     "and run every job that is not completed: with --executor local in worker "
                     "processes here, with --executor slurm as a SLURM job array (checkpointed and "
                     "requeued at the time limit). Run it again to resume, extend or add samples.")
register("status", "show a sweep's progress: samples per state point by state",
         "taichi_school.cli.sweep:add_status_arguments", "taichi_school.cli.sweep:cmd_status",
         description="One row per state point: samples completed, running, interrupted, failed and "
                     "pending, the time reached and the agent-steps per second; exit code 0 only "
                     "when every sample is completed.")
register("reproduce", "reproduce a figure of the paper: sweep, analysis, figure, table and report",
         "taichi_school.cli.sweep:add_reproduce_arguments", "taichi_school.cli.sweep:cmd_reproduce",
         description="Run the sweep of one of the paper's figures (configs/sweeps/paper/FIG.yaml) at a "
                     "scale (smoke, laptop, paper), analyse it and draw the figure into "
                     "renders/reproduce/<fig>-<scale>/: FIG.png, FIG.pdf, table.csv, report.md. "
                     "Fig. 3 draws from the runs of Fig. 2's sweep (fig2.yaml, in "
                     "renders/reproduce/fig2-<scale>/sweep/). Resumable: run it again after an "
                     "interrupt.")
register("sweep-job", argparse.SUPPRESS, "taichi_school.cli.sweep:add_job_arguments",
         "taichi_school.cli.sweep:cmd_job",
         description="One job of a sweep in its job folder (started by the sweep's executors).")
register("render", "re-render a run's movie and snapshots from its trajectory, with another camera",
         add_render_arguments, cmd_render)
register("figure", "compose the final snapshots of several runs into one panel figure",
         add_figure_arguments, cmd_figure)
register("export", "write the scalar observables of run folders as one table (CSV or parquet)",
         add_export_arguments, cmd_export,
         description="Write one tidy table of every scalar observable of a run folder or of the "
                     "run folders in a sweep folder: one row per time and replica, with the run, "
                     "the control parameters, N and the seed (pandas; parquet needs pyarrow).")


# --------------------------------------------------------------------------- main

class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line of usage, one line of error, exit 2 (argparse's way)
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from ..version import __version__
    parser = _Parser(prog=PROG, description="Ito & Uchida's 3D fish-school model on Taichi.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for cmd in COMMANDS.values():
        if cmd.help == argparse.SUPPRESS:  # a hidden command: no line in --help
            p = sub.add_parser(cmd.name, description=cmd.description)
        else:
            p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.description or cmd.help)
        cmd.add_to(p)
        p.set_defaults(_command=cmd)
    return parser


def main(argv=None) -> int:
    """Entry point of ``taichi-school`` and ``python -m taichi_school``; returns the exit code.

    SIGINT/SIGTERM handlers are in place from the start (``python -m taichi_school``
    installs them before its imports): ``run`` hands them to the run (see
    :mod:`taichi_school.run.signals`), every other command gets Python's own back."""
    early = install_early()
    try:
        return _main(argv, early)
    except EarlyStop as exc:  # before the run took its folder: nothing was written
        print(early_stop_line(exc.signum), file=sys.stderr, flush=True)
        return 128 + int(exc.signum)
    finally:
        early.restore()


def _main(argv, early) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv
    cmd = getattr(args, "_command", None)
    if cmd is None or cmd.name not in RUN_COMMANDS:
        early.restore()  # Ctrl-C is a KeyboardInterrupt again
    if cmd is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(cmd.resolve()(args) or 0)
    except TaichiSchoolError as exc:
        # A config error may list several problems, one per line; the others are one line.
        text = str(exc) if isinstance(exc, ConfigError) else " ".join(str(exc).split("\n"))
        print(f"{PROG}: error: {text}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr, flush=True)
        return 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
