"""Signals at any moment, from the first instruction (issue 9).

SIGINT and SIGTERM are sent from outside to a ``python -m taichi_school run``
subprocess 0.2, 1 and 3 s after its start (the imports, Taichi's import and compile,
the first steps) and in the middle of the run. Each one stops the run cleanly: either
before the run took its folder (nothing written, no folder, exit 130 / 143) or with a
folder that ``run FOLDER --resume`` continues to the files of an uninterrupted run
(observables.h5 datasets, every chunk of every GSD frame, the final state), t = 0
record included. In-process tests place signals exactly: before the folder, during
the build of the simulation (once and twice), while the files are being opened.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

h5py = pytest.importorskip("h5py")
gsd_fl = pytest.importorskip("gsd.fl")

from taichi_school.cli import app as cli  # noqa: E402
from taichi_school.cli import run as cli_run  # noqa: E402
from taichi_school.engine.simulation import Simulation  # noqa: E402
from taichi_school.run import loop as run_loop  # noqa: E402

from conftest import command, subprocess_env, tiny_config  # noqa: E402

#: Two replicas of 40 agents, 800 steps: ~2-3 s of stepping after a compile of a few s.
EARLY = tiny_config("early", t_end=4, replicas=2, seed=3, output={"checkpoint_every": 0.2})
N_OBS, N_TRAJ = 81, 17  # records of an uninterrupted run (t = 0, 0.05, ..., 4; 0, 0.25, ..., 4)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("early")
    (d / "early.yaml").write_text(yaml.safe_dump(EARLY), encoding="utf-8")
    return d


@pytest.fixture(scope="module")
def reference(workdir) -> Path:
    """An uninterrupted run of EARLY."""
    p = subprocess.run(command("run", "early.yaml", "--out", "reference", "--progress", "none"),
                       cwd=workdir, env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return workdir / "reference"


def assert_same_files(a: Path, b: Path) -> None:
    """observables.h5 datasets, every chunk of every GSD frame and the final state of two
    run folders are equal (arrays, not file bytes: run.json and its attributes carry times)."""
    with h5py.File(a / "observables.h5", "r") as fa, h5py.File(b / "observables.h5", "r") as fb:
        assert sorted(fa) == sorted(fb)
        for key in fa:
            if isinstance(fa[key], h5py.Dataset):
                x, y = fa[key][()], fb[key][()]
                assert x.shape == y.shape and np.array_equal(x, y), key
        assert fb["t"].shape[0] == N_OBS and fb["t"][0] == 0.0
    names = sorted(p.name for p in a.glob("*.gsd"))
    assert names and names == sorted(p.name for p in b.glob("*.gsd"))
    for name in names:
        with gsd_fl.open(str(a / name), "r") as x, gsd_fl.open(str(b / name), "r") as y:
            assert x.nframes == y.nframes == N_TRAJ, name
            chunks = sorted(x.find_matching_chunk_names(""))
            assert chunks == sorted(y.find_matching_chunk_names(""))
            for frame in range(x.nframes):
                for chunk in chunks:
                    assert x.chunk_exists(frame, chunk) == y.chunk_exists(frame, chunk), (name, frame)
                    if x.chunk_exists(frame, chunk):
                        assert np.array_equal(x.read_chunk(frame, chunk), y.read_chunk(frame, chunk)), \
                            (name, frame, chunk)
    with np.load(a / "checkpoint.npz") as x, np.load(b / "checkpoint.npz") as y:
        for key in ("wrapped_positions", "images", "velocities", "attraction", "timer", "step", "time"):
            assert np.array_equal(x[key], y[key]), key


def run_json(folder: Path) -> dict:
    return json.loads((folder / "run.json").read_text(encoding="utf-8"))


def catches_sigterm(pid: int) -> bool:
    """Whether the process has its own SIGTERM handler yet (Linux /proc; else assume so)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return True
    mask = next((int(line.split()[1], 16) for line in text.splitlines() if line.startswith("SigCgt:")),
                None)
    return mask is None or bool(mask >> (signal.SIGTERM - 1) & 1)


# --------------------------------------------------------------------------- from outside

