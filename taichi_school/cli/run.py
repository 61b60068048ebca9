"""``taichi-school run``: arguments and handler."""
from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from ..errors import UsageError
from ..files import display_path
from .common import PROG

# --------------------------------------------------------------------------- helpers

def parse_overrides(items) -> dict[str, str]:
    """``["model.zeta=0.5", ...]`` to ``{"model.zeta": "0.5"}`` (values parsed later as YAML)."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. --set model.zeta=0.5")
        out[key] = value
    return out


def load_run_config(source: str | None, overrides: dict):
    """(config, run folder or None) for CONFIG: a YAML file, a shipped name, or a run folder."""
    from ..config import load_config
    from ..run.meta import read_run_json
    if source is None:
        return load_config("quickstart", overrides), None
    path = Path(source).expanduser()
    if path.is_dir():
        meta = read_run_json(path)
        if meta is None or not isinstance(meta.get("config"), dict):
            raise UsageError(f"{source} is a folder without a run.json, not a config file; give a YAML "
                           "file, a shipped config name (see 'taichi-school configs') or a run folder")
        return load_config(meta["config"], overrides), path
    return load_config(source, overrides), None


def _resume_command(folder: Path) -> str:
    return f"{PROG} run {shlex.quote(display_path(folder))} --resume"


# --------------------------------------------------------------------------- run

def add_run_arguments(p: argparse.ArgumentParser) -> None:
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
    from ..run.folder import default_run_folder
    from ..run.loop import run
    overrides = parse_overrides(args.overrides)
    cfg, run_folder = load_run_config(args.config, overrides)
    out = Path(args.out) if args.out else (run_folder or default_run_folder(cfg))
    result = run(cfg, out, resume=args.resume, force=args.force, progress=args.progress,
                 resume_command=_resume_command(out), command=[PROG] + list(args.argv))
    return result.exit_code
