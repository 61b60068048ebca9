"""``taichi-school configs``: list and print the shipped configs."""
from __future__ import annotations

import argparse
import sys

# --------------------------------------------------------------------------- configs

def add_configs_arguments(p: argparse.ArgumentParser) -> None:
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
    from ..config import list_shipped_configs, shipped_config_text
    if args.name:
        sys.stdout.write(shipped_config_text(args.name))
        return 0
    names = list_shipped_configs()
    width = max((len(n) for n in names), default=0)
    for name in names:
        summary = _summary(shipped_config_text(name))
        print(f"{name:<{width}}  {summary}".rstrip())
    return 0
