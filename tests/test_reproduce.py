"""``taichi-school reproduce``: the smoke scale of every figure end to end (sweep,
analysis, figure, table, report), checking the table's content, and the resumable,
refusing and dry-run behaviour of the command."""
from __future__ import annotations

import csv
import math
import subprocess

import pytest

from taichi_school.reproduce import FIGURES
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
    spec = load_sweep_spec(f"paper/{fig}", "smoke")
    points = {tuple(sorted(j.point.items())) for j in make_plan(spec, folder / "sweep", create=False).jobs}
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


def test_a_second_call_runs_nothing_and_bad_input_is_refused(smoke):
    where, _ = smoke
    p = _cli("reproduce", "fig2", cwd=where)
    assert p.returncode == 0 and "completed in" not in p.stderr and "wrote" in p.stderr
    p = _cli("reproduce", "fig9", cwd=where)
    assert p.returncode == 2 and "no such figure; choose one of fig1" in p.stderr
    p = _cli("reproduce", "fig5", "--scale", "laptop", "--dry-run", cwd=where)
    assert p.returncode == 0 and "agent-steps" in p.stdout and "fig5 (laptop)" in p.stdout
    assert not (where / "renders" / "reproduce" / "fig5-laptop" / "sweep" / ".signac").exists()