@pytest.mark.parametrize("when", [0.2, 1.0, 3.0, "mid-run"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_at_any_moment_stops_cleanly_and_resumes(reference, workdir, sig, when):
    name = signal.Signals(sig).name
    out = f"{name}-{when}"
    folder = workdir / out
    t0 = time.monotonic()
    proc = subprocess.Popen(command("run", "early.yaml", "--out", out, "--progress", "log"), cwd=workdir,
                            env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        if when == "mid-run":
            while not (folder / "checkpoint.npz").exists():  # a wall-clock checkpoint: mid-run
                assert proc.poll() is None, proc.communicate()[1]
                assert time.monotonic() - t0 < 120
                time.sleep(0.005)
        else:
            time.sleep(max(0.0, t0 + when - time.monotonic()))
        # The interpreter's own start (tens of ms, more on a loaded machine) is before any
        # handler can be: give it up to 1 s.
        while proc.poll() is None and not catches_sigterm(proc.pid) and time.monotonic() - t0 < 1.0:
            time.sleep(0.002)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "Traceback" not in err, err
    if not folder.exists():  # before the run took its folder: nothing written, nothing left
        assert proc.returncode == 128 + sig, err
        assert f"interrupted by {name} while starting, before anything was written" in err
        return
    assert (folder / "run.json").exists(), f"a folder --resume refuses: {sorted(os.listdir(folder))}"
    meta = run_json(folder)
    if meta["status"] == "completed":  # the run was already done (a very fast machine)
        assert_same_files(reference, folder)
        return
    assert proc.returncode == 128 + sig, err
    assert meta["status"] == "interrupted" and name in meta["reason"], meta.get("reason")
    assert (folder / "checkpoint.npz").exists() and meta["checkpoint"]["step"] >= 1
    with h5py.File(folder / "observables.h5", "r") as f:
        assert f["t"][0] == 0.0  # the t = 0 record is there, whenever the signal came
    assert f"taichi-school run {out} --resume" in err
    p = subprocess.run(command("run", out, "--resume", "--progress", "none"), cwd=workdir,
                       env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    meta = run_json(folder)
    assert meta["status"] == "completed"
    assert [s["status"] for s in meta["sessions"]] == ["interrupted", "completed"]
    assert_same_files(reference, folder)


# --------------------------------------------------------------------------- placed exactly

@pytest.fixture
def early_yaml(workdir) -> str:
    return str(workdir / "early.yaml")


def test_before_the_folder_nothing_is_written(early_yaml, tmp_path, monkeypatch, capsys):
    original = cli_run.load_run_config

    def load(source, overrides):
        os.kill(os.getpid(), signal.SIGTERM)
        return original(source, overrides)

    monkeypatch.setattr(cli_run, "load_run_config", load)
    before = signal.getsignal(signal.SIGTERM)
    out = tmp_path / "never"
    assert cli.main(["run", early_yaml, "--out", str(out), "--progress", "none"]) == 143
    err = capsys.readouterr().err
    assert "interrupted by SIGTERM while starting, before anything was written" in err
    assert not out.exists()
    assert signal.getsignal(signal.SIGTERM) is before  # handed back


def test_other_commands_get_pythons_own_handlers(monkeypatch, capsys):
    seen = {}

    def handler(args):
        seen["int"] = signal.getsignal(signal.SIGINT)
        seen["term"] = signal.getsignal(signal.SIGTERM)
        return 0

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(cli.COMMANDS["configs"], "handler", handler)
    assert cli.main(["configs"]) == 0
    assert (seen["int"], seen["term"]) == before


def test_the_handlers_come_before_the_slow_imports(workdir):
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "taichi_school", "configs"],
                       cwd=workdir, env=subprocess_env(), capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    order = [line.split("|")[-1].strip() for line in p.stderr.splitlines() if "|" in line]
    first = order.index("taichi_school.run.signals")
    for slow in ("numpy", "pydantic", "yaml", "taichi_school.config", "taichi_school.cli.app"):
        if slow in order:
            assert order.index(slow) > first, slow


def signal_in_build(monkeypatch, sig, times: int):
    """``times`` signals to this process as a Simulation is being built (once)."""
    original = Simulation.__init__
    sent = []

    def init(self, *args, **kwargs):
        if not sent:
            sent.append(1)
            for _ in range(times):
                os.kill(os.getpid(), sig)
        original(self, *args, **kwargs)

    monkeypatch.setattr(Simulation, "__init__", init)


def test_a_signal_during_the_build_keeps_the_first_record(reference, early_yaml, tmp_path, monkeypatch,
                                                           capsys):
    out = tmp_path / "build"
    signal_in_build(monkeypatch, signal.SIGINT, 1)
    assert cli.main(["run", early_yaml, "--out", str(out), "--progress", "none"]) == 130
    err = capsys.readouterr().err
    assert "SIGINT received during the start-up" in err and f"run {out} --resume" in err
    meta = run_json(out)
    assert meta["status"] == "interrupted" and "SIGINT during the start-up" in meta["reason"]
    with np.load(out / "checkpoint.npz") as ck:  # after the one step that gives the t = 0 record
        assert int(ck["step"]) == 1 and int(ck["records_observables"]) == 1
        assert int(ck["records_trajectory"]) == 1
    with h5py.File(out / "observables.h5", "r") as f:
        assert list(f["t"][()]) == [0.0]

    # A second signal during the resume's start-up stops it at once and leaves the folder as it was.
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.name != ".lock"}
    signal_in_build(monkeypatch, signal.SIGTERM, 2)
    assert cli.main(["run", str(out), "--resume", "--progress", "none"]) == 143
    err = capsys.readouterr().err
    assert "second SIGTERM during the start-up: stopped at once" in err and "--resume" in err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != ".lock"} == before

    monkeypatch.undo()
    assert cli.main(["run", str(out), "--resume", "--progress", "none"]) == 0, capsys.readouterr().err
    assert run_json(out)["status"] == "completed"
    assert_same_files(reference, out)


def test_a_second_signal_during_the_build_leaves_no_folder(early_yaml, tmp_path, monkeypatch, capsys):
    out = tmp_path / "twice"
    signal_in_build(monkeypatch, signal.SIGTERM, 2)
    assert cli.main(["run", early_yaml, "--out", str(out), "--progress", "none"]) == 143
    err = capsys.readouterr().err
    assert "second SIGTERM during the start-up: stopped at once, nothing was written" in err
    assert "Traceback" not in err
    assert not out.exists()


def test_two_signals_while_the_files_open(reference, early_yaml, tmp_path, monkeypatch, capsys):
    original = run_loop.write_config_yaml

    def write_config_yaml(folder, cfg):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        return original(folder, cfg)

    monkeypatch.setattr(run_loop, "write_config_yaml", write_config_yaml)
    out = tmp_path / "opening"
    assert cli.main(["run", early_yaml, "--out", str(out), "--progress", "none"]) == 130
    err = capsys.readouterr().err
    assert "stopping once the files are open" in err
    meta = run_json(out)
    assert meta["status"] == "interrupted" and "second SIGINT" in meta["reason"]
    assert meta["checkpoint"] is None and meta["step"] == 0

    monkeypatch.undo()
    assert cli.main(["run", str(out), "--resume", "--progress", "none"]) == 0, capsys.readouterr().err
    assert_same_files(reference, out)
