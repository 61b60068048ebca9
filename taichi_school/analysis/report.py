"""The outputs of ``analyze``: CSV, JSON and the printed tables.

This module formats and writes what :mod:`.table` computed; every column list comes from
:func:`.table.row_columns` and :func:`.table.quantity_blocks` (and so, for the window means,
from :data:`taichi_school.observables.OBSERVABLES`). The formats:

``PREFIX.csv``, one row per replica: run folder, replica, N_u, lambda, zeta, seed, N, the box
``L`` (``L_x L_y L_z`` in r_e), the time step ``dt`` [tau0], the run's status, the window used
(``window_start``, ``window_end``, ``n_window`` records, ``window_note``), the time averages
over the window of P = |P|, M = |M|, R_o, S_1, S_2, S_3 (and their time standard deviations,
``*_std``), ``rotating`` (mean M > mean P), ``single_cluster`` (n_clusters = 1 at every
record of the run), ``max_n_clusters``, ``used`` (counts for p_m) and ``excluded`` (why not:
reasons joined by "; "), D_z and gamma of the fit Delta_z = 2 D_z dt^gamma on
``--fit-range`` (default [5, 50]) with their OLS errors, ``msd_points`` (the MSD points
fitted; below 3 the fit is refused: NaN, a warning and a ``msd_note``) and the MSD's source,
the mean of |Theta_z| over the window, the mean swirl weight w and the rotating-cylinder
prediction ``M_cylinder`` = w Psi(S_3/R_o) (h = 2 mean S_3, a = mean R_o).

``PREFIX-groups.csv`` (:func:`group_columns`), one row per group of :func:`.table.group_rows`:
the group columns (the ``--group-by`` keys, then N, L, dt, window_start, window_end, then any
other state-point key the runs differ in, e.g. ``model.r_a``), ``n_samples``, ``n_used``
(the sample count of p_m), ``n_excluded``, ``n_rotating``, ``p_m``, ``p_m_err`` (binomial
standard error sqrt(p_m (1 - p_m)/n_used), 0 at p_m = 0 or 1: quote the interval),
``p_m_low`` and ``p_m_high`` (the 95 % Wilson score interval), for every quantity its mean,
``_std`` (ddof = 1) and ``_n`` over the used samples (``M_cylinder``: the prediction from the
group means), ``excluded_reasons`` ("reason: count; ...") and ``runs``.

``PREFIX.json`` holds everything: ``format``, ``settings`` (the options; ``group_by`` the keys
asked for, ``group_columns`` those the groups were formed by), ``units``, ``descriptions``,
``runs`` (one entry per run folder: status, window, failed replicas, sources, notes), the
``rows`` (with each row's ``state``: the state-point keys of its run's config), the
``groups``, every note and ``excluded`` (run, replica, reason). NaN is ``nan`` in CSV and
``null`` in JSON; lists (the box) are space-separated in CSV.

Printed (``taichi-school analyze`` on stdout): the rows (:func:`format_rows`) and the groups
(:func:`format_groups`, p_m as ``p [low, high]`` with its sample count in ``used``; never a
bare "0+-0").
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from .table import (
    ANALYZE_FORMAT,
    GROUP_KEYS,
    Analysis,
    group_value,
    hashable,
    partition_rows,
    quantities,
    quantity_blocks,
    row_columns,
)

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
    if isinstance(x, (list, tuple)):
        return " ".join(_csv_value(v) for v in x)
    return str(x)


def group_columns(keys) -> list[str]:
    """The columns of ``PREFIX-groups.csv`` for groups formed by ``keys`` (the group columns,
    :func:`.table.grouping_keys`)."""
    cols = list(keys) + ["n_samples", "n_used", "n_excluded", "n_rotating", "p_m", "p_m_err", "p_m_low",
                         "p_m_high"]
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


def write_outputs(analysis: Analysis, groups, keys, prefix, requested=None) -> list[Path]:
    """Write PREFIX.csv, PREFIX-groups.csv (when grouped) and PREFIX.json; returns the paths.

    analysis: :func:`.table.analyze_runs`'s result; groups: :func:`.table.group_rows` of its
    rows; keys: the columns the groups were formed by (:func:`.table.grouping_keys`);
    requested: the ``--group-by`` keys (default: ``keys``); prefix: path prefix (a .csv/.json
    suffix is dropped). The formats are in the module docstring.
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
        "settings": {**analysis.settings, "group_by": list(keys if requested is None else requested),
                     "group_columns": list(keys)},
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
    if isinstance(x, (list, tuple)):
        return "x".join(_fmt(v, 1, prec) for v in x).rjust(width)
    if isinstance(x, str):
        return x.rjust(width)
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
    """The per-replica table as text: run, replica, control parameters, N, then every
    quantity (:func:`.table.quantity_blocks`), with ``rotating`` and ``single`` after the
    window means that come before the MSD fit and ``fit_n`` (MSD points fitted) after the
    MSD fit's D_z and gamma."""
    early, msd, *later = quantity_blocks()
    later = [q for block in later for q in block]
    headers = (["run", "r", *GROUP_KEYS, "N"] + [q.label for q in early] + ["rotating", "single"]
               + [q.label for q in msd] + ["fit_n"] + [q.label for q in later])
    body = []
    for r in rows:
        body.append([r["run"], str(r["replica"])] + [_fmt(r[key], 1) for key in (*GROUP_KEYS, "N")]
                    + [_fmt(r[q.key], 1) for q in early]
                    + [_fmt(r["rotating"], 1), _fmt(r["single_cluster"], 1)]
                    + [_fmt(r[q.key], 1) for q in msd] + [_fmt(r["msd_points"], 1)]
                    + [_fmt(r[q.key], 1) for q in later])
    return _table(headers, body)


