"""``taichi-school plot``: the paper's figure types from run folders, as PNG and PDF.

    taichi-school plot RUN_DIR... --figure pm|order-size|density|msd|axis [-o OUT]
                       [--window A B] [--fit-range A B] [--msd-source ...] [--dpi N]
                       [--title [TEXT]] [--density-range VMIN VMAX]

The figures of S. Ito and N. Uchida, "Effect of gravitational field on
collective motion of fish" (EPL) and J. Phys. Soc. Jpn. 91, 064806 (2022),
arXiv:2106.05892, drawn from the measurements of
:mod:`taichi_school.analysis.table` (same options, same window rules), as a
journal takes them: no title unless asked for, symbols in mathtext ($\\zeta$,
$\\lambda$, $N_u$, $\\Theta_z$ ...), units in brackets for dimensional axes only
(lengths in r_e, times in tau0), and one curve (or panel) for every state point:
samples are only pooled when every key of :func:`state_keys` (N_u, lambda, zeta,
N, ...) agrees, and a legend names the keys that differ (``N = 100``, ``N = 300``).

- ``pm``: p_m (rotating clusters among the single-cluster samples) against
  zeta, one line per state point, error bars the 95 % Wilson score interval
  (:func:`~taichi_school.analysis.averages.wilson_interval`) of n_rotating out of n_used;
  as the paper's Fig. 2, a close-up (a) of zeta <= 0.2 beside (b) every zeta when
  the points allow one;
- ``order-size``: mean P and M against zeta with the rotating-cylinder predictions
  M = Psi(S_3/R_o) and M = w Psi(S_3/R_o) from the group means, and mean R_o, S_1,
  S_2, S_3; as the paper's Fig. 3, a column per series ((a) N_u = 1, (b) N_u = 3;
  the predictions in (a)) for two to four series, else the series overlaid;
- ``density``: the cross-section density map f(x_P, z) [r_e^-2] of each state
  point, summed over its samples, all panels on one colour scale (0 to the
  largest value, or ``density_range``) and the same axes, cut to the bins that
  hold any agent;
- ``msd``: Delta_z(dt) on log-log axes, the mean over each group's samples,
  with the fit 2 D_z dt^gamma over the fit range and dt^1, dt^2 guides;
- ``axis``: Theta_z(t) of the replicas (left) and mean |Theta_z| against zeta
  (right) with Theta_0 = 1/2 - 1/pi (a randomly moving axis) and 1/2 (a
  vertical axis).

Error bars of means are standard errors over the samples, s/sqrt(n) (s: the
standard deviation with ddof = 1 over the n used samples; none for n < 2).
Run folders in legends are relative to the runs' common parent.

Written to ``OUT.png`` and ``OUT.pdf`` (default OUT: ``plot-<figure>`` in the
current folder; a given .png/.pdf suffix is dropped). Needs matplotlib
(``pip install 'taichi-school[plot]'``), imported only when a figure is drawn.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from ..errors import UsageError
from .plot_common import (AUTO_TITLE, SYMBOLS, column, differing, group_members,  # noqa: F401
                          legend_if_labelled, pm_interval, run_names, series_by_state, set_titles,
                          standard_error, state_keys, state_label, zeta_axis)

FIGURES = ("pm", "order-size", "density", "msd", "axis")
_MARKERS = "os^vDP*X"
_DASHES = ("-", "--", ":", "-.")
#: A signac job id (a sweep's job folder name).
SIGNAC_ID = re.compile(r"[0-9a-f]{32}")


def require_matplotlib():
    """matplotlib's Figure class, imported now (a clear message when it is missing)."""
    try:
        import matplotlib
        from matplotlib.figure import Figure
    except ImportError:
        raise UsageError("the plot command needs matplotlib: install taichi-school[plot] "
                         "(pip install 'taichi-school[plot]')") from None
    matplotlib.rcParams.setdefault("figure.dpi", 100)
    return Figure


# --------------------------------------------------------------------------- figures

#: The zeta range of Fig. 2 (a) of the paper, a close-up of the small-gravity side.
PM_ZOOM = 0.2
#: Series (state points other than zeta) drawn as panels of their own by ``order-size``
#: (the paper's Fig. 3: (a) N_u = 1, (b) N_u = 3); more are overlaid in one pair of panels.
MAX_PANEL_SERIES = 4


