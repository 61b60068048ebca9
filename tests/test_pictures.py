"""Pictures of runs: the movie writer of `taichi-school run` (movie.mp4, latest.png,
snapshots, resume parts), `taichi-school render` and `taichi-school figure snapshots`.

Short real runs (N = 40, t_end = 1, small pictures) on the CPU in float64, the
suite's Taichi settings. The rasteriser itself is tested in test_render.py.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import signal

import numpy as np
import pytest

imageio = pytest.importorskip("imageio.v2")
h5py = pytest.importorskip("h5py")
pytest.importorskip("gsd.hoomd")

import taichi_school as ts  # noqa: E402
from taichi_school.cli import app as cli  # noqa: E402
from taichi_school import run as run_mod  # noqa: E402
from taichi_school.engine.simulation import Simulation  # noqa: E402
from taichi_school.writers.defaults import default_writers  # noqa: E402
from taichi_school.render.camera import SteadyCamera  # noqa: E402
from taichi_school.render.camera import parse_camera  # noqa: E402
from taichi_school.render.camera import parse_size  # noqa: E402
from taichi_school.writers.movie import picture_names  # noqa: E402

SIZE = [160, 90]  # movie frames padded to 160x96

BASE = {
    "model": {"N": 40},
    "box": {"L": [10, 10, 10]},
    "integrator": {"dt": 0.005, "t_end": 1},
    "initial": {"kind": "sphere", "radius": 2.0},
    "backend": {"arch": "cpu", "precision": "f64"},
    "output": {"observe_every": 0.05, "trajectory_every": 0.25, "checkpoint_every": 1000},
}


def config(name, render=None, replicas=1, **extra):
    d = json.loads(json.dumps(BASE))
    d["name"] = name
    d["ensemble"] = {"replicas": replicas, "seed": 7}
    if render is not None:
        d["render"] = render
    d.update(extra)
    return ts.load_config(d)


def movie_frames(path):
    reader = imageio.get_reader(str(path))
    try:
        frames = [f for f in reader]
    finally:
        reader.close()
    return frames


def quiet_run(cfg, out, **kw):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        result = run_mod.run(cfg, out, progress="none", **kw)
    return result, err.getvalue()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(a) two replicas drawn into movie-r000/-r001 with a snapshot at t = 0.5;
    (b) one replica, stopped by SIGTERM and resumed; (c) the same physics as (b)
    without pictures."""
    d = tmp_path_factory.mktemp("pictures")
    both = config("both", {"every": 0.1, "size": SIZE, "fps": 10, "snapshot_times": [0.5],
                           "replicas": "all"}, replicas=2)
    res, _ = quiet_run(both, d / "both")
    assert res.status == "completed", res.message

    one = config("one", {"every": 0.1, "size": SIZE, "fps": 10})
    original = Simulation.step
    sent = []

    def step(self, n=1):
        original(self, n)
        if self.step_count >= 50 and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Simulation, "step", step)
        res, _ = quiet_run(one, d / "one")
    assert res.status == "interrupted" and res.exit_code == 143, res.message
    res, resumed_log = quiet_run(one, d / "one", resume=True)
    assert res.status == "completed", res.message

    plain = config("plain")
    res, _ = quiet_run(plain, d / "plain")
    assert res.status == "completed", res.message
    return {"both": d / "both", "one": d / "one", "plain": d / "plain", "log": resumed_log}


