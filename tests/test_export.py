"""``taichi-school export``: one tidy table (pandas) of the scalar observables of a run
folder or a sweep, from Python and from the command line."""
from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
pd = pytest.importorskip("pandas")
pytest.importorskip("gsd.hoomd")

import taichi_school as ts  # noqa: E402
from taichi_school import run as run_mod  # noqa: E402
from taichi_school.analysis import export as export_mod  # noqa: E402
from taichi_school.errors import UsageError  # noqa: E402
from taichi_school.observables import OBSERVABLES  # noqa: E402
from conftest import command, subprocess_env, tiny_config  # noqa: E402

CFG = tiny_config("export", N=30, t_end=0.3, replicas=2, model={"N_u": [3, 2], "lambda": [9.0, 4.0]},
                  output={"trajectory_every": None})
SCALARS = [o.name for o in OBSERVABLES if not o.dims]


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("export") / "run"
    result = run_mod.run(ts.load_config(CFG), folder, progress="none", log_result=False)
    assert result.status == "completed", result.message
    return folder


@pytest.fixture(scope="module")
def sweep(run_folder, tmp_path_factory):
    """A signac-like project: two copies of the run as jobs under workspace/."""
    root = tmp_path_factory.mktemp("sweep") / "project"
    for job in ("a1b2", "c3d4"):
        shutil.copytree(run_folder, root / "workspace" / job)
    (root / ".signac").mkdir()
    return root


def h5(folder):
    with h5py.File(folder / "observables.h5", "r") as f:
        return {k: f[k][()] for k in ("t", "step", *SCALARS) if k in f}


def test_table_of_a_run_matches_observables_h5(run_folder):
    table = export_mod.export_table(run_folder)
    data = h5(run_folder)
    T, R = data["t"].size, 2
    assert len(table) == T * R
    assert list(table.columns) == ["run", "replica", "N_u", "lambda", "zeta", "N", "seed", "failed", "t",
                                   "step", *SCALARS]
    assert (table["failed"] == "").all()  # no replica failed
    assert set(SCALARS) >= {"P_abs", "M_abs", "R_o", "Theta_z", "n_clusters"} and "P" not in table
    assert (table["run"] == ".").all() and (table["N"] == 30).all()
    assert np.array_equal(table["replica"], np.tile([0, 1], T))
    assert np.array_equal(table["t"], np.repeat(data["t"], R))
    assert np.array_equal(table["step"], np.repeat(data["step"], R))
    for key in SCALARS:
        assert np.array_equal(table[key].to_numpy(), data[key].reshape(-1)), key
    cfg = ts.load_config(CFG)
    by_replica = table.groupby("replica").first()
    assert list(by_replica["N_u"]) == [3, 2] and list(by_replica["lambda"]) == [9.0, 4.0]
    assert list(by_replica["seed"]) == cfg.replica_seeds()


def test_sweep_exports_every_job(sweep, run_folder):
    path, rows = export_mod.export(sweep, "parquet")
    assert path == sweep / "observables.parquet"
    table = pd.read_parquet(path)
    T = h5(run_folder)["t"].size
    assert rows == len(table) == 2 * T * 2
    assert list(table["run"].unique()) == ["workspace/a1b2", "workspace/c3d4"]
    single = export_mod.export_table(run_folder)
    part = table[table["run"] == "workspace/c3d4"].drop(columns="run").reset_index(drop=True)
    pd.testing.assert_frame_equal(part, single.drop(columns="run"), check_dtype=False)


def test_command_line_csv_and_parquet(run_folder, tmp_path):
    proc = subprocess.run(command("export", str(run_folder)), env=subprocess_env(), cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    T = h5(run_folder)["t"].size
    assert proc.stdout == ""
    assert "observables.csv" in proc.stderr and f"({2 * T} rows)" in proc.stderr
    table = pd.read_csv(run_folder / "observables.csv")
    assert len(table) == 2 * T and list(table.columns) == export_mod.table_columns()
    np.testing.assert_allclose(table["R_o"], h5(run_folder)["R_o"].reshape(-1), rtol=1e-15)
    out = tmp_path / "sub" / "obs.parquet"
    proc = subprocess.run(command("export", str(run_folder), "--format", "parquet", "-o", str(out)),
                          env=subprocess_env(), cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert len(pd.read_parquet(out)) == 2 * T and "obs.parquet" in proc.stderr


def test_errors_are_one_line(tmp_path, run_folder, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run(command("export", str(empty)), env=subprocess_env(), capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("taichi-school: error: ") and "no run folders" in lines[0]
    broken = tmp_path / "broken"
    shutil.copytree(run_folder, broken)
    (broken / "observables.h5").write_bytes(b"not an HDF5 file")
    with pytest.raises(UsageError, match="observables.h5 cannot be read"):
        export_mod.export_table(broken)
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if pyarrow were not installed
    with pytest.raises(UsageError, match="pip install pyarrow"):
        export_mod.export(run_folder, "parquet", tmp_path / "x.parquet")
    assert not (tmp_path / "x.parquet").exists()