def _draw_pm(ax, series) -> list:
    """Each series in its own colour and marker, fixed by its place in ``series`` (an empty
    one is skipped but keeps its place, so a series has the same look in every panel).
    Markers are open and the later series' smaller, so equal values (p_m = 1 at several
    N_u) show as nested markers instead of one hiding the other."""
    zetas = []
    n = len(series)
    for i, (label, gs) in enumerate(series.items()):
        if not gs:
            continue
        z, pm = column(gs, "zeta"), column(gs, "p_m")
        lo, hi = np.array([pm_interval(g) for g in gs], dtype=np.float64).reshape(-1, 2).T
        zetas += list(z)
        yerr = np.clip(np.stack([pm - lo, hi - pm]), 0.0, None)
        ax.errorbar(z, pm, yerr=yerr, marker=_MARKERS[i % len(_MARKERS)], color=f"C{i % 10}", capsize=3,
                    ms=6 + 3 * (n - 1 - i), mfc="none", mew=1.5, label=label or None)
    ax.set_ylim(-0.05, 1.15)  # room above p_m = 1 for the panel's tag
    ax.set_ylabel("$p_m$")
    return zetas


def _figure_pm(Figure, analysis, groups, keys, opts):
    """One panel; or, when two or more points lie at zeta <= PM_ZOOM and some beyond it, the
    paper's two: (a) zeta in [0, PM_ZOOM] (the points there), (b) every zeta."""
    series = series_by_state(groups, keys)
    limit = PM_ZOOM * (1 + 1e-9)  # a grid value of 0.2 written as 0.2000000001 still counts
    zetas = np.array([g["zeta"] for g in groups], dtype=np.float64)
    if np.sum(zetas <= limit) >= 2 and np.any(zetas > limit):
        fig = Figure(figsize=(9.6, 3.9), layout="constrained")
        ax_a, ax_b = fig.subplots(1, 2)
        near = {label: [g for g in gs if g["zeta"] <= limit] for label, gs in series.items()}
        _draw_pm(ax_a, near)
        ax_a.set_xlim(-0.01 * PM_ZOOM, 1.05 * PM_ZOOM)
        ax_a.set_xlabel(r"$\zeta$")
        zeta_axis(ax_b, _draw_pm(ax_b, series))
        for ax, tag in ((ax_a, "(a)"), (ax_b, "(b)")):
            ax.text(0.02, 0.97, tag, transform=ax.transAxes, va="top", fontsize="medium")
        legend_if_labelled(ax_b, fontsize="small")
        axes_titles = ((ax_a, rf"$\zeta \leq$ {PM_ZOOM:g}"), (ax_b, r"every $\zeta$"))
    else:
        fig = Figure(figsize=(5.2, 3.9), layout="constrained")
        ax = fig.add_subplot()
        zeta_axis(ax, _draw_pm(ax, series))
        legend_if_labelled(ax, fontsize="small")
        axes_titles = ()
    n = sum(g["n_used"] for g in groups)
    set_titles(fig, opts, analysis, keys, f"Rotating-cluster fraction $p_m$ ({n} single-cluster samples, "
                                        "95 % Wilson intervals)", axes_titles)
    return fig


def _draw_order(ax, gs, ls: str, suffix: str, theory: bool) -> None:
    """P and M with standard errors; with ``theory`` the cylinder predictions from the
    group means: M = Psi(S_3/R_o) (w = 1) and M = w Psi(S_3/R_o)."""
    z = column(gs, "zeta")
    ax.errorbar(z, column(gs, "P"), yerr=standard_error(gs, "P"), color="C0", ls=ls, marker="o",
                capsize=3, label="$P$" + suffix)
    ax.errorbar(z, column(gs, "M"), yerr=standard_error(gs, "M"), color="C3", ls=ls, marker="s",
                capsize=3, label="$M$" + suffix)
    if not theory:
        return
    from .cylinder import predicted_M
    S3, Ro = column(gs, "S_3"), column(gs, "R_o")
    ok = np.isfinite(S3) & np.isfinite(Ro) & (Ro > 0)
    if np.any(ok):
        psi = np.full(z.shape, np.nan)
        psi[ok] = predicted_M(1.0, S3[ok], Ro[ok])
        ax.plot(z, psi, color="0.5", ls=ls, marker="+", lw=1.0, label=r"$\Psi(S_3/R_o)$" + suffix)
    mc = column(gs, "M_cylinder")
    if np.any(np.isfinite(mc)):
        ax.plot(z, mc, color="k", ls=ls, marker="x", lw=1.2, label=r"$w\,\Psi(S_3/R_o)$" + suffix)


