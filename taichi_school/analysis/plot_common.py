"""What the figures of :mod:`taichi_school.analysis.plots` share: state points and their
labels, error bars (Wilson intervals of p_m, standard errors of means), axes, legends and
titles. Nothing here imports matplotlib; the functions take its objects."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: mathtext symbols of the state-point keys (others are shown as they are).
SYMBOLS = {"N": "$N$", "N_u": "$N_u$", "lambda": r"$\lambda$", "zeta": r"$\zeta$", "L": "$L$",
           "dt": r"$\delta t$", "window_start": r"$t_\mathrm{start}$", "window_end": r"$t_\mathrm{end}$"}
#: ``title`` of :func:`make_figure` that asks for the generated titles.
AUTO_TITLE = "auto"

# --------------------------------------------------------------------------- state points

def _hashable(v):
    return tuple(_hashable(x) for x in v) if isinstance(v, (list, tuple, np.ndarray)) else v


def _fmt(v) -> str:
    if isinstance(v, (list, tuple, np.ndarray)):
        return "×".join(_fmt(x) for x in v)
    return f"{v:g}" if isinstance(v, (int, float, np.number)) else str(v)


def state_value(row, key):
    """A row's (or group's) value of a state-point key: its own column, else its ``state`` entry."""
    return _hashable(row[key] if key in row else row.get("state", {}).get(key))


def state_keys(rows) -> tuple[str, ...]:
    """The keys of a state point in ``rows`` (:attr:`Analysis.rows`): those
    :func:`~taichi_school.analysis.table.grouping_keys` forms groups of N_u, lambda, zeta by
    (N, L, dt, the window and every other state-point key that differs). Samples are
    averaged together only when all of them agree."""
    from .table import GROUP_KEYS, grouping_keys
    return tuple(grouping_keys(rows, GROUP_KEYS))


def differing(items, keys) -> tuple[str, ...]:
    """The ``keys`` whose values differ between ``items`` (rows or groups: dicts)."""
    return tuple(k for k in keys if len({state_value(it, k) for it in items}) > 1)


def state_label(item, keys) -> str:
    """``$N_u$ = 3, $\\lambda$ = 9`` for ``keys`` of ``item`` ("" without keys)."""
    return ", ".join(f"{SYMBOLS.get(k, k)} = {_fmt(state_value(item, k))}" for k in keys)


def run_names(runs) -> dict:
    """Run labels -> names relative to their common parent folder (one run: its folder name)."""
    runs = list(dict.fromkeys(runs))
    if len(runs) == 1:
        return {runs[0]: Path(runs[0]).name or runs[0]}
    try:
        common = os.path.commonpath([os.path.abspath(r) for r in runs])
    except ValueError:  # different drives
        return {r: r for r in runs}
    return {r: os.path.relpath(os.path.abspath(r), common) for r in runs}


def series_by_state(groups, keys, x="zeta"):
    """Groups -> {legend label: groups sorted by ``x``}, one entry per value of the keys
    (other than ``x``) that differ between the groups."""
    split = [k for k in differing(groups, keys) if k != x]
    out: dict = {}
    for g in groups:
        out.setdefault(tuple(state_value(g, k) for k in split), []).append(g)
    return {state_label(v[0], split): sorted(v, key=lambda g: g[x])
            for _, v in sorted(out.items(), key=lambda kv: tuple(map(str, kv[0])))}


# --------------------------------------------------------------------------- errors

def pm_interval(group) -> tuple[float, float]:
    """(low, high) of a group's p_m: its ``p_m_low``/``p_m_high`` columns when the table
    gives them, else the 95 % :func:`~taichi_school.analysis.averages.wilson_interval` of
    ``n_rotating`` out of ``n_used``."""
    from .averages import wilson_interval
    if "p_m_low" in group and "p_m_high" in group:
        return float(group["p_m_low"]), float(group["p_m_high"])
    return wilson_interval(group["n_rotating"], group["n_used"])


def standard_error(groups, q) -> np.ndarray:
    """s/sqrt(n) of quantity ``q`` per group (its ``q_std``, ``q_n`` columns); NaN for n < 2."""
    std, n = column(groups, q + "_std"), column(groups, q + "_n")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n >= 2, std / np.sqrt(np.maximum(n, 1)), np.nan)


# --------------------------------------------------------------------------- helpers

def column(groups, key):
    return np.array([g[key] for g in groups], dtype=np.float64)


def zeta_axis(ax, zetas) -> None:
    z = np.asarray([x for x in zetas if np.isfinite(x)], dtype=np.float64)
    if z.size and np.all(z > 0) and z.max() / z.min() > 50:
        ax.set_xscale("log")
    ax.set_xlabel(r"$\zeta$")


def legend_if_labelled(ax, **kw) -> None:
    if any(not h.startswith("_") for h in ax.get_legend_handles_labels()[1]):
        ax.legend(**kw)


def title_text(analysis, keys, what: str) -> str:
    rows = analysis.rows
    const = [k for k in keys if k not in differing(rows, keys) and not k.startswith("window_")]
    windows = list(dict.fromkeys((r["window_start"], r["window_end"]) for r in rows))
    win = (f"$t$ in [{windows[0][0]:.4g}, {windows[0][1]:.4g}]" if len(windows) == 1
           else f"{len(windows)} windows")
    parts = ", ".join(p for p in (state_label(rows[0], const),) if p)
    return f"{what}\n{parts}{'; ' if parts else ''}{win}"


def set_titles(fig, opts, analysis, keys, what, axes_titles=()) -> None:
    """No title by default; ``opts["title"]`` AUTO_TITLE: the generated ones, other text: that."""
    title = opts.get("title")
    if not title:
        return
    if title == AUTO_TITLE:
        for ax, text in axes_titles:
            ax.set_title(text, fontsize="medium")
        fig.suptitle(title_text(analysis, keys, what), fontsize="medium")
    else:
        fig.suptitle(str(title), fontsize="medium")


def group_members(analysis, keys):
    """{group key tuple: (first row, indices of rows)}: used rows preferred (all when none is)."""
    groups: dict = {}
    for i, row in enumerate(analysis.rows):
        groups.setdefault(tuple(state_value(row, k) for k in keys), []).append(i)
    out = {}
    for key in sorted(groups, key=lambda k: tuple(map(str, k))):
        idx = groups[key]
        used = [i for i in idx if analysis.rows[i]["used"]]
        out[key] = (analysis.rows[idx[0]], used or idx)
    return out
