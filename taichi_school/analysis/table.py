"""The rows and groups of ``taichi-school analyze``: the paper's measurements of run folders.

This module computes (it returns data; :mod:`.report` writes CSV and JSON and formats the
printed tables, :mod:`taichi_school.cli.analyze` parses the arguments and prints). The
window means come from :data:`taichi_school.observables.OBSERVABLES` (each row's
``analyze``), the other columns from the MSD, the swirl weight and the clusters.

    taichi-school analyze RUN_DIR... [--window A B] [--group-by N_u,lambda,zeta]
                          [--fit-range A B] [--msd-source auto|online|trajectory|none]
                          [--strict-window] [--out PREFIX]

Each RUN_DIR is a run folder (it holds ``observables.h5``) or a folder of run
folders (e.g. ``renders/``). The measurements are those of S. Ito and
N. Uchida, "Effect of gravitational field on collective motion of fish"
(EPL) and J. Phys. Soc. Jpn. 91, 064806 (2022), arXiv:2106.05892 (docs/model.md §6,
"Measurements"); lengths in r_e, times in tau0.

One row per replica (``PREFIX.csv``): run folder, replica, N_u, lambda, zeta,
seed, the run's status, the window used, the time averages over the window
of P = |P|, M = |M|, R_o, S_1, S_2, S_3 (and their time standard
deviations, ``*_std``), ``rotating`` (mean M > mean P), ``single_cluster``
(n_clusters = 1 at every record of the run), ``used`` (counts for p_m) and
``excluded`` (why not), D_z and gamma of the fit Delta_z = 2 D_z dt^gamma on
``--fit-range`` (default [5, 50]) with their OLS errors and the MSD's source,
the mean of |Theta_z| over the window, the mean swirl weight w over the
window and the rotating-cylinder prediction ``M_cylinder`` = w Psi(S_3/R_o)
(h = 2 mean S_3, a = mean R_o).

Groups (``PREFIX-groups.csv``; ``--group-by``, default ``N_u,lambda,zeta``,
``none`` for no groups): per group the number of samples, used and excluded
samples with the reasons, p_m (rotating among the used samples) with its
binomial error, and the mean, standard deviation (ddof = 1) and count over
the *used* samples of every quantity above (multi-cluster samples have no
meaningful R_o or S_a); ``M_cylinder`` of a group is the prediction from the
group means of w, S_3 and R_o.

``PREFIX.json`` holds everything: settings, one entry per run folder (status,
window, notes), the rows, the groups and every note and exclusion.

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
cannot be judged), and replicas with non-finite observables in the window.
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

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..config.ensemble import control_parameters
from ..config.schema import ModelConfig
from ..errors import UsageError
from ..files import display_path
from .averages import DEFAULT_WINDOW, WINDOW_RTOL, window_mask
from .rundata import load_run
from .sources import RunSources, float_or_nan

__all__ = [
    "ANALYZE_FORMAT", "DEFAULT_WINDOW", "DEFAULT_FIT_RANGE", "GROUP_KEYS", "SHORT_WINDOW", "SKIPPED",
    "Quantity", "Analysis", "window_means", "quantity_blocks", "quantities", "row_columns",
    "resolve_window", "observable_window_means", "analyze_runs", "group_rows",
]

ANALYZE_FORMAT = "taichi-school-analyze-1"
DEFAULT_FIT_RANGE = (5.0, 50.0)
#: The per-replica control parameters (``N_u``, ``lambda``, ``zeta``): read off the config
#: schema, so a new per-replica parameter becomes a row column and a group key by itself.
CONTROL_PARAMETERS = control_parameters(ModelConfig)
GROUP_KEYS = tuple(p.key for p in CONTROL_PARAMETERS)
#: The words in a note that says a run is shorter than the averaging window (its fallback).
SHORT_WINDOW = "shorter than the window"
#: The words in a note (and warning) that says a run folder could not be read and was left out.
SKIPPED = "skipped, unreadable"


@dataclass(frozen=True)
class Quantity:
    """One averaged quantity of ``analyze``: a column of the rows and of the groups.

    ``key``: the column; ``description`` and ``units``: the JSON's ``descriptions`` and
    ``units`` entries; ``label``: header in the printed tables; ``in_group_table``: shown
    in the printed group table; ``group_stats``: groups carry ``key``, ``key_std`` and
    ``key_n`` (mean, standard deviation with ddof = 1 and count over the used samples;
    False for ``M_cylinder``, which a group predicts from its own means).
    """
    key: str
    description: str
    units: str
    label: str
    in_group_table: bool = True
    group_stats: bool = True


#: Quantities of the MSD fit Delta_z = 2 D_z dt^gamma (docs/model.md §6.10).
MSD_QUANTITIES = (
    Quantity("D_z", "vertical diffusion coefficient D_z (Delta_z = 2 D_z dt^gamma)", "r_e^2/tau0^gamma", "D_z"),
    Quantity("gamma", "MSD exponent gamma", "1", "gamma"),
)
#: The swirl weight and the rotating-cylinder prediction (docs/model.md §6.12).
SWIRL_QUANTITIES = (
    Quantity("w", "mean swirl weight w = |v_phi|/sqrt(v_r^2 + v_phi^2)", "1", "w", in_group_table=False),
    Quantity("M_cylinder", "rotating-cylinder prediction w Psi(S_3/R_o)", "1", "M_cyl", group_stats=False),
)
#: Columns of a row before the window means: the run, the replica and the window used.
ID_COLUMNS = ("run", "replica", *GROUP_KEYS, "seed", "N", "status", "t_last", "window_start",
              "window_end", "n_window", "window_note")
#: The rotating and single-cluster criteria and whether the sample counts for p_m.
CLUSTER_COLUMNS = ("rotating", "single_cluster", "max_n_clusters", "used", "excluded")
MSD_COLUMNS = ("D_z", "D_z_err", "gamma", "gamma_err", "msd_points", "msd_source", "msd_note")
SWIRL_COLUMNS = ("w", "w_source", "M_cylinder")
_REASON_SPLIT = "did not keep a single cluster until the end of the run"
_REASON_INCOMPLETE = "the run did not complete"
_REASON_NONFINITE = "non-finite observables in the window"


# --------------------------------------------------------------------------- the columns

def window_means(after_msd: bool | None = None) -> list:
    """(observable, :class:`~taichi_school.observables.WindowMean`) pairs of
    :data:`taichi_school.observables.OBSERVABLES`, in its order (all, or those with the given
    ``after_msd``). Read from the table when called."""
    from .. import observables
    return [(o, m) for o in observables.OBSERVABLES for m in o.analyze
            if after_msd is None or m.after_msd == after_msd]


def _mean_quantity(observable, mean) -> Quantity:
    return Quantity(mean.column, mean.description, mean.units or observable.units, mean.label or mean.column,
                    mean.in_group_table)


def quantity_blocks() -> tuple[list[Quantity], list[Quantity], list[Quantity], list[Quantity]]:
    """The averaged quantities in four blocks, in the order of every output: window means
    before the MSD fit (P, M, R_o, S_1..S_3), the MSD fit (D_z, gamma), window means after
    it (|Theta_z|), the swirl weight and cylinder prediction (w, M_cylinder)."""
    return ([_mean_quantity(o, m) for o, m in window_means(after_msd=False)], list(MSD_QUANTITIES),
            [_mean_quantity(o, m) for o, m in window_means(after_msd=True)], list(SWIRL_QUANTITIES))


def quantities() -> list[Quantity]:
    """Every averaged quantity, in column order (the JSON's ``units`` and ``descriptions``,
    the group columns)."""
    return [q for block in quantity_blocks() for q in block]


def _mean_columns(after_msd: bool) -> list[str]:
    cols = []
    for _, m in window_means(after_msd):
        cols += [m.column, m.column + "_std"] if m.std else [m.column]
    return cols


def row_columns() -> list[str]:
    """The columns of a row (``PREFIX.csv``), in order: :data:`ID_COLUMNS`, the window means
    before the MSD fit (each with ``_std`` where its WindowMean says so), :data:`CLUSTER_COLUMNS`,
    :data:`MSD_COLUMNS`, the window means after the MSD fit, :data:`SWIRL_COLUMNS`."""
    return [*ID_COLUMNS, *_mean_columns(False), *CLUSTER_COLUMNS, *MSD_COLUMNS, *_mean_columns(True),
            *SWIRL_COLUMNS]


def resolve_window(t, window=DEFAULT_WINDOW, strict: bool = False, label: str = "the run"):
    """The averaging window for a run recorded at times ``t``: (window, note).

    t: (T,) record times [tau0]; window: (start, end) [tau0]; label: the run's name in
    messages. Returns ((start, end), note): ``window`` when the run reaches its end, note
    None; otherwise (the run is shorter than the window) the last sixth of the recorded
    run, [t_first + 5/6 (t_last - t_first), t_last], with a note saying so (docs/model.md
    §6.9), or a :class:`~taichi_school.errors.UsageError` with ``strict``. Raises
    UsageError when the window holds no record.
    """
    t = np.asarray(t, dtype=np.float64)
    a, b = (float(x) for x in window)
    if not b > a:
        raise UsageError(f"--window {a:g} {b:g}: the end must come after the start")
    t_first, t_last = float(t[0]), float(t[-1])
    tol = 1e-9 * max(1.0, abs(b))
    note = None
    if t_last + tol < b:
        what = (f"{label} ends at t = {t_last:g}, before the end of the averaging window "
                f"[{a:g}, {b:g}] (the run is {SHORT_WINDOW})")
        if strict:
            raise UsageError(what + "; give a --window inside the run or drop --strict-window")
        a = t_first + 5.0 / 6.0 * (t_last - t_first)
        b = t_last
        note = what + f"; averaging over its last sixth [{a:.6g}, {b:.6g}] instead"
    inside = (t >= a - tol) & (t <= b + tol)
    if inside.sum() < 1 or (note is not None and inside.sum() < 2):
        raise UsageError(f"{label}: no record in the averaging window [{a:g}, {b:g}] (records from "
                         f"t = {t_first:g} to {t_last:g}); choose another --window")
    return (a, b), note


def _window_mask(t, window) -> np.ndarray:
    """Records of ``t`` in ``window``, ends included within :data:`WINDOW_RTOL`."""
    return window_mask(t, window, rtol=WINDOW_RTOL)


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


def observable_window_means(t, obs: dict, window, R: int) -> tuple[dict, list]:
    """The window means of every :class:`~taichi_school.observables.WindowMean` of the table.

    t: (T,) record times [tau0]; obs: observables.h5 series, name -> (T, R, ...); window:
    (start, end) selecting the records averaged (see :func:`used_window_exact`); R: replicas.
    Returns ({column: (R,) mean, and column + "_std": (R,) time standard deviation where the
    WindowMean has ``std``}, [columns whose series obs lacks: NaN]). Each series is averaged
    once (:func:`~taichi_school.analysis.window_mean` over the whole (T, R, ...) array) and
    its component taken after.
    """
    from .averages import window_mean
    out, missing, done = {}, [], {}
    for o, m in window_means():
        if o.name not in obs:
            missing.append(m.column)
            mean = std = np.full(R, np.nan)
        else:
            if (o.name, m.of) not in done:
                series = np.asarray(obs[o.name], dtype=np.float64)
                done[o.name, m.of] = window_mean(t, np.abs(series) if m.of == "abs" else series, window)
            mean, std = done[o.name, m.of]
            if m.component is not None:
                mean, std = mean[..., m.component], std[..., m.component]
        out[m.column] = mean
        if m.std:
            out[m.column + "_std"] = std
    return out, missing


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
    ``warn(message)`` receives every note about a shortened window or MSD origins that
    differ from the window's start (default: :func:`warnings.warn`); the CLI prints them.
    Raises :class:`~taichi_school.errors.UsageError` for a window without records, and
    for a run folder that cannot be read, unless ``skip_unreadable``: then such a folder
    is left out with a warning naming it and the reason (also in ``notes`` and
    :attr:`Analysis.skipped`); a UsageError still when no folder can be read.
    """
    from .averages import is_rotating, kept_single_cluster
    from .cylinder import predicted_M
    from .msd import fit_power_law
    warn = _warn if warn is None else warn
    rows, runs, curves, notes, skipped = [], [], [], [], []
    folders = list(folders)
    for folder in folders:
        try:
            run = load_run(folder)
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
        mask = _window_mask(run.t, used_window)
        sources = RunSources(run, used_window)
        msd = sources.msd(msd_source) if msd_source != "none" else None
        w, w_source = (sources.swirl(msd_source) if msd_source != "none"
                       else (np.full(run.R, np.nan), "none"))
        dens = sources.density(msd_source) if want_density else None
        msd_note = None
        if msd is None:
            msd_note = "no MSD: neither analysis.h5 (analysis.msd_every) nor a trajectory with 3+ frames"
        else:
            fit = fit_power_law(msd["lags"], msd["msd"], fit_range)
            if np.all(np.asarray(fit.n_points) < 2):
                msd_note = (f"fewer than 2 MSD lags in the fit range [{fit_range[0]:g}, {fit_range[1]:g}] "
                            + (f"(lags {msd['lags'].min():.3g} .. {msd['lags'].max():.3g})"
                               if msd["lags"].size else "(no lag recorded)"))
        if msd_note and msd_source != "none":
            run.notes.append(f"D_z and gamma are NaN: {msd_note}")
        obs = run.obs
        t = run.t
        means, missing = observable_window_means(t, obs, used_window_exact(t, mask), run.R)
        for column in missing:
            run.notes.append(f"{column} is NaN: observables.h5 has no series for it")
        early, late = _mean_columns(False), _mean_columns(True)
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
                     "msd_source": None if msd is None else msd["source"],
                     "msd_origins_from": None if msd is None else msd["origins_from"],
                     "w_source": w_source, "notes": run.notes}
        runs.append(run_entry)
        for r in range(run.R):
            row = {"run": run.label, "replica": r}
            row.update({p.key: control_value(p, run.params[p.key][r]) for p in CONTROL_PARAMETERS})
            row.update({
                "seed": int(run.params["seed"][r]), "N": run.N, "status": run.status, "t_last": t_last,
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
                           msd_source=msd["source"], msd_note=msd_note)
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
            reasons = []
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


def used_window_exact(t, mask):
    """A (start, end) window selecting exactly the records of ``mask`` (for window_mean).

    t: (T,) [tau0]; mask: (T,) bool with at least one True. Returns (t of the first
    selected record, t of the last)."""
    sel = np.asarray(t, dtype=np.float64)[mask]
    return (float(sel[0]), float(sel[-1]))


def _reason_kind(text: str) -> str:
    for kind in (_REASON_INCOMPLETE, _REASON_SPLIT, _REASON_NONFINITE):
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

    rows: :attr:`Analysis.rows`; keys: control parameters from :data:`GROUP_KEYS` (empty: no
    groups). Returns one dict per group, sorted by its keys: the keys, ``n_samples``,
    ``n_used``, ``n_excluded``, ``n_rotating``, ``p_m`` = n_rotating/n_used and ``p_m_err`` =
    sqrt(p_m (1 - p_m)/n_used) (docs/model.md §6.9), ``excluded_reasons`` (reason -> count),
    ``excluded``, ``runs``, then for every :func:`quantities` entry with ``group_stats`` its
    mean, ``_std`` (ddof = 1) and ``_n`` over the used samples, and ``M_cylinder`` =
    w Psi(S_3/R_o) from the group means.
    """
    from .averages import ensemble_mean, rotating_fraction
    from .cylinder import predicted_M
    if not keys:
        return []
    stats = [q.key for q in quantities() if q.group_stats]
    groups: dict = {}
    for i, row in enumerate(rows):
        groups.setdefault(tuple(row[k] for k in keys), []).append(i)
    out = []
    for key in sorted(groups, key=lambda k: tuple((v is None, v) for v in k)):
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
        g = {k: v for k, v in zip(keys, key)}
        g.update(n_samples=len(members), n_used=int(used.sum()), n_excluded=int((~used).sum()),
                 n_rotating=pm["n_rotating"], p_m=pm["p_m"], p_m_err=pm["p_m_err"],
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