def _draw_sizes(ax, gs, ls: str, suffix: str) -> None:
    z = column(gs, "zeta")
    for q, sym, c, m in (("R_o", "$R_o$", "C2", "D"), ("S_1", "$S_1$", "C4", "^"),
                         ("S_2", "$S_2$", "C5", "v"), ("S_3", "$S_3$", "C1", "o")):
        ax.errorbar(z, column(gs, q), yerr=standard_error(gs, q), color=c, ls=ls, marker=m, capsize=3,
                    label=sym + suffix)


def _figure_order_size(Figure, analysis, groups, keys, opts):
    """Order parameters (top or left) and sizes (bottom or right) against zeta. Two to
    MAX_PANEL_SERIES series (e.g. N_u = 1 and 3, the paper's Fig. 3 (a) and (b)) get a
    column each, the cylinder predictions in the first; otherwise one pair of panels with
    the series overlaid by line style."""
    series = series_by_state(groups, keys)
    zetas = [g["zeta"] for g in groups]
    if 2 <= len(series) <= MAX_PANEL_SERIES:
        cols = len(series)
        fig = Figure(figsize=(4.4 * cols, 6.6), layout="constrained")
        grid = fig.subplots(2, cols, sharex="col")
        axes_titles = []
        for k, (label, gs) in enumerate(series.items()):
            top, bottom = grid[0][k], grid[1][k]
            _draw_order(top, gs, "-", "", theory=k == 0)
            _draw_sizes(bottom, gs, "-", "")
            top.text(0.02, 0.97, f"({chr(ord('a') + k)}) {label}", transform=top.transAxes, va="top",
                     fontsize="medium")
            axes_titles.append((top, label))
        order_axes, size_axes = list(grid[0]), list(grid[1])
        panels = order_axes + size_axes
        unlabelled_x = order_axes  # the sizes below carry the shared zeta axis
    else:
        fig = Figure(figsize=(10.0, 4.0), layout="constrained")
        ax1, ax2 = fig.subplots(1, 2)
        styles = ["-", "--", ":", "-."]
        for i, (label, gs) in enumerate(series.items()):
            suffix = f" ({label})" if label else ""
            _draw_order(ax1, gs, styles[i % len(styles)], suffix, theory=True)
            _draw_sizes(ax2, gs, styles[i % len(styles)], suffix)
        order_axes, size_axes, panels = [ax1], [ax2], [ax1, ax2]
        unlabelled_x = []
        axes_titles = ((ax1, "Order parameters"), (ax2, "Outer radius and sizes"))
    for ax in panels:
        zeta_axis(ax, zetas)
    for ax in unlabelled_x:
        ax.set_xlabel("")
    for ax in order_axes:
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel("$P$, $M$")
    for ax in size_axes:
        ax.set_ylabel("$R_o$, $S_a$ [$r_e$]")
    for ax in panels:
        legend_if_labelled(ax, fontsize="x-small")
    if not any(np.any(np.isfinite(column(gs, "M_cylinder"))) for gs in series.values()):
        order_axes[0].text(0.02, 0.02, "no cylinder-theory curve: no swirl weight $w$ recorded\n"
                           "(set analysis.swirl_every or keep a trajectory)",
                           transform=order_axes[0].transAxes, fontsize="x-small", va="bottom")
    set_titles(fig, opts, analysis, keys, r"Order and size against $\zeta$ (mean $\pm$ s.e. over samples)",
            axes_titles)
    return fig


