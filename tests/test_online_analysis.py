"""Online measurements of a run (taichi_school.writers.analysis_h5 and taichi_school.analysis.trajectory): the analysis config section,
analysis.h5, online vs offline MSD (from the GSD trajectory), density map and swirl weight,
and interrupt/resume equality of the accumulators.

The runs are tiny (N = 40, two replicas, t_end = 3, CPU float64): about 2 s each.
"""
from __future__ import annotations

import copy
import os
import signal

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
pytest.importorskip("gsd.hoomd")

import taichi_school as ts  # noqa: E402
from taichi_school import run as run_mod  # noqa: E402
from taichi_school.analysis.msd import direct_msd  # noqa: E402
from taichi_school.config import with_overrides  # noqa: E402
from taichi_school.errors import RunError  # noqa: E402
from taichi_school.writers.defaults import default_writers  # noqa: E402
from taichi_school.runfolder import ANALYSIS_FORMAT  # noqa: E402
from taichi_school.writers.analysis_h5 import online_analysis_writer  # noqa: E402
from taichi_school.analysis import rundata  # noqa: E402
from taichi_school.analysis import trajectory  # noqa: E402
from conftest import sigterm_at_step, tiny_config  # noqa: E402

L = np.array([10.0, 10.0, 10.0])
#: Every online measurement on, a trajectory frame at every MSD sample.
TINY = tiny_config(
    "online", t_end=3, replicas=2, seed=11,
    output={"observe_every": 0.1, "trajectory_every": 0.05, "checkpoint_every": 300},
    analysis={"start": 0.5, "msd_every": 0.05, "msd_per_level": 8, "density_every": 0.1,
              "density_bins": [20, 16], "density_x_range": [-5, 5], "density_z_range": [-4, 4],
              "swirl_every": 0.1})


