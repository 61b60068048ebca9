"""The figures of ``taichi-school plot`` as a journal takes them, checked through matplotlib's
objects: hand-made run folders with known answers (two sizes N = 100 and 300 at the same
(N_u, lambda), two zeta, three replicas each) give the figures; the tests read back axis
labels, titles, curves, error bars and their lengths, and the density colour scale."""
from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
pytest.importorskip("matplotlib")

from matplotlib.collections import QuadMesh  # noqa: E402
from matplotlib.container import ErrorbarContainer  # noqa: E402

from taichi_school.analysis import plots  # noqa: E402
from taichi_school.analysis.averages import wilson_interval  # noqa: E402
from taichi_school.analysis.table import analyze_runs  # noqa: E402
from taichi_school.errors import UsageError  # noqa: E402

T = np.arange(0, 5.01, 0.5)  # t = 0, 0.5, ..., 5; window [2, 4]
LAGS = np.geomspace(0.1, 10, 15)
X_EDGES, Z_EDGES = np.linspace(-6, 6, 13), np.linspace(-5, 5, 11)
#: (N, zeta) -> which of the three replicas rotate (M > P)
ROTATING = {(100, 0.5): (1, 1, 0), (100, 1.0): (0, 0, 0), (300, 0.5): (1, 1, 1), (300, 1.0): (1, 0, 0)}
R_O = np.array([3.0, 4.0, 5.0])  # per replica: mean 4, s = 1, s.e. 1/sqrt(3)


def make_run(folder: Path, N: int, zeta: float, rotating) -> Path:
    """A completed run folder: observables.h5 (3 replicas, constant series), run.json and
    analysis.h5 with an MSD (2 D dt^gamma, D per replica) and a uniform density map on
    x bins 4..7, z bins 3..6 (N = 100: f = 1/16) or x bins 3..8, z bins 2..7 (N = 300: 1/36)."""
    folder.mkdir(parents=True)
    n, R = T.size, len(rotating)
    P = np.tile([0.2 if r else 0.8 for r in rotating], (n, 1))
    M = np.tile([0.7 if r else 0.1 for r in rotating], (n, 1))
    with h5py.File(folder / "observables.h5", "w") as f:
        f.create_dataset("t", data=T)
        f.create_dataset("step", data=np.round(T / 0.005).astype(np.int64))
        for name, data in {"P_abs": P, "M_abs": M, "R_o": np.tile(R_O, (n, 1)),
                           "S": np.tile([1.0, 2.0, 3.0], (n, R, 1)), "Theta_z": np.full((n, R), 0.1 * zeta),
                           "n_clusters": np.ones((n, R), dtype=np.int64)}.items():
            f.create_dataset(name, data=data)
        g = f.create_group("replicas")
        g.create_dataset("N_u", data=np.full(R, 3, dtype=np.int32))
        g.create_dataset("lambda", data=np.full(R, 9.0))
        g.create_dataset("zeta", data=np.full(R, zeta))
        g.create_dataset("seed", data=np.arange(R, dtype=np.uint32))
    counts = np.zeros((R, 12, 10), dtype=np.int64)
    if N == 100:
        counts[:, 4:8, 3:7] = 10
    else:
        counts[:, 3:9, 2:8] = 30
    D = 0.1 * (1 + np.arange(R))
    with h5py.File(folder / "analysis.h5", "w") as f:
        f.attrs["format"] = "taichi-school-analysis-1"
        m = f.create_group("msd")
        m.create_dataset("lags", data=LAGS)
        m.create_dataset("msd", data=2 * D[:, None] * LAGS[None, :] ** (1.0 + N / 1000))
        m.attrs.update(n_samples=100, t_first=0.0, t_last=5.0)
        d = f.create_group("density")
        d.create_dataset("counts", data=counts)
        d.create_dataset("x_edges", data=X_EDGES)
        d.create_dataset("z_edges", data=Z_EDGES)
        d.attrs.update(t_first=2.0, t_last=4.0)
    meta = {"format": "taichi-school-run-1", "status": "completed", "n_agents": N, "n_replicas": R,
            "t": 5.0, "t_end": 5.0,
            "config": {"model": {"N": N, "r_e": 1.0}, "box": {"L": [40.0, 40.0, 50.0]},
                       "integrator": {"dt": 0.005}}}
    (folder / "run.json").write_text(json.dumps(meta))
    return folder


