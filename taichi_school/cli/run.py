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
    from ..runfolder import read_run_json
    if source is None:
        return load_config("quickstart", overrides), None
    path = Path(source).expanduser()
    if _is_dir(path):
        meta = read_run_json(path)
        if meta is None or not isinstance(meta.get("config"), dict):
            raise UsageError(f"{source} is a folder without a run.json, not a config file; give a YAML "
                           "file, a shipped config name (see 'taichi-school configs') or a run folder")
        return load_config(meta["config"], overrides), path
    return load_config(source, overrides), None


def _is_dir(path: Path) -> bool:
    try:
        return path.is_dir()
    except OSError:  # a name too long ...: not a folder; load_config says what it is
        return False


def _os_error_line(exc: OSError) -> str:
    """One line for an OS error that stopped a run before its loop (it then recorded nothing)."""
    what = f"{display_path(exc.filename)}: " if exc.filename else ""
    return f"the run could not start: {what}{exc.strerror or exc}"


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
    # The handlers main() installed first (a signal until the run takes its folder stops
    # the command at once, nothing written); the run serves them from then on.
    from ..run.signals import take_early
    signals = take_early()
    from ..run.folder import default_run_folder
    from ..run.loop import run
    overrides = parse_overrides(args.overrides)
    try:
        cfg, run_folder = load_run_config(args.config, overrides)
    except BrokenPipeError:
        raise
    except OSError as exc:  # e.g. a CONFIG name too long for the file system
        raise UsageError(f"{args.config}: cannot be read ({exc.strerror or exc})") from None
    out = Path(args.out) if args.out else (run_folder or default_run_folder(cfg))
    try:
        result = run(cfg, out, resume=args.resume, force=args.force, progress=args.progress,
                     resume_command=_resume_command(out), command=[PROG] + list(args.argv),
                     signals=signals)
    except BrokenPipeError:
        raise
    except OSError as exc:  # the folder's own errors are RunErrors; this is a writer's, at its open
        raise UsageError(_os_error_line(exc)) from None
    return result.exit_code
