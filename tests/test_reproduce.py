"""``taichi-school reproduce``: the smoke scale of every figure end to end (sweep,
analysis, figure, table, report), checking the table's content, and the resumable,
refusing and dry-run behaviour of the command."""
from __future__ import annotations

import csv
import math
import subprocess

import pytest

from taichi_school.reproduce import FIGURES, data_space
from taichi_school.sweep.plan import make_plan
from taichi_school.sweep.spec import load_sweep_spec


def _cli(*args, cwd, timeout=900):
    from conftest import command, subprocess_env
    return subprocess.run(command(*args), cwd=cwd, env=subprocess_env(), capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """``reproduce all`` at the smoke scale, once for the module."""
    where = tmp_path_factory.mktemp("reproduce")
    p = _cli("reproduce", "all", "--jobs", "2", "--progress", "log", cwd=where)
    assert p.returncode == 0, p.stderr[-4000:]
    return where, p


def _table(path):
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _finite(row, key) -> bool:
    return row[key] != "" and math.isfinite(float(row[key]))


@pytest.mark.parametrize("fig", list(FIGURES))
def test_every_figure_at_the_smoke_scale(smoke, fig):
    where, p = smoke
    folder = where / "renders" / "reproduce" / f"{fig}-smoke"
    for name in (f"{fig}.png", f"{fig}.pdf", "table.csv", "report.md"):
        assert (folder / name).is_file() and (folder / name).stat().st_size > 0, name
    figure = FIGURES[fig]
    spec = load_sweep_spec(f"paper/{figure.sweep_name}", "smoke")
    plan = make_plan(spec, data_space(figure, "smoke", folder), create=False)
    assert plan.jobs and all(j.existing for j in plan.jobs)
    points = {tuple(sorted(j.point.items())) for j in plan.jobs
              if figure.N_u is None or j.point["model.N_u"] in figure.N_u}
    rows = _table(folder / "table.csv")
    report = (folder / "report.md").read_text(encoding="utf-8")
    assert "scale `smoke`" in report and f"![{fig}]({fig}.png)" in report
    assert "versions: taichi_school" in report and "agent-steps/s" in report
    if fig == "fig4":  # the density map, bin by bin, per state point
        bins = spec.set["analysis.density_bins"]
        assert len(rows) == len(points) * bins * bins
        assert all(_finite(r, "f") and float(r["f"]) >= 0 for r in rows)
        assert any(float(r["f"]) > 0 for r in rows)
        return
    assert len(rows) == len(points)  # one row per state point
    for r in rows:
        assert int(r["N"]) == spec.set["model.N"]
        assert float(r["window_start"]) == spec.measure.window[0]
    value = {"fig1": "P", "fig2": "p_m", "fig3": "S_3", "fig5": "gamma", "fig6": "abs_Theta_z"}[fig]
    assert all(_finite(r, value) for r in rows), value
    if fig == "fig2":
        for r in rows:
            n, k = int(r["n_used"]), int(r["n_rotating"])
            assert n == spec.samples and float(r["p_m"]) == pytest.approx(k / n)
            assert float(r["p_m_low"]) <= float(r["p_m"]) <= float(r["p_m_high"])
    elif fig != "fig1":  # the error columns: the standard error over the samples
        assert all(int(r[f"{value}_n"]) == spec.samples and _finite(r, f"{value}_err") for r in rows)
    if fig == "fig3":
        assert all(_finite(r, "M_cylinder") and _finite(r, "w") for r in rows)
    if fig == "fig5":
        assert all(_finite(r, "D_z") and float(r["D_z"]) > 0 for r in rows)


def test_fig3_draws_from_the_runs_of_fig2(smoke):
    """Figs. 2 and 3 are one ensemble: ``reproduce all`` runs it once, in fig2's data space."""
    where, p = smoke
    base = where / "renders" / "reproduce"
    assert not (base / "fig3-smoke" / "sweep").exists()
    spec = load_sweep_spec("paper/fig2", "smoke")
    workspace = [d for d in (base / "fig2-smoke" / "sweep" / "workspace").iterdir() if d.is_dir()]
    assert len(workspace) == len(make_plan(spec, base / "fig2-smoke" / "sweep", create=False).jobs)
    report = (base / "fig3-smoke" / "report.md").read_text(encoding="utf-8")
    assert "configs/sweeps/paper/fig2.yaml" in report and "shared with fig2" in report
    assert p.stderr.count("running") >= 1 and "sweep fig3" not in p.stderr


def test_a_second_call_runs_nothing_and_bad_input_is_refused(smoke):
    where, _ = smoke
    p = _cli("reproduce", "fig2", cwd=where)
    assert p.returncode == 0 and "completed in" not in p.stderr and "wrote" in p.stderr
    p = _cli("reproduce", "fig9", cwd=where)
    assert p.returncode == 2 and "no such figure; choose one of fig1" in p.stderr
    p = _cli("reproduce", "fig5", "--scale", "laptop", "--dry-run", cwd=where)
    assert p.returncode == 0 and "agent-steps" in p.stdout and "fig5 (laptop)" in p.stdout
    assert not (where / "renders" / "reproduce" / "fig5-laptop" / "sweep" / ".signac").exists()


def test_fig3_shows_the_paper_s_N_u_of_the_shared_runs(tmp_path):
    """At the paper scale fig2's sweep has N_u = 1, 2, 3; Fig. 3 draws N_u = 1 and 3 of it."""
    from taichi_school.reproduce import _shown
    plan = make_plan(load_sweep_spec("paper/fig2"), tmp_path / "sweep", create=False)
    assert {j.point["model.N_u"] for j in _shown(FIGURES["fig2"], plan)} == {1, 2, 3}
    shown = _shown(FIGURES["fig3"], plan)
    assert {j.point["model.N_u"] for j in shown} == {1, 3}
    assert len(shown) == 2 * len(plan.jobs) // 3
    assert data_space(FIGURES["fig3"], "paper", tmp_path / "fig3-paper") == tmp_path / "fig2-paper" / "sweep"
    assert data_space(FIGURES["fig3"], "paper", tmp_path / "mine", own=True) == tmp_path / "mine" / "sweep"


def test_without_matplotlib_it_refuses_before_running(tmp_path, monkeypatch):
    """The figure needs matplotlib: say so at once, not after the sweep's hours."""
    import sys

    from taichi_school.errors import UsageError
    from taichi_school.reproduce import reproduce
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(UsageError, match=r"taichi-school\[plot\]"):
        reproduce("fig2", "smoke", out=tmp_path / "fig2")
    assert not (tmp_path / "fig2").exists()
    assert reproduce("fig2", "smoke", out=tmp_path / "fig2", dry_run=True) == 0  # a plan needs no plot
