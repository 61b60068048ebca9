"""Outputs that tell the truth under faults: ``export`` over runs with a broken one, failed
replicas in the exported table, a replica not finite in a checkpoint, a run failing at its
first step, run names with control characters, config files that are not YAML configs, the
fallback window's message and copies of one run in one analysis.

Tiny schools (N = 40, one thread, t_end = 0.2 or 0.3), in process: one base run, copied
and changed by hand where a case needs a fault.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
pd = pytest.importorskip("pandas")

import taichi_school as ts  # noqa: E402
from taichi_school import run as run_mod  # noqa: E402
from taichi_school.analysis import export as export_mod  # noqa: E402
from taichi_school.cli.app import main  # noqa: E402
from taichi_school.config import yamlfile as config_yaml  # noqa: E402
from taichi_school.errors import ConfigError, RunError  # noqa: E402
from conftest import tiny_config  # noqa: E402

#: Two replicas, records every 0.05 (t = 0 .. 0.2: five), no trajectory.
CFG = tiny_config("reliable", t_end=0.2, replicas=2, seed=7, backend={"threads": 1},
                  output={"trajectory_every": None})
#: The same run extended to t = 0.3.
LONGER = {**CFG, "integrator": {**CFG["integrator"], "t_end": 0.3}}


def run_cfg(cfg: dict, folder: Path):
    return run_mod.run(ts.load_config(cfg), folder, progress="none", log_result=False)


def series(folder: Path) -> dict:
    """Every (records, replicas, ...) dataset of observables.h5."""
    with h5py.File(folder / "observables.h5", "r") as f:
        T = f["t"].shape[0]
        return {k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset) and f[k].ndim >= 2
                and f[k].shape[0] == T}


def folder_digest(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def spoil_checkpoint(folder: Path, replicas) -> None:
    """Put a NaN into the velocity of agent 3 of each of ``replicas`` in checkpoint.npz."""
    path = folder / "checkpoint.npz"
    with np.load(path, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data["velocities"] = data["velocities"].copy()
    for r in replicas:
        data["velocities"][r, 3, 0] = np.nan
    np.savez(path, **data)


@pytest.fixture(scope="module")
def base_run(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("reliable") / "base"
    result = run_cfg(CFG, folder)
    assert result.status == "completed", result.message
    return folder


@pytest.fixture(scope="module")
def held_run(base_run, tmp_path_factory):
    """(clean, held): the base run extended to t = 0.3 as it is, and with replica 1's
    checkpoint state made NaN before the extension."""
    root = tmp_path_factory.mktemp("extended")
    clean, held = root / "clean", root / "held"
    shutil.copytree(base_run, clean)
    shutil.copytree(base_run, held)
    spoil_checkpoint(held, [1])
    assert run_cfg(LONGER, clean).status == "completed"
    try:
        result = run_cfg(LONGER, held)
    except RunError as exc:  # for the test to report
        result = exc
    return clean, held, result


# --------------------------------------------------------------------------- checkpoints

def test_a_replica_not_finite_in_the_checkpoint_is_held_and_the_others_go_on(held_run):
    clean, held, result = held_run
    assert not isinstance(result, RunError), f"the resume was refused: {result}"
    assert result.status == "completed" and result.exit_code == 0, result.message
    meta = json.loads((held / "run.json").read_text())
    reason = meta["failed_replicas"]["1"]
    assert "checkpoint.npz" in reason and "t = 0.2" in reason and "not finite" in reason
    assert "0" not in meta["failed_replicas"]
    assert "replica 1 failed" in result.message
    a, b = series(clean), series(held)
    assert a.keys() == b.keys() and a["P_abs"].shape[0] == 7  # t = 0 .. 0.3
    for key in a:
        assert np.array_equal(a[key][:, 0], b[key][:, 0]), key  # its batch-mate: bit for bit
        assert np.array_equal(a[key][:5, 1], b[key][:5, 1]), key  # the records before the resume
    assert np.all(np.isnan(b["P_abs"][5:, 1]))  # held from the resume on


def test_a_checkpoint_with_no_finite_replica_is_refused_naming_them(base_run, tmp_path):
    folder = tmp_path / "all-nan"
    shutil.copytree(base_run, folder)
    spoil_checkpoint(folder, [0, 1])
    before = folder_digest(folder)
    with pytest.raises(RunError, match=r"no replica with a finite state.*replica 0.*replica 1"):
        run_cfg(LONGER, folder)
    assert folder_digest(folder) == before


def test_a_run_failing_at_its_first_step_keeps_its_t0_record(tmp_path):
    cfg = tiny_config("blowup", t_end=0.2, replicas=1, seed=7, model={"zeta": 1e6},
                      backend={"threads": 1}, output={"trajectory_every": None})
    result = run_cfg(cfg, tmp_path / "blowup")
    assert result.status == "failed" and "good at t = 0" in result.message
    s = series(tmp_path / "blowup")
    with h5py.File(tmp_path / "blowup" / "observables.h5", "r") as f:
        assert list(f["t"][()]) == [0.0] and list(f["step"][()]) == [0]
    assert s["P_abs"].shape == (1, 1) and np.isfinite(s["P_abs"]).all()


# --------------------------------------------------------------------------- export

def test_export_skips_a_broken_run_and_writes_the_others(base_run, tmp_path, capsys):
    root = tmp_path / "five"
    for i in range(5):
        shutil.copytree(base_run, root / f"r{i}")
    (root / "r2" / "observables.h5").write_bytes(b"not an HDF5 file")
    rc = main(["export", str(root)])
    err = capsys.readouterr().err
    assert rc == 1, err
    warnings = [line for line in err.splitlines() if line.startswith("taichi-school: warning")]
    assert len(warnings) == 1 and "r2" in warnings[0] and "skipped" in warnings[0]
    table = pd.read_csv(root / "observables.csv")
    assert list(table.columns) == export_mod.table_columns()
    assert sorted(table["run"].unique()) == ["r0", "r1", "r3", "r4"] and len(table) == 4 * 5 * 2


def test_export_says_which_replicas_failed(tmp_path):
    cfg = tiny_config("half", t_end=0.2, replicas=2, seed=7, model={"zeta": [0.5, 1e6]},
                      backend={"threads": 1}, output={"trajectory_every": None})
    folder = tmp_path / "half"
    result = run_cfg(cfg, folder)
    assert result.status == "completed" and "replica 1 failed" in result.message
    table = export_mod.export_table(folder)
    assert "failed" in table.columns and list(table.columns) == export_mod.table_columns()
    reasons = table.groupby("replica")["failed"].agg(set)
    assert reasons[0] == {""} and len(reasons[1]) == 1
    (reason,) = reasons[1]
    assert "t = 0.005" in reason and "exceeds" in reason
    later = table[(table["replica"] == 1) & (table["t"] > 0)]
    assert later["P_abs"].isna().all() and not table[table["replica"] == 0]["P_abs"].isna().any()
    path, _ = export_mod.export(folder, "csv")
    back = pd.read_csv(path, dtype={"failed": str})
    assert (back["failed"].fillna("") != "").tolist() == (table["failed"] != "").tolist()


# --------------------------------------------------------------------------- names and messages

@pytest.mark.parametrize("name", ["two\nlines", "red\x1b[31mtext", "nul\x00", "c1\x85", "tab\there"])
def test_a_run_name_with_a_control_character_is_refused(name, tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"^.*name = .*control characters"):
        ts.load_config(CFG, {"name": name})
    out = tmp_path / "out"
    assert main(["run", "quickstart", "--set", f"name={name}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "\x1b" not in err and name not in err
    assert err.startswith("taichi-school: error: ") and "name = " in err and not out.exists()


def test_a_file_that_is_not_a_yaml_config_is_named_not_echoed(tmp_path, monkeypatch):
    secret = "s3cr3t-token"
    passwd = tmp_path / "passwd"
    passwd.write_text(f"root:x:0:0:{secret}:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/bin/false\n")
    listed = tmp_path / "list.yaml"
    listed.write_text(f"- {secret}\n- 2\n")
    for path in (passwd, listed):
        with pytest.raises(ConfigError) as info:
            ts.load_config(str(path))
        text = str(info.value)
        assert str(path) in text and "not a YAML config" in text and secret not in text, text
    broken = tmp_path / "broken.yaml"
    broken.write_text(f"a: b: {secret}\n")
    # PyYAML's own parser (no libyaml) quotes the offending line in its message
    monkeypatch.setattr(config_yaml, "_parse_yaml", lambda text: __import__("yaml").safe_load(text))
    with pytest.raises(ConfigError) as info:
        ts.load_config(str(broken))
    assert "not valid YAML" in str(info.value) and "line 1" in str(info.value)
    assert secret not in str(info.value)


def test_the_fallback_window_message_counts_the_record_on_its_end(base_run, tmp_path, capsys,
                                                                 monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["analyze", str(base_run), "--quiet"]) == 2  # t = 0 .. 0.2: [0.1667, 0.2] holds t = 0.2
    err = capsys.readouterr().err
    assert "no record" not in err and "only one record (t = 0.2" in err and "[0.166667, 0.2]" in err


def test_copies_of_one_run_are_flagged_in_the_analysis(base_run, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for i in range(4):
        shutil.copytree(base_run, tmp_path / "copies" / f"c{i}")
    assert main(["analyze", "copies", "--window", "0", "0.2", "--quiet", "--out", "dup"]) == 0
    err = capsys.readouterr().err
    flagged = [line for line in err.splitlines() if "the same samples" in line]
    assert len(flagged) == 1 and "warning" in flagged[0]
    assert all(f"copies/c{i}" in flagged[0] for i in range(4))
    report = json.loads((tmp_path / "dup.json").read_text())
    assert any("the same samples" in n for n in report["notes"])
    assert all(any("the same samples" in n for n in run["notes"]) for run in report["runs"])
    assert main(["analyze", "copies/c0", "--window", "0", "0.2", "--quiet", "--out", "one"]) == 0
    assert "the same samples" not in capsys.readouterr().err
    assert "the same samples" not in (tmp_path / "one.json").read_text()