def format_groups(groups, keys) -> str:
    """The group table as text: the group columns ``keys``, counts (``used``: the samples p_m
    is over), p_m with its 95 % Wilson interval (``0.5 [0.095, 0.91]``; ``nan`` without used
    samples), and the quantities with ``in_group_table`` as mean +- std over the used samples
    (``M_cylinder`` as is)."""
    shown = [q for q in quantities() if q.in_group_table]
    headers = list(keys) + ["n", "used", "p_m [95% CI]"] + [q.label for q in shown]
    body = []
    for g in groups:
        def pm(q):
            if not np.isfinite(g[q]):
                return "nan"
            s = g[q + "_std"]
            return f"{g[q]:.3g}" + (f"+-{s:.2g}" if np.isfinite(s) else "")
        pmv = ("nan" if not np.isfinite(g["p_m"])
               else f"{g['p_m']:.3g} [{g['p_m_low']:.2g}, {g['p_m_high']:.2g}]")
        body.append([_fmt(g[k], 1) for k in keys] + [str(g["n_samples"]), str(g["n_used"]), pmv]
                    + [pm(q.key) if q.group_stats else _fmt(g[q.key], 1) for q in shown])
    return _table(headers, body)


def _shown(value) -> str:
    if isinstance(value, (list, tuple)):
        return "x".join(_shown(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def split_notes(rows, requested, keys) -> list[str]:
    """One line per group column in ``keys`` beyond the ``requested`` ones that splits a group
    of ``requested`` (:func:`.table.grouping_keys`), naming the key, its values and their runs:
    ``"N_u = 3, lambda = 9, zeta = 0.5: N differs (100: runs/a; 300: runs/b); not pooled,
    grouped by N as well"``."""
    notes = []
    for k in keys[len(requested):]:
        for values, members in partition_rows(rows, requested).items():
            by_value: dict = {}
            for i in members:
                by_value.setdefault(hashable(group_value(rows[i], k)), []).append(rows[i]["run"])
            if len(by_value) > 1:
                where = ", ".join(f"{n} = {_shown(v)}" for n, v in zip(requested, values))
                split = "; ".join(f"{_shown(v)}: {', '.join(dict.fromkeys(r))}" for v, r in by_value.items())
                notes.append(f"{where}: {k} differs ({split}); not pooled, grouped by {k} as well")
    return notes
