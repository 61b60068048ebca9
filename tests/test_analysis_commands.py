"""``taichi-school analyze`` and ``taichi-school plot``: hand-made run folders with known
answers (table, CSV, JSON, groups, p_m, exclusions, window fallback, MSD fit, cylinder theory),
every figure type written as PNG and PDF, and one end-to-end run -> analyze -> plot."""
from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from taichi_school.analysis import plots  # noqa: E402
from taichi_school.analysis.cylinder import psi  # noqa: E402
from taichi_school.analysis.vortex import THETA_0  # noqa: E402
from taichi_school.cli import analyze as cli_analyze  # noqa: E402
from taichi_school.cli import plot as cli_plot  # noqa: E402


# --------------------------------------------------------------------------- helpers

def main(argv) -> int:
    """Like ``taichi_school.cli.main`` for the two subcommands (parser built from this module's
    argument functions, so the test does not depend on other subcommands' modules)."""
    from taichi_school.errors import UsageError as CLIError
    parser = argparse.ArgumentParser(prog="taichi-school")
    sub = parser.add_subparsers(dest="command")
    cli_analyze.add_analyze_arguments(sub.add_parser("analyze"))
    cli_plot.add_plot_arguments(sub.add_parser("plot"))
    args = parser.parse_args(argv)
    handler = cli_analyze.cmd_analyze if args.command == "analyze" else cli_plot.cmd_plot
    try:
        return handler(args)
    except CLIError as exc:
        print(f"taichi-school: error: {exc}", file=sys.stderr)
        return 2


def make_run(folder: Path, t, params, series, *, status="completed", N=50, analysis=None, config=None,
             meta=None):
    """A run folder with observables.h5 (datasets (T, R, ...)) and run.json.

    params: list of (N_u, lambda, zeta) per replica; series: name -> (T, R[, 3]) arrays for
    P_abs, M_abs, R_o, S, Theta_z, n_clusters (defaults: constants); config: sections merged
    key by key into run.json's config (model N and r_e, box L); meta: more run.json entries."""
    folder.mkdir(parents=True)
    t = np.asarray(t, dtype=np.float64)
    T, R = t.size, len(params)
    base = {"P_abs": np.full((T, R), 0.5), "M_abs": np.full((T, R), 0.2), "R_o": np.full((T, R), 4.0),
            "S": np.tile([1.0, 2.0, 3.0], (T, R, 1)), "Theta_z": np.full((T, R), 0.1),
            "n_clusters": np.ones((T, R), dtype=np.int64)}
    base.update({k: np.asarray(v) for k, v in series.items()})
    with h5py.File(folder / "observables.h5", "w") as f:
        f.create_dataset("t", data=t)
        f.create_dataset("step", data=np.round(t / 0.005).astype(np.int64))
        for k, v in base.items():
            f.create_dataset(k, data=v)
        g = f.create_group("replicas")
        g.create_dataset("N_u", data=np.array([p[0] for p in params], dtype=np.int32))
        g.create_dataset("lambda", data=np.array([p[1] for p in params], dtype=np.float64))
        g.create_dataset("zeta", data=np.array([p[2] for p in params], dtype=np.float64))
        g.create_dataset("seed", data=np.arange(R, dtype=np.uint32) + 100)
    meta = {"format": "taichi-school-run-1", "status": status, "n_agents": N, "n_replicas": R,
            "t": float(t[-1]), "t_end": float(t[-1]) if status == "completed" else float(t[-1]) * 2,
            "config": {"model": {"N": N, "r_e": 1.0}, "box": {"L": [40.0, 40.0, 50.0]}}, **(meta or {})}
    for section, values in (config or {}).items():
        meta["config"].setdefault(section, {}).update(values)
    (folder / "run.json").write_text(json.dumps(meta))
    if analysis is not None:
        with h5py.File(folder / "analysis.h5", "w") as f:
            f.attrs["format"] = "taichi-school-analysis-1"
            for group, items in analysis.items():
                g = f.create_group(group)
                for k, v in items.items():
                    if isinstance(v, np.ndarray):
                        g.create_dataset(k, data=v)
                    else:
                        g.attrs[k] = v
    return folder


