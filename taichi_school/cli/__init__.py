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
existing run folder) raise :class:`UsageError`, :class:`~taichi_school.config.ConfigError`
or :class:`~taichi_school.run.RunError`; :func:`main` prints them as one
``taichi-school: error: ...`` line on stderr and returns 2, never a traceback.
"""
from .app import COMMANDS, Command, build_parser, main, register

__all__ = ["COMMANDS", "Command", "register", "build_parser", "main"]
