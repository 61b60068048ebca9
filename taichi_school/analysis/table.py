"""The rows and groups of ``taichi-school analyze``: the paper's measurements of run folders.

This module computes (it returns data; :mod:`.report` writes CSV and JSON and formats the
printed tables, :mod:`taichi_school.cli.analyze` parses the arguments and prints). The
window means come from :data:`taichi_school.observables.OBSERVABLES` (each row's
``analyze``), the other columns from the MSD, the swirl weight and the clusters, each run
measured by :func:`.measure.measure_run` before its rows are made here.

    taichi-school analyze RUN_DIR... [--window A B] [--group-by KEY,KEY,...]
                          [--fit-range A B] [--msd-source auto|online|trajectory|none]
                          [--strict-window] [--out PREFIX]

Each RUN_DIR is a run folder (it holds ``observables.h5``) or a folder of run
folders (e.g. ``renders/``). The measurements are those of S. Ito and
N. Uchida, "Effect of gravitational field on collective motion of fish"
(EPL) and J. Phys. Soc. Jpn. 91, 064806 (2022), arXiv:2106.05892 (docs/model.md §6,
"Measurements"); lengths in r_e, times in tau0.

The rows (one per replica), the groups and the files they are written to are described
in :mod:`.report` (the formats of ``PREFIX.csv``, ``PREFIX-groups.csv``, ``PREFIX.json``
and the printed tables).

Groups (:func:`group_rows`) never pool unlike runs: besides the ``--group-by`` keys (any
state-point key, :func:`taichi_school.cli.analyze.group_key_names`) a group is always split by :data:`ALWAYS_GROUPED`
(N, the box L, the time step dt, the window used) and by every other state-point key of
:func:`state_point` (model.*, initial.*, precision) its rows differ in; each split the
asked-for keys did not make is named in a note (:func:`grouping_keys`).

Window (default [2500, 3000], the paper's): a run whose last record comes
before the window's end is *shorter than the window*. Then the analysis
falls back to the last sixth of the recorded run, [t_first + 5/6 (t_last -
t_first), t_last] (the paper's window is the last sixth of t = 3000), and
says so on stderr, in the row's ``window_note`` and in the JSON;
``--strict-window`` makes it an error instead. A window with no record is
always an error: averages are never silently empty.

Samples excluded from p_m (and from the group means): replicas that did not
keep a single cluster until the end of the run, replicas of runs that did not
complete (status other than ``completed``: the single-cluster condition
cannot be judged), replicas that run.json marks as failed (``failed_replicas``:
{"<replica index>": "<reason>"}; the reason is listed) and replicas with non-finite
observables in the window.
A folder without run.json is taken as complete, with a note. A folder that cannot be
read is an error, or with ``skip_unreadable`` (``taichi-school analyze``) left out with a
warning naming it and the reason (:data:`SKIPPED`), the others analysed all the same.
Run folders holding the same samples (copies of one run: one recorded identity, the same
seeds) are named in a warning and a note (:mod:`.duplicates`); their rows are kept.

Sources of D_z, gamma and w (``--msd-source auto``): the online measurements
of ``analysis.h5`` (:mod:`taichi_school.writers.analysis_h5`; MSD origins from
the config's ``analysis.start``) when present, else the GSD trajectory
(origins every frame from the window's start, frames in the window for w),
else NaN with a note.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ..config.ensemble import control_parameters
from ..config.schema import InitialConfig, ModelConfig
from ..errors import UsageError
from ..files import display_path
from .averages import (
    DEFAULT_WINDOW,
    MSD_QUANTITIES,
    SHORT_WINDOW,
    SWIRL_QUANTITIES,
    Quantity,
    mean_columns,
    observable_window_means,
    quantities,
    quantity_blocks,
    resolve_window,
    window_means,
)
from .duplicates import DUPLICATES, duplicate_notes, sample_key
from .measure import DEFAULT_FIT_RANGE, AnalyzeOptions, RunMeasures, measure_run
from .rundata import load_run
from .sources import float_or_nan

__all__ = [
    "ANALYZE_FORMAT", "DEFAULT_WINDOW", "DEFAULT_FIT_RANGE", "GROUP_KEYS", "SHORT_WINDOW", "SKIPPED", "DUPLICATES",
    "ALWAYS_GROUPED", "AnalyzeOptions", "Quantity", "MSD_QUANTITIES", "SWIRL_QUANTITIES", "Analysis", "window_means", "quantity_blocks", "quantities",
    "row_columns", "resolve_window", "observable_window_means", "analyze_runs", "group_rows",
    "state_point", "grouping_keys", "group_value", "partition_rows", "hashable", "failed_replicas",
]

ANALYZE_FORMAT = "taichi-school-analyze-1"
#: The per-replica control parameters (``N_u``, ``lambda``, ``zeta``): read off the config
#: schema, so a new per-replica parameter becomes a row column and a group key by itself.
CONTROL_PARAMETERS = control_parameters(ModelConfig)
GROUP_KEYS = tuple(p.key for p in CONTROL_PARAMETERS)
#: Row columns every group is split by, whatever ``--group-by`` says: runs of other sizes,
#: boxes, time steps or averaging windows are never pooled.
ALWAYS_GROUPED = ("N", "L", "dt", "window_start", "window_end")
#: The words in a note (and warning) that says a run folder could not be read and was left out.
SKIPPED = "skipped, unreadable"


#: Columns of a row before the window means: the run, the replica and the window used.
ID_COLUMNS = ("run", "replica", *GROUP_KEYS, "seed", "N", "L", "dt", "status", "t_last", "window_start",
              "window_end", "n_window", "window_note")
#: The rotating and single-cluster criteria and whether the sample counts for p_m.
CLUSTER_COLUMNS = ("rotating", "single_cluster", "max_n_clusters", "used", "excluded")
MSD_COLUMNS = ("D_z", "D_z_err", "gamma", "gamma_err", "msd_points", "msd_source", "msd_note")
SWIRL_COLUMNS = ("w", "w_source", "M_cylinder")
_REASON_SPLIT = "did not keep a single cluster until the end of the run"
_REASON_INCOMPLETE = "the run did not complete"
_REASON_NONFINITE = "non-finite observables in the window"
_REASON_FAILED = "the replica failed"


# --------------------------------------------------------------------------- the columns

def row_columns() -> list[str]:
    """The columns of a row (``PREFIX.csv``), in order: :data:`ID_COLUMNS`, the window means
    before the MSD fit (each with ``_std`` where its WindowMean says so), :data:`CLUSTER_COLUMNS`,
    :data:`MSD_COLUMNS`, the window means after the MSD fit, :data:`SWIRL_COLUMNS`."""
    return [*ID_COLUMNS, *mean_columns(False), *CLUSTER_COLUMNS, *MSD_COLUMNS, *mean_columns(True),
            *SWIRL_COLUMNS]


# --------------------------------------------------------------------------- state points

def _plain(value):
    """A config value as a row value: lists (JSON) stay lists of plain numbers/strings."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def hashable(value):
    """A row value as a dict key: lists become tuples."""
    return tuple(hashable(v) for v in value) if isinstance(value, (list, tuple)) else value