@pytest.fixture(scope="module")
def sizes(tmp_path_factory):
    """The Analysis of four runs: N in {100, 300} x zeta in {0.5, 1.0}."""
    base = tmp_path_factory.mktemp("figures") / "ens"
    folders = [make_run(base / f"N{N}-z{zeta:g}", N, zeta, rot)
               for (N, zeta), rot in ROTATING.items()]
    return analyze_runs(folders, window=(2.0, 4.0), fit_range=(0.5, 5.0), want_density=True,
                        warn=lambda message: None)


def texts(fig) -> list[str]:
    """Every label, tick-free text, legend entry and title of ``fig``."""
    out = [fig._suptitle.get_text()] if fig._suptitle is not None else []
    for ax in fig.axes:
        out += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()] + [t.get_text() for t in ax.texts]
        if ax.get_legend():
            out += [t.get_text() for t in ax.get_legend().get_texts()]
    return [t for t in out if t]


def errorbars(ax) -> list[ErrorbarContainer]:
    return [c for c in ax.containers if isinstance(c, ErrorbarContainer)]


def bar_extent(container) -> np.ndarray:
    """(n, 2) low and high ends of a container's vertical error bars."""
    segments = container.lines[2][0].get_segments()
    return np.array([[s[:, 1].min(), s[:, 1].max()] for s in segments])


def no_title_no_unit_one(fig) -> None:
    assert fig._suptitle is None and all(ax.get_title() == "" for ax in fig.axes)
    for text in texts(fig):
        assert "[1]" not in text and not re.search(r"(?<!\\)(lambda|zeta|Theta)", text), text


def test_pm_one_curve_per_size_with_wilson_bars(sizes):
    fig = plots.make_figure("pm", sizes)
    no_title_no_unit_one(fig)
    ax = fig.axes[0]
    assert ax.get_ylabel() == "$p_m$" and ax.get_xlabel() == r"$\zeta$"
    bars = errorbars(ax)
    assert [c.get_label() for c in bars] == ["$N$ = 100", "$N$ = 300"]  # not pooled
    for container, N in zip(bars, (100, 300)):
        x, y = container.lines[0].get_data()
        assert list(x) == [0.5, 1.0]
        k = [sum(ROTATING[N, z]) for z in (0.5, 1.0)]
        assert list(y) == pytest.approx([kk / 3 for kk in k])
        assert bar_extent(container) == pytest.approx(np.array([wilson_interval(kk, 3) for kk in k]))
    titled = plots.make_figure("pm", sizes, title=plots.AUTO_TITLE)
    suptitle = titled._suptitle.get_text()
    assert "$p_m$" in suptitle and "100, 300" not in suptitle and r"$\lambda$ = 9" in suptitle
    assert plots.make_figure("pm", sizes, title="Fig. 2")._suptitle.get_text() == "Fig. 2"


def test_order_size_standard_errors_and_curves(sizes):
    """Two series (N = 100, 300): a column each, as the paper's Fig. 3 (a), (b); order
    parameters on top, sizes below, the cylinder predictions in (a) only."""
    fig = plots.make_figure("order-size", sizes)
    no_title_no_unit_one(fig)
    order_a, order_b, sizes_a, sizes_b = fig.axes
    assert order_a.get_ylabel() == order_b.get_ylabel() == "$P$, $M$"
    assert sizes_a.get_ylabel() == sizes_b.get_ylabel() == "$R_o$, $S_a$ [$r_e$]"
    assert [t.get_text() for t in order_a.texts][0] == "(a) $N$ = 100"
    assert [t.get_text() for t in order_b.texts][0] == "(b) $N$ = 300"
    for ax in (order_a, order_b):
        assert [c.get_label() for c in errorbars(ax)] == ["$P$", "$M$"]
    for ax in (sizes_a, sizes_b):
        assert [c.get_label() for c in errorbars(ax)] == ["$R_o$", "$S_1$", "$S_2$", "$S_3$"]
    r_o = errorbars(sizes_a)[0]
    assert list(r_o.lines[0].get_data()[1]) == pytest.approx([4.0, 4.0])
    half = np.diff(bar_extent(r_o), axis=1).ravel() / 2
    assert half == pytest.approx([1 / math.sqrt(3)] * 2)  # s / sqrt(n), s = 1, n = 3
    # Psi(S_3/R_o) from the group means (S_3 = 3, R_o = 4), in (a) only; no w recorded here
    from taichi_school.analysis.cylinder import psi
    lines = {ln.get_label(): ln for ln in order_a.get_lines()}
    assert list(lines["$\\Psi(S_3/R_o)$"].get_ydata()) == pytest.approx([float(psi(3.0 / 4.0))] * 2)
    assert not any("Psi" in ln.get_label() for ln in order_b.get_lines())
    assert any("no cylinder-theory curve" in t.get_text() for t in order_a.texts)