def density_panels(analysis, keys):
    """Per state point of ``keys``: (its row, the summed density map normalised to 1
    [r_e^-2] (n_x, n_z), the first map (edges), the number of maps summed)."""
    panels = []
    for key, (row, idx) in group_members(analysis, keys).items():
        maps = [analysis.curves[i]["density"] for i in idx if analysis.curves[i]["density"] is not None]
        if not maps:
            continue
        ref = maps[0]
        same = [m for m in maps if m["counts"].shape == ref["counts"].shape
                and np.allclose(m["x_edges"], ref["x_edges"]) and np.allclose(m["z_edges"], ref["z_edges"])]
        counts = np.sum([m["counts"] for m in same], axis=0).astype(np.float64)
        dx, dz = ref["x_edges"][1] - ref["x_edges"][0], ref["z_edges"][1] - ref["z_edges"][0]
        total = counts.sum()
        panels.append((row, counts / (total * dx * dz) if total > 0 else counts, ref, len(same)))
    if not panels:
        raise UsageError("--figure density: no density map in these runs; record one with "
                         "analysis.density_every (analysis.h5) or keep a trajectory (output.trajectory_every)")
    return panels


def _occupied(edges_list, occupied_list):
    """[low, high] of the bins occupied in any panel (one bin to spare), or None."""
    lo, hi = np.inf, -np.inf
    for edges, occ in zip(edges_list, occupied_list):
        k = np.flatnonzero(occ)
        if k.size:
            lo = min(lo, edges[max(k[0] - 1, 0)])
            hi = max(hi, edges[min(k[-1] + 2, edges.size - 1)])
    return (lo, hi) if hi > lo else None


def _figure_density(Figure, analysis, groups, keys, opts):
    panels = density_panels(analysis, keys)
    labels = differing([p[0] for p in panels], keys)
    vmin, vmax = opts.get("density_range") or (0.0, max(float(np.max(p[1])) for p in panels) or 1.0)
    n = len(panels)
    ncols = min(4, n)
    nrows = int(math.ceil(n / ncols))
    fig = Figure(figsize=(3.0 * ncols + 1.0, 3.2 * nrows + 0.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)).ravel()
    mesh = None
    for k, (ax, (row, f, ref, count)) in enumerate(zip(axes, panels)):
        mesh = ax.pcolormesh(ref["x_edges"], ref["z_edges"], f.T, cmap="viridis", shading="flat",
                             vmin=vmin, vmax=vmax)
        ax.set_aspect("equal")
        if k % ncols == 0:
            ax.set_ylabel("$z$ [$r_e$]")
        if k >= n - ncols:
            ax.set_xlabel("$x_P$ [$r_e$]")
        if labels:
            ax.text(0.04, 0.96, state_label(row, labels), transform=ax.transAxes, va="top", ha="left",
                    fontsize="small", bbox=dict(facecolor="white", alpha=0.8, lw=0, pad=2))
    xlim = _occupied([p[2]["x_edges"] for p in panels], [p[1].sum(axis=1) > 0 for p in panels])
    zlim = _occupied([p[2]["z_edges"] for p in panels], [p[1].sum(axis=0) > 0 for p in panels])
    if xlim:
        axes[0].set_xlim(*xlim)
    if zlim:
        axes[0].set_ylim(*zlim)
    for ax in axes[n:]:
        ax.set_visible(False)
    cb = fig.colorbar(mesh, ax=list(axes[:n]), shrink=0.85)
    cb.set_label("$f(x_P, z)$ [$r_e^{-2}$]")
    ref = panels[0][2]
    set_titles(fig, opts, analysis, keys, r"Density $f(x_P, z)$ on the cross-section $|y_P| < r_e/2$ "
            f"({ref['source']}, $t$ in [{ref['t_first']:.4g}, {ref['t_last']:.4g}])")
    return fig