def _sort_key(values) -> tuple:
    """Groups in order: by each key's value, None last, values of unlike types by type name."""
    return tuple((v is None, type(v).__name__ if not isinstance(v, (int, float)) else "", v)
                 for v in values)


def _run_config(run) -> dict:
    """The run's resolved config: run.json's ``config``, else observables.h5's ``config``
    attribute (JSON), else {}."""
    cfg = (run.meta or {}).get("config")
    if not isinstance(cfg, dict):
        try:
            cfg = json.loads(run.attrs.get("config", "{}"))
        except (TypeError, ValueError):
            cfg = {}
    return cfg if isinstance(cfg, dict) else {}


def state_point(run) -> dict:
    """The state-point keys of a run read from its stored config, dotted key -> value.

    ``model.<key>`` for every model key that is not a per-replica control parameter or N
    (a key the config lacks has its schema default), ``initial.<key>`` (None where the
    config has none: options of another ``initial.kind``), ``precision`` (``backend.precision``)
    and ``ensemble.seed``; lists as lists. Also ``dt``: ``integrator.dt`` [tau0], else run.json's
    ``dt``, else None.
    """
    cfg = _run_config(run)
    section = lambda name: cfg.get(name) if isinstance(cfg.get(name), dict) else {}  # noqa: E731
    model, initial = section("model"), section("initial")
    control = {p.key for p in CONTROL_PARAMETERS} | {"N"}
    out = {}
    for attr, f in ModelConfig.model_fields.items():
        key = f.alias or attr
        if key not in control:
            default = f.get_default(call_default_factory=True)
            out["model." + key] = _plain(model.get(key, None if default is None else default))
    for attr, f in InitialConfig.model_fields.items():
        out["initial." + (f.alias or attr)] = _plain(initial.get(f.alias or attr))
    out["precision"] = section("backend").get("precision")
    out["ensemble.seed"] = section("ensemble").get("seed")
    dt = section("integrator").get("dt", (run.meta or {}).get("dt"))
    out["dt"] = None if dt is None else float(dt)
    return out


