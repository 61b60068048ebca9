"""The outputs of ``analyze``: CSV, JSON and the printed tables."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from .table import _ROW_COLUMNS, ANALYZE_FORMAT, QUANTITIES, Analysis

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


def _group_columns(keys) -> list[str]:
    cols = list(keys) + ["n_samples", "n_used", "n_excluded", "n_rotating", "p_m", "p_m_err"]
    for q, _, _ in QUANTITIES:
        cols += [q] if q == "M_cylinder" else [q, q + "_std", q + "_n"]
    return cols + ["excluded_reasons", "runs"]


def write_outputs(analysis: Analysis, groups, keys, prefix) -> list[Path]:
    """Write PREFIX.csv, PREFIX-groups.csv (when grouped) and PREFIX.json; returns the paths."""
    prefix = Path(prefix)
    if prefix.suffix.lower() in (".csv", ".json"):
        prefix = prefix.with_suffix("")
    prefix.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    rows_path = prefix.with_name(prefix.name + ".csv")
    with open(rows_path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(_ROW_COLUMNS)
        for row in analysis.rows:
            writer.writerow([_csv_value(row.get(c)) for c in _ROW_COLUMNS])
    paths.append(rows_path)
    if keys:
        groups_path = prefix.with_name(prefix.name + "-groups.csv")
        cols = _group_columns(keys)
        with open(groups_path, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(cols)
            for g in groups:
                writer.writerow([_csv_value(g.get(c)) for c in cols])
        paths.append(groups_path)
    json_path = prefix.with_name(prefix.name + ".json")
    doc = {
        "format": ANALYZE_FORMAT,
        "settings": {**analysis.settings, "group_by": list(keys)},
        "units": {q: u for q, _, u in QUANTITIES} | {"window": "tau0", "fit_range": "tau0"},
        "descriptions": {q: d for q, d, _ in QUANTITIES},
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
    """The per-replica table as text."""
    headers = ["run", "r", "N_u", "lambda", "zeta", "P", "M", "R_o", "S_1", "S_2", "S_3", "rotating",
               "single", "D_z", "gamma", "|Theta_z|", "w", "M_cyl"]
    body = []
    for r in rows:
        body.append([r["run"], str(r["replica"]), _fmt(r["N_u"], 1), _fmt(r["lambda"], 1),
                     _fmt(r["zeta"], 1)] + [_fmt(r[k], 1) for k in ("P", "M", "R_o", "S_1", "S_2", "S_3")]
                    + [_fmt(r["rotating"], 1), _fmt(r["single_cluster"], 1)]
                    + [_fmt(r[k], 1) for k in ("D_z", "gamma", "abs_Theta_z", "w", "M_cylinder")])
    return _table(headers, body)


def format_groups(groups, keys) -> str:
    """The group table as text (mean +- std over used samples)."""
    headers = list(keys) + ["n", "used", "p_m", "P", "M", "R_o", "S_3", "D_z", "gamma", "|Theta_z|",
                            "M_cyl"]
    body = []
    for g in groups:
        def pm(q):
            if not np.isfinite(g[q]):
                return "nan"
            s = g[q + "_std"]
            return f"{g[q]:.3g}" + (f"+-{s:.2g}" if np.isfinite(s) else "")
        pmv = "nan" if not np.isfinite(g["p_m"]) else f"{g['p_m']:.3g}+-{g['p_m_err']:.2g}"
        body.append([_fmt(g[k], 1) for k in keys] + [str(g["n_samples"]), str(g["n_used"]), pmv]
                    + [pm(q) for q in ("P", "M", "R_o", "S_3", "D_z", "gamma", "abs_Theta_z")]
                    + [_fmt(g["M_cylinder"], 1)])
    return _table(headers, body)
