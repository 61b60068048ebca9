"""``run.json`` and ``config.yaml``: what a run records about itself, written atomically."""
from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

from ..errors import RunError
from ..files import atomic_write
from ..writers.observables_h5 import ObservablesWriter

RUN_FORMAT = "taichi-school-run-1"

RUN_JSON = "run.json"
CONFIG_YAML = "config.yaml"


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def write_json_atomic(path, obj) -> None:
    """JSON to a temporary file beside ``path``, fsync, then rename over ``path``."""
    with atomic_write(path, "w", encoding="utf-8") as handle:
        json.dump(obj, handle, indent=2, allow_nan=True)
        handle.write("\n")


def _write_text_atomic(path, text: str) -> None:
    with atomic_write(path, "w", encoding="utf-8") as handle:
        handle.write(text)


def read_run_json(folder) -> dict | None:
    """The run.json of a run folder, or None when there is none.

    Raises :class:`RunError` when it exists but cannot be read."""
    path = Path(folder) / RUN_JSON
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RunError(f"{path} cannot be read ({exc}); use --force to start the run over") from None


def final_summary(folder, max_replicas: int = 4) -> list[str]:
    """A few lines for the user at the end of a run: the last recorded observables of
    the first replicas, and the files the run folder holds."""
    folder = Path(folder)
    lines = []
    path = folder / ObservablesWriter.filename
    try:
        import h5py
        with h5py.File(path, "r", locking=False) as h5:
            if len(h5["t"]):
                t = float(h5["t"][-1])
                for r in range(min(h5["P_abs"].shape[1], max_replicas)):
                    lines.append(f"replica {r} at t = {t:.6g}: P = {h5['P_abs'][-1, r]:.3f}, "
                                 f"M = {h5['M_abs'][-1, r]:.3f}, R_o = {h5['R_o'][-1, r]:.2f}, "
                                 f"Theta_z = {h5['Theta_z'][-1, r]:+.3f}, "
                                 f"clusters = {int(h5['n_clusters'][-1, r])}")
    except (OSError, KeyError, ImportError):
        pass
    files = sorted(p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if files:
        lines.append("files: " + ", ".join(files))
    return lines