def test_pm_close_up_panel_beside_every_zeta(tmp_path):
    """Points at zeta <= 0.2 and beyond: the paper's Fig. 2, (a) the close-up, (b) all."""
    folders = [make_run(tmp_path / f"z{zeta:g}", 100, zeta, (1, 0, 0)) for zeta in (0.0, 0.1, 0.2, 1.0)]
    analysis = analyze_runs(folders, window=(2.0, 4.0), warn=lambda message: None)
    fig = plots.make_figure("pm", analysis)
    ax_a, ax_b = fig.axes
    (a,), (b,) = errorbars(ax_a), errorbars(ax_b)
    assert list(a.lines[0].get_data()[0]) == [0.0, 0.1, 0.2]
    assert list(b.lines[0].get_data()[0]) == [0.0, 0.1, 0.2, 1.0]
    assert list(b.lines[0].get_data()[1]) == pytest.approx([1 / 3] * 4)
    assert ax_a.get_xlim()[1] == pytest.approx(0.21) and ax_a.get_xlabel() == ax_b.get_xlabel() == r"$\zeta$"
    assert [t.get_text() for t in ax_a.texts] == ["(a)"] and [t.get_text() for t in ax_b.texts] == ["(b)"]


def test_pm_series_keep_their_colour_and_marker_in_both_panels(tmp_path):
    """A series with no point at zeta <= 0.2 is missing from the close-up (a), and the
    others keep the colour and marker they have in (b) (the laptop Fig. 2 once drew
    N_u = 3 in N_u = 1's colour there)."""
    points = [(100, 1.0), (100, 2.0), (300, 0.0), (300, 0.1), (300, 1.0)]
    folders = [make_run(tmp_path / f"n{n}z{zeta:g}", n, zeta, (1, 0, 0)) for n, zeta in points]
    analysis = analyze_runs(folders, window=(2.0, 4.0), warn=lambda message: None)
    ax_a, ax_b = plots.make_figure("pm", analysis).axes
    look = {c.get_label(): (c.lines[0].get_color(), c.lines[0].get_marker()) for c in errorbars(ax_b)}
    assert len(look) == 2 and len(set(look.values())) == 2
    (close_up,) = errorbars(ax_a)
    assert list(close_up.lines[0].get_data()[0]) == [0.0, 0.1]
    assert (close_up.lines[0].get_color(), close_up.lines[0].get_marker()) == look["$N$ = 300"]


def test_density_panels_share_one_colour_scale(sizes):
    fig = plots.make_figure("density", sizes)
    no_title_no_unit_one(fig)
    colorbars = [ax for ax in fig.axes if ax.get_ylabel() == "$f(x_P, z)$ [$r_e^{-2}$]"]
    assert len(colorbars) == 1  # one colour bar for all panels
    panels = [ax for ax in fig.axes if ax not in colorbars and ax.get_visible()]
    meshes = [c for ax in panels for c in ax.collections if isinstance(c, QuadMesh)]
    assert len(panels) == len(meshes) == 4  # one panel per (N, zeta)
    limits = {m.get_clim() for m in meshes}
    assert len(limits) == 1
    assert sorted(float(np.max(m.get_array())) for m in meshes) == pytest.approx([1 / 36] * 2 + [1 / 16] * 2)
    assert limits.pop() == pytest.approx((0.0, 1 / 16))  # the largest of all panels
    # every panel is a probability density: sum f dx dz = 1 (bins of 1 x 1 r_e)
    assert all(float(np.sum(m.get_array())) == pytest.approx(1.0) for m in meshes)
    assert sorted(t.get_text() for ax in panels for t in ax.texts) == sorted(
        rf"$\zeta$ = {z:g}, $N$ = {N}" for N, z in ROTATING)
    # every panel shows the bins occupied in any panel, and one to spare
    assert all(ax.get_xlim() == pytest.approx((-4.0, 4.0)) for ax in panels)
    assert all(ax.get_ylim() == pytest.approx((-4.0, 4.0)) for ax in panels)
    ranged = plots.make_figure("density", sizes, density_range=(0.01, 0.2))
    assert {c.get_clim() for ax in ranged.axes[:4] for c in ax.collections} == {(0.01, 0.2)}
    with pytest.raises(UsageError, match="VMIN < VMAX"):
        plots.make_figure("density", sizes, density_range=(1, 1))


