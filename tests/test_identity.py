"""A run's identity is its physics: resume with other threads, extend a completed run,
old run folders, and one failed replica of a batch not stopping the others."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import gsd.hoomd
import h5py
import numpy as np
import pytest
import yaml

import taichi_school as ts
from taichi_school import cli
from taichi_school.config import with_overrides
from taichi_school.config.identity import identity, recording_changes, recording_settings
from taichi_school.engine.simulation import Simulation
from taichi_school.engine.statefile import HELD_KEY

TINY = {
    "name": "ident",
    "model": {"N": 40, "N_u": 3, "lambda": 9.0, "zeta": 0.5},
    "box": {"L": [10.0, 10.0, 10.0]},
    "integrator": {"dt": 0.01, "t_end": 1.0},
    "initial": {"kind": "sphere", "radius": 2.5},
    "output": {"observe_every": 0.1, "trajectory_every": 0.25},
}
#: In this process Taichi keeps the test session's settings (a Simulation with other threads
#: would re-initialise it and invalidate the session's cached fields): threads are set only
#: in child processes.


def _write(path: Path, cfg: dict) -> Path:
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- the identity

def test_hash_ignores_session_and_recording_settings_but_not_physics():
    base = ts.load_config(TINY)
    same = [{"backend.threads": "1"}, {"backend.arch": "cuda"}, {"integrator.t_end": "5"},
            {"output.checkpoint_every": "10"}, {"output.observe_every": "0.5"}, {"name": "other"},
            {"render.every": "0.5"}, {"output.trajectory_every": "null"}]
    for o in same:
        assert with_overrides(base, o).hash8() == base.hash8(), o
    other = [{"model.zeta": "0.6"}, {"model.N": "41"}, {"box.L": "[11, 10, 10]"},
             {"integrator.dt": "0.005"}, {"initial.radius": "2.4"}, {"ensemble.seed": "1"},
             {"ensemble.replicas": "2"}, {"ensemble.first_sample": "3"},
             {"backend.precision": "f32"}, {"model.v_a": "4"}]
    hashes = {with_overrides(base, o).hash8() for o in other}
    assert base.hash8() not in hashes and len(hashes) == len(other)


def test_identity_is_the_physics_keys_and_recording_changes_name_them():
    cfg = ts.load_config(TINY)
    ident = identity(cfg)
    assert set(ident) == {"model", "box", "integrator", "initial", "ensemble", "backend"}
    assert ident["integrator"] == {"dt": 0.01} and ident["backend"] == {"precision": "f64"}
    assert identity(cfg.to_dict()) == ident == cfg.identity()
    lines = recording_changes(cfg, with_overrides(cfg, {"output.observe_every": "0.2"}))
    assert lines == ["output.observe_every = 0.2 (the run recorded 0.1)"]
    assert recording_changes(cfg, with_overrides(cfg, {"backend.threads": "1",
                                                       "integrator.t_end": "9"})) == []


def test_first_sample_offsets_the_seeds():
    four = ts.load_config({**TINY, "ensemble": {"replicas": 4}})
    tail = ts.load_config({**TINY, "ensemble": {"replicas": 2, "first_sample": 2}})
    assert tail.replica_seeds() == four.replica_seeds()[2:]
    assert "first_sample" not in four.to_dict()["ensemble"]


# --------------------------------------------------------------------------- file equality

def _h5_equal(a: Path, b: Path) -> None:
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        def walk(ga, gb, where):
            assert sorted(ga.keys()) == sorted(gb.keys()), where
            for key in ("hash", "name"):
                if key in ga.attrs:
                    assert ga.attrs[key] == gb.attrs[key], f"{where} attribute {key}"
            if "config" in ga.attrs:  # the same but for the session settings (threads ...)
                a, b = (json.loads(g.attrs["config"]) for g in (ga, gb))
                assert identity(a) == identity(b) and recording_settings(a) == recording_settings(b)
                assert a["integrator"] == b["integrator"], f"{where}: t_end"
            for k in ga:
                if isinstance(ga[k], h5py.Dataset):
                    x, y = ga[k][()], gb[k][()]
                    assert x.shape == y.shape and x.dtype == y.dtype, f"{where}/{k}"
                    assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{where}/{k}"
                else:
                    walk(ga[k], gb[k], f"{where}/{k}")
        walk(fa, fb, a.name)


def _gsd_equal(a: Path, b: Path) -> None:
    with gsd.hoomd.open(str(a), "r") as fa, gsd.hoomd.open(str(b), "r") as fb:
        assert len(fa) == len(fb)
        for x, y in zip(fa, fb):
            assert x.configuration.step == y.configuration.step
            for name in ("position", "velocity", "image"):
                assert np.array_equal(getattr(x.particles, name), getattr(y.particles, name))


def _npz_equal(a: Path, b: Path, skip=("versions",)) -> None:
    with np.load(a) as x, np.load(b) as y:
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            if k == "config":  # the same but for the session settings (threads ...)
                ca, cb = json.loads(str(x[k])), json.loads(str(y[k]))
                assert identity(ca) == identity(cb) and ca["integrator"] == cb["integrator"]
            elif k not in skip:
                assert np.array_equal(x[k], y[k]), k


def _files_equal(a: Path, b: Path) -> None:
    """Every HDF5, GSD and checkpoint file of run folder ``a`` equals ``b``'s."""
    names = sorted(p.name for p in a.iterdir() if p.suffix in (".h5", ".gsd", ".npz"))
    assert names == sorted(p.name for p in b.iterdir() if p.suffix in (".h5", ".gsd", ".npz"))
    assert "observables.h5" in names and "checkpoint.npz" in names
    for name in names:
        {".h5": _h5_equal, ".gsd": _gsd_equal, ".npz": _npz_equal}[Path(name).suffix](a / name, b / name)