def read_csv(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


T_GRID = np.arange(0, 5.01, 0.5)  # t = 0, 0.5, ..., 5


@pytest.fixture
def two_runs(tmp_path):
    """zeta = 0.5: replica 0 rotates (M > P), replica 1 is polarized, replica 2 splits into two
    clusters at t = 1.5; zeta = 1.0: an interrupted run with one rotating replica."""
    T = T_GRID.size
    P = np.stack([0.1 * T_GRID, np.full(T, 0.8), np.full(T, 0.3)], axis=1)  # mean over [2, 4]: 0.3
    M = np.stack([np.full(T, 0.7), np.full(T, 0.1), np.full(T, 0.9)], axis=1)
    ncl = np.ones((T, 3), dtype=np.int64)
    ncl[3, 2] = 2
    theta = np.stack([np.where(np.arange(T) % 2, 0.2, -0.4), np.full(T, 0.5), np.zeros(T)], axis=1)
    a = make_run(tmp_path / "runs" / "a", T_GRID, [(3, 9.0, 0.5)] * 3,
                 {"P_abs": P, "M_abs": M, "n_clusters": ncl, "Theta_z": theta})
    b = make_run(tmp_path / "runs" / "b", T_GRID, [(3, 9.0, 1.0)],
                 {"M_abs": np.full((T, 1), 0.9)}, status="interrupted")
    return a, b


# --------------------------------------------------------------------------- analyze

def test_analyze_table_csv_json_and_p_m(two_runs, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["analyze", "runs", "--window", "2", "4", "--out", "out/res"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "runs/a" in out and "p_m" in out
    assert "excluded from p_m" in err and "replica 2" in err and "did not keep a single cluster" in err
    assert "runs/b replica 0: the run did not complete (status interrupted" in err
    rows = read_csv(tmp_path / "out" / "res.csv")
    assert [(r["run"], r["replica"]) for r in rows] == [("runs/a", "0"), ("runs/a", "1"), ("runs/a", "2"),
                                                       ("runs/b", "0")]
    r0 = rows[0]
    assert float(r0["P"]) == pytest.approx(0.3) and float(r0["M"]) == pytest.approx(0.7)
    assert float(r0["P_std"]) == pytest.approx(np.std(0.1 * T_GRID[4:9]))
    assert (float(r0["R_o"]), float(r0["S_1"]), float(r0["S_2"]), float(r0["S_3"])) == (4, 1, 2, 3)
    assert r0["rotating"] == "True" and r0["single_cluster"] == "True" and r0["used"] == "True"
    assert float(r0["abs_Theta_z"]) == pytest.approx(np.mean([0.4, 0.2, 0.4, 0.2, 0.4]))
    assert (r0["N_u"], r0["lambda"], r0["zeta"], r0["n_window"]) == ("3", "9", "0.5", "5")
    assert (r0["window_start"], r0["window_end"], r0["window_note"]) == ("2", "4", "")
    assert rows[1]["rotating"] == "False" and float(rows[1]["abs_Theta_z"]) == 0.5
    assert rows[2]["single_cluster"] == "False" and rows[2]["used"] == "False"
    assert "first at t = 1.5" in rows[2]["excluded"]
    assert rows[3]["used"] == "False" and "did not complete" in rows[3]["excluded"]
    assert r0["D_z"] == "nan" and r0["msd_source"] == "none"  # no analysis.h5, no trajectory
    assert r0["w"] == "nan" and r0["M_cylinder"] == "nan"

    groups = read_csv(tmp_path / "out" / "res-groups.csv")
    assert len(groups) == 2
    g = groups[0]
    assert (g["zeta"], g["n_samples"], g["n_used"], g["n_excluded"], g["n_rotating"]) == ("0.5", "3", "2", "1", "1")
    assert float(g["p_m"]) == 0.5 and float(g["p_m_err"]) == pytest.approx(math.sqrt(0.25 / 2))
    assert float(g["P"]) == pytest.approx((0.3 + 0.8) / 2)  # over the used samples only
    assert float(g["P_std"]) == pytest.approx(np.std([0.3, 0.8], ddof=1))
    assert g["P_n"] == "2" and "did not keep a single cluster until the end of the run: 1" in g["excluded_reasons"]
    assert groups[1]["n_used"] == "0" and groups[1]["p_m"] == "nan"

    doc = json.loads((tmp_path / "out" / "res.json").read_text())
    assert doc["format"] == "taichi-school-analyze-1"
    assert doc["settings"]["window"] == [2.0, 4.0] and doc["settings"]["group_by"] == ["N_u", "lambda", "zeta"]
    assert len(doc["rows"]) == 4 and doc["rows"][0]["D_z"] is None  # NaN -> null
    assert doc["groups"][0]["p_m"] == 0.5 and doc["groups"][0]["n_excluded"] == 1
    assert doc["groups"][0]["excluded"][0]["replica"] == 2
    assert doc["groups"][1]["p_m"] is None
    assert {(e["run"], e["replica"]) for e in doc["excluded"]} == {("runs/a", 2), ("runs/b", 0)}
    assert doc["runs"][1]["status"] == "interrupted"
    assert doc["units"]["R_o"] == "r_e"


def test_group_by_zeta_only_and_none(two_runs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["analyze", "runs/a", "runs/b", "--window", "2", "4", "--group-by", "lambda",
                 "--out", "x", "--quiet"]) == 0
    groups = read_csv(tmp_path / "x-groups.csv")
    assert len(groups) == 1 and groups[0]["n_samples"] == "4" and groups[0]["n_used"] == "2"
    # the asked-for key, then the keys every group is split by (here all equal), then counts
    assert list(groups[0])[:7] == ["lambda", "N", "L", "dt", "window_start", "window_end", "n_samples"]
    assert (groups[0]["N"], groups[0]["L"], groups[0]["dt"]) == ("50", "40 40 50", "")
    assert main(["analyze", "runs", "--window", "2", "4", "--group-by", "none", "--out", "y", "--quiet"]) == 0
    assert not (tmp_path / "y-groups.csv").exists() and (tmp_path / "y.json").exists()
    assert main(["analyze", "runs", "--group-by", "zeta,foo"]) == 2
    assert "--group-by" in capsys.readouterr().err


def test_window_fallback_strict_and_empty(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    t = np.arange(0, 6.01, 0.5)
    P = np.where(t >= 5, 0.9, 0.1)[:, None]
    make_run(tmp_path / "short", t, [(1, 9.0, 0.1)], {"P_abs": P})
    assert main(["analyze", "short", "--out", "s"]) == 0  # default window [2500, 3000]
    err = capsys.readouterr().err
    assert "shorter than the window" in err and "[2500, 3000]" in err and "last sixth [5, 6]" in err
    row = read_csv(tmp_path / "s.csv")[0]
    assert (row["window_start"], row["window_end"], row["n_window"]) == ("5", "6", "3")
    assert float(row["P"]) == pytest.approx(0.9) and "last sixth" in row["window_note"]
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc["runs"][0]["window"] == [5.0, 6.0] and doc["runs"][0]["window_requested"] == [2500.0, 3000.0]
    assert main(["analyze", "short", "--strict-window", "--out", "s2"]) == 2
    assert "shorter than the window" in capsys.readouterr().err and not (tmp_path / "s2.csv").exists()
    assert main(["analyze", "short", "--window", "1.1", "1.4"]) == 2  # inside the run, no record in it
    assert "no record in the averaging window" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "nothing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["analyze", "empty"]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_msd_fit_swirl_and_cylinder_theory_from_analysis_h5(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    lags = np.geomspace(0.05, 200, 40)
    D, gamma = np.array([0.3, 0.05]), np.array([1.0, 2.0])
    msd = 2 * D[:, None] * lags[None, :] ** gamma[:, None]
    t = np.arange(0, 3000.1, 10.0)
    w = np.tile([0.8, 0.6], (t.size, 1))
    analysis = {"msd": {"lags": lags, "msd": msd, "counts": np.ones(40, dtype=np.int64), "n_samples": 1000,
                        "t_first": 2500.0, "t_last": 3000.0},
                "swirl": {"t": t, "w": w}}
    S = np.tile([2.0, 3.0, 5.0], (t.size, 2, 1))
    make_run(tmp_path / "m", t, [(1, 9.0, 0.5), (1, 9.0, 0.5)],
             {"S": S, "R_o": np.full((t.size, 2), 4.0), "M_abs": np.full((t.size, 2), 0.6)}, analysis=analysis)
    assert main(["analyze", "m", "--out", "m"]) == 0  # default window and fit range
    rows = read_csv(tmp_path / "m.csv")
    for r, row in enumerate(rows):
        assert float(row["D_z"]) == pytest.approx(D[r], rel=1e-9)
        assert float(row["gamma"]) == pytest.approx(gamma[r], rel=1e-9)
        assert row["msd_source"] == "online" and int(row["msd_points"]) > 5
        assert float(row["w"]) == pytest.approx([0.8, 0.6][r]) and row["w_source"] == "online"
        assert float(row["M_cylinder"]) == pytest.approx([0.8, 0.6][r] * psi(5.0 / 4.0))
    g = read_csv(tmp_path / "m-groups.csv")[0]
    assert float(g["M_cylinder"]) == pytest.approx(0.7 * psi(5.0 / 4.0))
    assert float(g["p_m"]) == 1.0


def test_cli_registers_analyze_and_plot():
    from taichi_school.cli import app as cli
    try:
        parser = cli.build_parser()
    except ModuleNotFoundError as exc:  # another subcommand's module is not there yet
        if "taichi_school.analysis" in str(exc):
            raise
        pytest.skip(f"the CLI cannot be built here: {exc}")
    args = parser.parse_args(["analyze", "x", "--window", "1", "2"])
    assert args._command.name == "analyze" and args.window == [1.0, 2.0]
    args = parser.parse_args(["plot", "x", "--figure", "msd", "-o", "f"])
    assert args._command.name == "plot" and args.figure == "msd"


def test_argument_modules_do_not_import_matplotlib_or_taichi():
    import subprocess
    code = ("import sys, argparse; from taichi_school.cli import analyze, plot; "
            "p = argparse.ArgumentParser(); analyze.add_analyze_arguments(p); "
            "plot.add_plot_arguments(argparse.ArgumentParser()); "
            "print(any(m.split('.')[0] in ('matplotlib', 'taichi') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         cwd="/")
    assert out.stdout.strip() == "False", out.stderr


# --------------------------------------------------------------------------- plot

@pytest.fixture
def plot_runs(tmp_path):
    """Three zeta values, two replicas each, with online MSD, density and swirl."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 20.01, 0.5)
    lags = np.geomspace(0.05, 15, 25)
    for k, zeta in enumerate([0.1, 0.5, 1.0]):
        T = t.size
        counts = rng.integers(0, 20, size=(2, 12, 10))
        analysis = {"msd": {"lags": lags, "msd": np.stack([2 * 0.1 * lags ** 1.2, 2 * 0.12 * lags ** 1.1]),
                            "n_samples": 100, "t_first": 0.0, "t_last": 20.0},
                    "density": {"counts": counts, "x_edges": np.linspace(-6, 6, 13),
                                "z_edges": np.linspace(-5, 5, 11), "t_first": 10.0, "t_last": 20.0},
                    "swirl": {"t": t, "w": rng.uniform(0.5, 0.9, (T, 2))}}
        make_run(tmp_path / "ens" / f"z{k}", t, [(3, 9.0, zeta), (3, 9.0, zeta)],
                 {"P_abs": rng.uniform(0, 1, (T, 2)), "M_abs": rng.uniform(0, 1, (T, 2)),
                  "Theta_z": rng.uniform(-0.5, 0.5, (T, 2))}, analysis=analysis)
    return tmp_path / "ens"


@pytest.mark.parametrize("figure", plots.FIGURES)
def test_plot_writes_png_and_pdf(plot_runs, tmp_path, figure, capsys):
    imageio = pytest.importorskip("imageio.v3")
    pytest.importorskip("matplotlib")
    out = tmp_path / "fig" / figure
    rc = main(["plot", str(plot_runs), "--figure", figure, "--window", "10", "20",
               "--fit-range", "0.5", "10", "-o", str(out) + ".png", "--dpi", "80"])
    assert rc == 0, capsys.readouterr().err
    png, pdf = out.with_name(figure + ".png"), out.with_name(figure + ".pdf")
    image = imageio.imread(png)
    assert image.ndim == 3 and image.shape[0] >= 250 and image.shape[1] >= 400
    assert image.std() > 5  # not blank
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 5000


def test_plot_explains_what_is_missing(tmp_path, capsys, monkeypatch):
    pytest.importorskip("matplotlib")
    make_run(tmp_path / "bare", T_GRID, [(3, 9.0, 0.5)], {})
    assert main(["plot", str(tmp_path / "bare"), "--figure", "msd", "--window", "2", "4",
                 "-o", str(tmp_path / "m")]) == 2
    assert "analysis.msd_every" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "bare"), "--figure", "density", "--window", "2", "4",
                 "-o", str(tmp_path / "d")]) == 2
    assert "analysis.density_every" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if it were not installed
    assert main(["plot", str(tmp_path / "bare"), "--figure", "pm", "-o", str(tmp_path / "p")]) == 2
    assert "install taichi-school[plot]" in capsys.readouterr().err


# --------------------------------------------------------------------------- end to end

def test_end_to_end_ensemble_run_analyze_plot(tmp_path, monkeypatch, capsys):
    """A small ensemble (zeta in {0, 1}, 2 replicas each, N = 40, t = 4) with the online
    measurements, then analyze and every figure on it."""
    pytest.importorskip("gsd.hoomd")
    pytest.importorskip("matplotlib")
    import imageio.v3 as imageio
    import taichi_school as ts
    from taichi_school import run as run_mod
    monkeypatch.chdir(tmp_path)
    cfg = ts.load_config({
        "name": "e2e", "model": {"N": 40}, "box": {"L": [10, 10, 10]},
        "integrator": {"dt": 0.005, "t_end": 4}, "initial": {"kind": "sphere", "radius": 2.0},
        "ensemble": {"replicas": 2, "seed": 5, "grid": {"zeta": [0.0, 1.0]}},
        "backend": {"arch": "cpu", "precision": "f64"},
        "output": {"observe_every": 0.1, "trajectory_every": 0.5},
        "analysis": {"start": 1.0, "msd_every": 0.05, "density_every": 0.25, "swirl_every": 0.25,
                     "density_bins": 16, "density_x_range": [-4, 4], "density_z_range": [-4, 4]}})
    result = run_mod.run(cfg, "renders/e2e", progress="none", log_result=False)
    assert result.status == "completed", result.message
    assert main(["analyze", "renders", "--window", "2", "4", "--fit-range", "0.1", "1", "--out", "e2e"]) == 0
    out = capsys.readouterr().out
    assert "renders/e2e" in out
    doc = json.loads((tmp_path / "e2e.json").read_text())
    rows, groups = doc["rows"], doc["groups"]
    assert [(r["replica"], r["zeta"]) for r in rows] == [(0, 0.0), (1, 0.0), (2, 1.0), (3, 1.0)]
    assert [g["zeta"] for g in groups] == [0.0, 1.0] and all(g["n_samples"] == 2 for g in groups)
    for r in rows:
        assert r["status"] == "completed" and r["n_window"] == 21
        assert 0 <= r["P"] <= 1 and 0 <= r["M"] <= 1 and r["R_o"] > 0 and r["S_3"] >= r["S_1"] > 0
        assert r["msd_source"] == "online" and r["D_z"] > 0 and 0.5 < r["gamma"] < 2.5
        assert r["w_source"] == "online" and 0 < r["w"] < 1 and 0 < r["M_cylinder"] < 1
        assert 0 <= r["abs_Theta_z"] <= 0.5
    for g in groups:
        if g["n_used"]:
            assert 0 <= g["p_m"] <= 1
    # the trajectory gives the same kind of MSD offline (coarser lags)
    assert main(["analyze", "renders", "--window", "2", "4", "--fit-range", "0.5", "2", "--msd-source",
                 "trajectory", "--out", "e2e-traj", "--quiet"]) == 0
    traj_rows = read_csv(tmp_path / "e2e-traj.csv")
    assert all(r["msd_source"] == "trajectory" and float(r["D_z"]) > 0 for r in traj_rows)
    for figure in plots.FIGURES:
        assert main(["plot", "renders", "--figure", figure, "--window", "2", "4", "--fit-range", "0.1", "1",
                     "-o", f"figs/{figure}", "--dpi", "60"]) == 0, capsys.readouterr().err
        image = imageio.imread(tmp_path / "figs" / f"{figure}.png")
        assert image.shape[0] > 200 and image.shape[1] > 300
        assert (tmp_path / "figs" / f"{figure}.pdf").stat().st_size > 5000
    assert THETA_0 == pytest.approx(0.5 - 1 / math.pi)


def test_single_since_counts_samples_that_merged_early(tmp_path, monkeypatch, capsys):
    """Two groups at t < 2 that merge and stay one cluster: excluded from p_m by default
    (not single for the whole run), used with --single-since 2."""
    monkeypatch.chdir(tmp_path)
    t = np.arange(0, 10.01, 0.5)
    ncl = np.where(t < 2, 2, 1)[:, None]
    make_run(tmp_path / "merge", t, [(3, 9.0, 0.5)], {"n_clusters": ncl, "M_abs": np.full((t.size, 1), 0.8)})
    assert main(["analyze", "merge", "--window", "5", "10", "--out", "a"]) == 0
    row = read_csv(tmp_path / "a.csv")[0]
    assert row["single_cluster"] in ("False", "false", "0") and "first at t = 0" in row["excluded"]
    assert main(["analyze", "merge", "--window", "5", "10", "--single-since", "2", "--out", "b"]) == 0
    row = read_csv(tmp_path / "b.csv")[0]
    assert row["single_cluster"] in ("True", "true", "1") and not row["excluded"]
    capsys.readouterr()


# --------------------------------------------------------------------------- the table of quantities

def test_columns_come_from_the_table_in_the_historic_order():
    """The analyze columns derived from OBSERVABLES (and the MSD and swirl quantities) are the
    ones every earlier output had, in the same order."""
    from taichi_school.analysis import report, table
    assert table.row_columns() == [
        "run", "replica", "N_u", "lambda", "zeta", "seed", "N", "L", "dt", "status", "t_last", "window_start",
        "window_end", "n_window", "window_note", "P", "P_std", "M", "M_std", "R_o", "R_o_std", "S_1",
        "S_2", "S_3", "rotating", "single_cluster", "max_n_clusters", "used", "excluded", "D_z",
        "D_z_err", "gamma", "gamma_err", "msd_points", "msd_source", "msd_note", "abs_Theta_z",
        "abs_Theta_z_std", "w", "w_source", "M_cylinder"]
    assert [(q.key, q.units) for q in table.quantities()] == [
        ("P", "1"), ("M", "1"), ("R_o", "r_e"), ("S_1", "r_e"), ("S_2", "r_e"), ("S_3", "r_e"),
        ("D_z", "r_e^2/tau0^gamma"), ("gamma", "1"), ("abs_Theta_z", "1"), ("w", "1"), ("M_cylinder", "1")]
    assert report.group_columns(("zeta",))[:15] == [
        "zeta", "n_samples", "n_used", "n_excluded", "n_rotating", "p_m", "p_m_err", "p_m_low", "p_m_high",
        "P", "P_std", "P_n", "M", "M_std", "M_n"]
    assert report.group_columns(("zeta",))[-3:] == ["M_cylinder", "excluded_reasons", "runs"]


def test_a_new_observable_is_one_table_row(tmp_path, monkeypatch, capsys):
    """A row added to OBSERVABLES (a function of the SchoolState plus its metadata, nothing
    else) is recorded in observables.h5 with its attributes and averaged by analyze into the
    rows, the groups, the CSV, the JSON and the printed tables."""
    pytest.importorskip("gsd.hoomd")
    import taichi_school as ts
    from taichi_school import observables as ob
    from taichi_school import run as run_mod
    from taichi_school.analysis import table
    monkeypatch.chdir(tmp_path)
    before = table.row_columns()
    speed = ob.Observable(
        "mean_speed", lambda s: np.linalg.norm(s.v, axis=-1).mean(axis=1), "r_e/tau0", "(1/N) sum_i |v_i|",
        analyze=(ob.WindowMean("v_mean", "mean speed (1/N) sum_i |v_i|", label="<|v|>"),))
    monkeypatch.setattr(ob, "OBSERVABLES", ob.OBSERVABLES + (speed,))
    cfg = ts.load_config({
        "name": "speed", "model": {"N": 30}, "box": {"L": [10, 10, 10]},
        "integrator": {"dt": 0.005, "t_end": 1}, "initial": {"kind": "sphere", "radius": 2.0},
        "ensemble": {"replicas": 2, "seed": 7}, "backend": {"arch": "cpu", "precision": "f64"},
        "output": {"observe_every": 0.1}})
    result = run_mod.run(cfg, "runs/speed", progress="none", log_result=False)
    assert result.status == "completed", result.message

    with h5py.File(tmp_path / "runs" / "speed" / "observables.h5", "r") as f:
        ds = f["mean_speed"]
        assert ds.shape == (11, 2) and ds.dtype == np.float64
        assert (ds.attrs["units"], ds.attrs["formula"], ds.attrs["dims"]) == (
            "r_e/tau0", "(1/N) sum_i |v_i|", "t, replica")
        series, t = ds[()], f["t"][()]
        assert f["P_abs"].attrs["dims"] == "t, replica" and f["axes"].attrs["dims"] == "t, replica, axis, component"
    with np.load(tmp_path / "runs" / "speed" / "checkpoint.npz") as ck:  # the last record is the final state
        np.testing.assert_allclose(series[-1], np.linalg.norm(ck["velocities"], axis=-1).mean(axis=1),
                                   rtol=1e-12)

    capsys.readouterr()  # what the run printed
    assert main(["analyze", "runs", "--window", "0.5", "1", "--out", "speed"]) == 0
    out = capsys.readouterr().out
    assert "<|v|>" in out.splitlines()[0]
    with open(tmp_path / "speed.csv", newline="") as handle:
        header = next(csv.reader(handle))
    i = before.index("rotating")
    assert header == before[:i] + ["v_mean", "v_mean_std"] + before[i:]
    rows = read_csv(tmp_path / "speed.csv")
    inside = (t >= 0.5 - 1e-9) & (t <= 1 + 1e-9)
    for r, row in enumerate(rows):
        assert float(row["v_mean"]) == pytest.approx(series[inside, r].mean(), rel=1e-9)
        assert float(row["v_mean_std"]) == pytest.approx(series[inside, r].std(), rel=1e-6, abs=1e-12)
    g = read_csv(tmp_path / "speed-groups.csv")[0]
    used = [float(row["v_mean"]) for row in rows if row["used"] == "True"]
    assert int(g["v_mean_n"]) == len(used)
    if used:
        assert float(g["v_mean"]) == pytest.approx(np.mean(used))
    doc = json.loads((tmp_path / "speed.json").read_text())
    assert doc["units"]["v_mean"] == "r_e/tau0" and doc["descriptions"]["v_mean"].startswith("mean speed")
    assert list(doc["rows"][0]).index("v_mean") == list(doc["rows"][0]).index("S_3") + 1


# --------------------------------------------------------------------------- unlike runs, fits, p_m, failures

def test_runs_of_other_sizes_are_never_pooled_and_group_by_N_works(tmp_path, monkeypatch, capsys):
    """N = 100 and N = 300 at the same (N_u, lambda, zeta): two groups, each named by its N,
    and a warning naming the difference; --group-by N (or model.N) groups by N alone."""
    monkeypatch.chdir(tmp_path)
    T = T_GRID.size
    make_run(tmp_path / "runs" / "small", T_GRID, [(3, 9.0, 0.5)], {"R_o": np.full((T, 1), 2.0)}, N=100,
             config={"integrator": {"dt": 0.005}})
    make_run(tmp_path / "runs" / "big", T_GRID, [(3, 9.0, 0.5), (3, 9.0, 1.0)],
             {"R_o": np.full((T, 2), 3.5)}, N=300, config={"integrator": {"dt": 0.005}})
    assert main(["analyze", "runs", "--window", "2", "4", "--out", "a", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert ("warning: N_u = 3, lambda = 9, zeta = 0.5: N differs (300: runs/big; 100: runs/small); "
            "not pooled, grouped by N as well") in err
    groups = read_csv(tmp_path / "a-groups.csv")
    got = sorted((g["zeta"], g["N"], g["n_samples"], float(g["R_o"])) for g in groups)
    assert got == [("0.5", "100", "1", 2.0), ("0.5", "300", "1", 3.5), ("1", "300", "1", 3.5)]
    assert all(g["dt"] == "0.005" and g["L"] == "40 40 50" for g in groups)
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["settings"]["group_by"] == ["N_u", "lambda", "zeta"]
    assert doc["settings"]["group_columns"] == ["N_u", "lambda", "zeta", "N", "L", "dt", "window_start",
                                                "window_end"]
    assert any("N differs" in n for n in doc["notes"])
    for spelling in ("N", "model.N"):
        assert main(["analyze", "runs", "--window", "2", "4", "--group-by", spelling, "--out", "n",
                     "--quiet"]) == 0
        groups = read_csv(tmp_path / "n-groups.csv")
        assert [(g["N"], g["n_samples"]) for g in groups] == [("100", "1"), ("300", "2")]
        assert float(groups[1]["R_o"]) == 3.5 and "split" not in capsys.readouterr().err
    assert main(["analyze", "runs", "--window", "2", "4", "--group-by", "zeta,box.L,integrator.dt",
                 "--out", "z", "--quiet"]) == 0
    groups = read_csv(tmp_path / "z-groups.csv")
    assert list(groups[0])[:3] == ["zeta", "L", "dt"]
    assert sorted((g["zeta"], g["N"]) for g in groups) == [("0.5", "100"), ("0.5", "300"), ("1", "300")]


def test_group_by_accepts_every_state_point_key_and_names_unknown_ones(tmp_path, monkeypatch, capsys):
    """Runs that differ only in a model key other than the control parameters (r_a), in the
    initial density or in the precision are split by it with a note; --group-by takes short
    and dotted names, initial.*, ensemble.seed, precision; an unknown key lists the allowed."""
    monkeypatch.chdir(tmp_path)
    for name, r_a, density, precision, seed in (("a", 5.0, 1.0, "f64", 1), ("b", 4.0, 1.0, "f64", 2),
                                                 ("c", 5.0, 2.0, "f32", 3)):
        make_run(tmp_path / "runs" / name, T_GRID, [(3, 9.0, 0.5)], {}, config={
            "model": {"r_a": r_a}, "initial": {"kind": "sphere", "density": density},
            "backend": {"precision": precision}, "ensemble": {"seed": seed}})
    assert main(["analyze", "runs", "--window", "2", "4", "--out", "d", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "model.r_a differs (5: runs/a, runs/c; 4: runs/b); not pooled" in err
    assert "initial.density differs" in err and "precision differs" in err and "ensemble.seed" not in err
    groups = read_csv(tmp_path / "d-groups.csv")
    assert len(groups) == 3 and all(g["n_samples"] == "1" for g in groups)
    assert {"model.r_a", "initial.density", "precision"} <= set(groups[0])
    for spelling, column, expected in (("r_a", "model.r_a", ["4", "5"]), ("model.r_a", "model.r_a", ["4", "5"]),
                                       ("initial.density", "initial.density", ["1", "2"]),
                                       ("backend.precision", "precision", ["f32", "f64"]),
                                       ("ensemble.seed", "ensemble.seed", ["1", "2", "3"])):
        assert main(["analyze", "runs", "--window", "2", "4", "--group-by", spelling, "--out", "g",
                     "--quiet"]) == 0, spelling
        groups = read_csv(tmp_path / "g-groups.csv")
        assert list(groups[0])[0] == column
        assert sorted(dict.fromkeys(g[column] for g in groups)) == expected, spelling
    capsys.readouterr()
    assert main(["analyze", "runs", "--group-by", "zeta,temperature"]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'temperature'" in err and "allowed: " in err
    for key in ("N_u", "model.zeta", "box.L", "integrator.dt", "initial.kind", "ensemble.seed", "precision"):
        assert key in err
    assert main(["analyze", "runs", "--group-by", "zeta,model.zeta"]) == 2
    assert "given twice" in capsys.readouterr().err


def test_runs_averaged_over_other_windows_are_not_pooled(tmp_path, monkeypatch, capsys):
    """A run shorter than the window falls back to its last sixth: never pooled with a run
    averaged over the asked-for window."""
    monkeypatch.chdir(tmp_path)
    make_run(tmp_path / "runs" / "long", np.arange(0, 12.01, 0.5), [(3, 9.0, 0.5)], {})
    make_run(tmp_path / "runs" / "short", np.arange(0, 6.01, 0.5), [(3, 9.0, 0.5)], {})
    assert main(["analyze", "runs", "--window", "9", "12", "--out", "w", "--quiet"]) == 0
    assert "window_start differs (9: runs/long; 5: runs/short)" in capsys.readouterr().err
    groups = read_csv(tmp_path / "w-groups.csv")
    assert sorted((g["window_start"], g["window_end"], g["n_samples"]) for g in groups) == [
        ("5", "6", "1"), ("9", "12", "1")]


def test_a_two_point_msd_fit_is_refused_loudly(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    lags = np.array([1.0, 5.0, 10.0, 100.0])  # two lags in the default fit range [5, 50]
    msd = np.stack([2 * 0.3 * lags, 2 * 0.3 * lags])
    t = np.arange(0, 3000.1, 10.0)
    analysis = {"msd": {"lags": lags, "msd": msd, "counts": np.ones(4, dtype=np.int64), "n_samples": 100,
                        "t_first": 2500.0, "t_last": 3000.0}}
    make_run(tmp_path / "m", t, [(1, 9.0, 0.5), (1, 9.0, 0.5)], {}, analysis=analysis)
    assert main(["analyze", "m", "--out", "m"]) == 0
    out, err = capsys.readouterr()
    assert ("warning: m: D_z and gamma are NaN for every replica: fit refused: 2 MSD points in the fit "
            "range [5, 50] (lags 1 .. 100), at least 3 needed") in err
    assert "fit_n" in out.splitlines()[0]
    for row in read_csv(tmp_path / "m.csv"):
        assert row["D_z"] == row["gamma"] == row["D_z_err"] == row["gamma_err"] == "nan"
        assert row["msd_points"] == "2" and "fit refused" in row["msd_note"]
    g = read_csv(tmp_path / "m-groups.csv")[0]
    assert g["D_z"] == "nan" and g["D_z_n"] == "0" and g["gamma_n"] == "0"
    assert main(["analyze", "m", "--fit-range", "1", "10", "--out", "m3"]) == 0  # three points: fitted
    assert "fit refused" not in capsys.readouterr().err
    for row in read_csv(tmp_path / "m3.csv"):
        assert row["msd_points"] == "3" and float(row["D_z"]) == pytest.approx(0.3, rel=1e-12)
        assert float(row["gamma"]) == pytest.approx(1.0, rel=1e-12) and row["msd_note"] == ""


def test_p_m_comes_with_its_count_and_wilson_interval(tmp_path, monkeypatch, capsys):
    """One polarized sample: p_m = 0 of n = 1 is [0, 0.793], never "0+-0"; 1 rotating of 2
    used: the interval of scipy's binomtest (Wilson)."""
    stats = pytest.importorskip("scipy.stats")
    monkeypatch.chdir(tmp_path)
    T = T_GRID.size
    make_run(tmp_path / "runs" / "one", T_GRID, [(3, 9.0, 0.5)], {})  # M 0.2 < P 0.5: not rotating
    M = np.stack([np.full(T, 0.9), np.full(T, 0.1), np.full(T, 0.9)], axis=1)
    ncl = np.ones((T, 3), dtype=np.int64)
    ncl[2, 2] = 3  # replica 2 splits: excluded
    make_run(tmp_path / "runs" / "three", T_GRID, [(3, 9.0, 1.0)] * 3, {"M_abs": M, "n_clusters": ncl})
    assert main(["analyze", "runs", "--window", "2", "4", "--out", "p"]) == 0
    out = capsys.readouterr().out
    z = 1.959963984540054
    header, *lines = [re.split(r"\s{2,}", line.strip()) for line in out.split("\n\n")[1].splitlines()]
    i = header.index("p_m [95% CI]")
    assert header[i - 2:i] == ["n", "used"]
    assert lines[0][i - 2:i + 1] == ["1", "1", f"0 [0, {z * z / (1 + z * z):.2g}]"]  # never "0+-0"
    assert lines[1][i - 2:i + 1] == ["3", "2", "0.5 [0.095, 0.91]"]
    g1, g2 = read_csv(tmp_path / "p-groups.csv")
    assert (g1["n_used"], g1["n_rotating"], float(g1["p_m"]), float(g1["p_m_low"])) == ("1", "0", 0.0, 0.0)
    assert float(g1["p_m_high"]) == pytest.approx(z * z / (1 + z * z), rel=1e-9)
    ci = stats.binomtest(1, 2).proportion_ci(method="wilson")
    assert (g2["n_samples"], g2["n_used"], g2["n_rotating"], float(g2["p_m"])) == ("3", "2", "1", 0.5)
    assert float(g2["p_m_low"]) == pytest.approx(ci.low, rel=1e-9)
    assert float(g2["p_m_high"]) == pytest.approx(ci.high, rel=1e-9)
    doc = json.loads((tmp_path / "p.json").read_text())
    assert doc["groups"][1]["p_m_low"] == pytest.approx(0.0945312057342307, rel=1e-9)


def test_failed_replicas_are_excluded_with_their_reason(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    T = T_GRID.size
    M = np.full((T, 3), 0.9)  # all three rotate
    M[:, 1] = np.nan  # the failed replica's record is garbage
    make_run(tmp_path / "runs" / "f", T_GRID, [(3, 9.0, 0.5)] * 3, {"M_abs": M},
             meta={"failed_replicas": {"1": "non-finite positions at t = 1.5; stopped"}})
    assert main(["analyze", "runs", "--window", "2", "4", "--out", "f"]) == 0
    err = capsys.readouterr().err
    assert ("excluded from p_m and the group means: runs/f replica 1: the replica failed: non-finite "
            "positions at t = 1.5, stopped") in err
    assert "note: runs/f: replica 1 failed" in err
    rows = read_csv(tmp_path / "f.csv")
    assert [r["used"] for r in rows] == ["True", "False", "True"]
    assert rows[1]["excluded"].startswith("the replica failed: non-finite positions")
    g = read_csv(tmp_path / "f-groups.csv")[0]
    assert (g["n_samples"], g["n_used"], g["n_excluded"], float(g["p_m"]), g["M_n"]) == ("3", "2", "1", 1.0, "2")
    assert "the replica failed: 1" in g["excluded_reasons"]
    doc = json.loads((tmp_path / "f.json").read_text())
    assert doc["runs"][0]["failed_replicas"] == {"1": "non-finite positions at t = 1.5, stopped"}
    assert doc["excluded"] == [{"run": "runs/f", "replica": 1, "reason": rows[1]["excluded"]}]
    # a malformed entry: the run is skipped with a warning naming it (or an error when alone)
    make_run(tmp_path / "runs" / "g", T_GRID, [(3, 9.0, 0.5)], {}, meta={"failed_replicas": {"4": "x"}})
    assert main(["analyze", "runs", "--window", "2", "4", "--out", "h", "--quiet"]) == 1
    assert "failed_replicas must map replica indices 0 .. 0 to reasons, got the key '4'" in capsys.readouterr().err
    assert main(["analyze", "runs/g", "--window", "2", "4", "--out", "h", "--quiet"]) == 2