def group_value(row, key):
    """A row's value of a group column: the row's own, else its ``state`` entry."""
    return row[key] if key in row else row.get("state", {}).get(key)


def partition_rows(rows, keys) -> dict:
    """{tuple of the keys' (hashable) values: [row indices]}, in row order."""
    groups: dict = {}
    for i, row in enumerate(rows):
        groups.setdefault(tuple(hashable(group_value(row, k)) for k in keys), []).append(i)
    return groups


def grouping_keys(rows, keys=GROUP_KEYS) -> tuple[str, ...]:
    """The columns groups by ``keys`` are really formed by: () without keys, else ``keys``, then
    :data:`ALWAYS_GROUPED`, then every other state-point key of the rows' ``state`` (seeds
    excepted) whose values differ inside a group of those (in the order rows carry them).
    :func:`.report.split_notes` names each split the asked-for keys did not make."""
    if not keys:
        return ()
    state = dict.fromkeys(k for row in rows for k in row.get("state", {}) if k != "ensemble.seed")
    effective = tuple(dict.fromkeys([*keys, *ALWAYS_GROUPED]))
    groups = partition_rows(rows, effective).values()
    return effective + tuple(k for k in state if k not in effective and any(
        len({hashable(group_value(rows[i], k)) for i in members}) > 1 for members in groups))


# --------------------------------------------------------------------------- analysis

@dataclass
class Analysis:
    """Result of :func:`analyze_runs`.

    - ``rows``: one dict per replica, keys :func:`row_columns` (the JSON's ``rows``);
    - ``runs``: one dict per run folder (status, window used and requested, sources, notes);
    - ``curves``: per row, ``theta_t`` (T,) [tau0] and ``theta`` (T,) the Theta_z series,
      ``msd_lags`` (n_lags,) [tau0] and ``msd`` (n_lags,) [r_e^2] or None, ``density``
      (counts (n_x, n_z), x_edges, z_edges [r_e], source, t_first, t_last) or None;
    - ``notes``: every note, ``"<run>: <note>"`` (one on several runs names them);
      ``settings``: the options used;
    - ``skipped``: the run folders that could not be read (``skip_unreadable``), each
      ``{"run": label, "reason": message}``; they have no row.
    """
    rows: list
    runs: list
    curves: list
    notes: list
    settings: dict
    skipped: list = field(default_factory=list)


def _warn(message: str) -> None:
    """The default ``warn`` of :func:`analyze_runs`: a :class:`UserWarning` at the line that
    called it (each warning comes from a helper one call below analyze_runs)."""
    warnings.warn(message, stacklevel=4)


