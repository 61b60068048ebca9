"""``taichi-school analyze``: the paper's measurements of run folders as a table, CSV and JSON.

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
A folder without run.json is taken as complete, with a note.

Sources of D_z, gamma and w (``--msd-source auto``): the online measurements
of ``analysis.h5`` (:mod:`taichi_school.analysis.online`; MSD origins from
the config's ``analysis.start``) when present, else the GSD trajectory
(origins every frame from the window's start, frames in the window for w),
else NaN with a note.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from ..errors import UsageError
from .rundata import RunData, load_run

ANALYZE_FORMAT = "taichi-school-analyze-1"
DEFAULT_WINDOW = (2500.0, 3000.0)
DEFAULT_FIT_RANGE = (5.0, 50.0)
GROUP_KEYS = ("N_u", "lambda", "zeta")
#: Averaged quantities: (row key, description, units).
QUANTITIES = [
    ("P", "mean polar order |P|", "1"),
    ("M", "mean rotational order |M|", "1"),
    ("R_o", "mean outer radius R_o", "r_e"),
    ("S_1", "mean size S_1", "r_e"),
    ("S_2", "mean size S_2", "r_e"),
    ("S_3", "mean size S_3", "r_e"),
    ("D_z", "vertical diffusion coefficient D_z (Delta_z = 2 D_z dt^gamma)", "r_e^2/tau0^gamma"),
    ("gamma", "MSD exponent gamma", "1"),
    ("abs_Theta_z", "mean |Theta_z| of the vortex axis", "1"),
    ("w", "mean swirl weight w = |v_phi|/sqrt(v_r^2 + v_phi^2)", "1"),
    ("M_cylinder", "rotating-cylinder prediction w Psi(S_3/R_o)", "1"),
]
_ROW_COLUMNS = [
    "run", "replica", "N_u", "lambda", "zeta", "seed", "N", "status", "t_last", "window_start",
    "window_end", "n_window", "window_note", "P", "P_std", "M", "M_std", "R_o", "R_o_std", "S_1",
    "S_2", "S_3", "rotating", "single_cluster", "max_n_clusters", "used", "excluded", "D_z",
    "D_z_err", "gamma", "gamma_err", "msd_points", "msd_source", "msd_note", "abs_Theta_z",
    "abs_Theta_z_std", "w", "w_source", "M_cylinder",
]
_REASON_SPLIT = "did not keep a single cluster until the end of the run"
_REASON_INCOMPLETE = "the run did not complete"
_REASON_NONFINITE = "non-finite observables in the window"


def _warn(message: str) -> None:
    print(f"taichi-school: warning: {message}", file=sys.stderr, flush=True)


def resolve_window(t, window=DEFAULT_WINDOW, strict: bool = False, label: str = "the run"):
    """The averaging window for a run recorded at times ``t``: (window, note).

    ``window`` when the run reaches its end; otherwise (the run is shorter than
    the window) the last sixth of the recorded run, with a note saying so, or
    an error with ``strict``. Raises when the window holds no record.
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
                f"[{a:g}, {b:g}] (the run is shorter than the window)")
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


def _window_mask(t, window):
    a, b = window
    tol = 1e-9 * max(1.0, abs(b))
    return (t >= a - tol) & (t <= b + tol)


# --------------------------------------------------------------------------- analysis

@dataclass
class Analysis:
    """Result of :func:`analyze_runs`: ``rows`` (one dict per replica), ``runs`` (one
    dict per folder), ``curves`` (per row: MSD lags and values, Theta_z series,
    density map) and ``notes``; ``settings`` the options used."""
    rows: list
    runs: list
    curves: list
    notes: list
    settings: dict


