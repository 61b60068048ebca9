"""``taichi-school plot``: the paper's figure types from run folders, as PNG and PDF.

    taichi-school plot RUN_DIR... --figure pm|order-size|density|msd|axis [-o OUT]
                       [--window A B] [--fit-range A B] [--msd-source ...] [--dpi N]

The figures of S. Ito and N. Uchida, "Effect of gravitational field on
collective motion of fish" (EPL) and J. Phys. Soc. Jpn. 91, 064806 (2022),
arXiv:2106.05892, drawn from the measurements of
:mod:`taichi_school.analysis.table` (same options, same window rules):

- ``pm``: p_m (rotating clusters among the single-cluster samples) against
  zeta, one line per (N_u, lambda), binomial error bars;
- ``order-size``: mean P and M against zeta (left) with the rotating-cylinder
  prediction M = w Psi(S_3/R_o) from the group means, and mean R_o, S_1, S_2,
  S_3 (right); error bars are the standard deviation over the used samples;
- ``density``: the cross-section density map f(x_P, z) of each (N_u, lambda,
  zeta), summed over its samples (online map, or the trajectory's frames in
  the window);
- ``msd``: Delta_z(dt) on log-log axes, the mean over each group's samples,
  with the fit 2 D_z dt^gamma over the fit range and dt^1, dt^2 guides;
- ``axis``: Theta_z(t) of the replicas (left) and mean |Theta_z| against zeta
  (right) with Theta_0 = 1/2 - 1/pi (a randomly moving axis) and 1/2 (a
  vertical axis).

Written to ``OUT.png`` and ``OUT.pdf`` (default OUT: ``plot-<figure>`` in the
current folder; a given .png/.pdf suffix is dropped). Needs matplotlib
(``pip install 'taichi-school[plot]'``), imported only when a figure is drawn.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import UsageError

FIGURES = ("pm", "order-size", "density", "msd", "axis")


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


# --------------------------------------------------------------------------- helpers

def _unique(values):
    out = []
    for v in values:
        if v is not None and not (isinstance(v, float) and math.isnan(v)) and v not in out:
            out.append(v)
    return out


def _fmt_values(values) -> str:
    vals = _unique(values)
    if not vals:
        return "?"
    return ", ".join(f"{v:g}" if isinstance(v, (int, float, np.number)) else str(v) for v in sorted(vals))


def _title(analysis, what: str) -> str:
    rows = analysis.rows
    N = _fmt_values([r["N"] for r in rows])
    nu = _fmt_values([r["N_u"] for r in rows])
    lam = _fmt_values([r["lambda"] for r in rows])
    windows = _unique([(r["window_start"], r["window_end"]) for r in rows])
    if len(windows) == 1:
        win = f"t in [{windows[0][0]:.4g}, {windows[0][1]:.4g}]"
    else:
        win = f"windows {', '.join(f'[{a:.4g}, {b:.4g}]' for a, b in windows[:3])}" + (
            " ..." if len(windows) > 3 else "")
    return f"{what}\nN = {N}, N_u = {nu}, λ = {lam}; {win}"


def _series(groups):
    """Groups by (N_u, lambda) -> list of groups sorted by zeta."""
    out: dict = {}
    for g in groups:
        out.setdefault((g["N_u"], g["lambda"]), []).append(g)
    return {k: sorted(v, key=lambda g: g["zeta"]) for k, v in sorted(out.items(),
                                                                    key=lambda kv: tuple(map(str, kv[0])))}


def _series_label(key) -> str:
    nu, lam = key
    return f"N_u = {nu}, λ = {lam:g}"


def _zeta_axis(ax, zetas) -> None:
    z = np.asarray([x for x in zetas if np.isfinite(x)], dtype=np.float64)
    if z.size and np.all(z > 0) and z.max() / z.min() > 50:
        ax.set_xscale("log")
    ax.set_xlabel("ζ (gravity strength) [1]")


def _arr(groups, key):
    return np.array([g[key] for g in groups], dtype=np.float64)


def _need_groups(groups, figure):
    if not groups:
        raise UsageError(f"--figure {figure}: no sample to plot")


# --------------------------------------------------------------------------- figures

def _figure_pm(Figure, analysis, groups):
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.add_subplot()
    zetas = []
    for i, (key, gs) in enumerate(_series(groups).items()):
        z, pm, err = _arr(gs, "zeta"), _arr(gs, "p_m"), _arr(gs, "p_m_err")
        n = sum(g["n_used"] for g in gs)
        zetas += list(z)
        ax.errorbar(z, pm, yerr=err, marker="os^vD"[i % 5], capsize=3,
                    label=f"{_series_label(key)} ({n} single-cluster samples)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("p_m (fraction of rotating clusters) [1]")
    _zeta_axis(ax, zetas)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    excluded = sum(g["n_excluded"] for g in groups)
    extra = f"; {excluded} sample{'s' if excluded != 1 else ''} excluded" if excluded else ""
    ax.set_title(_title(analysis, "Rotating-cluster fraction p_m (mean M > mean P)" + extra), fontsize="medium")
    return fig


def _figure_order_size(Figure, analysis, groups):
    fig = Figure(figsize=(11.5, 4.8), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    styles = ["-", "--", ":", "-."]
    zetas = []
    series = _series(groups)
    for i, (key, gs) in enumerate(series.items()):
        ls = styles[i % len(styles)]
        suffix = f" ({_series_label(key)})" if len(series) > 1 else ""
        z = _arr(gs, "zeta")
        zetas += list(z)
        ax1.errorbar(z, _arr(gs, "P"), yerr=_arr(gs, "P_std"), color="C0", ls=ls, marker="o", capsize=3,
                     label="P (polar order)" + suffix)
        ax1.errorbar(z, _arr(gs, "M"), yerr=_arr(gs, "M_std"), color="C3", ls=ls, marker="s", capsize=3,
                     label="M (rotational order)" + suffix)
        mc = _arr(gs, "M_cylinder")
        if np.any(np.isfinite(mc)):
            ax1.plot(z, mc, color="k", ls=ls, marker="x", lw=1.2,
                     label="cylinder theory w Ψ(S_3/R_o)" + suffix)
        for q, c, m in (("R_o", "C2", "D"), ("S_1", "C4", "^"), ("S_2", "C5", "v"), ("S_3", "C1", "o")):
            ax2.errorbar(z, _arr(gs, q), yerr=_arr(gs, q + "_std"), color=c, ls=ls, marker=m, capsize=3,
                         label=q + suffix)
    if not any(np.any(np.isfinite(_arr(gs, "M_cylinder"))) for gs in series.values()):
        ax1.text(0.02, 0.02, "no cylinder-theory curve: no swirl weight w recorded\n"
                 "(set analysis.swirl_every or keep a trajectory)", transform=ax1.transAxes,
                 fontsize="x-small", va="bottom")
    ax1.set_ylim(-0.05, 1.05)
    ax1.set_ylabel("order parameter [1]")
    ax2.set_ylabel("size [r_e]")
    for ax in (ax1, ax2):
        _zeta_axis(ax, zetas)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="x-small")
    ax1.set_title("Order parameters", fontsize="medium")
    ax2.set_title("Outer radius R_o and sizes S_a", fontsize="medium")
    fig.suptitle(_title(analysis, "Order and size against ζ (mean ± s.d. over single-cluster samples)"),
                 fontsize="medium")
    return fig


def _group_members(analysis, keys=("N_u", "lambda", "zeta")):
    """(group key) -> indices of rows, used rows preferred (all rows when none is used)."""
    groups: dict = {}
    for i, row in enumerate(analysis.rows):
        groups.setdefault(tuple(row[k] for k in keys), []).append(i)
    out = {}
    for key in sorted(groups, key=lambda k: tuple(map(str, k))):
        idx = groups[key]
        used = [i for i in idx if analysis.rows[i]["used"]]
        out[key] = used or idx
    return out


def _figure_density(Figure, analysis, groups):
    panels = []
    for key, idx in _group_members(analysis).items():
        maps = [analysis.curves[i]["density"] for i in idx if analysis.curves[i]["density"] is not None]
        if not maps:
            continue
        ref = maps[0]
        same = [m for m in maps if m["counts"].shape == ref["counts"].shape
                and np.allclose(m["x_edges"], ref["x_edges"]) and np.allclose(m["z_edges"], ref["z_edges"])]
        counts = np.sum([m["counts"] for m in same], axis=0).astype(np.float64)
        dx = ref["x_edges"][1] - ref["x_edges"][0]
        dz = ref["z_edges"][1] - ref["z_edges"][0]
        total = counts.sum()
        f = counts / (total * dx * dz) if total > 0 else counts
        panels.append((key, f, ref, len(same)))
    if not panels:
        raise UsageError("--figure density: no density map in these runs; record one with "
                         "analysis.density_every (analysis.h5) or keep a trajectory (output.trajectory_every)")
    n = len(panels)
    ncols = min(4, n)
    nrows = int(math.ceil(n / ncols))
    fig = Figure(figsize=(3.6 * ncols + 0.8, 3.4 * nrows + 0.9), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for ax, (key, f, ref, count) in zip(axes, panels):
        nu, lam, zeta = key
        mesh = ax.pcolormesh(ref["x_edges"], ref["z_edges"], f.T, cmap="viridis", shading="flat")
        ax.set_aspect("equal")
        ax.set_xlabel("x_P [r_e]")
        ax.set_ylabel("z [r_e]")
        ax.set_title(f"N_u = {nu}, λ = {lam:g}, ζ = {zeta:g}\n{count} sample{'s' if count != 1 else ''}, "
                     f"{ref['source']}, t in [{ref['t_first']:.4g}, {ref['t_last']:.4g}]", fontsize="small")
        cb = fig.colorbar(mesh, ax=ax, shrink=0.85)
        cb.set_label("f(x_P, z) [r_e^-2]")
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(_title(analysis, "Density f(x_P, z) on the vertical cross-section |y_P| < r_e/2 "
                                "(x_P along the horizontal part of P, relative to r_G)"),
                 fontsize="medium")
    return fig


def _figure_msd(Figure, analysis, groups):
    from .msd import fit_power_law
    fit_range = analysis.settings["fit_range"]
    fig = Figure(figsize=(6.8, 5.2), layout="constrained")
    ax = fig.add_subplot()
    drawn = 0
    anchor = None
    lag_span = [np.inf, 0.0]
    for i, (key, idx) in enumerate(_group_members(analysis).items()):
        curves = [analysis.curves[j] for j in idx if analysis.curves[j]["msd"] is not None]
        if not curves:
            continue
        ref = curves[0]["msd_lags"]
        same = [c["msd"] for c in curves if c["msd_lags"].shape == ref.shape and np.allclose(c["msd_lags"], ref)]
        mean = np.mean(same, axis=0)
        ok = (ref > 0) & np.isfinite(mean) & (mean > 0)
        if not ok.any():
            continue
        color = f"C{i % 10}"
        nu, lam, zeta = key
        fit = fit_power_law(ref, mean, fit_range)
        label = f"N_u = {nu}, λ = {lam:g}, ζ = {zeta:g} ({len(same)} sample{'s' if len(same) != 1 else ''})"
        if np.isfinite(fit.gamma):
            label += f": D_z = {float(fit.D):.3g}, γ = {float(fit.gamma):.3g}"
        ax.loglog(ref[ok], mean[ok], marker="o", ms=3, color=color, lw=1, label=label)
        if np.isfinite(fit.gamma):
            xs = ref[ok & (ref >= fit_range[0]) & (ref <= fit_range[1])]
            xs = np.geomspace(xs.min(), xs.max(), 20) if xs.size else np.geomspace(*fit_range, 20)
            ax.loglog(xs, 2 * float(fit.D) * xs ** float(fit.gamma), color=color, ls="--", lw=2, alpha=0.8)
        lag_span = [min(lag_span[0], ref[ok].min()), max(lag_span[1], ref[ok].max())]
        if anchor is None:
            k = int(np.flatnonzero(ok)[len(np.flatnonzero(ok)) // 2])
            anchor = (ref[k], mean[k])
        drawn += 1
    if not drawn:
        raise UsageError("--figure msd: no MSD in these runs; record it online with analysis.msd_every "
                         "(analysis.h5) or keep a trajectory (output.trajectory_every) with 3+ frames")
    xs = np.geomspace(lag_span[0], lag_span[1], 30)
    x0, y0 = anchor
    ax.loglog(xs, y0 * (xs / x0), color="0.5", ls=":", lw=1.2, label="∝ Δt (diffusive)")
    ax.loglog(xs, y0 * (xs / x0) ** 2, color="0.5", ls="-.", lw=1.2, label="∝ Δt² (ballistic)")
    ax.axvspan(fit_range[0], fit_range[1], color="0.9", zorder=0,
               label=f"fit range [{fit_range[0]:g}, {fit_range[1]:g}], dashed: 2 D_z Δt^γ")
    ax.set_xlabel("lag Δt [τ0]")
    ax.set_ylabel("vertical MSD Δ_z [r_e²]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize="x-small")
    ax.set_title(_title(analysis, "Vertical mean-square displacement of c_z"), fontsize="medium")
    return fig


def _figure_axis(Figure, analysis, groups):
    from .vortex import THETA_0
    fig = Figure(figsize=(11.5, 4.8), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    shown = 0
    limit = 12
    for row, curve in zip(analysis.rows, analysis.curves):
        if shown >= limit:
            break
        ax1.plot(curve["theta_t"], curve["theta"], lw=0.8,
                 label=f"{row['run']} r{row['replica']} (ζ = {row['zeta']:g})")
        shown += 1
    windows = _unique([(r["window_start"], r["window_end"]) for r in analysis.rows])
    if len(windows) == 1:
        ax1.axvspan(*windows[0], color="0.9", zorder=0, label="averaging window")
    ax1.set_ylim(-0.52, 0.52)
    ax1.set_xlabel("t [τ0]")
    ax1.set_ylabel("Θ_z = θ_z/π − 1/2 [1]")
    more = len(analysis.rows) - shown
    ax1.set_title("Vortex-axis angle" + (f" (first {shown} of {len(analysis.rows)} samples)" if more else ""),
                  fontsize="medium")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize="xx-small", ncol=2)
    zetas = []
    for i, (key, gs) in enumerate(_series(groups).items()):
        z = _arr(gs, "zeta")
        zetas += list(z)
        ax2.errorbar(z, _arr(gs, "abs_Theta_z"), yerr=_arr(gs, "abs_Theta_z_std"), marker="os^vD"[i % 5],
                     capsize=3, label=_series_label(key))
    ax2.axhline(THETA_0, color="k", ls="--", lw=1, label=f"Θ_0 = 1/2 − 1/π ≈ {THETA_0:.3f} (random axis)")
    ax2.axhline(0.5, color="0.5", ls=":", lw=1, label="1/2 (vertical axis)")
    ax2.set_ylim(-0.02, 0.55)
    ax2.set_ylabel("mean |Θ_z| [1]")
    _zeta_axis(ax2, zetas)
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize="x-small")
    ax2.set_title("Mean |Θ_z| over the window (± s.d. over samples)", fontsize="medium")
    fig.suptitle(_title(analysis, "Vortex axis"), fontsize="medium")
    return fig


_FIGURES = {"pm": _figure_pm, "order-size": _figure_order_size, "density": _figure_density,
            "msd": _figure_msd, "axis": _figure_axis}


def make_figure(figure: str, analysis, groups=None):
    """The matplotlib Figure of type ``figure`` for an :class:`~taichi_school.analysis.table.Analysis`.

    groups: :func:`~taichi_school.analysis.table.group_rows` of its rows (default: by
    N_u, lambda, zeta). Raises :class:`~taichi_school.errors.UsageError` when there is
    nothing to draw."""
    from .table import GROUP_KEYS, group_rows
    if figure not in _FIGURES:
        raise ValueError(f"figure must be one of {', '.join(FIGURES)}, got {figure!r}")
    Figure = require_matplotlib()
    if groups is None:
        groups = group_rows(analysis.rows, GROUP_KEYS)
    _need_groups(groups, figure)
    return _FIGURES[figure](Figure, analysis, groups)


def save_figure(fig, out, dpi: int = 150) -> list[Path]:
    """Save ``fig`` as OUT.png and OUT.pdf (a .png/.pdf suffix of ``out`` is dropped)."""
    out = Path(out)
    if out.suffix.lower() in (".png", ".pdf"):
        out = out.with_suffix("")
    out.parent.mkdir(parents=True, exist_ok=True)
    paths = [out.with_name(out.name + ".png"), out.with_name(out.name + ".pdf")]
    fig.savefig(paths[0], dpi=dpi)
    fig.savefig(paths[1])
    return paths
