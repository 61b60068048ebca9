"""The outputs of ``analyze``: CSV, JSON and the printed tables.

This module formats and writes what :mod:`.table` computed; every column list comes from
:func:`.table.row_columns` and :func:`.table.quantity_blocks` (and so, for the window means,
from :data:`taichi_school.observables.OBSERVABLES`).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from .table import ANALYZE_FORMAT, GROUP_KEYS, Analysis, quantities, quantity_blocks, row_columns

# --------------------------------------------------------------------------- output

def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def _csv_value(x):
    if x is None:
        return ""
    if isinstance(x, (bool, np.bool_)):
        return "True" if x else "False"
    if isinstance(x, (float, np.floating)):
        return "nan" if not math.isfinite(float(x)) else format(float(x), ".10g")
    if isinstance(x, dict):
        return "; ".join(f"{k}: {v}" for k, v in x.items())
    if isinstance(x, list):
        return " ".join(str(v) for v in x)
    return str(x)


def group_columns(keys) -> list[str]:
    """The columns of ``PREFIX-groups.csv`` for groups by ``keys``."""
    cols = list(keys) + ["n_samples", "n_used", "n_excluded", "n_rotating", "p_m", "p_m_err"]
    for q in quantities():
        cols += [q.key, q.key + "_std", q.key + "_n"] if q.group_stats else [q.key]
    return cols + ["excluded_reasons", "runs"]


def _write_csv(path: Path, columns, records) -> Path:
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for record in records:
            writer.writerow([_csv_value(record.get(c)) for c in columns])
    return path


def write_outputs(analysis: Analysis, groups, keys, prefix) -> list[Path]:
    """Write PREFIX.csv, PREFIX-groups.csv (when grouped) and PREFIX.json; returns the paths.

    analysis: :func:`.table.analyze_runs`'s result; groups: :func:`.table.group_rows` of its
    rows by ``keys``; prefix: path prefix (a .csv/.json suffix is dropped). NaN is written as
    ``nan`` in CSV and ``null`` in JSON.
    """
    prefix = Path(prefix)
    if prefix.suffix.lower() in (".csv", ".json"):
        prefix = prefix.with_suffix("")
    prefix.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    paths.append(_write_csv(prefix.with_name(prefix.name + ".csv"), row_columns(), analysis.rows))
    if keys:
        paths.append(_write_csv(prefix.with_name(prefix.name + "-groups.csv"), group_columns(keys), groups))
    json_path = prefix.with_name(prefix.name + ".json")
    doc = {
        "format": ANALYZE_FORMAT,
        "settings": {**analysis.settings, "group_by": list(keys)},
        "units": {q.key: q.units for q in quantities()} | {"window": "tau0", "fit_range": "tau0"},
        "descriptions": {q.key: q.description for q in quantities()},
        "runs": analysis.runs,
        "rows": analysis.rows,
        "groups": groups,
        "notes": analysis.notes,
        "excluded": [{"run": r["run"], "replica": r["replica"], "reason": r["excluded"]}
                     for r in analysis.rows if not r["used"]],
    }
    text = json.dumps(_jsonable(doc), indent=2, allow_nan=False)
    json_path.write_text(text + "\n", encoding="utf-8")
    paths.append(json_path)
    return paths


def _fmt(x, width=8, prec=4) -> str:
    if x is None:
        return "-".rjust(width)
    if isinstance(x, (bool, np.bool_)):
        return ("yes" if x else "no").rjust(width)
    if isinstance(x, (int, np.integer)):
        return str(int(x)).rjust(width)
    x = float(x)
    if not math.isfinite(x):
        return "nan".rjust(width)
    return f"{x:.{prec}g}".rjust(width)


def _table(headers, rows) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def format_rows(rows) -> str:
    """The per-replica table as text: run, replica, control parameters, then every
    quantity (:func:`.table.quantity_blocks`), with ``rotating`` and ``single`` after the
    window means that come before the MSD fit."""
    early, *later = quantity_blocks()
    later = [q for block in later for q in block]
    headers = (["run", "r", *GROUP_KEYS] + [q.label for q in early] + ["rotating", "single"]
               + [q.label for q in later])
    body = []
    for r in rows:
        body.append([r["run"], str(r["replica"])] + [_fmt(r[key], 1) for key in GROUP_KEYS]
                    + [_fmt(r[q.key], 1) for q in early]
                    + [_fmt(r["rotating"], 1), _fmt(r["single_cluster"], 1)]
                    + [_fmt(r[q.key], 1) for q in later])
    return _table(headers, body)


def format_groups(groups, keys) -> str:
    """The group table as text: keys, counts, p_m +- its error, and the quantities with
    ``in_group_table`` as mean +- std over the used samples (``M_cylinder`` as is)."""
    shown = [q for q in quantities() if q.in_group_table]
    headers = list(keys) + ["n", "used", "p_m"] + [q.label for q in shown]
    body = []
    for g in groups:
        def pm(q):
            if not np.isfinite(g[q]):
                return "nan"
            s = g[q + "_std"]
            return f"{g[q]:.3g}" + (f"+-{s:.2g}" if np.isfinite(s) else "")
        pmv = "nan" if not np.isfinite(g["p_m"]) else f"{g['p_m']:.3g}+-{g['p_m_err']:.2g}"
        body.append([_fmt(g[k], 1) for k in keys] + [str(g["n_samples"]), str(g["n_used"]), pmv]
                    + [pm(q.key) if q.group_stats else _fmt(g[q.key], 1) for q in shown])
    return _table(headers, body)