def analyze_runs(folders, options: AnalyzeOptions | None = None, *, warn=None,
                 skip_unreadable: bool = False, **settings) -> Analysis:
    """The per-replica measurements of run folders (see the module docstring).

    Parameters
    ----------
    folders : iterable of path-like
        Run folders (see :func:`~taichi_school.analysis.rundata.find_run_folders`).
    options : AnalyzeOptions, optional
        The window and fit range [tau0], the MSD source, whether to collect the density
        maps and the start of the single-cluster check (default: ``AnalyzeOptions()``).
    warn : callable, optional
        ``warn(message)`` receives every note about a shortened window, an MSD fit refused
        for fewer than 3 points, MSD origins that differ from the window's start or a
        folder skipped (default: :func:`warnings.warn`); the CLI prints them.
    skip_unreadable : bool
        Leave out a run folder that cannot be read, with a warning naming it and the reason
        (also in ``notes`` and :attr:`Analysis.skipped`), instead of raising.
    **settings
        Fields of :class:`AnalyzeOptions` by keyword (``window=``, ``fit_range=``,
        ``strict_window=``, ``msd_source=``, ``want_density=``, ``single_since=``), applied
        over ``options``.

    Returns
    -------
    Analysis
        Replicas in run.json's ``failed_replicas`` are excluded with their reason
        (:func:`failed_replicas`).

    Raises
    ------
    UsageError
        For a window without records, and for a run folder that cannot be read unless
        ``skip_unreadable`` (still when no folder can be read, or only one was given).
    """
    options = replace(options or AnalyzeOptions(), **settings)
    warn = _warn if warn is None else warn
    out = Analysis(rows=[], runs=[], curves=[], notes=[], settings={})
    folders, keyed = list(folders), []
    for folder in folders:
        loaded = _load(folder, skip_unreadable and len(folders) > 1, warn, out)
        if loaded is None:
            continue
        run, failed = loaded
        measures = measure_run(run, failed, options, warn)
        out.runs.append(_run_entry(run, measures, failed, options.window))
        keyed.append((sample_key(run), out.runs[-1]))
        state = state_point(run)
        L = [float(x) for x in run.L] if np.all(np.isfinite(run.L)) else None
        for r in range(run.R):
            row, curve = _replica_row(run, measures, r, state, L, options.fit_range)
            _judge(row, run, measures, r, failed)
            row["state"] = state
            out.rows.append(row)
            out.curves.append(curve)
        out.notes.extend(f"{run.label}: {note}" for note in run.notes)
    if out.skipped and not out.runs:
        raise UsageError(f"none of the {len(folders)} run folders could be read (each is named "
                         "in a warning above)")
    for note in duplicate_notes(keyed):  # also in the runs' entries
        warn(note)
        out.notes.append(note)
    out.settings = options.settings()
    return out



def _load(folder, skip: bool, warn, out: Analysis):
    """(run, failed replicas) of ``folder``, or None when it cannot be read and ``skip``:
    then the warning, the note and the :attr:`Analysis.skipped` entry are added to ``out``."""
    try:
        run = load_run(folder)
        return run, failed_replicas(run)
    except UsageError as exc:
        if not skip:
            raise
        label = display_path(folder)
        warn(f"{label}: {SKIPPED}: {exc}")
        out.skipped.append({"run": label, "reason": str(exc)})
        out.notes.append(f"{label}: {SKIPPED}: {exc}")
        return None


def _run_entry(run, m: RunMeasures, failed: dict, window) -> dict:
    """The :attr:`Analysis.runs` entry of ``run``: status, window used and asked for, sources, notes."""
    msd, t = m.msd, run.t
    return {"run": run.label, "folder": str(run.folder.absolute()), "status": run.status,
            "t_first": float(t[0]), "t_last": float(t[-1]),
            "t_end": float_or_nan((run.meta or {}).get("t_end")), "n_records": int(t.size),
            "replicas": run.R, "N": run.N, "window": list(m.window),
            "window_requested": [float(x) for x in window], "window_note": m.window_note,
            "failed_replicas": {str(r): v for r, v in failed.items()},
            "msd_source": None if msd is None else msd["source"],
            "msd_origins_from": None if msd is None else msd["origins_from"],
            "w_source": m.w_source, "notes": run.notes}


