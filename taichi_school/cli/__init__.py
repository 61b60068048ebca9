"""The ``taichi-school`` command line: one module per command, the table in :mod:`.app`.

    taichi-school run [CONFIG] [--set KEY=VALUE ...] [--out DIR] [--resume] [--force]
    taichi-school configs [NAME]
    taichi-school analyze RUN_DIR... | plot RUN_DIR... | render RUN_DIR | figure snapshots RUN_DIR...

CONFIG is a YAML file, the name of a shipped config (``taichi-school
configs`` lists them; default ``quickstart``) or a run folder (it then runs
that folder's config into that folder: ``taichi-school run renders/x --resume``).
Only this package turns :mod:`taichi_school.errors` into ``taichi-school: error:`` lines.
"""
from .app import COMMANDS, Command, build_parser, main, register

__all__ = ["COMMANDS", "Command", "register", "build_parser", "main"]