def test_msd_curves_with_standard_errors(sizes):
    fig = plots.make_figure("msd", sizes)
    no_title_no_unit_one(fig)
    ax = fig.axes[0]
    assert ax.get_xlabel() == r"$\Delta t$ [$\tau_0$]" and ax.get_ylabel() == r"$\Delta_z$ [$r_e^2$]"
    assert ax.get_xscale() == ax.get_yscale() == "log"
    bars = errorbars(ax)
    assert len(bars) == 4
    assert sum(c.get_label().startswith(r"$\zeta$ = 0.5, $N$ = 100") for c in bars) == 1
    x, y = bars[0].lines[0].get_data()
    D = 0.1 * np.arange(1, 4)
    msd = 2 * D[:, None] * LAGS ** 1.1  # the N = 100 runs
    assert y == pytest.approx(msd.mean(axis=0))
    half = np.diff(bar_extent(bars[0]), axis=1).ravel() / 2
    assert half == pytest.approx(msd.std(axis=0, ddof=1) / math.sqrt(3))


def test_axis_legend_names_are_relative(sizes):
    fig = plots.make_figure("axis", sizes)
    no_title_no_unit_one(fig)
    ax1, ax2 = fig.axes[:2]
    assert ax1.get_ylabel() == r"$\Theta_z$" and ax1.get_xlabel() == r"$t$ [$\tau_0$]"
    assert ax2.get_ylabel() == r"$\langle|\Theta_z|\rangle$"
    labels = [t.get_text() for t in ax1.get_legend().get_texts()]
    assert "N100-z0.5 r0 ($\\zeta$ = 0.5, $N$ = 100)" in labels
    assert not any("/" in label for label in labels)
    assert [c.get_label() for c in errorbars(ax2)] == ["$N$ = 100", "$N$ = 300"]


def test_axis_curves_of_sweep_jobs_are_named_by_their_state(tmp_path):
    """Sweep jobs live in folders named by 32-hex signac ids: the Theta_z(t) legend names
    the state and replica instead, and the curves of one state share a colour (one dash
    style per replica)."""
    ids = {(100, 0.5): "0" * 31 + "a", (300, 0.5): "b" * 32}
    folders = [make_run(tmp_path / "workspace" / ids[key], key[0], key[1], ROTATING[key]) for key in ids]
    analysis = analyze_runs(folders, window=(2.0, 4.0), warn=lambda message: None)
    ax1 = plots.make_figure("axis", analysis).axes[0]
    lines = [ln for ln in ax1.get_lines() if not ln.get_label().startswith("_")]
    labels = [ln.get_label() for ln in lines]
    assert "$N$ = 100, r0" in labels and "$N$ = 300, r2" in labels
    assert not any(i in "".join(labels) for i in ids.values())
    colour = {}
    for ln in lines:
        colour.setdefault(ln.get_label().split(",")[0], set()).add(ln.get_color())
    assert all(len(c) == 1 for c in colour.values()) and len(set.union(*colour.values())) == 2
    assert len({ln.get_linestyle() for ln in lines if ln.get_label().startswith("$N$ = 100")}) == 3


def test_plot_command_options(sizes, tmp_path, capsys):
    from taichi_school.cli import plot as cli_plot
    parser = argparse.ArgumentParser()
    cli_plot.add_plot_arguments(parser)
    folder = Path(sizes.runs[0]["folder"]).parent
    args = parser.parse_args([str(folder), "--figure", "density", "--window", "2", "4", "--title",
                              "--density-range", "0", "0.5", "-o", str(tmp_path / "d"), "--dpi", "40"])
    assert args.title == plots.AUTO_TITLE and args.density_range == [0.0, 0.5]
    assert parser.parse_args([str(folder), "--figure", "pm"]).title is None
    assert cli_plot.cmd_plot(args) == 0
    assert "wrote" in capsys.readouterr().err
    assert (tmp_path / "d.png").stat().st_size > 1000 and (tmp_path / "d.pdf").stat().st_size > 1000