def _replica_row(run, m: RunMeasures, r: int, state: dict, L, fit_range) -> tuple[dict, dict]:
    """(row, curve) of replica ``r``: every column but ``used`` and ``excluded`` (``L`` the
    box [r_e] or None, ``dt`` from ``state``), and its Theta_z, MSD and density curves."""
    from .cylinder import predicted_M
    from .msd import fit_power_law
    t_last, checked = float(run.t[-1]), m.checked
    row = {"run": run.label, "replica": r}
    row.update({p.key: control_value(p, run.params[p.key][r]) for p in CONTROL_PARAMETERS})
    row.update({"seed": int(run.params["seed"][r]), "N": run.N, "L": L, "dt": state["dt"],
                "status": run.status, "t_last": t_last, "window_start": m.window[0],
                "window_end": m.window[1], "n_window": int(m.mask.sum()), "window_note": m.window_note})
    row.update({c: float(m.means[c][r]) for c in mean_columns(False)})
    row.update({"rotating": bool(m.rotating[r]), "single_cluster": bool(m.single[r]),
                "max_n_clusters": int(m.n_clusters[checked, r].max()) if checked.any() else 0})
    row.update({c: float(m.means[c][r]) for c in mean_columns(True)})
    row.update({"w": float(m.w[r]), "w_source": m.w_source})
    curve = {"theta_t": run.t, "theta": np.asarray(run.obs["Theta_z"])[:, r], "msd_lags": None,
             "msd": None, "density": None}
    if m.msd is not None:
        fr = fit_power_law(m.msd["lags"], m.msd["msd"][r], fit_range)
        row.update(D_z=float(fr.D), D_z_err=float(fr.D_err), gamma=float(fr.gamma),
                   gamma_err=float(fr.gamma_err), msd_points=int(fr.n_points),
                   msd_source=m.msd["source"], msd_note=m.fit_notes[r])
        curve["msd_lags"], curve["msd"] = m.msd["lags"], m.msd["msd"][r]
    else:
        row.update(D_z=float("nan"), D_z_err=float("nan"), gamma=float("nan"),
                   gamma_err=float("nan"), msd_points=0, msd_source="none", msd_note=m.msd_note)
    if m.density is not None:
        dens = m.density
        curve["density"] = {"counts": np.asarray(dens["counts"])[r], "x_edges": dens["x_edges"],
                            "z_edges": dens["z_edges"], "source": dens["source"],
                            "t_first": dens["t_first"], "t_last": dens["t_last"]}
    row["M_cylinder"] = (float(predicted_M(row["w"], row["S_3"], row["R_o"]))
                         if np.isfinite(row["w"]) and row["R_o"] > 0 else float("nan"))
    return row, curve


def _judge(row: dict, run, m: RunMeasures, r: int, failed: dict) -> None:
    """Set the row's ``used`` and ``excluded`` (the reasons it does not count for p_m, "; "-joined)."""
    reasons = [f"{_REASON_FAILED}: {failed[r]}"] if r in failed else []
    if not run.completed:
        reasons.append(f"{_REASON_INCOMPLETE} (status {run.status}, last record t = {float(run.t[-1]):g})")
    if not row["single_cluster"]:
        first = int(np.argmax(m.checked & (m.n_clusters[:, r] != 1)))
        reasons.append(f"{_REASON_SPLIT} ({row['max_n_clusters']} clusters at most, first at "
                       f"t = {float(run.t[first]):g})")
    if not all(np.isfinite(row[c]) for c in m.finite_columns):
        reasons.append(_REASON_NONFINITE)
    row["used"] = not reasons
    row["excluded"] = "; ".join(reasons) if reasons else None


def failed_replicas(run) -> dict:
    """The replicas run.json marks as failed: {replica index (int): reason (str)}.

    run.json's ``failed_replicas`` is {"<replica index>": "<reason>"} ({} without it).
    Raises :class:`~taichi_school.errors.UsageError` when it is not such a mapping or names
    a replica the run does not have.
    """
    raw = (run.meta or {}).get("failed_replicas") or {}
    bad = f"{run.label}/run.json: failed_replicas must map replica indices 0 .. {run.R - 1} to reasons"
    if not isinstance(raw, dict):
        raise UsageError(f"{bad}, got {raw!r}")
    out = {}
    for key, reason in raw.items():
        try:
            r = int(key)
        except (TypeError, ValueError):
            raise UsageError(f"{bad}, got the key {key!r}") from None
        if not 0 <= r < run.R or str(r) != str(key).strip():
            raise UsageError(f"{bad}, got the key {key!r}")
        out[r] = " ".join(str(reason or "no reason given").replace(";", ",").split())
    return dict(sorted(out.items()))


