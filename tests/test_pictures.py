"""Pictures of runs: the movie writer of `taichi-school run` (movie.mp4, latest.png,
snapshots, resume parts), `taichi-school render` and `taichi-school figure snapshots`.

Short real runs (N = 40, t_end = 1, small pictures) on the CPU in float64, the
suite's Taichi settings. The rasteriser itself is tested in test_render.py.
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
import subprocess
import sys

import numpy as np
import pytest

imageio = pytest.importorskip("imageio.v2")
h5py = pytest.importorskip("h5py")
pytest.importorskip("gsd.hoomd")

import taichi_school as ts  # noqa: E402
from taichi_school.cli import app as cli  # noqa: E402
from taichi_school import run as run_mod  # noqa: E402
from taichi_school.writers.defaults import default_writers  # noqa: E402
from taichi_school.errors import UsageError  # noqa: E402
from taichi_school import cameras as presets  # noqa: E402
from taichi_school.render.camera import Camera, SteadyCamera, parse_camera, parse_size  # noqa: E402
from taichi_school.analysis import rundata  # noqa: E402
from taichi_school.render.annotate import picture_label, replica_caption  # noqa: E402
from taichi_school.render.figure import compose_snapshots, scale_bar_length  # noqa: E402
from taichi_school.runfolder import picture_names  # noqa: E402
from conftest import sigterm_at_step, tiny_config  # noqa: E402

SIZE = [160, 90]  # movie frames exactly 160x90

def config(name, render=None, replicas=1, **extra):
    d = tiny_config(name, replicas=replicas, seed=7, output={"checkpoint_every": 1000})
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
    with pytest.MonkeyPatch.context() as mp:
        sigterm_at_step(mp, 50)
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
        assert frames[0].shape == (90, 160, 3)  # exactly render.size, no padding to macro-blocks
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
    assert first[0].shape == second[0].shape == (90, 160, 3)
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
    assert len(frames) == 3 and frames[0].shape == (72, 128, 3)  # t = 0, 0.5, 1 of frames every 0.25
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
                        (["--size", "161x90"], "--size 161x90: a movie needs an even width and height"),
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
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert captured.out == "" and captured.err == f"taichi-school: wrote {out}\n"
    img = imageio.imread(out)
    # three panels (two runs and the legend) in one row, with captions and a title
    assert img.shape[1] == 3 * 120 + 4 * 6 and img.shape[0] > 90
    assert img.std() > 5
    assert cli.main(["figure", "snapshots", str(runs["one"]), "-o", str(tmp_path / "p.png"),
                     "--scale", "per-panel", "--panel-size", "64x48", "--no-legend"]) == 0
    assert imageio.imread(tmp_path / "p.png").shape[1] == 64 + 2 * 6
    rc = cli.main(["figure", "snapshots", str(tmp_path / "nope"), "-o", str(tmp_path / "x.png")])
    assert rc == 2 and "no such run folder" in capsys.readouterr().err


def bigger_school(source, folder, factor: float):
    """A copy of run folder ``source`` (run.json and checkpoint.npz) whose school is
    ``factor`` times as wide (positions scaled about their mean)."""
    folder.mkdir()
    (folder / "run.json").write_bytes((source / "run.json").read_bytes())
    with np.load(source / "checkpoint.npz") as data:
        arrays = {k: data[k] for k in data.files}
    L = np.asarray(arrays["box"], dtype=np.float64)
    whole = arrays["wrapped_positions"] + arrays["images"] * L
    whole = whole.mean(axis=1, keepdims=True) + factor * (whole - whole.mean(axis=1, keepdims=True))
    arrays["images"] = np.floor(whole / L).astype(arrays["images"].dtype)
    arrays["wrapped_positions"] = (whole - arrays["images"] * L).astype(arrays["wrapped_positions"].dtype)
    np.savez(folder / "checkpoint.npz", **arrays)
    return folder


def test_snapshot_panels_share_one_scale_with_a_scale_bar(runs, tmp_path):
    """One zoom for all panels by default (each panel's pixels per r_e the same), each
    fitted to its school with per-panel; a 1, 2 or 5 x 10^k r_e bar in every panel; Greek
    letters in the captions where a font has them (matplotlib ships DejaVu Sans)."""
    folders = [runs["plain"], bigger_school(runs["plain"], tmp_path / "big", 1.8)]
    common, layout = compose_snapshots(folders, panel_size=(120, 90), replica=0)
    scales = [p["px_per_re"] for p in layout["panels"]]
    assert len(scales) == 2 and max(scales) == pytest.approx(min(scales))
    own, per_panel = compose_snapshots(folders, panel_size=(120, 90), scale="per-panel", legend=False)
    fitted = [p["px_per_re"] for p in per_panel["panels"]]
    assert min(fitted) == pytest.approx(min(scales))  # the largest school sets the common zoom
    assert fitted[0] > 1.3 * fitted[1]  # the small school drawn larger (arrow reach: not 1.8)
    for p in layout["panels"] + per_panel["panels"]:
        mantissa = p["bar_re"] / 10 ** math.floor(math.log10(p["bar_re"]))
        assert round(mantissa, 9) in (1.0, 2.0, 5.0)
        assert p["bar_px"] == pytest.approx(p["bar_re"] * p["px_per_re"]) and p["bar_px"] <= 0.25 * 120
        assert p["bar_px"] > 0.1 * 120
    assert common.shape == (layout["size"][1], layout["size"][0], 3)
    assert own.shape[1] == 2 * 120 + 3 * 6  # no legend panel
    if importlib.util.find_spec("matplotlib") is not None:
        assert layout["greek"]
        first = layout["panels"][0]["caption"][0]
        assert "\u03bb = " in first and "\u03b6 = " in first and "lambda" not in first
    assert scale_bar_length(10.0, 25.0) == 2.0 and scale_bar_length(10.0, 49.0) == 2.0
    assert scale_bar_length(10.0, 50.0) == 5.0 and scale_bar_length(3.0, 1.0) == pytest.approx(0.2)
    with pytest.raises(UsageError, match="--scale 'zoom'"):
        compose_snapshots(folders, scale="zoom")


def test_run_prints_nothing_on_stdout_and_movies_keep_their_size(tmp_path):
    """``taichi-school run`` in a subprocess: stdout stays empty (no Taichi banner, no
    ``[Taichi] Starting on arch=``), stderr holds only our lines; the movie is exactly
    render.size."""
    from conftest import command, subprocess_env
    cfg = tiny_config("quiet", t_end=0.2, render={"every": 0.1, "size": [96, 54], "fps": 5})
    path = tmp_path / "quiet.yaml"  # JSON is YAML
    path.write_text(json.dumps(cfg))
    done = subprocess.run(command("run", str(path), "--out", str(tmp_path / "run"), "--progress", "none"),
                          capture_output=True, text=True, timeout=300, env=subprocess_env(), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout == ""
    assert all(line.startswith(("taichi-school: ", "    ")) for line in done.stderr.splitlines()), done.stderr
    frames = movie_frames(tmp_path / "run" / "movie.mp4")
    assert len(frames) == 3 and frames[0].shape == (54, 96, 3)


def test_run_info_and_final_state_of_a_run(runs, tmp_path):
    """read_run_info reads run.json only; read_final_state gives the later of the
    checkpoint and the last trajectory frame."""
    info = rundata.read_run_info(runs["both"])
    meta = json.loads((runs["both"] / "run.json").read_text())
    assert info.meta == meta and info.name == "both" and info.n_replicas == 2
    assert info.n_agents == 40 and info.dt == 0.005 and info.status == "completed"
    assert set(info.params) == set(meta["replica_parameters"])  # every key run.json lists
    for key, values in meta["replica_parameters"].items():
        assert info.params[key].shape == (2,) and info.params[key].tolist() == values
    assert info.L.tolist() == [10.0, 10.0, 10.0] and info.render["size"] == SIZE
    none = rundata.read_run_info(tmp_path / "nothing")
    assert (none.meta, none.name, none.n_replicas, none.params, none.L, none.dt, none.status) == (
        None, "nothing", 1, {}, None, None, "unknown")
    for r in (0, 1):
        pos, vel, t, L = rundata.read_final_state(runs["both"], r)
        ck_pos, ck_vel, ck_t, ck_L = rundata.read_state(runs["both"] / "checkpoint.npz")
        assert pos.shape == vel.shape == (40, 3) and t == ck_t == 1.0
        assert np.array_equal(pos, ck_pos[r]) and np.array_equal(vel, ck_vel[r])  # the checkpoint
        assert np.array_equal(L, ck_L)
    with pytest.raises(UsageError, match="no checkpoint.npz and no trajectory to draw"):
        rundata.read_final_state(tmp_path, 0, rundata.read_run_info(tmp_path))


def test_expand_run_folders_names_the_mistake(runs, tmp_path):
    assert rundata.expand_run_folders([runs["one"]]) == [runs["one"]]
    assert rundata.expand_run_folders([runs["one"].parent]) == sorted(
        [runs["both"], runs["one"], runs["plain"]])
    with pytest.raises(UsageError, match="no such run folder"):
        rundata.expand_run_folders([tmp_path / "nope"])
    with pytest.raises(UsageError, match="neither a run folder \\(no run.json\\) nor a folder of run folders"):
        rundata.expand_run_folders([tmp_path])


def test_picture_label_and_caption():
    params = {"N_u": np.array([3, 1]), "lambda": np.array([9.0, 9.0]), "zeta": np.array([0.5, 0.1])}
    assert picture_label(params, 1, 2.5, 2) == {"t": 2.5, "N_u": 1, "lam": 9.0, "zeta": 0.1,
                                                "extra": "replica 1"}
    assert picture_label({}, 0, 1, 1) == picture_label(None, 0, 1, 1) == {"t": 1.0}
    assert replica_caption(params, 0) == "N_u = 3, lambda = 9, zeta = 0.5"  # Pillow's default font
    assert replica_caption(params, 1, greek=True) == "N\u1d64 = 1, \u03bb = 9, \u03b6 = 0.1"
    assert replica_caption({}, 0) == ""


def test_render_command_says_what_it_wrote(runs, tmp_path, capsys):
    """The command prints the library's messages as ``taichi-school: ...`` lines on stderr;
    the library itself prints nothing."""
    from taichi_school.render.rerender import render_run
    out = tmp_path / "a"
    rc = cli.main(["render", str(runs["plain"]), "--size", "64x48", "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert captured.err.startswith(f"taichi-school: wrote {out / 'movie.mp4'} (5 frames, t = 0 .. 1, ")
    assert len(captured.err.splitlines()) == 1 and captured.err.endswith(" s)\n"), captured.err
    # a run folder without its trajectory is drawn from its checkpoint, and says so
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("run.json", "checkpoint.npz"):
        (bare / name).write_bytes((runs["plain"] / name).read_bytes())
    rc = cli.main(["render", str(bare), "--size", "64x48"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert captured.err == f"taichi-school: {bare}: no trajectory; drawing the state of checkpoint.npz\n"
    said = []
    render_run(runs["plain"], tmp_path / "b", size=(64, 48), log=said.append)
    assert len(said) == 1 and said[0].startswith(f"wrote {tmp_path / 'b' / 'movie.mp4'} (5 frames")
    render_run(bare, tmp_path / "c", size=(64, 48))
    assert not capsys.readouterr().err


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


# --------------------------------------------------------------------------- cameras

def test_camera_specs_as_strings_and_mappings():
    top = presets.CAMERA_PRESETS["top"]
    assert (Camera().azimuth, Camera().elevation) == tuple(presets.CAMERA_PRESETS["default"].values())
    assert parse_camera(None) == parse_camera([]) == parse_camera("default") == Camera()
    assert parse_camera({"preset": "top", "distance": 30}) == parse_camera("top,distance=30") == \
        parse_camera(["top", "dist=30"]) == Camera(**top, distance=30.0)
    # a mapping's preset comes first, its other keys then win; strings go left to right
    assert parse_camera({"azimuth": 10, "preset": "top"}).azimuth == 10.0
    assert parse_camera("azimuth=10,top").azimuth == top["azimuth"]
    cam = parse_camera({"az": -30, "el": 10, "proj": "ortho", "fov": "20"})
    assert (cam.azimuth, cam.elevation, cam.projection, cam.fov) == (-30.0, 10.0, "orthographic", 20.0)
    for spec, match in (("sideways", "--camera 'sideways': not a preset (default, top, side, front)"),
                        ({"preset": "tpo"}, "preset must be one of default, top, side, front"),
                        ({"tilt": 3}, "unknown key 'tilt'"), ({"azimuth": True}, "azimuth must be a number"),
                        ("fov=200", "fov must be in (0, 179)"), ("distance=0", "distance must be"),
                        ("elevation=nan", "finite"), ([3], "must be a string")):
        with pytest.raises(UsageError) as info:
            parse_camera(spec)
        assert match in str(info.value) and "\n" not in str(info.value), (spec, str(info.value))


def _help(command, capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args([command, "--help"])
    return " ".join(capsys.readouterr().out.split())


def test_a_camera_preset_is_one_table_entry(monkeypatch, capsys):
    """A new entry of CAMERA_PRESETS is all it takes: --camera, its help and errors and
    render.camera know it."""
    monkeypatch.setitem(presets.CAMERA_PRESETS, "below", {"azimuth": -90.0, "elevation": -90.0})
    names = ", ".join(presets.CAMERA_PRESETS)
    assert names.endswith("front, below")
    cam = parse_camera(["below"])
    assert (cam.azimuth, cam.elevation) == (-90.0, -90.0)
    assert config("x", {"camera": "below"}).render.camera == "below"
    for command in ("render", "figure"):
        assert f"a preset ({names})" in _help(command, capsys)
    with pytest.raises(UsageError, match=f"not a preset \\({names}\\)"):
        parse_camera("sideways")
    with pytest.raises(ts.ConfigError, match=f"\\({names}\\)"):
        config("x", {"camera": "sideways"})


def test_render_help_names_the_run_camera(capsys):
    assert "Default view: the run's render.camera, else default" in _help("render", capsys)


@pytest.mark.parametrize("value, why", [
    ("sideways", "must be a camera preset"),
    (3, "must be a camera preset"),
    ({"preset": "tpo"}, "preset must be one of"),
    ({"azimuth": "left"}, "azimuth must be a number"),
    ({"tilt": 3}, "unknown key 'tilt'"),
    ({"fov": 200}, "fov must be in (0, 179) degrees"),
    ({"distance": -1}, "distance must be a finite number > 0"),
])
def test_bad_render_camera_is_one_line(value, why):
    with pytest.raises(ts.ConfigError) as info:
        config("x", {"camera": value})
    message = str(info.value)
    assert "\n" not in message and message.startswith("render.camera = "), message
    assert why in message and "(default, top, side, front)" in message, message
    assert str(value if not isinstance(value, dict) else next(iter(value))) in message, message


def test_render_camera_values_and_hashes():
    plain = config("x")
    assert plain.render.camera == presets.DEFAULT_CAMERA == "default"
    assert config("x", {"camera": " TOP "}).render.camera == "top"
    assert config("x", {"camera": {"preset": "top"}}).render.camera == "top"
    assert config("x", {"camera": {}}).render.camera == "default"
    cam = config("x", {"camera": {"az": -30, "el": 10, "proj": "ortho"}}).render.camera
    assert cam == {"azimuth": -30.0, "elevation": 10.0, "projection": "orthographic"}
    # the default is left out of the canonical JSON: run folders of earlier configs keep their names
    assert "camera" not in plain.to_dict()["render"]
    assert config("x", {"camera": "default"}).hash8() == config("x", {"camera": {}}).hash8() == plain.hash8()
    top = config("x", {"camera": "top"})
    # the camera is a recording setting, not physics: same hash, but a run cannot change it
    assert top.to_dict()["render"]["camera"] == "top" and top.hash8() == plain.hash8()
    from taichi_school.config.identity import recording_changes
    assert recording_changes(plain, top) == ['render.camera = "top" (the run recorded "(default)")']
    mapped = config("x", {"camera": {"preset": "side", "distance": 30}})
    assert ts.load_config(mapped.to_dict()).hash8() == mapped.hash8()
    assert ts.load_config("quickstart", {"render.camera": "{preset: top, distance: 30}"}).render.camera == \
        {"preset": "top", "distance": 30.0}
    # the hashes of the shipped configs (their identity: run format 2)
    shipped = {"quickstart": "6b2a07c4",
               "paper/nu1_lambda9_zeta0.1": "ab116f3f", "paper/nu1_lambda9_zeta0.5": "167d29c8",
               "paper/nu1_lambda9_zeta1.0": "231a3d14", "paper/nu1_lambda9_zeta2.0": "5fd5f362",
               "paper/nu3_lambda9_zeta0.1": "de02622f", "paper/nu3_lambda9_zeta0.5": "e4287883",
               "paper/nu3_lambda9_zeta1.0": "3d830417", "paper/nu3_lambda9_zeta2.0": "1ab858e1"}
    assert {name: ts.load_config(name).hash8() for name in shipped} == shipped


def test_config_checks_cameras_without_taichi():
    code = ("import sys, taichi_school.config; "
            "print('taichi' in sys.modules, 'PIL' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"], out.stderr
    source = open(presets.__file__, encoding="utf-8").read()
    imports = [line.split()[1] for line in source.splitlines() if line.startswith(("import ", "from "))]
    assert imports == ["math"]  # the standard library only


@pytest.fixture(scope="module")
def top_run(tmp_path_factory):
    """A run drawn with ``render.camera: top`` (movie frames every 0.25, the final still)."""
    folder = tmp_path_factory.mktemp("camera") / "top"
    res, _ = quiet_run(config("top", {"every": 0.25, "size": SIZE, "fps": 10, "camera": "top"}), folder)
    assert res.status == "completed", res.message
    return folder


def test_run_camera_draws_the_movie_stills_and_render(top_run, tmp_path, capsys):
    folder = top_run

    def render(*args):
        out = tmp_path / str(len(list(tmp_path.iterdir())))
        rc = cli.main(["render", str(folder), "--out", str(out), *args])
        assert rc == 0, capsys.readouterr().err
        return out

    # the run's final still is its last state drawn with its camera, as `render`
    # draws that state when given no --camera
    final = (folder / "snapshot-final.png").read_bytes()
    assert (render("--state", str(folder / "checkpoint.npz")) / "snapshot-t1.png").read_bytes() == final
    # the movie re-rendered from the trajectory with the run's camera is, bit for bit,
    # the one of --camera top; its first frame is the run's first movie frame (the same
    # state, stored in float32 by the trajectory, through H.264)
    run_camera, top, default = render(), render("--camera", "top"), render("--camera", "default")
    assert (run_camera / "movie.mp4").read_bytes() == (top / "movie.mp4").read_bytes()
    assert (run_camera / "snapshot-final.png").read_bytes() == (top / "snapshot-final.png").read_bytes()
    first = movie_frames(folder / "movie.mp4")[0].astype(float)
    again = movie_frames(top / "movie.mp4")[0].astype(float)
    other = movie_frames(default / "movie.mp4")[0].astype(float)
    assert np.abs(first - again).mean() < 1.0 and np.abs(first - other).mean() > 5.0