def test_movie_latest_and_snapshots_of_a_run(runs):
    folder = runs["both"]
    meta = json.loads((folder / "run.json").read_text())
    for r in (0, 1):
        frames = movie_frames(folder / f"movie-r{r:03d}.mp4")
        assert len(frames) == 11  # t = 0, 0.1, ..., 1
        assert frames[0].shape == (96, 160, 3)  # 90 rows padded up to a multiple of 16
        for name in (f"latest-r{r:03d}.png", f"snapshot-final-r{r:03d}.png", f"snapshot-t0.5-r{r:03d}.png"):
            img = imageio.imread(folder / name)
            assert img.shape[:2] == (90, 160), name
            assert img.std() > 5, name  # something is drawn on the grey background
    assert not (folder / "movie.mp4").exists() and not (folder / "latest.png").exists()
    info = meta["movie"]
    assert info["replicas"] == [0, 1]
    assert [(p["file"], p["frames"], p["status"]) for p in info["parts"]] == [
        ("movie-r000.mp4", 11, "finalised"), ("movie-r001.mp4", 11, "finalised")]
    assert info["parts"][0]["t_first"] == 0.0 and info["parts"][0]["t_last"] == 1.0
    assert meta["records"]["movie"] == 11
    assert "snapshot-final-r001.png" in meta["files"]["movie"]
    assert meta["timing"]["writers_s"]["movie"] > 0
    # the label names the replica's parameters: replicas differ only by seed here,
    # so the two movies differ in their pictures, not in their labels
    assert not np.array_equal(movie_frames(folder / "movie-r000.mp4")[-1],
                              movie_frames(folder / "movie-r001.mp4")[-1])


def test_interrupted_and_resumed_run_writes_a_second_part(runs):
    folder = runs["one"]
    first, second = movie_frames(folder / "movie.mp4"), movie_frames(folder / "movie.part2.mp4")
    assert len(first) >= 1 and len(second) >= 1
    assert len(first) + len(second) == 11  # no frame lost or repeated
    assert first[0].shape == second[0].shape == (96, 160, 3)
    assert "movie.part2.mp4" in runs["log"]  # the resumed run says where its movie goes
    meta = json.loads((folder / "run.json").read_text())
    parts = meta["movie"]["parts"]
    assert [(p["file"], p["status"]) for p in parts] == [("movie.mp4", "finalised"),
                                                        ("movie.part2.mp4", "finalised")]
    assert parts[1]["continues"] == "movie.mp4" and parts[1]["session"] == 2
    assert [p["frames"] for p in parts] == [len(first), len(second)]
    assert parts[0]["t_last"] <= parts[1]["resumed_at_t"] < parts[1]["t_first"]
    assert parts[1]["t_first"] == pytest.approx(parts[0]["t_last"] + 0.1)
    assert meta["records"]["movie"] == 11
    assert {"movie.mp4", "movie.part2.mp4", "latest.png", "snapshot-final.png"} <= set(meta["files"]["movie"])
    assert imageio.imread(folder / "snapshot-final.png").shape[:2] == (90, 160)


def test_pictures_leave_the_other_files_unchanged(runs):
    """Rendering only reads the state: an interrupted, resumed run with a movie records
    the same observables and trajectory, bit for bit, as one without pictures."""
    import gsd.hoomd
    a, b = runs["one"], runs["plain"]
    with h5py.File(a / "observables.h5", "r") as fa, h5py.File(b / "observables.h5", "r") as fb:
        for key in ("t", "step", "P", "M", "R_o", "S", "centre_of_mass", "mean_neighbour_count"):
            assert np.array_equal(fa[key][()], fb[key][()]), key
    with gsd.hoomd.open(str(a / "trajectory.gsd")) as ta, gsd.hoomd.open(str(b / "trajectory.gsd")) as tb:
        assert len(ta) == len(tb) == 5
        for fa_, fb_ in zip(ta, tb):
            assert np.array_equal(fa_.particles.position, fb_.particles.position)
            assert np.array_equal(fa_.particles.velocity, fb_.particles.velocity)
    with np.load(a / "checkpoint.npz") as ca, np.load(b / "checkpoint.npz") as cb:
        for key in ("wrapped_positions", "velocities", "attraction", "timer", "images"):
            assert np.array_equal(ca[key], cb[key]), key


