"""A run recorded before a per-replica parameter existed still analyses.

The analysis takes its list of control parameters from the config schema
(:data:`taichi_school.analysis.rundata.CONTROL_PARAMETERS`), so a parameter made per
replica later is one an older run folder does not list. Such a folder is made here from a
tiny real run by taking ``zeta`` out of what it recorded (observables.h5's replica table,
run.json's ``replica_parameters`` and, for a run older still, the recorded config), and
``analyze`` must give the same rows with ``zeta`` from the recorded config, or its schema
default where the config lacks it too.
"""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

ZETAS = [0.0, 2.0]
YAML = f"""\
name: old-walk
model: {{N: 40, N_u: 3, lambda: 9.0, zeta: {ZETAS}}}
box: {{L: [10, 10, 10]}}
integrator: {{dt: 0.005, t_end: 0.5}}
initial: {{kind: sphere, radius: 2.0}}
ensemble: {{replicas: 2, seed: 5}}
backend: {{arch: cpu, precision: f64}}
output: {{observe_every: 0.05, trajectory_every: null}}
"""
ANALYZE = ["--window", "0.25", "0.5", "--group-by", "none", "--quiet"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A completed two-replica run folder (zeta 0.0 and 2.0)."""
    import taichi_school as ts
    from taichi_school import run as run_mod
    root = tmp_path_factory.mktemp("old-run")
    path = root / "old-walk.yaml"
    path.write_text(YAML, encoding="utf-8")
    result = run_mod.run(ts.load_config(str(path)), root / "new" / "old-walk", progress="none",
                         log_result=False)
    assert result.status == "completed", result.message
    return root / "new" / "old-walk"


def forget(folder, key: str, *, in_config: bool) -> None:
    """Take the control parameter ``key`` out of what ``folder`` recorded, as a run made
    before it was per replica (and, with ``in_config``, before it existed) would have it."""
    with h5py.File(folder / "observables.h5", "r+") as f:
        for where in (f, f["replicas"]):
            del where[key]
            names = where.attrs["coordinates"]
            names = names.decode() if isinstance(names, bytes) else str(names)
            where.attrs["coordinates"] = " ".join(n for n in names.split() if n != key)
        if in_config:
            config = json.loads(f.attrs["config"])
            del config["model"][key]
            f.attrs["config"] = json.dumps(config)
    meta = json.loads((folder / "run.json").read_text())
    del meta["replica_parameters"][key]
    if in_config:
        del meta["config"]["model"][key]
    (folder / "run.json").write_text(json.dumps(meta))


def analyze_rows(root, out, monkeypatch):
    """The rows of ``taichi-school analyze old-walk`` run in ``root`` (so the runs' names agree)."""
    from taichi_school.cli.app import main
    monkeypatch.chdir(root)
    assert main(["analyze", "old-walk", "--out", str(out), *ANALYZE]) == 0
    return json.loads(out.with_suffix(".json").read_text())["rows"]


@pytest.mark.parametrize("in_config, expected", [(False, ZETAS), (True, [0.5, 0.5])],
                         ids=["recorded-config", "schema-default"])
def test_a_run_without_a_per_replica_parameter_analyses(recorded, tmp_path, monkeypatch, capsys, in_config,
                                                        expected):
    from taichi_school.analysis.rundata import CONTROL_PARAMETERS, load_run
    from taichi_school.config.schema import ModelConfig
    assert "zeta" in {p.key for p in CONTROL_PARAMETERS}
    assert ModelConfig.model_fields["zeta"].default == 0.5
    want = analyze_rows(recorded.parent, tmp_path / "want", monkeypatch)

    old = tmp_path / "old"
    shutil.copytree(recorded, old / "old-walk")
    forget(old / "old-walk", "zeta", in_config=in_config)
    with h5py.File(old / "old-walk" / "observables.h5", "r") as f:
        assert "zeta" not in f["replicas"] and "zeta" not in f
    run = load_run(old / "old-walk")
    assert run.params["zeta"].tolist() == expected and run.params["zeta"].dtype == np.float64
    np.testing.assert_array_equal(run.params["N_u"], [3, 3])

    got = analyze_rows(old, tmp_path / "got", monkeypatch)
    capsys.readouterr()
    assert [r["zeta"] for r in got] == expected
    assert len(got) == len(want) == 2
    for g, w in zip(got, want):
        differs = {k for k in set(g) | set(w) if json.dumps(g.get(k)) != json.dumps(w.get(k))}
        assert differs == ({"zeta"} if expected != ZETAS else set()), differs
