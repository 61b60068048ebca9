"""Issue 9, the API and the commands around runs: ``Simulation.step(n)`` validates ``n``
and checks the state (replica, agent and time of a NaN), the memory of R x N agents is
estimated and refused before Taichi allocates anything, ``analyze`` skips an unreadable
run and still writes the others, ``figure`` warns on runs that did not complete, ``render``
and ``figure`` say what they accept and take ``--threads``.

Each test failed on the code before (``PYTHONPATH=/work/golden``): ``step(1.5)`` did one
step silently, a NaN went unreported, N = 1e9 gave ~30 lines of Taichi warnings and
"Virtual memory allocation failed", one unreadable run aborted the whole table, a run
interrupted at t = 0 was drawn without a word, a bad run.json made ``render`` suggest
``--force``, and pictures took every core.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import taichi_school as ts
from taichi_school.cli import app as cli
from taichi_school.engine import backend
from taichi_school.errors import ConfigError, TaichiSchoolError
from conftest import CFG_A, get_sim, random_state, tiny_config

ROOT = Path(__file__).resolve().parents[1]


def _fresh(h, seed=1):
    pos, vel, lam, timer = random_state(np.random.default_rng(seed), h)
    h.sim.set_state(pos, vel, lam, timer)
    return h.sim


# --------------------------------------------------------------------------- step(n)

@pytest.mark.parametrize("n", [1.5, 2.0, True, False, "3", None, np.float64(2), np.bool_(True), [1]])
def test_step_refuses_what_is_not_a_whole_number(n):
    sim = _fresh(get_sim(CFG_A))
    with pytest.raises(TypeError, match="non-negative integer") as err:
        sim.step(n)
    assert repr(n) in str(err.value)
    assert sim.step_count == 0


def test_step_refuses_negative_counts_and_takes_numpy_integers():
    sim = _fresh(get_sim(CFG_A))
    with pytest.raises(ValueError, match="n = -1 is negative"):
        sim.step(-1)
    sim.step(0)
    assert sim.step_count == 0
    sim.step(np.int64(2))
    sim.step(np.uint8(1))
    assert sim.step_count == 3


def test_step_names_replica_agent_and_time_of_a_blow_up():
    """One agent of replica 1 with a speed of 1e200: |v|^2 overflows and its state turns
    NaN in the first step; the call stops after that chunk and says where."""
    from taichi_school.engine.sanity import NonFiniteStateError, check_state
    h = get_sim(CFG_A)
    pos, vel, lam, timer = random_state(np.random.default_rng(3), h)
    vel[1, 5] = [1e200, 1e200, 1e200]
    sim = h.sim
    sim.set_state(pos, vel, lam, timer)
    with pytest.raises(NonFiniteStateError) as err:
        sim.step(500)
    e = err.value
    assert isinstance(e, FloatingPointError)
    assert sim.step_count <= 64  # stopped after the first chunk, not after 500 steps
    bad = check_state(sim.state(), 1.0, limit=None)
    assert (e.replica, e.agent) == bad[:2] and e.replica == 1
    assert e.time == pytest.approx(sim.time) and e.step == sim.step_count
    msg = str(e)
    assert f"replica 1, agent {e.agent}, t = {sim.time:.6g}" in msg and "not finite" in msg
    assert "last found finite at t = 0" in msg
    # check=False steps on silently, as before (the run loop checks by itself)
    sim.set_state(pos, vel, lam, timer)
    sim.step(3, check=False)
    assert sim.step_count == 3


def test_check_finds_each_kind_of_non_finite_value():
    """The device-side count sees NaN and infinities in positions, velocities, Lambda_i and
    timers, in f64 (this suite's precision); its answer agrees with check_state."""
    from taichi_school.engine.sanity import count_nonfinite
    sim = _fresh(get_sim(CFG_A))
    fields = sim._school.fields
    assert count_nonfinite(fields, "f64") == 0
    for name, index, value in (("velocities", (0, 3, 1), np.nan), ("positions", (1, 7, 2), np.inf),
                               ("attraction", (1, 2), -np.inf), ("timer", (0, 9), np.nan)):
        _fresh(get_sim(CFG_A))
        a = getattr(fields, name).to_numpy()
        a[index] = value
        getattr(fields, name).from_numpy(a)
        assert count_nonfinite(fields, "f64") == 1, name


def test_the_run_checks_with_the_engine_check():
    """One check of the state: the run's sanity module uses the engine's."""
    from taichi_school.engine import sanity as engine_sanity
    from taichi_school.run import sanity as run_sanity
    assert run_sanity.check_state is engine_sanity.check_state
    assert run_sanity.SPEED_LIMIT == engine_sanity.SPEED_LIMIT


# --------------------------------------------------------------------------- memory

def test_field_estimate_is_the_bytes_taichi_allocates():
    from taichi_school.engine.sanity import field_bytes
    sim = get_sim(CFG_A).sim
    school = sim._school
    est = sim.field_bytes
    groups = {"state": school.fields, "backup": school.backup, "candidates": school.candidates,
              "work": school.work, "cells": school.cells}
    for group, fields in groups.items():
        assert est[group] == sum(f.to_numpy().nbytes for f in fields), group
    assert est["replica"] >= sum(f.to_numpy().nbytes for f in school.replica)
    diag = school.diagnostics
    assert est["diagnostics"] == sum(f.to_numpy().nbytes for f in diag)
    assert est["total"] == sum(est[k] for k in ("state", "backup", "candidates", "work", "cells",
                                                "replica"))
    assert field_bytes(1, 10**9, 4000, 20, 3, 64, "f64")["total"] // 10**9 == 684


def _no_taichi(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("Taichi was initialised (fields about to be allocated)")
    monkeypatch.setattr(backend, "init_taichi", refuse)


def test_a_billion_agents_are_refused_before_taichi(monkeypatch):
    from taichi_school.engine.sanity import FieldsTooLargeError
    _no_taichi(monkeypatch)
    cfg = ts.load_config(tiny_config(N=10**9))  # validation accepts it
    t0 = time.perf_counter()
    with pytest.raises(FieldsTooLargeError) as err:
        ts.Simulation(cfg)
    assert time.perf_counter() - t0 < 5
    e = err.value
    assert isinstance(e, ConfigError) and isinstance(e, TaichiSchoolError) and isinstance(e, MemoryError)
    assert "684 GB" in str(e) and "1 x 1000000000 agents" in str(e) and "\n" not in str(e)
    assert e.estimate // 10**9 == 684


def test_the_refusal_names_the_machine_memory(monkeypatch):
    from taichi_school.engine import sanity
    _no_taichi(monkeypatch)
    monkeypatch.setattr(sanity, "machine_memory", lambda: (8 * 10**9, 16 * 10**9))
    with pytest.raises(sanity.FieldsTooLargeError,
                       match=r"need about 13.7 GB .* more than the 8 GB of memory available on "
                             r"this machine \(16 GB physical\); lower model.N or ensemble.replicas"):
        ts.Simulation(ts.load_config(tiny_config(N=10**7, replicas=2)))


def test_taichi_index_limit_is_refused_even_with_memory_to_spare(monkeypatch):
    from taichi_school.engine import sanity
    _no_taichi(monkeypatch)
    monkeypatch.setattr(sanity, "machine_memory", lambda: (10**15, 10**15))
    with pytest.raises(sanity.FieldsTooLargeError, match="int32 index limit"):
        ts.Simulation(ts.load_config(tiny_config(N=4 * 10**7)))


def test_run_command_refuses_a_billion_agents_in_one_line(tmp_path):
    cfg = tmp_path / "big.yaml"
    cfg.write_text(yaml.safe_dump(tiny_config("big")))
    env = dict(os.environ, PYTHONPATH=str(ROOT), TI_LOG_LEVEL="warn")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "taichi_school", "run", str(cfg), "--set",
                           "model.N=1000000000", "--out", str(tmp_path / "big")],
                          capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert time.perf_counter() - t0 < 120
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("taichi-school: error:"), proc.stderr
    assert "684 GB" in lines[0] and "Virtual memory" not in proc.stderr


# --------------------------------------------------------------------------- analyze

def test_analyze_skips_an_unreadable_run_and_writes_the_others(tmp_path, capsys):
    h5py = pytest.importorskip("h5py")  # noqa: F841
    from test_analysis_commands import T_GRID, make_run
    runs = tmp_path / "runs"
    make_run(runs / "a", T_GRID, [(3, 9.0, 0.5)], {})
    bad = make_run(runs / "b", T_GRID, [(3, 9.0, 1.0)], {})
    data = (bad / "observables.h5").read_bytes()
    (bad / "observables.h5").write_bytes(data[: len(data) // 2])
    odd = make_run(runs / "c", T_GRID, [(3, 9.0, 1.5)], {})
    (odd / "run.json").write_text('{"n_replicas": "many"}')
    prefix = tmp_path / "table"
    rc = cli.main(["analyze", str(runs), "--window", "2", "4", "--out", str(prefix), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "taichi-school: error" not in err
    warnings = [line for line in err.splitlines() if "warning:" in line]
    assert len(warnings) == 2
    assert str(runs / "b") in warnings[0] and "observables.h5 cannot be read" in warnings[0]
    assert str(runs / "c") in warnings[1] and "run.json is not a run's record" in warnings[1]
    assert "2 run folders skipped" in err
    doc = json.loads(prefix.with_suffix(".json").read_text())
    assert [r["run"] for r in doc["rows"]] == [str(runs / "a")]
    assert sum("skipped, unreadable" in n for n in doc["notes"]) == 2
    assert prefix.with_suffix(".csv").read_text().count("\n") == 2  # header and one row
    # one run and it is unreadable: an error as before (exit 2), nothing written
    rc = cli.main(["analyze", str(bad), "--window", "2", "4", "--out", str(tmp_path / "t2")])
    assert rc == 2 and "cannot be read" in capsys.readouterr().err
    assert not (tmp_path / "t2.csv").exists()
    # none of several readable: exit 2
    rc = cli.main(["analyze", str(bad), str(odd), "--window", "2", "4", "--out", str(tmp_path / "t3")])
    assert rc == 2 and "none of the 2 run folders could be read" in capsys.readouterr().err


# --------------------------------------------------------------------------- pictures

@pytest.fixture
def checkpoint_run(tmp_path):
    """A run folder as a run interrupted at t = 0 leaves it: run.json and checkpoint.npz only."""
    sim = _fresh(get_sim(CFG_A))
    folder = tmp_path / "stopped"
    folder.mkdir()
    sim.save_state(folder / "checkpoint.npz")
    meta = {"format": "taichi-school-run-1", "name": "stopped", "status": "interrupted",
            "reason": "SIGINT at t = 0", "n_replicas": 2, "n_agents": 64, "dt": 0.005,
            "replica_parameters": {"N_u": [3, 2], "lambda": [9.0, 5.0], "zeta": [0.5, 1.5]},
            "config": {"box": {"L": list(CFG_A["box"]["L"])}, "backend": {"threads": 1}}}
    (folder / "run.json").write_text(json.dumps(meta))
    return folder


def test_figure_warns_on_a_run_that_did_not_complete(checkpoint_run, tmp_path, capsys):
    out = tmp_path / "fig.png"
    rc = cli.main(["figure", "snapshots", str(checkpoint_run), "-o", str(out), "--panel-size",
                   "120x90", "--supersample", "1"])
    captured = capsys.readouterr()
    assert rc == 0 and out.is_file(), captured.err
    assert ("warning: " + str(checkpoint_run) + ": the run did not complete (status interrupted: "
            "SIGINT at t = 0); panel (a) shows the last state it recorded, t = 0") in captured.err


def test_render_and_figure_on_a_bad_run_json_say_what_they_accept(checkpoint_run, tmp_path, capsys):
    (checkpoint_run / "run.json").write_text("{not json")
    rc = cli.main(["render", str(checkpoint_run), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and "--force" not in err and len(err.strip().splitlines()) == 1, err
    assert "run.json cannot be read" in err and "--state FILE" in err
    rc = cli.main(["figure", "snapshots", str(checkpoint_run), "-o", str(tmp_path / "f.png")])
    err = capsys.readouterr().err
    assert rc == 2 and "--force" not in err and "figure snapshots draws run folders" in err, err
    # with --state the state is drawn all the same, and the run.json reported
    rc = cli.main(["render", str(checkpoint_run), "--state", str(checkpoint_run / "checkpoint.npz"),
                   "--out", str(tmp_path / "r"), "--size", "64x48", "--supersample", "1"])
    err = capsys.readouterr().err
    assert rc == 0 and "drawing" in err and "default picture settings" in err, err
    assert len(list((tmp_path / "r").glob("snapshot-*.png"))) == 1


class _Initialised(Exception):
    pass


@pytest.mark.parametrize("argv, threads", [
    (["render", "{run}"], 1),                    # the run's backend.threads
    (["render", "{run}", "--threads", "2"], 2),
    (["figure", "snapshots", "{run}"], 1),
    (["figure", "snapshots", "{run}", "--threads", "3"], 3),
])
def test_render_and_figure_initialise_taichi_with_the_threads(checkpoint_run, monkeypatch, argv,
                                                              threads):
    seen = []

    def init(arch="cpu", precision="f64", threads=None, debug=False):
        seen.append((arch, precision, threads))
        raise _Initialised

    monkeypatch.setattr(backend, "current", lambda: None)
    monkeypatch.setattr(backend, "init_taichi", init)
    with pytest.raises(_Initialised):
        cli.main([a.format(run=checkpoint_run) for a in argv])
    assert seen == [("cpu", "f32", threads)]


def test_threads_option_is_checked(checkpoint_run, capsys):
    for argv in (["render", str(checkpoint_run)], ["figure", "snapshots", str(checkpoint_run)]):
        with pytest.raises(SystemExit) as exc:
            cli.main([*argv, "--threads", "0"])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and "argument --threads: 0 must be >= 1" in err, err


# --------------------------------------------------------------------------- Taichi initialised again

def test_a_simulation_refuses_to_run_after_taichi_was_initialised_again(tmp_path):
    """Another Simulation with other threads initialises Taichi again, which frees the first
    one's fields: using the first must raise a clear error, not touch freed memory (it
    crashed the test process, or gave other numbers, before)."""
    from taichi_school.errors import StaleSimulationError
    cfg = tiny_config()
    first = ts.Simulation(ts.load_config(cfg))
    first.step(2)
    settings = backend.current()
    other_threads = 1 if settings.threads != 1 else 2
    second = ts.Simulation(ts.load_config({**cfg, "backend": {**cfg.get("backend", {}),
                                                             "threads": other_threads}}))
    second.step(2)  # the new one runs
    for use in (lambda: first.step(1), first.state, lambda: first.save_state(tmp_path / "never.npz")):
        with pytest.raises(StaleSimulationError, match="Taichi was initialised again .* make this "
                                                       "Simulation again"):
            use()
    assert not (tmp_path / "never.npz").exists()
    assert isinstance(StaleSimulationError("x"), TaichiSchoolError)
