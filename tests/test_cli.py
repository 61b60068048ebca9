"""The `taichi-school` command line: subcommand table, shipped configs and the
errors a user can make (each one line on stderr, exit code 2, no traceback).

None of these tests runs a simulation: run folders are faked with a run.json.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import taichi_school as ts
from taichi_school.cli import app as cli
from taichi_school.config import list_shipped_configs

from conftest import tiny_config

SMALL = tiny_config("clitest", N=30, backend=None)


@pytest.fixture
def cfg_path(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "clitest.yaml"
    path.write_text(yaml.safe_dump(SMALL), encoding="utf-8")
    return path


def fake_run(folder: Path, cfg, status: str = "completed", **extra) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    from taichi_school.runfolder import RUN_FORMAT
    meta = {"format": RUN_FORMAT, "name": cfg.name, "hash": cfg.hash8(), "status": status,
            "config": cfg.to_dict(), "t": 0.5, "sessions": [], **extra}
    (folder / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    return folder


def error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("taichi-school: error: ")
    return lines[0]


# --------------------------------------------------------------------------- the table

def test_command_table_and_register(monkeypatch, capsys):
    assert {"run", "configs"} <= set(cli.COMMANDS)
    monkeypatch.setattr(cli, "COMMANDS", dict(cli.COMMANDS))

    def add(p):
        p.add_argument("--n", type=int, default=1)

    cli.register("echo-n", "print n", add, lambda args: print(f"n={args.n}") or 0)
    cli.register("lazy", "a handler named by a string", None, "taichi_school.cli.app:_lazy_for_tests")
    assert cli.main(["echo-n", "--n", "4"]) == 0
    assert "n=4" in capsys.readouterr().out
    monkeypatch.setattr(cli, "_lazy_for_tests", lambda args: 5, raising=False)
    assert cli.main(["lazy"]) == 5


def test_no_command_prints_help(capsys):
    assert cli.main([]) == 2
    err = capsys.readouterr().err
    assert "run" in err and "configs" in err


def test_python_m_taichi_school(tmp_path):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    p = subprocess.run([sys.executable, "-m", "taichi_school", "--help"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "run" in p.stdout and "configs" in p.stdout
    p = subprocess.run([sys.executable, "-m", "taichi_school", "run", "--help"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "--resume" in p.stdout and "--set" in p.stdout


# --------------------------------------------------------------------------- configs

def test_configs_lists_shipped(capsys):
    assert cli.main(["configs"]) == 0
    out = capsys.readouterr().out
    names = [ln.split()[0] for ln in out.splitlines() if ln.strip()]
    assert names == list_shipped_configs()
    assert "quickstart" in names and any(n.startswith("paper/") for n in names)


def test_configs_prints_one(capsys):
    assert cli.main(["configs", "quickstart"]) == 0
    assert "model:" in capsys.readouterr().out
    assert cli.main(["configs", "no-such-config"]) == 2
    assert "no-such-config" in error_line(capsys)


# --------------------------------------------------------------------------- run: errors

def test_missing_config_file(cfg_path, capsys):
    assert cli.main(["run", "missing.yaml"]) == 2
    line = error_line(capsys)
    assert "missing.yaml" in line and "no such config file" in line


def test_bad_set_key(cfg_path, capsys):
    assert cli.main(["run", str(cfg_path), "--set", "model.foo=1"]) == 2
    line = error_line(capsys)
    assert "model.foo" in line and "unknown key" in line


def test_bad_set_value(cfg_path, capsys):
    assert cli.main(["run", str(cfg_path), "--set", "model.N_u=0"]) == 2
    line = error_line(capsys)
    assert "model.N_u = 0" in line
    assert cli.main(["run", str(cfg_path), "--set", "model.zeta=abc"]) == 2
    assert "model.zeta" in error_line(capsys)


def test_set_without_equals(cfg_path, capsys):
    assert cli.main(["run", str(cfg_path), "--set", "model.zeta"]) == 2
    assert "KEY=VALUE" in error_line(capsys)


def test_existing_completed_run_folder(cfg_path, capsys):
    cfg = ts.load_config(SMALL)
    folder = fake_run(Path("renders") / f"clitest-{cfg.hash8()}", cfg)
    assert cli.main(["run", str(cfg_path)]) == 2
    line = error_line(capsys)
    assert "completed run" in line and str(folder) in line and "--force" in line
    # --set changes the hash, so the same command with an override goes to another folder
    other = ts.load_config(SMALL, {"model.zeta": 1.0})
    assert other.hash8() != cfg.hash8()


def test_unfinished_run_folder(cfg_path, capsys):
    cfg = ts.load_config(SMALL)
    fake_run(Path("out"), cfg, status="interrupted")
    assert cli.main(["run", str(cfg_path), "--out", "out"]) == 2
    line = error_line(capsys)
    assert "unfinished" in line and "--resume" in line and "out" in line


def test_folder_of_another_config(cfg_path, capsys):
    other = ts.load_config(SMALL, {"model.zeta": 1.0})
    fake_run(Path("out"), other, status="interrupted")
    assert cli.main(["run", str(cfg_path), "--out", "out", "--resume"]) == 2
    assert "other physics" in error_line(capsys)


def test_nothing_to_resume(cfg_path, capsys):
    assert cli.main(["run", str(cfg_path), "--out", "new", "--resume"]) == 2
    assert "nothing to resume" in error_line(capsys)
    assert not Path("new").exists()  # a refused run leaves nothing behind


def test_resume_and_force_exclude_each_other(cfg_path, capsys):
    assert cli.main(["run", str(cfg_path), "--resume", "--force"]) == 2
    assert "--resume and --force" in error_line(capsys)


def test_output_files_without_run_json(cfg_path, capsys):
    Path("out").mkdir()
    Path("out/observables.h5").write_text("x")
    assert cli.main(["run", str(cfg_path), "--out", "out"]) == 2
    assert "no run.json" in error_line(capsys)


def test_busy_run_folder(cfg_path, capsys):
    fcntl = pytest.importorskip("fcntl")
    cfg = ts.load_config(SMALL)
    folder = fake_run(Path("busy"), cfg, status="running")
    with open(folder / ".lock", "a+") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert cli.main(["run", str(cfg_path), "--out", "busy", "--resume"]) == 2
        assert "another taichi-school process" in error_line(capsys)


def test_folder_without_run_json_is_not_a_config(cfg_path, capsys):
    Path("empty").mkdir()
    assert cli.main(["run", "empty"]) == 2
    assert "without a run.json" in error_line(capsys)


# --------------------------------------------------------------------------- run: what CONFIG means

def test_no_config_runs_the_shipped_quickstart(cfg_path, capsys):
    cfg = ts.load_config("quickstart")
    folder = fake_run(Path("renders") / f"quickstart-{cfg.hash8()}", cfg)
    assert cli.main(["run"]) == 2  # refused: proves it resolved to the quickstart's folder
    assert str(folder) in error_line(capsys)


def test_shipped_name_is_accepted(cfg_path, capsys):
    name = next(n for n in list_shipped_configs() if n.startswith("paper/"))
    cfg = ts.load_config(name, {"model.N": 50})
    folder = fake_run(Path("renders") / f"{cfg.name}-{cfg.hash8()}", cfg)
    assert cli.main(["run", name, "--set", "model.N=50"]) == 2
    assert str(folder) in error_line(capsys)


def test_run_folder_as_config(cfg_path, capsys):
    cfg = ts.load_config(SMALL)
    fake_run(Path("somewhere"), cfg)
    assert cli.main(["run", "somewhere"]) == 2  # its config, into that folder
    line = error_line(capsys)
    assert "completed run" in line and "somewhere" in line
    assert cli.main(["run", "somewhere", "--resume"]) == 0
    assert "already completed" in capsys.readouterr().err