def datasets(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
        f.visititems(visit)
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of TINY."""
    folder = tmp_path_factory.mktemp("online") / "ref"
    result = run_mod.run(ts.load_config(TINY), folder, progress="none", log_result=False)
    assert result.status == "completed", result.message
    return folder


# --------------------------------------------------------------------------- config and registration

def test_analysis_section_is_off_by_default_and_keeps_hashes():
    cfg = ts.load_config({})
    assert not cfg.analysis.enabled
    assert "analysis" not in cfg.to_dict() and "analysis" not in cfg.to_yaml()
    assert online_analysis_writer(cfg, "x") is None
    assert [w.name for w in default_writers(cfg, "x")] == ["observables", "trajectory"]
    on = ts.load_config(TINY)
    assert on.to_dict()["analysis"]["msd_every"] == 0.05
    # a measurement is a recording setting, not physics: same hash, but a run keeps it
    off = ts.load_config({k: v for k, v in TINY.items() if k != "analysis"})
    assert ts.load_config(on.to_dict()) == on and on.hash8() == off.hash8()
    from taichi_school.config.identity import recording_changes
    assert "analysis.msd_every = 0.05 (the run recorded \"(default)\")" in recording_changes(off, on)
    w = [w for w in default_writers(on, "x") if w.name == "analysis"][0]
    assert w.strides == {"msd": 10, "density": 20, "swirl": 20} and w.trigger.period == 10


def test_analysis_config_errors():
    bad = copy.deepcopy(TINY)
    bad["analysis"].update(msd_every=0.0123, msd_per_level=7, density_bins=[0, 3], foo=1)
    with pytest.raises(ts.ConfigError) as info:
        ts.load_config(bad)
    text = str(info.value)
    assert "analysis.foo: unknown key" in text
    assert "analysis.msd_per_level = 7: must be an even integer >= 4" in text
    assert "analysis.density_bins = [0, 3]" in text
    ok = copy.deepcopy(TINY)
    ok["analysis"]["swirl_every"] = 0.0123
    with pytest.raises(ts.ConfigError, match=r"analysis\.swirl_every = 0\.0123: must be a positive "
                                             r"multiple of integrator\.dt"):
        ts.load_config(ok)


# --------------------------------------------------------------------------- analysis.h5

def test_analysis_h5_layout(reference):
    a = rundata.read_analysis(reference)
    assert a["attrs"]["format"] == ANALYSIS_FORMAT
    assert np.array_equal(a["replicas"]["zeta"], [0.5, 0.5])
    m = a["msd"]
    assert m["msd"].shape == (2, m["lags"].size) and np.all(np.diff(m["lags"]) > 0)
    assert m["n_samples"] == 51 and m["t_first"] == 0.5 and m["t_last"] == 3.0
    assert m["lags"][0] == pytest.approx(0.05) and m["lags"][-1] > 1.5  # several levels
    assert np.all(m["msd"] > 0) and m["counts"][0] == 50
    d = a["density"]
    assert d["counts"].shape == (2, 20, 16) and d["x_edges"].size == 21 and d["z_edges"].size == 17
    assert np.array_equal(d["n_snapshots"], [26, 26])  # t = 0.5, 0.6, ..., 3.0
    dx, dz = 0.5, 0.5
    assert np.allclose(d["f"].sum(axis=(1, 2)) * dx * dz, 1.0)
    s = a["swirl"]
    assert s["t"].shape == (31,) and s["w"].shape == (31, 2)
    assert np.allclose(s["t"], np.arange(31) * 0.1) and np.all((s["w"] >= 0) & (s["w"] <= 1))


def _block_series(x, level):
    """Level ``level`` of the multiple-tau correlator, naively: averages of 2^level consecutive
    samples from the first one (non-overlapping blocks)."""
    n = 2 ** level
    T = (x.shape[0] // n) * n
    return x[:T].reshape(T // n, n, *x.shape[1:]).mean(axis=1)


def test_online_msd_equals_offline_msd_from_the_trajectory(reference):
    """The online multiple-tau MSD equals (a) the same correlator fed from the GSD frames, (b) a
    naive direct MSD of the block-averaged series at every level, and (c) the plain direct MSD at
    the first level's lags; beyond it, the direct MSD within the documented bias plus the noise of
    a different set of origins."""
    on = rundata.read_analysis(reference)["msd"]
    traj = rundata.read_trajectory(reference, 2, L)
    assert np.allclose(traj["t"], np.arange(61) * 0.05)
    c_z = trajectory.cluster_relative_heights(traj["positions"], L)
    # (a)
    off = trajectory.trajectory_msd(traj["t"], c_z, method="multiple-tau", origins_from=0.5, n_per_level=8)
    assert np.allclose(off["lags"], on["lags"], rtol=1e-9)
    assert np.array_equal(off["counts"], on["counts"])
    assert np.allclose(off["msd"], on["msd"], rtol=1e-5, atol=0)  # float32 positions in the GSD
    # (b) level k correlates block averages of 2^k samples at lags j 2^k (j = 4..7 for p = 8)
    x = c_z[traj["t"] >= 0.5 - 1e-9]
    p = 8
    for k, (lag, value) in enumerate(zip(on["lags"], on["msd"].T)):
        level = int(np.log2(on["block_widths"][k]))
        j = int(round(lag / 0.05 / 2 ** level))
        blocks = _block_series(x, level)
        assert (1 if level == 0 else p // 2) <= j < p
        naive = np.mean((blocks[j:] - blocks[:-j]) ** 2, axis=(0, 2))
        assert np.allclose(value, naive, rtol=1e-5), (lag, level, j)
    # (c)
    lags = np.round(on["lags"] / 0.05).astype(np.int64)
    direct = direct_msd(x, lags)
    first = on["block_widths"] == 1
    assert first.sum() == 7
    assert np.allclose(direct[:, first], on["msd"][:, first], rtol=1e-5)
    rel = np.abs(on["msd"][:, ~first] / direct[:, ~first] - 1)
    assert np.all(rel <= np.abs(on["relative_bias"][~first]) + 0.25)


def test_online_density_and_swirl_equal_the_trajectory_ones(reference):
    a = rundata.read_analysis(reference)
    traj = rundata.read_trajectory(reference, 2, L, t_min=0.5)
    every = np.isclose(np.mod(np.round(traj["t"] / 0.05), 2), 0)  # density every 0.1 from 0.5
    acc = trajectory.trajectory_density(traj["positions"][every], traj["velocities"][every], L,
                                    [-5, 5], [-4, 4], (20, 16))
    assert np.array_equal(acc.n_snapshots, a["density"]["n_snapshots"])
    # float32 GSD positions may move an agent on a bin edge: at most a couple of counts
    assert np.abs(acc.counts - a["density"]["counts"]).sum() <= 4
    assert acc.counts.sum() > 100
    full = rundata.read_trajectory(reference, 2, L)
    sel = np.isclose(np.mod(np.round(full["t"] / 0.05), 2), 0)
    w = trajectory.trajectory_swirl(full["positions"][sel], full["velocities"][sel], L)
    assert np.allclose(w, a["swirl"]["w"], atol=1e-5)


# --------------------------------------------------------------------------- resume

def test_interrupted_and_resumed_run_equals_the_uninterrupted_one(reference, tmp_path, monkeypatch):
    from taichi_school.engine.simulation import Simulation
    cfg = ts.load_config(TINY)
    # Checkpoints after every chunk (checkpoint_state refreshes the results), then SIGTERM at t ~ 1.3.
    cfg = with_overrides(cfg, {"output.checkpoint_every": 1e-4})
    original = sigterm_at_step(monkeypatch, 260)
    folder = tmp_path / "resumed"
    result = run_mod.run(cfg, folder, progress="none", log_result=False)
    assert result.status == "interrupted" and result.exit_code == 143
    with np.load(folder / "checkpoint.npz") as ck:
        keys = set(ck.files)
        n_analysis = int(ck["records_analysis"])
        step_ck = int(ck["step"])
        assert int(ck["state_analysis__count"]) == n_analysis
        n_swirl = int(ck["state_analysis__swirl_count"])
    assert {"state_analysis__msd.buffer", "state_analysis__density.counts"} <= keys
    assert 260 <= step_ck < 600 and n_analysis == step_ck // 10 + 1
    part = rundata.read_analysis(folder)
    assert part["msd"]["t_last"] == pytest.approx(step_ck * 0.005) and part["swirl"]["t"].size == n_swirl
    # As if killed later: swirl records written after the checkpoint must be dropped.
    with h5py.File(folder / "analysis.h5", "r+") as f:
        for key in ("t", "step", "w"):
            f["swirl"][key].resize(n_swirl + 2, axis=0)
            f["swirl"][key][n_swirl:] = 7
    monkeypatch.setattr(Simulation, "step", original)
    result = run_mod.run(cfg, folder, resume=True, progress="none", log_result=False)
    assert result.status == "completed", result.message
    got, want = datasets(folder / "analysis.h5"), datasets(reference / "analysis.h5")
    assert set(got) == set(want)
    for name in want:
        assert got[name].shape == want[name].shape, name
        assert np.array_equal(got[name], want[name]), name
    with h5py.File(folder / "analysis.h5", "r") as f, h5py.File(reference / "analysis.h5", "r") as g:
        assert dict(f["msd"].attrs) == dict(g["msd"].attrs)
        assert dict(f["density"].attrs) == dict(g["density"].attrs)


def test_resume_without_the_accumulator_state_is_refused(tmp_path, monkeypatch):
    from taichi_school.engine.simulation import Simulation
    cfg = with_overrides(ts.load_config(TINY), {"integrator.t_end": 0.5, "analysis.start": 0.0})
    original = Simulation.step

    def step(self, n=1):
        original(self, n)
        if self.step_count >= 40:
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(Simulation, "step", step)
    folder = tmp_path / "nostate"
    assert run_mod.run(cfg, folder, progress="none", log_result=False).status == "interrupted"
    with np.load(folder / "checkpoint.npz") as ck:
        kept = {k: ck[k] for k in ck.files if not k.startswith("state_analysis__")}
    np.savez(folder / "checkpoint.npz", **kept)
    monkeypatch.setattr(Simulation, "step", original)
    with pytest.raises(RunError, match="holds no state of the online analysis"):
        run_mod.run(cfg, folder, resume=True, progress="none", log_result=False)