def _figure_msd(Figure, analysis, groups, keys, opts):
    from .msd import fit_power_law
    fit_range = analysis.settings["fit_range"]
    fig = Figure(figsize=(5.6, 4.4), layout="constrained")
    ax = fig.add_subplot()
    members = group_members(analysis, keys)
    labels = differing([row for row, _ in members.values()], keys)
    drawn, anchor, lag_span = 0, None, [np.inf, 0.0]
    for i, (row, idx) in enumerate(members.values()):
        curves = [analysis.curves[j] for j in idx if analysis.curves[j]["msd"] is not None]
        if not curves:
            continue
        ref = curves[0]["msd_lags"]
        same = np.array([c["msd"] for c in curves if c["msd_lags"].shape == ref.shape
                         and np.allclose(c["msd_lags"], ref)], dtype=np.float64)
        mean = np.mean(same, axis=0)
        ok = (ref > 0) & np.isfinite(mean) & (mean > 0)
        if not ok.any():
            continue
        err = np.std(same, axis=0, ddof=1) / np.sqrt(len(same)) if len(same) > 1 else None
        color = f"C{i % 10}"
        fit = fit_power_law(ref, mean, fit_range)
        label = state_label(row, labels)
        if np.isfinite(fit.gamma):
            label += (("; " if label else "")
                      + rf"$D_z$ = {float(fit.D):.3g}, $\gamma$ = {float(fit.gamma):.3g}")
        ax.errorbar(ref[ok], mean[ok], yerr=None if err is None else err[ok], marker="o", ms=3, color=color,
                    lw=1, capsize=2, label=label or None)
        if np.isfinite(fit.gamma):
            xs = ref[ok & (ref >= fit_range[0]) & (ref <= fit_range[1])]
            xs = np.geomspace(xs.min(), xs.max(), 20) if xs.size else np.geomspace(*fit_range, 20)
            ax.plot(xs, 2 * float(fit.D) * xs ** float(fit.gamma), color=color, ls="--", lw=2, alpha=0.8)
        lag_span = [min(lag_span[0], ref[ok].min()), max(lag_span[1], ref[ok].max())]
        if anchor is None:
            k = int(np.flatnonzero(ok)[len(np.flatnonzero(ok)) // 2])
            anchor = (ref[k], mean[k])
        drawn += 1
    if not drawn:
        raise UsageError("--figure msd: no MSD in these runs; record it online with analysis.msd_every "
                         "(analysis.h5) or keep a trajectory (output.trajectory_every) with 3+ frames")
    ax.set_xscale("log")
    ax.set_yscale("log")
    xs = np.geomspace(lag_span[0], lag_span[1], 30)
    x0, y0 = anchor
    ax.plot(xs, y0 * (xs / x0), color="0.5", ls=":", lw=1.2, label=r"$\propto \Delta t$")
    ax.plot(xs, y0 * (xs / x0) ** 2, color="0.5", ls="-.", lw=1.2, label=r"$\propto \Delta t^2$")
    ax.axvspan(fit_range[0], fit_range[1], color="0.92", zorder=0,
               label=r"fit range, dashed: $2 D_z \Delta t^\gamma$")
    ax.set_xlabel(r"$\Delta t$ [$\tau_0$]")
    ax.set_ylabel(r"$\Delta_z$ [$r_e^2$]")
    legend_if_labelled(ax, fontsize="x-small")
    set_titles(fig, opts, analysis, keys, r"Vertical mean-square displacement of $c_z$ (mean $\pm$ s.e.)")
    return fig


def _figure_axis(Figure, analysis, groups, keys, opts):
    from .vortex import THETA_0
    fig = Figure(figsize=(10.0, 4.0), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    limit = 12
    names = run_names([r["run"] for r in analysis.rows])
    labels = differing(analysis.rows, keys)
    states: dict = {}  # state label -> curves drawn so far: one colour per state, a dash per curve
    for row, curve in list(zip(analysis.rows, analysis.curves))[:limit]:
        extra = state_label(row, labels)
        drawn = states.setdefault(extra, 0)
        colour, dash = f"C{list(states).index(extra) % 10}", _DASHES[drawn % len(_DASHES)]
        states[extra] = drawn + 1
        name = names[row["run"]]
        # A sweep's job folder is named by its signac id, which says nothing: the state does.
        label = (f"{extra}, r{row['replica']}" if extra and SIGNAC_ID.fullmatch(Path(name).name)
                 else f"{name} r{row['replica']}" + (f" ({extra})" if extra else ""))
        ax1.plot(curve["theta_t"], curve["theta"], lw=0.8, color=colour, ls=dash, label=label)
    windows = list(dict.fromkeys((r["window_start"], r["window_end"]) for r in analysis.rows))
    if len(windows) == 1:
        ax1.axvspan(*windows[0], color="0.92", zorder=0, label="averaging window")
    ax1.set_ylim(-0.52, 0.52)
    ax1.set_xlabel(r"$t$ [$\tau_0$]")
    ax1.set_ylabel(r"$\Theta_z$")
    # Below the panel: inside it the legend hid the curves near Theta_z = +-1/2.
    ax1.legend(fontsize="xx-small", ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    zetas = []
    for i, (label, gs) in enumerate(series_by_state(groups, keys).items()):
        z = column(gs, "zeta")
        zetas += list(z)
        ax2.errorbar(z, column(gs, "abs_Theta_z"), yerr=standard_error(gs, "abs_Theta_z"),
                     marker=_MARKERS[i % len(_MARKERS)], capsize=3, label=label or None)
    ax2.axhline(THETA_0, color="k", ls="--", lw=1,
                label=rf"$\Theta_0 = 1/2 - 1/\pi \approx {THETA_0:.3f}$ (random axis)")
    ax2.axhline(0.5, color="0.5", ls=":", lw=1, label="1/2 (vertical axis)")
    ax2.set_ylim(-0.02, 0.55)
    ax2.set_ylabel(r"$\langle|\Theta_z|\rangle$")
    zeta_axis(ax2, zetas)
    ax2.legend(fontsize="x-small")
    shown = min(limit, len(analysis.rows))
    set_titles(fig, opts, analysis, keys, "Vortex axis",
            ((ax1, r"$\Theta_z(t)$" + (f" (first {shown} of {len(analysis.rows)} samples)"
                                       if shown < len(analysis.rows) else "")),
             (ax2, r"Mean $|\Theta_z|$ over the window ($\pm$ s.e. over samples)")))
    return fig


_FIGURES = {"pm": _figure_pm, "order-size": _figure_order_size, "density": _figure_density,
            "msd": _figure_msd, "axis": _figure_axis}


def make_figure(figure: str, analysis, groups=None, *, title: str | None = None,
                density_range: tuple[float, float] | None = None):
    """The matplotlib Figure of type ``figure`` for an :class:`~taichi_school.analysis.table.Analysis`.

    groups: :func:`~taichi_school.analysis.table.group_rows` of its rows (default: by N_u,
    lambda, zeta, which group_rows splits by every other state-point key that differs);
    curves are separated by every key of :func:`state_keys` that differs between the groups.
    title: None (no title, the default), :data:`AUTO_TITLE` (generated titles naming the
    figure, the state-point values all samples share and the window) or a title text.
    density_range: (vmin, vmax) of the density colour scale [r_e^-2], default (0, largest
    value of any panel). Raises :class:`~taichi_school.errors.UsageError` when there is
    nothing to draw or the range is empty.
    """
    from .table import GROUP_KEYS, group_rows
    if figure not in _FIGURES:
        raise ValueError(f"figure must be one of {', '.join(FIGURES)}, got {figure!r}")
    if density_range is not None:
        density_range = tuple(float(v) for v in density_range)
        if not (len(density_range) == 2 and all(map(math.isfinite, density_range))
                and density_range[1] > density_range[0]):
            raise UsageError(f"--density-range {' '.join(f'{v:g}' for v in density_range)}: "
                             "needs two numbers VMIN < VMAX")
    Figure = require_matplotlib()
    keys = state_keys(analysis.rows)
    if groups is None:
        groups = group_rows(analysis.rows, GROUP_KEYS)
    elif groups:  # the caller's groups: separated by the keys they carry
        keys = tuple(k for k in keys if k in groups[0])
    if not groups:
        raise UsageError(f"--figure {figure}: no sample to plot")
    opts = {"title": title, "density_range": density_range}
    return _FIGURES[figure](Figure, analysis, groups, keys, opts)


def save_figure(fig, out, dpi: int = 150) -> list[Path]:
    """Save ``fig`` as OUT.png (``dpi`` dots per inch) and OUT.pdf (a .png/.pdf suffix of
    ``out`` is dropped). Returns the two paths."""
    out = Path(out)
    if out.suffix.lower() in (".png", ".pdf"):
        out = out.with_suffix("")
    out.parent.mkdir(parents=True, exist_ok=True)
    paths = [out.with_name(out.name + ".png"), out.with_name(out.name + ".pdf")]
    fig.savefig(paths[0], dpi=dpi)
    fig.savefig(paths[1])
    return paths