def _reason_kind(text: str) -> str:
    for kind in (_REASON_FAILED, _REASON_INCOMPLETE, _REASON_SPLIT, _REASON_NONFINITE):
        if text.startswith(kind):
            return kind
    return text


def control_value(parameter, value):
    """One replica's value of a control parameter for a row: an int for an integer
    parameter (None when the run does not record it), else a float (NaN when missing)."""
    if np.issubdtype(parameter.dtype, np.integer):
        return int(value) if np.isfinite(float_or_nan(value)) else None
    return float_or_nan(value)


def group_rows(rows, keys=GROUP_KEYS) -> list[dict]:
    """Per group of equal ``keys``: counts, exclusions, p_m and mean/std over used samples.

    rows: :attr:`Analysis.rows`; keys: group columns (row columns or ``state`` keys, e.g.
    :data:`GROUP_KEYS`; empty: no groups). Groups are formed by :func:`grouping_keys`: the keys,
    :data:`ALWAYS_GROUPED` and every other state-point key the rows differ in, so unlike runs are
    never pooled. Returns one dict per group, sorted by those keys: their values, ``n_samples``,
    ``n_used``, ``n_excluded``, ``n_rotating``, ``p_m`` = n_rotating/n_used, ``p_m_err`` =
    sqrt(p_m (1 - p_m)/n_used) (docs/model.md §6.9), ``p_m_low`` and ``p_m_high`` (the 95 %
    Wilson score interval, :func:`~taichi_school.analysis.averages.wilson_interval`; NaN
    without used samples), ``excluded_reasons`` (reason -> count),
    ``excluded``, ``runs``, then for every :func:`quantities` entry with ``group_stats`` its
    mean, ``_std`` (ddof = 1) and ``_n`` over the used samples, and ``M_cylinder`` =
    w Psi(S_3/R_o) from the group means.
    """
    from .averages import ensemble_mean, rotating_fraction
    from .cylinder import predicted_M
    if not keys:
        return []
    keys = grouping_keys(rows, keys)
    stats = [q.key for q in quantities() if q.group_stats]
    groups = partition_rows(rows, keys)
    out = []
    for key in sorted(groups, key=_sort_key):
        members = [rows[i] for i in groups[key]]
        used = np.array([m["used"] for m in members])
        rotating = np.array([m["rotating"] for m in members])
        pm = rotating_fraction(rotating, used)
        reasons: dict = {}
        excluded = []
        for m in members:
            if not m["used"]:
                for part in m["excluded"].split("; "):
                    kind = _reason_kind(part)
                    reasons[kind] = reasons.get(kind, 0) + 1
                excluded.append({"run": m["run"], "replica": m["replica"], "reason": m["excluded"]})
        g = {k: group_value(members[0], k) for k in keys}
        g.update(n_samples=len(members), n_used=int(used.sum()), n_excluded=int((~used).sum()),
                 n_rotating=pm["n_rotating"], p_m=pm["p_m"], p_m_err=pm["p_m_err"],
                 p_m_low=pm["p_m_low"], p_m_high=pm["p_m_high"],
                 excluded_reasons=reasons, excluded=excluded,
                 runs=sorted({m["run"] for m in members}))
        for q in stats:
            values = np.array([m[q] for m in members if m["used"]], dtype=np.float64)
            if values.size:
                mean, std, count = ensemble_mean(values)
                g[q], g[q + "_std"], g[q + "_n"] = float(mean), float(std), int(count)
            else:
                g[q], g[q + "_std"], g[q + "_n"] = float("nan"), float("nan"), 0
        ok = np.isfinite(g["w"]) and np.isfinite(g["S_3"]) and np.isfinite(g["R_o"]) and g["R_o"] > 0
        g["M_cylinder"] = float(predicted_M(g["w"], g["S_3"], g["R_o"])) if ok else float("nan")
        out.append(g)
    return out