def _float(x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x


def _online_msd(run: RunData):
    on = run.online or {}
    m = on.get("msd")
    if not m or "msd" not in m or not int(m.get("n_samples", 0)):
        return None
    return {"lags": np.asarray(m["lags"], dtype=np.float64), "msd": np.asarray(m["msd"], dtype=np.float64),
            "origins_from": _float(m.get("t_first")), "source": "online"}


def _trajectory(run: RunData, window, cache: dict):
    """GSD frames from the window's start (cached per run), or None with a note."""
    if "trajectory" in cache:
        return cache["trajectory"]
    from ..writers.trajectory_gsd import trajectory_paths
    from .rundata import read_trajectory
    traj = None
    paths = trajectory_paths(run.folder, run.R)
    if all(p.is_file() for p in paths) and np.all(np.isfinite(run.L)):
        try:
            traj = read_trajectory(run.folder, run.R, run.L, t_min=window[0])
        except (OSError, ValueError, RuntimeError) as exc:
            run.notes.append(f"the trajectory cannot be read ({exc})")
            traj = None
        if traj is not None and traj["t"].size == 0:
            traj = None
    cache["trajectory"] = traj
    return traj


def _trajectory_msd(run: RunData, window, cache: dict):
    from .trajectory import cluster_relative_heights, trajectory_msd
    if "msd" in cache:
        return cache["msd"]
    traj = _trajectory(run, window, cache)
    out = None
    if traj is not None and traj["t"].size >= 3:
        try:
            c_z = cluster_relative_heights(traj["positions"], run.L)
            m = trajectory_msd(traj["t"], c_z, method="direct")
            out = {"lags": m["lags"], "msd": m["msd"], "origins_from": m["t_first"], "source": "trajectory"}
        except ValueError as exc:
            run.notes.append(f"no MSD from the trajectory: {exc}")
    cache["msd"] = out
    return out


def _swirl(run: RunData, window, source: str, cache: dict):
    """(w per replica (R,), source) averaged over the window."""
    on = (run.online or {}).get("swirl")
    if source in ("auto", "online") and on and np.size(on.get("t", [])):
        t = np.asarray(on["t"], dtype=np.float64)
        mask = _window_mask(t, window)
        if mask.any():
            return np.asarray(on["w"], dtype=np.float64)[mask].mean(axis=0), "online"
    if source in ("auto", "trajectory"):
        traj = _trajectory(run, window, cache)
        if traj is not None:
            from .trajectory import trajectory_swirl
            mask = _window_mask(traj["t"], window)
            if mask.any():
                w = trajectory_swirl(traj["positions"][mask], traj["velocities"][mask], run.L)
                return w.mean(axis=0), "trajectory"
    return np.full(run.R, np.nan), "none"


def _msd(run: RunData, window, source: str, cache: dict):
    if source in ("auto", "online"):
        m = _online_msd(run)
        if m is not None:
            return m
    if source in ("auto", "trajectory"):
        return _trajectory_msd(run, window, cache)
    return None


def _density(run: RunData, window, source: str, cache: dict):
    """Per replica density counts (R, n_x, n_z) with edges and source, or None."""
    on = (run.online or {}).get("density")
    if source in ("auto", "online") and on and "counts" in on:
        return {"counts": np.asarray(on["counts"]), "x_edges": np.asarray(on["x_edges"]),
                "z_edges": np.asarray(on["z_edges"]), "source": "online",
                "t_first": _float(on.get("t_first")), "t_last": _float(on.get("t_last"))}
    if source in ("auto", "trajectory"):
        traj = _trajectory(run, window, cache)
        if traj is not None:
            from .trajectory import trajectory_density
            mask = _window_mask(traj["t"], window)
            if mask.any():
                a = ((run.meta or {}).get("config") or {}).get("analysis") or {}
                bins = a.get("density_bins", [60, 60])
                xr = a.get("density_x_range", [-15.0, 15.0])
                zr = a.get("density_z_range", [-15.0, 15.0])
                r_e = float(((run.meta or {}).get("config") or {}).get("model", {}).get("r_e", 1.0))
                acc = trajectory_density(traj["positions"][mask], traj["velocities"][mask], run.L,
                                         xr, zr, tuple(bins), r_e=r_e)
                return {"counts": acc.counts, "x_edges": acc.x_edges, "z_edges": acc.z_edges,
                        "source": "trajectory", "t_first": float(traj["t"][mask][0]),
                        "t_last": float(traj["t"][mask][-1])}
    return None


def analyze_runs(folders, window=DEFAULT_WINDOW, fit_range=DEFAULT_FIT_RANGE, strict_window: bool = False,
                 msd_source: str = "auto", want_density: bool = False, warn=_warn,
                 single_since: float | None = None) -> Analysis:
    """The per-replica measurements of run folders (see the module docstring).

    folders: run folders (see :func:`find_run_folders`); window, fit_range in
    tau0; msd_source "auto", "online", "trajectory" or "none"; want_density:
    also collect the density maps (for plots). ``warn`` receives every note
    about a shortened window.
    """
    from .averages import is_rotating, kept_single_cluster, window_mean
    from .cylinder import predicted_M
    from .msd import fit_power_law
    from .vortex import mean_abs_theta
    rows, runs, curves, notes = [], [], [], []
    for folder in folders:
        run = load_run(folder)
        used_window, wnote = resolve_window(run.t, window, strict_window, run.label)
        if wnote:
            warn(wnote)
            run.notes.append(wnote)
        mask = _window_mask(run.t, used_window)
        cache: dict = {}
        msd = _msd(run, used_window, msd_source, cache) if msd_source != "none" else None
        w, w_source = (_swirl(run, used_window, msd_source, cache) if msd_source != "none"
                       else (np.full(run.R, np.nan), "none"))
        dens = _density(run, used_window, msd_source, cache) if want_density else None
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
        P, P_std = window_mean(t, obs["P_abs"], used_window_exact(t, mask))
        M, M_std = window_mean(t, obs["M_abs"], used_window_exact(t, mask))
        R_o, R_o_std = window_mean(t, obs["R_o"], used_window_exact(t, mask))
        S, _ = window_mean(t, obs["S"], used_window_exact(t, mask))
        th, th_std = mean_abs_theta(t, obs["Theta_z"], used_window_exact(t, mask))
        rotating = is_rotating(M, P)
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
                     "t_end": _float((run.meta or {}).get("t_end")), "n_records": int(t.size),
                     "replicas": run.R, "N": run.N, "window": list(used_window),
                     "window_requested": [float(x) for x in window], "window_note": wnote,
                     "msd_source": None if msd is None else msd["source"],
                     "msd_origins_from": None if msd is None else msd["origins_from"],
                     "w_source": w_source, "notes": run.notes}
        runs.append(run_entry)
        for r in range(run.R):
            row = {
                "run": run.label, "replica": r, "N_u": int(run.params["N_u"][r])
                if np.isfinite(_float(run.params["N_u"][r])) else None,
                "lambda": _float(run.params["lambda"][r]), "zeta": _float(run.params["zeta"][r]),
                "seed": int(run.params["seed"][r]), "N": run.N, "status": run.status, "t_last": t_last,
                "window_start": used_window[0], "window_end": used_window[1], "n_window": int(mask.sum()),
                "window_note": wnote,
                "P": float(P[r]), "P_std": float(P_std[r]), "M": float(M[r]), "M_std": float(M_std[r]),
                "R_o": float(R_o[r]), "R_o_std": float(R_o_std[r]),
                "S_1": float(S[r, 0]), "S_2": float(S[r, 1]), "S_3": float(S[r, 2]),
                "rotating": bool(rotating[r]), "single_cluster": bool(single[r]),
                "max_n_clusters": int(n_cl[checked, r].max()) if checked.any() else 0,
                "abs_Theta_z": float(th[r]), "abs_Theta_z_std": float(th_std[r]),
                "w": float(w[r]), "w_source": w_source,
            }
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
            finite = all(np.isfinite(row[k]) for k in ("P", "M", "R_o", "S_1", "S_2", "S_3", "abs_Theta_z"))
            if not finite:
                reasons.append(_REASON_NONFINITE)
            row["used"] = not reasons
            row["excluded"] = "; ".join(reasons) if reasons else None
            rows.append(row)
            curves.append(curve)
        for note in run.notes:
            notes.append(f"{run.label}: {note}")
    settings = {"window": [float(x) for x in window], "fit_range": [float(x) for x in fit_range],
                "strict_window": bool(strict_window), "msd_source": msd_source}
    return Analysis(rows=rows, runs=runs, curves=curves, notes=notes, settings=settings)


def used_window_exact(t, mask):
    """A (start, end) window selecting exactly the records of ``mask`` (for window_mean)."""
    sel = np.asarray(t, dtype=np.float64)[mask]
    return (float(sel[0]), float(sel[-1]))


def _reason_kind(text: str) -> str:
    for kind in (_REASON_INCOMPLETE, _REASON_SPLIT, _REASON_NONFINITE):
        if text.startswith(kind):
            return kind
    return text


def group_rows(rows, keys=GROUP_KEYS) -> list[dict]:
    """Per group of equal ``keys``: counts, exclusions, p_m and mean/std over used samples."""
    from .averages import ensemble_mean, rotating_fraction
    from .cylinder import predicted_M
    if not keys:
        return []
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
        for q, _, _ in QUANTITIES:
            if q == "M_cylinder":
                continue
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