def test_render_command_rerenders_movie_and_stills(runs, tmp_path, capsys):
    folder = runs["one"]
    out = tmp_path / "top"
    rc = cli.main(["render", str(folder), "--camera", "top,orthographic", "--size", "128x72",
                   "--every", "0.5", "--times", "0.25", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    frames = movie_frames(out / "movie.mp4")
    assert len(frames) == 3 and frames[0].shape == (80, 128, 3)  # t = 0, 0.5, 1 of frames every 0.25
    for name in ("snapshot-final.png", "snapshot-t0.25.png"):
        assert imageio.imread(out / name).shape[:2] == (72, 128)
    assert not list(out.glob(".*"))  # no temporary files left
    # from a state file, both replicas of an ensemble
    rc = cli.main(["render", str(runs["both"]), "--state", str(runs["both"] / "checkpoint.npz"),
                   "--replica", "all", "--size", "64x48", "--camera", "azimuth=10,elevation=60,fov=40"])
    assert rc == 0, capsys.readouterr().err
    for r in (0, 1):
        img = imageio.imread(runs["both"] / "render" / f"snapshot-t1-r{r:03d}.png")
        assert img.shape[:2] == (48, 64) and img.std() > 5
    printed = capsys.readouterr().out
    assert "snapshot-t1-r001.png" in printed


def test_render_command_mistakes(runs, tmp_path, capsys):
    for args, match in ((["--camera", "sideways"], "--camera 'sideways'"),
                        (["--camera", "tilt=3"], "unknown key 'tilt'"),
                        (["--camera", "fov=200"], "fov"),
                        (["--size", "12x9"], "--size '12x9'"),
                        (["--replica", "5"], "--replica 5")):
        rc = cli.main(["render", str(runs["one"]), "--out", str(tmp_path), *args])
        err = capsys.readouterr().err
        assert rc == 2 and match in err, (args, err)
    rc = cli.main(["render", str(tmp_path)])
    assert rc == 2 and "no run.json" in capsys.readouterr().err


def test_figure_of_snapshots(runs, tmp_path, capsys):
    out = tmp_path / "fig1.png"
    rc = cli.main(["figure", "snapshots", str(runs["one"]), str(runs["both"]), "-o", str(out),
                   "--panel-size", "120x90", "--title", "test"])
    assert rc == 0, capsys.readouterr().err
    img = imageio.imread(out)
    # three panels (two runs and the legend) in one row, with captions and a title
    assert img.shape[1] == 3 * 120 + 4 * 6 and img.shape[0] > 90
    assert img.std() > 5
    rc = cli.main(["figure", "snapshots", str(tmp_path / "nope"), "-o", str(tmp_path / "x.png")])
    assert rc == 2 and "no such run folder" in capsys.readouterr().err


def test_steady_camera_holds_the_zoom(tmp_path):
    from taichi_school.engine import backend
    if backend.current() is None:
        backend.init_taichi("cpu", "f64")
    from taichi_school.render.renderer import Renderer
    r = Renderer(64, 48, legend=False)
    try:
        rng = np.random.default_rng(1)
        x = rng.normal(size=(50, 3))
        cam = SteadyCamera()
        _, c0 = cam.frame(r, x, None)
        _, c1 = cam.frame(r, x + [3.0, 1.0, 0.0], None)  # moved: re-centred, same zoom
        assert c1.distance == c0.distance and c1.target is None
        _, c2 = cam.frame(r, 0.9 * x, None)  # a little smaller: same zoom
        assert c2.distance == c0.distance
        _, c3 = cam.frame(r, 2.0 * x, None)  # grown: zooms out at once
        assert c3.distance > 1.5 * c0.distance
        _, c4 = cam.frame(r, 0.5 * x, None)  # much smaller: zooms in slowly
        assert c3.distance * 0.97 < c4.distance < c3.distance
        fixed = SteadyCamera(parse_camera(["distance=30"]))
        assert fixed.frame(r, 3 * x, None)[1].distance == 30.0
    finally:
        r.close()


def test_names_and_camera_specs():
    names = picture_names(2, True)
    assert (names["movie"], names["latest"], names["final"], names["snapshot"](2500.0)) == (
        "movie-r002.mp4", "latest-r002.png", "snapshot-final-r002.png", "snapshot-t2500-r002.png")
    assert picture_names(0, False)["snapshot"](0.25) == "snapshot-t0.25.png"
    cam = parse_camera(["side", "ortho", "fov=20"])
    assert (cam.azimuth, cam.elevation, cam.projection, cam.fov) == (-90.0, 0.0, "orthographic", 20.0)
    assert parse_size("640x360") == (640, 360)
    assert default_writers(config("x"), "f")[-1].name != "movie"  # no render section: no writer
    assert default_writers(config("x", {"snapshot_times": [0.5]}), "f")[-1].name == "movie"
