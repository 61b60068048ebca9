"""`taichi-school run`: run folder, run.json, observables.h5, GSD trajectories,
checkpoints, interruption (SIGINT, SIGTERM, SIGKILL), resume and the sanity check.

The interruption tests run the real command in a subprocess on a tiny school
(N = 40, two replicas, t_end = 4) and compare every file of the resumed run
with an uninterrupted run's, bit for bit (CPU, float64).
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

h5py = pytest.importorskip("h5py")
gsd_hoomd = pytest.importorskip("gsd.hoomd")
import gsd.fl  # noqa: E402

import taichi_school as ts  # noqa: E402
from taichi_school.cli import app as cli  # noqa: E402
from taichi_school import run as run_mod  # noqa: E402
from taichi_school.engine.simulation import Simulation  # noqa: E402
from taichi_school.writers.base import NEVER, After, AtSteps, Or, Periodic, Writer  # noqa: E402
from taichi_school.errors import RunError  # noqa: E402
from taichi_school.run import loop as run_loop  # noqa: E402
from taichi_school.writers.defaults import default_writers  # noqa: E402
from taichi_school.runfolder import trajectory_paths  # noqa: E402
from taichi_school.writers.trajectory_gsd import truncate_gsd  # noqa: E402

from conftest import command, subprocess_env, sigterm_at_step, tiny_config  # noqa: E402

#: Two replicas of 40 agents: ~1 s of stepping after the compile.
TINY = tiny_config("tiny", t_end=4, replicas=2, seed=3, output={"checkpoint_every": 0.2})
#: One replica, a short run, for the in-process tests.
SMALL = tiny_config("small", N=30, replicas=1, seed=5, output={"checkpoint_every": 1e-3})

SERIES = ["t", "step", "P", "P_abs", "M", "M_abs", "R_o", "S", "axes", "Theta_z", "centre_of_mass",
          "n_clusters", "largest_cluster_fraction", "attraction_on_fraction", "mean_neighbour_count"]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("runs")
    (d / "tiny.yaml").write_text(yaml.safe_dump(TINY), encoding="utf-8")
    return d


@pytest.fixture(scope="module")
def reference(workdir) -> Path:
    """An uninterrupted run of TINY (default folder renders/tiny-<hash8>)."""
    p = subprocess.run(command("run", "tiny.yaml"), cwd=workdir, env=subprocess_env(),
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    cfg = ts.load_config(TINY)
    folder = workdir / "renders" / f"tiny-{cfg.hash8()}"
    assert folder.is_dir(), p.stderr
    return folder


def start(workdir: Path, out: str) -> subprocess.Popen:
    return subprocess.Popen(command("run", "tiny.yaml", "--out", out), cwd=workdir,
                            env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def wait_for(predicate, proc, timeout=120.0):
    t0 = time.monotonic()
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"the run ended (rc {proc.returncode}) before the signal: "
                                 f"{proc.communicate()[1]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("timed out waiting for the run")
        time.sleep(0.003)


def h5_records(path: Path) -> int:
    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f["t"].shape[0]) if "t" in f else 0
    except Exception:  # noqa: BLE001 - the writer may be half-way through a record
        return 0


def resume_from_message(stderr: str, workdir: Path) -> subprocess.CompletedProcess:
    """Run the resume command the interrupted run printed."""
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip().startswith("taichi-school run ")]
    assert lines, stderr
    argv = shlex.split(lines[-1])
    assert argv[:2] == ["taichi-school", "run"] and "--resume" in argv
    return subprocess.run(command(*argv[1:]), cwd=workdir, env=subprocess_env(),
                          capture_output=True, text=True, timeout=180)


def assert_same_files(a: Path, b: Path) -> None:
    """observables.h5 datasets, every GSD chunk of every frame and the final
    checkpoint state of two run folders are equal bit for bit."""
    with h5py.File(a / "observables.h5", "r") as fa, h5py.File(b / "observables.h5", "r") as fb:
        def walk(ga, gb, prefix=""):
            assert set(ga) == set(gb), prefix
            for key in ga:
                if isinstance(ga[key], h5py.Dataset):
                    x, y = ga[key][()], gb[key][()]
                    assert x.shape == y.shape, prefix + key
                    assert np.array_equal(x, y), prefix + key
                else:
                    walk(ga[key], gb[key], prefix + key + "/")
        walk(fa, fb)
    names_a = sorted(p.name for p in a.glob("*.gsd"))
    assert names_a == sorted(p.name for p in b.glob("*.gsd")) and names_a
    for name in names_a:
        with gsd.fl.open(str(a / name), "r") as x, gsd.fl.open(str(b / name), "r") as y:
            assert x.nframes == y.nframes, name
            chunks = x.find_matching_chunk_names("")
            assert sorted(chunks) == sorted(y.find_matching_chunk_names(""))
            for frame in range(x.nframes):
                for chunk in chunks:
                    assert x.chunk_exists(frame, chunk) == y.chunk_exists(frame, chunk), (name, frame)
                    if x.chunk_exists(frame, chunk):
                        assert np.array_equal(x.read_chunk(frame, chunk), y.read_chunk(frame, chunk)), \
                            (name, frame, chunk)
    with np.load(a / "checkpoint.npz") as x, np.load(b / "checkpoint.npz") as y:
        for key in ("wrapped_positions", "images", "velocities", "attraction", "timer", "step", "time",
                    "records_observables", "records_trajectory"):
            assert np.array_equal(x[key], y[key]), key


# --------------------------------------------------------------------------- an uninterrupted run

def test_run_json(reference):
    cfg = ts.load_config(TINY)
    meta = json.loads((reference / "run.json").read_text())
    assert meta["status"] == "completed" and meta["reason"] is None
    assert meta["hash"] == cfg.hash8() and meta["name"] == "tiny"
    assert ts.load_config(meta["config"]).hash8() == cfg.hash8()
    assert ts.load_config(yaml.safe_load(meta["config_yaml"])).hash8() == cfg.hash8()
    assert (reference / "config.yaml").read_text() == meta["config_yaml"]
    assert meta["seeds"] == cfg.replica_seeds()
    assert meta["replica_parameters"]["N_u"] == [3, 3]
    for key in ("taichi_school", "taichi", "numpy", "python"):
        assert meta["versions"][key]
    assert meta["arch"] == "cpu" and meta["precision"] == "f64" and "threads" in meta
    assert meta["host"] and meta["started"] and meta["ended"]
    assert meta["wall_time_s"] > 0 and meta["agent_steps_per_s"] > 0
    assert meta["agent_steps"] == 800 * 80
    assert meta["step"] == meta["end_step"] == 800 and meta["t"] == 4.0
    assert meta["records"] == {"observables": 81, "trajectory": 17}
    assert meta["checkpoint"]["step"] == 800
    timing = meta["timing"]
    assert timing["stepping_s"] > 0 and timing["observing_s"] > 0
    assert set(timing["writers_s"]) == {"observables", "trajectory"}
    assert len(meta["sessions"]) == 1 and meta["sessions"][0]["status"] == "completed"
    assert meta["files"]["trajectory"] == ["trajectory-r000.gsd", "trajectory-r001.gsd"]
    assert meta["resume_command"].startswith("taichi-school run ")


def test_observables_h5(reference):
    from taichi_school.observables import OBSERVABLE_METADATA
    with h5py.File(reference / "observables.h5", "r") as f:
        T, R = 81, 2
        assert set(SERIES) <= set(f)
        shapes = {"t": (T,), "step": (T,), "P": (T, R, 3), "M": (T, R, 3), "S": (T, R, 3),
                  "axes": (T, R, 3, 3), "centre_of_mass": (T, R, 3)}
        for key in SERIES:
            assert f[key].shape == shapes.get(key, (T, R)), key
            assert f[key].maxshape[0] is None and f[key].chunks is not None, key
            assert "units" in f[key].attrs and "formula" in f[key].attrs, key
        for key, meta in OBSERVABLE_METADATA.items():
            assert f[key].attrs["units"] == meta["units"]
        step = f["step"][()]
        assert np.array_equal(step, np.arange(T) * 10)
        assert np.array_equal(f["t"][()], step * 0.005)  # t from integer steps, exactly
        assert np.allclose(np.linalg.norm(f["P"][()], axis=-1), f["P_abs"][()])
        assert np.all(f["mean_neighbour_count"][()] > 0)  # also the first record (t = 0)
        assert np.all((f["largest_cluster_fraction"][()] > 0) & (f["largest_cluster_fraction"][()] <= 1))
        run_meta = json.loads(f.attrs["run"])
        assert run_meta["status"] == "completed" and run_meta["hash"] == f.attrs["hash"]
        assert np.array_equal(f["replicas/seed"][()], run_meta["seeds"])
        # the first record is the initial state: the sphere's agents all move along +x at v0
        assert np.allclose(f["P_abs"][0], 1.0) and np.allclose(f["P"][0, :, 0], 1.0)
        # the centre of mass is continuous (no jumps of a box length between records)
        com = f["centre_of_mass"][()]
        assert np.max(np.abs(np.diff(com, axis=0))) < 1.0


def test_gsd_trajectory(reference):
    from taichi_school.engine.initial import initial_state
    L = np.array([10.0, 10.0, 10.0])
    initial = initial_state(ts.load_config(TINY))["positions"]
    frames = []
    for r in range(2):
        with gsd_hoomd.open(str(reference / f"trajectory-r{r:03d}.gsd"), "r") as traj:
            assert len(traj) == 17
            assert [traj[k].configuration.step for k in range(len(traj))] == list(range(0, 801, 50))
            f = traj[-1]
            assert np.allclose(f.configuration.box, [10, 10, 10, 0, 0, 0])
            assert f.particles.N == 40 and f.particles.types == ["fish"]
            pos = f.particles.position
            assert pos.dtype == np.float32 and np.all(pos >= -5) and np.all(pos < 5)
            assert f.log["particles/attraction"].shape == (40,)
            assert f.log["particles/neighbour_count"].shape == (40,)
            # |L_i| of the first frame is that of the initial state: min(N_u, #{j : |r_ij| <= r_e})
            x = initial[r]
            d = x[:, None, :] - x[None, :, :]
            d -= L * np.round(d / L)
            within = (np.linalg.norm(d, axis=-1) <= 1.0).sum(axis=1) - 1
            assert np.array_equal(traj[0].log["particles/neighbour_count"], np.minimum(within, 3))
            assert float(f.log["taichi_school/time"][0]) == 4.0
            frames.append(f)
    with np.load(reference / "checkpoint.npz") as ck:
        unwrapped = ck["positions"]
        for r, f in enumerate(frames):
            got = f.particles.position + f.particles.image * L + L / 2
            assert np.allclose(got, unwrapped[r], atol=1e-4)
            assert np.allclose(f.particles.velocity, ck["velocities"][r], atol=1e-5)
            assert np.array_equal(f.log["particles/attraction"], ck["attraction"][r].astype(np.float32))


def test_completed_run_is_not_overwritten(reference, workdir, capsys, monkeypatch):
    monkeypatch.chdir(workdir)
    assert cli.main(["run", "tiny.yaml"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "completed run" in err and reference.name in err
    assert "--force" in err
    assert cli.main(["run", "tiny.yaml", "--resume"]) == 0  # nothing to do
    assert "already completed" in capsys.readouterr().err


# --------------------------------------------------------------------------- interruption and resume

def test_sigint_then_resume(reference, workdir):
    out = "int"
    proc = start(workdir, out)
    wait_for(lambda: (workdir / out / "checkpoint.npz").exists(), proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    folder = workdir / out
    meta = json.loads((folder / "run.json").read_text())
    assert meta["status"] == "interrupted" and "SIGINT" in meta["reason"]
    assert "taichi-school run int --resume" in err
    with np.load(folder / "checkpoint.npz") as ck:
        step, n_obs, n_traj = int(ck["step"]), int(ck["records_observables"]), int(ck["records_trajectory"])
    assert 0 < step < 800 and meta["step"] == step
    assert n_obs == step // 10 + 1 and n_traj == step // 50 + 1
    assert h5_records(folder / "observables.h5") == n_obs

    # Records written after the checkpoint (as by a run killed later) must be dropped on resume.
    with h5py.File(folder / "observables.h5", "r+") as f:
        for key in SERIES:
            f[key].resize(n_obs + 3, axis=0)
            f[key][n_obs:] = 7
    for name in ("trajectory-r000.gsd", "trajectory-r001.gsd"):
        with gsd_hoomd.open(str(folder / name), "r+") as traj:
            junk = traj[0]
            junk.configuration.step = 10 ** 6
            junk.particles.position = junk.particles.position * 0.5
            traj.append(junk)
            traj.append(junk)

    p = resume_from_message(err, workdir)
    assert p.returncode == 0, p.stderr
    meta = json.loads((folder / "run.json").read_text())
    assert meta["status"] == "completed"
    assert [s["status"] for s in meta["sessions"]] == ["interrupted", "completed"]
    assert meta["sessions"][1]["resumed"] and meta["sessions"][1]["start_step"] == step
    assert_same_files(reference, folder)


def test_sigkill_then_resume(reference, workdir):
    out = "kill"
    folder = workdir / out
    proc = start(workdir, out)
    wait_for(lambda: (folder / "checkpoint.npz").exists(), proc)
    with np.load(folder / "checkpoint.npz") as ck:
        n0 = int(ck["records_observables"])
    wait_for(lambda: h5_records(folder / "observables.h5") >= n0 + 5, proc)
    proc.kill()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    meta = json.loads((folder / "run.json").read_text())
    assert meta["status"] == "running"  # it never knew
    with np.load(folder / "checkpoint.npz") as ck:
        n_obs = int(ck["records_observables"])
    assert h5_records(folder / "observables.h5") >= n_obs

    # A plain rerun refuses and points at --resume.
    p = subprocess.run(command("run", "tiny.yaml", "--out", out), cwd=workdir, env=subprocess_env(),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--resume" in p.stderr and "Traceback" not in p.stderr

    p = subprocess.run(command("run", "tiny.yaml", "--out", out, "--resume"), cwd=workdir,
                       env=subprocess_env(), capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    meta = json.loads((folder / "run.json").read_text())
    assert meta["status"] == "completed"
    assert [s["status"] for s in meta["sessions"]] == ["killed", "completed"]
    assert_same_files(reference, folder)


# --------------------------------------------------------------------------- in-process runs

@pytest.fixture
def small_yaml(tmp_path) -> Path:
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(SMALL), encoding="utf-8")
    return path


def test_nan_stops_the_run_and_keeps_the_last_good_checkpoint(small_yaml, tmp_path, monkeypatch, capsys):
    original = Simulation.step

    def step(self, n=1):
        original(self, n)
        if self.step_count >= 100:  # t = 0.5: agent 7 of replica 0 blows up
            self._school.fields.velocities[0, 7] = [np.nan, 0.0, 0.0]

    monkeypatch.setattr(Simulation, "step", step)
    out = tmp_path / "nan"
    rc = cli.main(["run", str(small_yaml), "--out", str(out), "--progress", "none"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "replica 0, agent 7, t = 0.5" in err and "not finite" in err
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "failed" and "agent 7" in meta["reason"]
    with np.load(out / "checkpoint.npz") as ck:
        assert int(ck["step"]) < 100 and np.all(np.isfinite(ck["velocities"]))
        assert meta["checkpoint"]["step"] == int(ck["step"])
    with h5py.File(out / "observables.h5", "r") as f:
        assert f["step"][-1] < 100 and np.all(np.isfinite(f["P"][()]))
    assert (out / "trajectory.gsd").exists()  # one replica: trajectory.gsd


def test_too_fast_initial_state_fails_at_once(small_yaml, tmp_path, capsys):
    rng = np.random.default_rng(0)
    pos = 5.0 + rng.normal(size=(30, 3))
    vel = np.tile([1.0, 0.0, 0.0], (30, 1))
    vel[12] = [0.0, 150.0, 0.0]  # 150 v0
    state = tmp_path / "state.npz"
    np.savez(state, positions=pos, velocities=vel)
    out = tmp_path / "fast"
    rc = cli.main(["run", str(small_yaml), "--out", str(out), "--progress", "none",
                   "--set", "initial.kind=file", "--set", f"initial.path={state}"])
    err = capsys.readouterr().err
    assert rc == 1 and "replica 0, agent 12, t = 0" in err and "speed 150" in err
    assert json.loads((out / "run.json").read_text())["status"] == "failed"
    assert not (out / "checkpoint.npz").exists()


def test_sigterm_in_process_and_second_signal(small_yaml, tmp_path, monkeypatch, capsys):
    original = Simulation.step
    sent = []

    def step(self, n=1):
        original(self, n)
        if self.step_count >= 50 and len(sent) < self.signals:
            for _ in range(self.signals):
                sent.append(1)
                os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(Simulation, "step", step)
    monkeypatch.setattr(Simulation, "signals", 1, raising=False)
    out = tmp_path / "term"
    rc = cli.main(["run", str(small_yaml), "--out", str(out), "--progress", "none"])
    err = capsys.readouterr().err
    assert rc == 143, err
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "interrupted" and "SIGTERM" in meta["reason"]
    assert meta["checkpoint"]["step"] == meta["step"] >= 50
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL or callable(signal.getsignal(signal.SIGTERM))

    # A second signal stops at once: no new checkpoint, status interrupted.
    sent.clear()
    monkeypatch.setattr(Simulation, "signals", 2, raising=False)
    out2 = tmp_path / "term2"
    rc = cli.main(["run", str(small_yaml), "--out", str(out2), "--progress", "none"])
    err = capsys.readouterr().err
    assert rc == 143, err
    meta = json.loads((out2 / "run.json").read_text())
    assert meta["status"] == "interrupted" and "second SIGTERM" in meta["reason"]
    assert meta["checkpoint"] is None or meta["checkpoint"]["step"] < 50
    # ... and it resumes from wherever its last checkpoint was, to the end
    monkeypatch.setattr(Simulation, "step", original)
    rc = cli.main(["run", str(out2), "--resume", "--progress", "none"])
    assert rc == 0, capsys.readouterr().err
    meta = json.loads((out2 / "run.json").read_text())
    assert meta["status"] == "completed" and meta["records"] == {"observables": 21, "trajectory": 5}
    with h5py.File(out2 / "observables.h5", "r") as f:
        assert np.array_equal(f["step"][()], np.arange(21) * 10)


# --------------------------------------------------------------------------- pieces

def test_periodic_trigger():
    trig = Periodic(10, phase=3)
    assert [s for s in range(40) if trig(s)] == [3, 13, 23, 33]
    assert trig.next_after(0) == 3 and trig.next_after(3) == 13 and trig.next_after(12) == 13
    with pytest.raises(ValueError):
        Periodic(0)


def test_trigger_composition_and_anchoring():
    at = AtSteps([12, 3, 3, 40])
    assert at.steps == (3, 12, 40) and [s for s in range(50) if at(s)] == [3, 12, 40]
    assert at.next_after(0) == 3 and at.next_after(3) == 12 and at.next_after(40) == NEVER
    late = After(25, Periodic(10))
    assert [s for s in range(60) if late(s)] == [30, 40, 50]
    assert late.next_after(0) == 30 and late.next_after(30) == 40
    both = Or(Periodic(10, 5), at)
    assert [s for s in range(50) if both(s)] == [3, 5, 12, 15, 25, 35, 40, 45]
    assert Or().next_after(0) == NEVER and not Or()(0)
    # next_after agrees with __call__ for every composition
    for trig in (Periodic(10), Periodic(7, 4), at, late, both, Periodic(6) | at, Or(),
                 After(4, Or(AtSteps([1, 9]), Periodic(5, 2)))):
        step, got = -1, []
        while (step := trig.next_after(step)) < 60:
            got.append(step)
        assert got == [s for s in range(60) if trig(s)], trig
    # a run starting at step 7: phase-0 Periodics move there, everything else stays
    assert Periodic(10).anchored(7) == Periodic(10, 7)
    assert Periodic(10, 3).anchored(7) == Periodic(10, 3)
    assert at.anchored(7) is at
    assert Or(Periodic(10), at).anchored(7) == Or(Periodic(10, 7), at)
    assert After(25, Periodic(10)).anchored(7) == After(25, Periodic(10, 7))


def test_truncate_gsd(tmp_path):
    path = tmp_path / "t.gsd"
    with gsd_hoomd.open(str(path), "w") as traj:
        for k in range(5):
            f = gsd_hoomd.Frame()
            f.configuration.step = k
            f.particles.N = 3
            f.particles.position = np.full((3, 3), k, dtype=np.float32)
            f.log["particles/x"] = np.arange(3, dtype=np.float32) + k
            traj.append(f)
    assert truncate_gsd(path, 7) == 5  # fewer frames than asked: untouched
    assert truncate_gsd(path, 3) == 5
    with gsd_hoomd.open(str(path), "r") as traj:
        assert len(traj) == 3
        assert [f.configuration.step for f in traj] == [0, 1, 2]
        assert np.all(traj[2].particles.position == 2)
        assert np.array_equal(traj[2].log["particles/x"], [2, 3, 4])


def test_check_state():
    st = {"velocities": np.ones((2, 4, 3)), "wrapped_positions": np.ones((2, 4, 3)),
          "attraction": np.zeros((2, 4)), "timer": np.zeros((2, 4))}
    assert run_mod.check_state(st, 1.0) is None
    st["velocities"][1, 2] = [0, 0, 101]
    assert run_mod.check_state(st, 1.0)[:2] == (1, 2)
    st["wrapped_positions"][0, 3, 1] = np.inf
    r, i, what = run_mod.check_state(st, 1.0)
    assert (r, i) == (0, 3) and "position" in what


def test_default_run_folder():
    cfg = ts.load_config(TINY)
    assert run_mod.default_run_folder(cfg) == Path("renders") / f"tiny-{cfg.hash8()}"
    assert trajectory_paths("x", 1) == [Path("x/trajectory.gsd")]
    assert trajectory_paths("x", 2)[1] == Path("x/trajectory-r001.gsd")


def test_force_removes_only_run_files(tmp_path):
    folder = tmp_path / "f"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    (folder / "observables.h5").write_text("old")
    cfg = ts.load_config(SMALL)
    with pytest.raises(RunError, match="no run.json"):
        run_mod.run(cfg, folder)
    # --force too: without a run.json nothing says which files a run wrote (issue 9)
    job = run_loop._Run(cfg, folder, resume=False, force=True,
                       writers=default_writers(cfg, folder), progress="none",
                       resume_command=None, command=None)
    with pytest.raises(RunError, match="no run.json"):
        job.prepare()
    job.lock.release()
    assert (folder / "notes.txt").exists() and (folder / "observables.h5").read_text() == "old"
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt", "observables.h5"]
    shutil.rmtree(folder)


# --------------------------------------------------------------------------- a writer of one's own

class Counter(Writer):
    """A writer the run loop has never heard of: one line per record in counter.txt
    (at steps 0, 7, 14, ... from the start, plus 3 and 101), and an accumulator (the
    sum of the recorded steps) that must survive an interruption."""
    name = "counter"

    def __init__(self, folder):
        super().__init__(Or(Periodic(7), AtSteps([3, 101])))
        self.path = Path(folder) / "counter.txt"
        self.total = 0
        self.restored = None

    def restore_state(self, state):
        self.restored = {k: int(v) for k, v in state.items()}
        self.total = self.restored["total"]

    def checkpoint_state(self):
        return {"total": np.array(self.total, dtype=np.int64)}

    def open(self, ctx, resume_count):
        if resume_count is None:
            self.path.write_text("")
            self.count = 0
            return
        lines = self.path.read_text().splitlines()
        if len(lines) < resume_count:
            raise RunError(f"{self.path} holds {len(lines)} records, the checkpoint counts {resume_count}")
        self.path.write_text("".join(f"{line}\n" for line in lines[:resume_count]))
        self.count = resume_count

    def write(self, snap):
        with open(self.path, "a") as handle:
            handle.write(f"{snap.step}\n")
        self.total += snap.step
        self.count += 1

    def output_paths(self):
        return [self.path]

    def session_timing(self):
        return {"counting_s": 0.5}

    def summary(self):
        return [f"counter: {self.count} records"]


def test_a_writer_of_ones_own_is_run_checkpointed_and_resumed(tmp_path, monkeypatch):
    cfg = ts.load_config(SMALL)
    folder = tmp_path / "own"
    want = sorted(set(range(0, 201, 7)) | {3, 101})
    original = sigterm_at_step(monkeypatch, 50)
    first = Counter(folder)
    result = run_mod.run(cfg, folder, writers=default_writers(cfg, folder) + [first],
                         progress="none", log_result=False)
    assert result.status == "interrupted" and result.exit_code == 143, result.message
    with np.load(folder / "checkpoint.npz") as ck:
        n, total, step_ck = int(ck["records_counter"]), int(ck["state_counter__total"]), int(ck["step"])
    done = [s for s in want if s <= step_ck]
    assert n == len(done) == first.count and total == sum(done)
    assert (folder / "counter.txt").read_text().split() == [str(s) for s in done]
    with open(folder / "counter.txt", "a") as handle:  # as if killed after the checkpoint
        handle.write("999\n")

    monkeypatch.setattr(Simulation, "step", original)
    second = Counter(folder)
    result = run_mod.run(cfg, folder, resume=True, writers=default_writers(cfg, folder) + [second],
                         progress="none", log_result=False)
    assert result.status == "completed", result.message
    assert second.restored == {"total": sum(done)}
    assert (folder / "counter.txt").read_text().split() == [str(s) for s in want]
    assert second.count == len(want) and second.total == sum(want)
    assert "counter: %d records" % len(want) in result.message
    meta = json.loads((folder / "run.json").read_text())
    assert meta["records"]["counter"] == len(want) and meta["files"]["counter"] == ["counter.txt"]
    assert meta["timing"]["counting_s"] == 1.0 and "counter" in meta["timing"]["writers_s"]
    assert meta["records"]["observables"] == 21  # the default writers are untouched by it
    # --force removes its file with the run's
    job = run_loop._Run(cfg, folder, resume=False, force=True,
                        writers=default_writers(cfg, folder) + [Counter(folder)], progress="none",
                        resume_command=None, command=None)
    assert job.prepare() is None
    job.lock.release()
    assert not (folder / "counter.txt").exists()


def test_the_run_package_knows_writers_only_through_base_and_defaults():
    import ast
    for path in Path(run_loop.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and "writers" in node.module:
                assert node.module.rsplit(".", 1)[-1] in ("base", "defaults"), (path.name, node.module)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id != "hasattr", path.name
