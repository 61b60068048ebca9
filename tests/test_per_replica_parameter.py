"""One per-replica control parameter, end to end: zeta.

YAML list -> ``cfg.replica_parameters()`` -> the Taichi replica field -> its effect
on the acceleration of each replica (against ``tests/reference.py``) ->
``observables.h5`` ``replicas/zeta`` -> the grouping column of ``analyze``.

The engine side is generic over ``cfg.replica_parameters()`` (one field per entry,
``engine/state.py`` :func:`replica_fields`); a new per-replica parameter needs its
entry in the config's table of control parameters, its use in a kernel
(``replica.<name>[r]``) and nothing else in the engine. The checks below that the
files and the analysis carry *every* entry of the table keep it that way.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

import reference as ref  # noqa: E402
from conftest import mixed_timers, random_positions, random_velocities  # noqa: E402

ZETAS = [0.0, 0.7, 2.0]
YAML = f"""\
name: zeta-walk
model: {{N: 40, N_u: 3, lambda: 9.0, zeta: {ZETAS}}}
box: {{L: [10, 10, 10]}}
integrator: {{dt: 0.005, t_end: 0.5}}
initial: {{kind: sphere, radius: 2.0}}
ensemble: {{replicas: 3, seed: 4}}
backend: {{arch: cpu, precision: f64}}
output: {{observe_every: 0.05, trajectory_every: 0.25}}
"""


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    import taichi_school as ts
    path = tmp_path_factory.mktemp("zeta") / "zeta-walk.yaml"
    path.write_text(YAML, encoding="utf-8")
    return ts.load_config(str(path))


def test_zeta_from_yaml_to_the_kernel(cfg):
    import taichi as ti

    import taichi_school as ts

    # YAML list -> the config's table of per-replica parameters.
    params = cfg.replica_parameters()
    np.testing.assert_array_equal(params["zeta"], ZETAS)
    assert params["zeta"].dtype.kind == "f" and params["N_u"].dtype.kind == "i"

    # -> one Taichi field per entry of the table, dtype from the array.
    sim = ts.Simulation(cfg)
    replica = sim._school.replica
    assert set(sim.replica_parameters) == set(params)
    for name, values in params.items():
        field = getattr(replica, name + "_" if name == "lambda" else name)
        assert field.shape == (3,)
        assert field.dtype == (ti.i32 if values.dtype.kind == "i" else ti.f64), name
        np.testing.assert_array_equal(field.to_numpy(), values, err_msg=name)
        np.testing.assert_array_equal(sim.replica_parameters[name], values, err_msg=name)

    # -> its effect on the kernel's acceleration, replica by replica. The same state
    # in every replica, so gravity is the only term that tells them apart.
    rng = np.random.default_rng(21)
    L = np.asarray(cfg.box.L, dtype=np.float64)
    pos = random_positions(rng, 40, L)
    vel = random_velocities(rng, 40)
    vel[:, 2] += 0.5  # every agent moves vertically: gravity acts on all of them
    p = [ref.Params(N_u=int(nu), lam=float(la), zeta=float(ze), L=tuple(L))
         for nu, la, ze in zip(params["N_u"], params["lambda"], params["zeta"])]
    lam, timer = mixed_timers(rng, 1, 40, p[:1], cfg.integrator.dt)
    sim.set_state(pos, vel, attraction=lam[0], timer=timer[0])
    terms = sim.acceleration_terms()
    acc = sim.acceleration()
    for r, pr in enumerate(p):
        expected = ref.acceleration_terms(pos, vel, lam[0], pr)
        for k in ref.TERMS:
            np.testing.assert_allclose(terms[k][r], expected[k], rtol=1e-10, atol=1e-10,
                                       err_msg=f"replica {r}, term {k}")
        np.testing.assert_allclose(acc[r], ref.acceleration(pos, vel, lam[0], pr), rtol=1e-10,
                                   atol=1e-10, err_msg=f"replica {r}")
        np.testing.assert_array_equal(terms["gravity"][r][:, :2], 0.0)
        np.testing.assert_allclose(terms["gravity"][r][:, 2], -ZETAS[r] * vel[:, 2], rtol=1e-14)
    for k in ref.TERMS:
        if k != "gravity":
            np.testing.assert_array_equal(terms[k][1], terms[k][0], err_msg=k)
            np.testing.assert_array_equal(terms[k][2], terms[k][0], err_msg=k)

    # ... and on the dynamics: vertical speed decays faster under stronger gravity.
    sim.set_state(pos, vel, attraction=lam[0], timer=timer[0])
    sim.step(20)
    vz = np.abs(sim.state()["velocities"][:, :, 2]).mean(axis=1)
    assert vz[0] > vz[1] > vz[2]


def test_zeta_from_the_run_to_analyze(cfg, tmp_path, monkeypatch, capsys):
    from taichi_school import run as run_mod
    from taichi_school.analysis.table import GROUP_KEYS
    from taichi_school.cli.app import main

    params = cfg.replica_parameters()
    monkeypatch.chdir(tmp_path)
    result = run_mod.run(cfg, "zeta-walk", progress="none", log_result=False)
    assert result.status == "completed", result.message

    # -> observables.h5 replicas/<name>, for every entry of the table.
    with h5py.File(tmp_path / "zeta-walk" / "observables.h5", "r") as f:
        table = {k: f["replicas"][k][()] for k in f["replicas"]}
    assert set(table) == set(params) | {"seed"}
    for name, values in params.items():
        np.testing.assert_array_equal(table[name], values, err_msg=name)
    assert table["zeta"].dtype == np.float64

    # -> analyze: a column of every row, and a grouping key (default and --group-by).
    assert set(GROUP_KEYS) == set(params)
    assert main(["analyze", "zeta-walk", "--window", "0.25", "0.5", "--out", "all", "--quiet"]) == 0
    assert main(["analyze", "zeta-walk", "--window", "0.25", "0.5", "--group-by", "zeta",
                 "--out", "by-zeta", "--quiet"]) == 0
    capsys.readouterr()
    doc = json.loads((tmp_path / "all.json").read_text())
    assert [r["zeta"] for r in doc["rows"]] == ZETAS
    for name, values in params.items():
        assert [r[name] for r in doc["rows"]] == list(values), name
    assert sorted(g["zeta"] for g in doc["groups"]) == ZETAS
    assert all(set(params) <= set(g) for g in doc["groups"])
    groups = json.loads((tmp_path / "by-zeta.json").read_text())["groups"]
    assert [g["zeta"] for g in groups] == ZETAS
    assert all(g["n_samples"] == 1 and "N_u" not in g for g in groups)


def test_replica_fields_follow_the_table():
    """A parameter added to the table becomes a field with no engine edit: int -> i32,
    float -> the real type; a Python keyword gets a trailing underscore."""
    import taichi as ti

    from taichi_school.engine import backend
    from taichi_school.engine.state import ENGINE_REPLICA_FIELDS, replica_fields

    if backend.current() is None:
        backend.init_taichi("cpu", "f64")
    table = {"N_u": np.array([3, 1], dtype=np.int32), "lambda": np.array([9.0, 0.5]),
             "zeta": np.array([0.5, 2.0]), "v_a": np.array([5.0, 4.0]), "k": np.array([2, 7])}
    fields = replica_fields(table, 2, ti.f64)
    assert fields._fields == ("N_u", "lambda_", "zeta", "v_a", "k") + ENGINE_REPLICA_FIELDS
    for name, values in table.items():
        field = getattr(fields, name + "_" if name == "lambda" else name)
        assert field.dtype == (ti.i32 if values.dtype.kind == "i" else ti.f64), name
        np.testing.assert_array_equal(field.to_numpy(), values)
    for bad in ({"exact": np.array([1, 2])}, {"zeta": np.array([1.0])},
                {"name": np.array(["a", "b"])}):
        with pytest.raises((ValueError, TypeError)):
            replica_fields(bad, 2, ti.f64)
