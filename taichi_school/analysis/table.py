"""The rows and groups of ``taichi-school analyze``: the paper's measurements of run folders.

This module computes (it returns data; :mod:`.report` writes CSV and JSON and formats the
printed tables, :mod:`taichi_school.cli.analyze` parses the arguments and prints). The
window means come from :data:`taichi_school.observables.OBSERVABLES` (each row's
``analyze``), the other columns from the MSD, the swirl weight and the clusters.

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

Sources of D_z, gamma and w (``--msd-source auto``): the online measurements
of ``analysis.h5`` (:mod:`taichi_school.writers.analysis_h5`; MSD origins from
the config's ``analysis.start``) when present, else the GSD trajectory
(origins every frame from the window's start, frames in the window for w),
else NaN with a note.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field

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
    WINDOW_RTOL,
    Quantity,
    mean_columns,
    observable_window_means,
    quantities,
    quantity_blocks,
    resolve_window,
    used_window_exact,
    window_mask,
    window_means,
)
from .rundata import load_run
from .sources import RunSources, float_or_nan

__all__ = [
    "ANALYZE_FORMAT", "DEFAULT_WINDOW", "DEFAULT_FIT_RANGE", "GROUP_KEYS", "SHORT_WINDOW", "SKIPPED",
    "ALWAYS_GROUPED", "Quantity", "MSD_QUANTITIES", "SWIRL_QUANTITIES", "Analysis", "window_means", "quantity_blocks", "quantities",
    "row_columns", "resolve_window", "observable_window_means", "analyze_runs", "group_rows",
    "state_point", "grouping_keys", "group_value", "partition_rows", "hashable", "failed_replicas",
]

ANALYZE_FORMAT = "taichi-school-analyze-1"
DEFAULT_FIT_RANGE = (5.0, 50.0)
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
    - ``notes``: every note, ``"<run>: <note>"``; ``settings``: the options used;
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
    """The default ``warn`` of :func:`analyze_runs`: a :class:`UserWarning`."""
    warnings.warn(message, stacklevel=3)


def analyze_runs(folders, window=DEFAULT_WINDOW, fit_range=DEFAULT_FIT_RANGE, strict_window: bool = False,
                 msd_source: str = "auto", want_density: bool = False, warn=None,
                 single_since: float | None = None, skip_unreadable: bool = False) -> Analysis:
    """The per-replica measurements of run folders (see the module docstring).

    folders: run folders (see :func:`~taichi_school.analysis.rundata.find_run_folders`);
    window, fit_range in tau0; msd_source "auto", "online", "trajectory" or "none";
    want_density: also collect the density maps (for plots); single_since: the
    single-cluster condition is checked from this time on (None: every record).
    ``warn(message)`` receives every note about a shortened window, an MSD fit refused for
    fewer than 3 points or MSD origins that differ from the window's start (default:
    :func:`warnings.warn`); the CLI prints them. Replicas in run.json's ``failed_replicas``
    are excluded with their reason (:func:`failed_replicas`).
    Raises :class:`~taichi_school.errors.UsageError` for a window without records, and
    for a run folder that cannot be read, unless ``skip_unreadable``: then such a folder
    is left out with a warning naming it and the reason (also in ``notes`` and
    :attr:`Analysis.skipped`); a UsageError still when no folder can be read.
    """
    from .averages import is_rotating, kept_single_cluster
    from .cylinder import predicted_M
    from .msd import MIN_FIT_POINTS, fit_power_law
    warn = _warn if warn is None else warn
    rows, runs, curves, notes, skipped = [], [], [], [], []
    folders = list(folders)
    for folder in folders:
        try:
            run = load_run(folder)
            failed = failed_replicas(run)
        except UsageError as exc:
            if not skip_unreadable or len(folders) == 1:
                raise
            label = display_path(folder)
            warn(f"{label}: {SKIPPED}: {exc}")
            skipped.append({"run": label, "reason": str(exc)})
            notes.append(f"{label}: {SKIPPED}: {exc}")
            continue
        used_window, wnote = resolve_window(run.t, window, strict_window, run.label)
        if wnote:
            warn(wnote)
            run.notes.append(wnote)
        mask = window_mask(run.t, used_window, rtol=WINDOW_RTOL)
        sources = RunSources(run, used_window)
        msd = sources.msd(msd_source) if msd_source != "none" else None
        w, w_source = (sources.swirl(msd_source) if msd_source != "none"
                       else (np.full(run.R, np.nan), "none"))
        dens = sources.density(msd_source) if want_density else None
        msd_note, fit_notes = None, [None] * run.R
        if msd is None:
            msd_note = "no MSD: neither analysis.h5 (analysis.msd_every) nor a trajectory with 3+ frames"
        else:
            fit = fit_power_law(msd["lags"], msd["msd"], fit_range)
            points = np.broadcast_to(np.asarray(fit.n_points), (run.R,))
            short = np.flatnonzero(points < MIN_FIT_POINTS)
            lags = (f"lags {msd['lags'].min():.3g} .. {msd['lags'].max():.3g}" if msd["lags"].size
                    else "no lag recorded")
            for r in short:
                fit_notes[r] = (f"fit refused: {int(points[r])} MSD point{'s' if points[r] != 1 else ''} in "
                                f"the fit range [{fit_range[0]:g}, {fit_range[1]:g}] ({lags}), at least "
                                f"{MIN_FIT_POINTS} needed")
            if short.size:
                which = "every replica" if short.size == run.R else "replica " + ", ".join(map(str, short))
                warn(f"{run.label}: D_z and gamma are NaN for {which}: {fit_notes[short[0]]}; widen "
                     "--fit-range or record the MSD at more lags")
        if msd_note and msd_source != "none":
            run.notes.append(f"D_z and gamma are NaN: {msd_note}")
        for r, reason in failed.items():
            run.notes.append(f"replica {r} failed ({reason}): excluded from p_m and the group means")
        obs = run.obs
        t = run.t
        means, missing = observable_window_means(t, obs, used_window_exact(t, mask), run.R)
        for column in missing:
            run.notes.append(f"{column} is NaN: observables.h5 has no series for it")
        early, late = mean_columns(False), mean_columns(True)
        finite_columns = [m.column for _, m in window_means() if m.column not in missing]
        rotating = is_rotating(means["M"], means["P"])
        n_cl = np.asarray(obs["n_clusters"])
        checked = np.ones(t.shape, dtype=bool) if single_since is None else t >= single_since
        single = kept_single_cluster(n_cl, t, since=single_since)
        if msd is not None and msd.get("origins_from") is not None and \
                abs(float(msd["origins_from"]) - used_window[0]) > 1e-9 * max(1.0, used_window[0]):
            mnote = (f"MSD origins start at t = {float(msd['origins_from']):.6g} "
                     f"({msd['source']}), not at the window start {used_window[0]:.6g}")
            warn(f"{run.label}: {mnote}")
            run.notes.append(mnote)
        t_last = float(t[-1])
        run_entry = {"run": run.label, "folder": str(run.folder.absolute()), "status": run.status,
                     "t_first": float(t[0]), "t_last": t_last,
                     "t_end": float_or_nan((run.meta or {}).get("t_end")), "n_records": int(t.size),
                     "replicas": run.R, "N": run.N, "window": list(used_window),
                     "window_requested": [float(x) for x in window], "window_note": wnote,
                     "failed_replicas": {str(r): v for r, v in failed.items()},
                     "msd_source": None if msd is None else msd["source"],
                     "msd_origins_from": None if msd is None else msd["origins_from"],
                     "w_source": w_source, "notes": run.notes}
        runs.append(run_entry)
        state = state_point(run)
        L = [float(x) for x in run.L] if np.all(np.isfinite(run.L)) else None
        for r in range(run.R):
            row = {"run": run.label, "replica": r}
            row.update({p.key: control_value(p, run.params[p.key][r]) for p in CONTROL_PARAMETERS})
            row.update({
                "seed": int(run.params["seed"][r]), "N": run.N, "L": L, "dt": state["dt"],
                "status": run.status, "t_last": t_last,
                "window_start": used_window[0], "window_end": used_window[1], "n_window": int(mask.sum()),
                "window_note": wnote,
            })
            row.update({c: float(means[c][r]) for c in early})
            row.update({"rotating": bool(rotating[r]), "single_cluster": bool(single[r]),
                        "max_n_clusters": int(n_cl[checked, r].max()) if checked.any() else 0})
            row.update({c: float(means[c][r]) for c in late})
            row.update({"w": float(w[r]), "w_source": w_source})
            curve = {"theta_t": t, "theta": np.asarray(obs["Theta_z"])[:, r], "msd_lags": None, "msd": None,
                     "density": None}
            if msd is not None:
                fr = fit_power_law(msd["lags"], msd["msd"][r], fit_range)
                row.update(D_z=float(fr.D), D_z_err=float(fr.D_err), gamma=float(fr.gamma),
                           gamma_err=float(fr.gamma_err), msd_points=int(fr.n_points),
                           msd_source=msd["source"], msd_note=fit_notes[r])
                curve["msd_lags"], curve["msd"] = msd["lags"], msd["msd"][r]
            else:
                row.update(D_z=float("nan"), D_z_err=float("nan"), gamma=float("nan"),
                           gamma_err=float("nan"), msd_points=0, msd_source="none", msd_note=msd_note)
            if dens is not None:
                curve["density"] = {"counts": np.asarray(dens["counts"])[r], "x_edges": dens["x_edges"],
                                    "z_edges": dens["z_edges"], "source": dens["source"],
                                    "t_first": dens["t_first"], "t_last": dens["t_last"]}
            row["M_cylinder"] = (float(predicted_M(row["w"], row["S_3"], row["R_o"]))
                                 if np.isfinite(row["w"]) and row["R_o"] > 0 else float("nan"))
            reasons = [f"{_REASON_FAILED}: {failed[r]}"] if r in failed else []
            if not run.completed:
                reasons.append(f"{_REASON_INCOMPLETE} (status {run.status}, last record t = {t_last:g})")
            if not row["single_cluster"]:
                first = int(np.argmax(checked & (n_cl[:, r] != 1)))
                reasons.append(f"{_REASON_SPLIT} ({row['max_n_clusters']} clusters at most, first at "
                               f"t = {float(t[first]):g})")
            if not all(np.isfinite(row[c]) for c in finite_columns):
                reasons.append(_REASON_NONFINITE)
            row["used"] = not reasons
            row["excluded"] = "; ".join(reasons) if reasons else None
            row["state"] = state
            rows.append(row)
            curves.append(curve)
        for note in run.notes:
            notes.append(f"{run.label}: {note}")
    if skipped and not runs:
        raise UsageError(f"none of the {len(folders)} run folders could be read (each is named "
                         "in a warning above)")
    settings = {"window": [float(x) for x in window], "fit_range": [float(x) for x in fit_range],
                "strict_window": bool(strict_window), "msd_source": msd_source}
    return Analysis(rows=rows, runs=runs, curves=curves, notes=notes, settings=settings,
                    skipped=skipped)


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