def _run(args, cwd) -> subprocess.CompletedProcess:
    from conftest import command, subprocess_env
    return subprocess.run(command(*args), cwd=cwd, env=subprocess_env(), capture_output=True,
                          text=True, timeout=300)


def test_extension_equals_one_run_and_resume_takes_other_threads(tmp_path):
    """run to t = 1 (2 threads), extend to 2 (1 thread) == one run to 2: bit for bit."""
    _write(tmp_path / "tiny.yaml", TINY)
    p = _run(["run", "tiny.yaml", "--out", "ext", "--set", "backend.threads=2", "--progress", "none"],
             tmp_path)
    assert p.returncode == 0, p.stderr
    p = _run(["run", "ext", "--set", "integrator.t_end=2", "--set", "backend.threads=1",
              "--progress", "none"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "extending ident" in p.stderr and "t = 1 -> 2" in p.stderr
    p = _run(["run", "tiny.yaml", "--out", "one", "--set", "integrator.t_end=2",
              "--set", "backend.threads=2", "--progress", "none"], tmp_path)
    assert p.returncode == 0, p.stderr
    _files_equal(tmp_path / "ext", tmp_path / "one")
    meta = json.loads((tmp_path / "ext" / "run.json").read_text())
    assert meta["status"] == "completed" and meta["t"] == pytest.approx(2.0)
    assert [s["settings"]["backend.threads"] for s in meta["sessions"]] == [2, 1]
    assert [s["settings"]["integrator.t_end"] for s in meta["sessions"]] == [1.0, 2.0]
    assert meta["config"]["integrator"]["t_end"] == 2.0 and meta["threads"] == 1
    # the same end again: nothing to do; an earlier end: refused; other physics: refused
    p = _run(["run", "ext", "--progress", "none"], tmp_path)
    assert p.returncode == 2 and "already in" in p.stderr and "integrator.t_end=4" in p.stderr
    p = _run(["run", "ext", "--set", "integrator.t_end=1.5", "--progress", "none"], tmp_path)
    assert p.returncode == 2 and "never shortened" in p.stderr
    p = _run(["run", "ext", "--set", "model.zeta=0.3", "--progress", "none"], tmp_path)
    assert p.returncode == 2 and "other physics" in p.stderr and "model.zeta = 0.3" in p.stderr
    p = _run(["run", "ext", "--set", "integrator.t_end=3", "--set", "output.observe_every=0.2",
              "--progress", "none"], tmp_path)
    assert p.returncode == 2 and "output.observe_every = 0.2 (the run recorded 0.1)" in p.stderr


def test_resume_with_other_threads_is_bit_for_bit(tmp_path, monkeypatch, capsys):
    from conftest import sigterm_at_step
    cfg = {**TINY, "integrator": {"dt": 0.01, "t_end": 2.0}}
    path = _write(tmp_path / "tiny.yaml", cfg)
    p = _run(["run", "tiny.yaml", "--out", "whole", "--progress", "none"], tmp_path)
    assert p.returncode == 0, p.stderr
    folder = tmp_path / "cut"  # cut in this process (the session's threads), resumed on 1 thread
    original = sigterm_at_step(monkeypatch, 120)
    assert cli.main(["run", str(path), "--out", str(folder), "--progress", "none"]) == 143
    monkeypatch.setattr(Simulation, "step", original)
    assert json.loads((folder / "run.json").read_text())["status"] == "interrupted"
    p = _run(["run", "cut", "--resume", "--set", "backend.threads=1", "--progress", "none"], tmp_path)
    assert p.returncode == 0, p.stderr
    _files_equal(tmp_path / "whole", folder)


def test_an_old_run_folder_is_read_but_not_resumed(tmp_path):
    cfg = ts.load_config(TINY)
    folder = tmp_path / "old"
    folder.mkdir()
    meta = {"format": "taichi-school-run-1", "name": "ident", "hash": "0123abcd", "status": "interrupted",
            "config": cfg.to_dict(), "t": 0.5, "step": 50, "files": {}}
    (folder / "run.json").write_text(json.dumps(meta))
    p = _run(["run", "old", "--resume", "--progress", "none"], tmp_path)
    assert p.returncode == 2 and "older taichi-school" in p.stderr and "--force" in p.stderr
    assert json.loads((folder / "run.json").read_text()) == meta  # nothing changed


# --------------------------------------------------------------------------- a failed replica

def test_a_failed_replica_is_held_and_the_others_finish(tmp_path, monkeypatch, capsys):
    cfg = {**TINY, "ensemble": {"replicas": 3}, "integrator": {"dt": 0.01, "t_end": 1.0}}
    path = _write(tmp_path / "three.yaml", cfg)
    original = Simulation.step
    hit = {}

    def step(self, n=1, check=None):
        original(self, n, check)
        if self.step_count >= 50 and not hit:  # t = 0.5: replica 1's agent 7 blows up, once
            hit["done"] = True
            self._school.fields.velocities[1, 7] = [np.nan, 0.0, 0.0]

    monkeypatch.setattr(Simulation, "step", step)
    out = tmp_path / "three"
    rc = cli.main(["run", str(path), "--out", str(out), "--progress", "none"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "replica 1 failed: agent 7" in err and "the other 2 go on" in err
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "completed" and list(meta["failed_replicas"]) == ["1"]
    assert "agent 7" in meta["failed_replicas"]["1"] and "not finite" in meta["failed_replicas"]["1"]
    with np.load(out / "checkpoint.npz") as ck:
        assert ck[HELD_KEY].tolist() == [False, True, False]
        assert np.all(np.isfinite(ck["velocities"]))
    with h5py.File(out / "observables.h5", "r") as f:
        t, P, k = f["t"][()], f["P_abs"][()], f["n_clusters"][()]
        late = t > 0.5 - 1e-9  # the state at t = 0.5 is the bad one
        assert np.all(np.isnan(P[late, 1])) and np.all(k[late, 1] == -1)
        assert np.all(np.isfinite(P[~late, 1])) and np.all(np.isfinite(P[:, [0, 2]]))
    # the others are exactly what a batch without the failure computes
    monkeypatch.setattr(Simulation, "step", original)
    clean = ts.Simulation(ts.load_config(cfg))
    clean.step(100)
    with np.load(out / "checkpoint.npz") as ck:
        for r in (0, 2):
            assert np.array_equal(ck["velocities"][r], clean.state()["velocities"][r])


def test_all_replicas_failing_fails_the_run(tmp_path, monkeypatch, capsys):
    cfg = {**TINY, "ensemble": {"replicas": 2}}
    path = _write(tmp_path / "two.yaml", cfg)
    original = Simulation.step

    def step(self, n=1, check=None):
        original(self, n, check)
        if self.step_count >= 30:
            self._school.fields.velocities[0, 3] = [np.inf, 0.0, 0.0]
            self._school.fields.velocities[1, 4] = [np.nan, 0.0, 0.0]

    monkeypatch.setattr(Simulation, "step", step)
    out = tmp_path / "two"
    rc = cli.main(["run", str(path), "--out", str(out), "--progress", "none"])
    err = capsys.readouterr().err
    assert rc == 1 and "replica 0, agent 3" in err and "1 other replica(s) failed with it" in err
    assert json.loads((out / "run.json").read_text())["status"] == "failed"


def test_hold_replicas_keeps_the_others_bit_for_bit():
    cfg = ts.load_config({**TINY, "ensemble": {"replicas": 2}})
    a, b = ts.Simulation(cfg), ts.Simulation(cfg)
    a.hold_replicas([0])
    held = a.state()
    a.step(30)
    b.step(30)
    sa, sb = a.state(), b.state()
    assert np.array_equal(sa["positions"][1], sb["positions"][1])
    assert np.array_equal(sa["positions"][0], held["positions"][0])  # held where it was
    assert sa["held"].tolist() == [True, False]
    with pytest.raises(ValueError, match="replica indices"):
        a.hold_replicas([2])
