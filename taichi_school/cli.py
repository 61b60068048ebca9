"""The ``taichi-school`` command line.

    taichi-school run [CONFIG] [--set KEY=VALUE ...] [--out DIR] [--resume] [--force]
    taichi-school configs [NAME]

CONFIG is a YAML file, the name of a shipped config (``taichi-school
configs`` lists them; default ``quickstart``) or a run folder (it then runs
that folder's config into that folder: ``taichi-school run renders/x --resume``).

Subcommands live in one table, :data:`COMMANDS`: add one with
:func:`register` (its handler may be a callable or a ``"module:function"``
string imported only when the subcommand runs)::

    register("render", "render pictures of a run", add_render_arguments,
             "taichi_school.render:cli_render")

A handler takes the parsed ``argparse.Namespace`` and returns the exit code.
Mistakes of the user (a missing file, a bad ``--set`` key or value, an
existing run folder) raise :class:`CLIError`, :class:`~taichi_school.config.ConfigError`
or :class:`~taichi_school.run.RunError`; :func:`main` prints them as one
``taichi-school: error: ...`` line on stderr and returns 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Union

__all__ = ["COMMANDS", "Command", "CLIError", "register", "build_parser", "main"]

PROG = "taichi-school"


class CLIError(Exception):
    """A mistake on the command line: printed as one line, exit code 2."""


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


# --------------------------------------------------------------------------- helpers

def parse_overrides(items) -> dict[str, str]:
    """``["model.zeta=0.5", ...]`` to ``{"model.zeta": "0.5"}`` (values parsed later as YAML)."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise CLIError(f"--set {item!r}: expected KEY=VALUE, e.g. --set model.zeta=0.5")
        out[key] = value
    return out


def load_run_config(source: str | None, overrides: dict):
    """(config, run folder or None) for CONFIG: a YAML file, a shipped name, or a run folder."""
    from .config import load_config
    from .run import read_run_json
    if source is None:
        return load_config("quickstart", overrides), None
    path = Path(source).expanduser()
    if path.is_dir():
        meta = read_run_json(path)
        if meta is None or not isinstance(meta.get("config"), dict):
            raise CLIError(f"{source} is a folder without a run.json, not a config file; give a YAML "
                           "file, a shipped config name (see 'taichi-school configs') or a run folder")
        return load_config(meta["config"], overrides), path
    return load_config(source, overrides), None


def _resume_command(folder: Path) -> str:
    from .run import _display_path
    return f"{PROG} run {shlex.quote(_display_path(folder))} --resume"


# --------------------------------------------------------------------------- run

def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", metavar="CONFIG",
                   help="YAML config file, shipped config name or run folder (default: quickstart)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set model.zeta=0.5 (repeatable; the value "
                        "is read as YAML)")
    p.add_argument("--out", metavar="DIR",
                   help="run folder (default: renders/<name>-<hash8>, or CONFIG if it is a run folder)")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted, failed or killed run in the folder from its checkpoint")
    p.add_argument("--force", action="store_true",
                   help="overwrite a previous run in the folder")
    p.add_argument("--progress", choices=("auto", "bar", "log", "none"), default="auto",
                   help="progress display: a bar on a terminal, log lines otherwise (default: auto)")


def cmd_run(args: argparse.Namespace) -> int:
    from .run import run, default_run_folder
    overrides = parse_overrides(args.overrides)
    cfg, run_folder = load_run_config(args.config, overrides)
    out = Path(args.out) if args.out else (run_folder or default_run_folder(cfg))
    result = run(cfg, out, resume=args.resume, force=args.force, progress=args.progress,
                 resume_command=_resume_command(out), command=[PROG] + list(args.argv))
    return result.exit_code


register("run", "run a simulation into its run folder", _add_run_arguments, cmd_run,
         description="Run a config to its end, recording observables.h5, trajectory GSD files, "
                     "checkpoint.npz and run.json in one folder. Ctrl-C (or SIGTERM) stops cleanly "
                     "with a checkpoint; --resume continues.")


# --------------------------------------------------------------------------- configs

def _add_configs_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", nargs="?", metavar="NAME", help="print this shipped config's YAML")


def _summary(text: str) -> str:
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("#"):
            return line.lstrip("#").strip()
        if line:
            break
    return ""


def cmd_configs(args: argparse.Namespace) -> int:
    from .config import list_shipped_configs, shipped_config_text
    if args.name:
        sys.stdout.write(shipped_config_text(args.name))
        return 0
    names = list_shipped_configs()
    width = max((len(n) for n in names), default=0)
    for name in names:
        summary = _summary(shipped_config_text(name))
        print(f"{name:<{width}}  {summary}".rstrip())
    return 0


register("configs", "list the shipped configs (or print one)", _add_configs_arguments, cmd_configs,
         description="List the configs shipped in the package; each name is accepted wherever a "
                     "config path is (taichi-school run NAME).")


# Subcommands of the analysis modules.
register("analyze", "tabulate the paper's measurements of run folders (CSV and JSON)",
         "taichi_school.analysis.commands:add_analyze_arguments",
         "taichi_school.analysis.commands:cmd_analyze")
register("plot", "draw the paper's figure types from run folders (needs the plot extra)",
         "taichi_school.analysis.plots:add_plot_arguments",
         "taichi_school.analysis.plots:cmd_plot")

# Subcommands of the pictures module (it also adds the movie writer of `run`).
register("render", "re-render a run's movie and snapshots from its trajectory, with another camera",
         "taichi_school.pictures:add_render_arguments", "taichi_school.pictures:cmd_render")
register("figure", "compose the final snapshots of several runs into one panel figure",
         "taichi_school.pictures:add_figure_arguments", "taichi_school.pictures:cmd_figure")


# --------------------------------------------------------------------------- main

class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line of usage, one line of error, exit 2 (argparse's way)
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    parser = _Parser(prog=PROG, description="Ito & Uchida's 3D fish-school model on Taichi.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for cmd in COMMANDS.values():
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.description or cmd.help)
        cmd.add_to(p)
        p.set_defaults(_command=cmd)
    return parser


def main(argv=None) -> int:
    """Entry point of ``taichi-school`` and ``python -m taichi_school``; returns the exit code."""
    from .config import ConfigError
    from .run import RunError
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv
    cmd = getattr(args, "_command", None)
    if cmd is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(cmd.resolve()(args) or 0)
    except (CLIError, ConfigError, RunError) as exc:
        text = " ".join(str(exc).split("\n")) if isinstance(exc, (CLIError, RunError)) else str(exc)
        print(f"{PROG}: error: {text}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr, flush=True)
        return 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
