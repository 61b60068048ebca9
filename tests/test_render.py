"""The offscreen arrow renderer, the colour sphere, and PNG / MP4 output (Taichi CPU)."""
from __future__ import annotations

import hashlib
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

imageio = pytest.importorskip("imageio.v2")


@pytest.fixture(scope="module")
def render():
    from taichi_school.engine import backend
    if backend.current() is None:
        # the suite's settings, so that the engine tests' fields stay valid
        backend.init_taichi("cpu", "f64")
    from taichi_school import render as R
    return R


@pytest.fixture(scope="module")
def renderer(render):
    """One renderer for the module (Taichi compiles its kernel once)."""
    r = render.Renderer(160, 120, legend=False, axes=False)
    yield r
    r.close()


@pytest.fixture
def plain(renderer):
    """The renderer with no depth shading, outlines, legend or box."""
    saved = (renderer.depth_shading, renderer.outline, renderer.legend, renderer.axes, renderer.box)
    renderer.depth_shading, renderer.outline = 0.0, 0.0
    renderer.legend = renderer.axes = renderer.box = False
    yield renderer
    (renderer.depth_shading, renderer.outline, renderer.legend, renderer.axes,
     renderer.box) = saved


def front_ortho(render, half_height=3.0):
    """Orthographic camera looking along +y at the origin: +x right, +z up."""
    fov = 30.0
    return render.Camera(projection="orthographic", azimuth=-90.0, elevation=0.0, fov=fov,
                         target=(0.0, 0.0, 0.0),
                         distance=half_height / math.tan(math.radians(fov / 2)))


def bg_mask(img, r):
    bg = np.array([int(c * 255 + 0.5) for c in r.background], np.uint8)
    return np.all(img == bg, axis=-1)


def rgb8(render, v):
    return np.round(render.heading_colour(np.asarray(v, float)) * 255).astype(int)


# --------------------------------------------------------------------------- geometry

def test_arrow_along_x_lands_on_expected_pixels(render, plain):
    cam = front_ortho(render, 3.0)  # 120 px for 6 units: 20 px per unit
    img = plain.render([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], L=None, camera=cam)
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    covered = ~bg_mask(img, plain)
    ys, xs = np.nonzero(covered)
    scale = 20.0
    half = plain.arrow_length / 2 * scale  # 6.67 px each side of the centre (80, 60)
    head_half = plain.head_width / 2 * scale
    assert abs(xs.min() - (80 - half)) <= 1.5  # the round tail end
    assert 80 + half - 2.5 <= xs.max() + 1 <= 80 + half + 1  # the pointed tip
    assert ys.min() >= 60 - head_half - 1 and ys.max() + 1 <= 60 + head_half + 1
    # the shaft is thin, the head (on the +x side) is wide
    shaft_col = int(80 - half / 2)
    head_col = int(80 + half * (1 - 2 * plain.head_fraction) + 1)
    assert 1 <= covered[:, shaft_col].sum() <= 3
    assert covered[:, head_col].sum() >= 3
    assert covered[:, head_col].sum() > covered[:, shaft_col].sum()
    # symmetric about the axis row y = 60
    np.testing.assert_array_equal(covered[:60][::-1], covered[60:])
    # colour: +x is red on the colour sphere
    expected = rgb8(render, [1, 0, 0])
    got = img[60, 80].astype(int)
    assert np.abs(got - expected).max() <= 1, (got, expected)
    assert got[0] > 200 and got[1] < 40 and got[2] < 40


def test_headings_are_drawn_with_the_sphere_colour(render, plain):
    """Each agent's centre pixel has the colour heading_colour gives (kernel == NumPy)."""
    rng = np.random.default_rng(3)
    heads = np.concatenate([np.eye(3), -np.eye(3), rng.normal(size=(10, 3))])
    heads[-1] = (0.0, 0.0, 0.0)  # no heading: grey
    n = len(heads)
    pos = np.zeros((n, 3))
    pos[:, 0] = (np.arange(n) % 4) * 1.5
    pos[:, 2] = (np.arange(n) // 4) * 1.5
    pos -= pos.mean(axis=0)
    cam = front_ortho(render, 3.5)
    img = plain.render(pos, heads, L=None, camera=cam)
    S, _ = cam.screen_matrix(160, 120)
    for p, v in zip(pos, heads):
        x, y = S[0, :3] @ p + S[0, 3], S[1, :3] @ p + S[1, 3]
        got = img[int(y), int(x)].astype(int)
        assert np.abs(got - rgb8(render, v)).max() <= 1, (v, got, rgb8(render, v))


@pytest.mark.parametrize("near_first", [True, False])
def test_nearer_arrow_wins(render, plain, near_first):
    cam = front_ortho(render, 3.0)
    plain.depth_shading = 0.25
    # the camera looks along +y: smaller y is nearer; red (+x) near, cyan (-x) far
    near = ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0])
    far = ([0.0, 1.0, 0.0], [-1.0, 0.0, 0.0])
    order = [near, far] if near_first else [far, near]
    pos = np.array([o[0] for o in order])
    vel = np.array([o[1] for o in order])
    img = plain.render(pos, vel, L=None, camera=cam)
    r, g, b = img[60, 80].astype(int)
    assert r > 150 and g < 60 and b < 60, img[60, 80]
    # the far arrow's head (at -x) shows above and below the near arrow's thin shaft
    covered = ~bg_mask(img, plain)
    half = plain.arrow_length / 2 * 20
    col = int(80 - half + 0.8 * 2 * half * plain.head_fraction)
    rows = np.nonzero(covered[:, col])[0]
    assert len(rows) >= 3
    far = img[rows[0], col].astype(int)
    assert far[1] > far[0] + 50 and far[2] > far[0] + 50, far
    # depth shading: the far arrow is darker than the same colour near
    assert far.sum() < rgb8(render, [-1, 0, 0]).sum() - 10


def test_outline_darkens_silhouettes(render, renderer):
    cam = front_ortho(render, 1.0)  # 60 px per unit: a 40 px arrow with a 4 px shaft
    renderer.legend = renderer.axes = False
    img = renderer.render([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], L=None, camera=cam)
    half = renderer.arrow_length / 2 * 60
    head_col = int(80 + half * (1 - 2 * renderer.head_fraction) + 2)
    column = img[:, head_col].astype(int)
    covered = np.nonzero(~bg_mask(img, renderer)[:, head_col])[0]
    assert len(covered) >= 8
    edge, inner = column[covered[0]], column[covered[len(covered) // 2]]
    assert edge.sum() < inner.sum() - 40, (edge, inner)  # silhouettes are darker
    # thin arrows (far zoomed out) keep their colour: no outline
    img = renderer.render([[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], L=None, camera=front_ortho(render, 4.0))
    covered = ~bg_mask(img, renderer)
    lit = img[covered].astype(int)  # all red (only depth shading, <= 25 %)
    assert lit[:, 0].min() >= 0.74 * rgb8(render, [1, 0, 0])[0] and lit[:, 1:].max() < 30


# --------------------------------------------------------------------------- colour sphere

def test_colour_sphere_poles_and_zero(render):
    c = render.heading_colour(np.array([[0, 0, 1.0], [0, 0, -2.0], [0, 0, 0.0], [3.0, 0, 0]]))
    np.testing.assert_allclose(c[0], [1, 1, 1], atol=1e-12)  # up: white
    np.testing.assert_allclose(c[1], [0, 0, 0], atol=1e-12)  # down: black
    np.testing.assert_allclose(c[2], [0.5, 0.5, 0.5])  # no heading: grey
    assert c[3][0] > 0.9 and c[3][1] < 0.1 and c[3][2] < 0.1  # +x: red
    assert np.all(np.isfinite(c)) and c.min() >= 0 and c.max() <= 1
    # lightness rises with v_z, whatever the horizontal direction
    rng = np.random.default_rng(0)
    h = rng.normal(size=(500, 2))
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    for z0, z1 in [(-0.9, -0.3), (-0.3, 0.3), (0.3, 0.9)]:
        a = render.heading_colour(np.c_[h * math.sqrt(1 - z0 * z0), np.full(500, z0)])
        b = render.heading_colour(np.c_[h * math.sqrt(1 - z1 * z1), np.full(500, z1)])
        assert np.all(b.mean(axis=1) > a.mean(axis=1))
    # the scale of v does not matter
    v = rng.normal(size=(50, 3))
    np.testing.assert_allclose(render.heading_colour(v), render.heading_colour(7.5 * v), atol=1e-12)


def test_colour_sphere_is_continuous(render):
    """Small changes of the heading give small changes of colour, also at the poles."""
    rng = np.random.default_rng(1)
    v = rng.normal(size=(200000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    # sample densely near the poles and across the hue seam (v_y ~ 0, v_x < 0)
    v[:20000] = [0, 0, 1] + 0.02 * rng.normal(size=(20000, 3))
    v[20000:40000] = [0, 0, -1] + 0.02 * rng.normal(size=(20000, 3))
    v[40000:60000] = [-1, 0, 0] + 0.02 * rng.normal(size=(20000, 3))
    eps = 1e-4
    dv = rng.normal(size=v.shape)
    dv *= eps / np.linalg.norm(dv, axis=1, keepdims=True)
    u = v / np.linalg.norm(v, axis=1, keepdims=True)
    w = (v + dv) / np.linalg.norm(v + dv, axis=1, keepdims=True)
    step = np.linalg.norm(w - u, axis=1)
    jump = np.abs(render.heading_colour(w) - render.heading_colour(v)).max(axis=1)
    assert np.all(jump <= 4.0 * step + 1e-9), jump.max()
    # and exactly at the poles
    for z in (1.0, -1.0):
        for ang in np.linspace(0, 2 * math.pi, 17):
            near = render.heading_colour([1e-6 * math.cos(ang), 1e-6 * math.sin(ang), z])
            assert np.abs(near - render.heading_colour([0, 0, z])).max() < 1e-5


def test_colour_sphere_legend(render):
    rgb, alpha = render.colour_sphere(96, render.Camera(azimuth=-90, elevation=0))
    assert rgb.shape == (96, 96, 3) and alpha.shape == (96, 96)
    assert alpha[48, 48] == 255 and alpha[0, 0] == 0
    # looking along +y: the pixel at (right, up) = (a, b) shows heading (a, -sqrt(1-a^2-b^2), b)
    radius = np.sum(alpha[48] > 128) / 2
    for row, col in [(56, 40), (40, 41), (52, 58)]:
        a, b = (col + 0.5 - 48) / radius, -(row + 0.5 - 48) / radius
        want = render.heading_colour([a, -math.sqrt(1 - a * a - b * b), b])
        assert np.abs(rgb[row, col].astype(int) - want * 255).max() <= 12, (row, col)
    col = rgb[:, 48].astype(int).sum(axis=1)
    inside = np.nonzero(alpha[:, 48] == 255)[0]
    assert col[inside[2]] > col[inside[-3]]  # up light, down dark


# --------------------------------------------------------------------------- periodic box

def test_cluster_across_the_boundary_is_drawn_whole(render, renderer):
    renderer.legend = renderer.axes = False
    rng = np.random.default_rng(5)
    L = 20.0
    blob = rng.normal(size=(60, 3)) * 1.2
    vel = rng.normal(size=(60, 3)) + [1.0, 0.3, 0.0]
    middle = blob + [10.0, 10.0, 10.0]
    straddle = np.mod(blob + [0.2, 19.6, 10.0], L)  # wraps in x and y
    assert (straddle[:, 0] > 15).any() and (straddle[:, 0] < 5).any()
    a = renderer.render(middle, vel, L)
    b = renderer.render(straddle, vel, L)
    c = renderer.render(middle + [L, -2 * L, 0.0], vel, L)  # unwrapped coordinates
    for other in (b, c):
        differ = np.any(a != other, axis=-1).mean()
        assert differ < 1e-3, differ
    assert (~bg_mask(a, renderer)).mean() > 0.05  # the cluster fills the frame


def test_box_outline_and_supersampling(render):
    r = render.Renderer(96, 64, supersample=2, box=True, legend=True)
    try:
        rng = np.random.default_rng(2)
        pos = rng.normal(size=(40, 3)) + 5.0
        img = r.render(pos, rng.normal(size=(40, 3)), 12.0, label=dict(t=1.5, N_u=4, lam=0.5, zeta=1.0))
        assert img.shape == (64, 96, 3)
        # anti-aliased: intermediate shades exist besides the arrow colours
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    finally:
        r.close()


def test_gpu_code_path_draws_the_same(render):
    """The GPU strategy (atomic_min per fragment), run here on the CPU, gives the
    bytes of the CPU strategy (row bands, plain stores); with 32-bit keys (as on
    Vulkan/Metal) the picture is the same but for rare depth ties."""
    rng = np.random.default_rng(8)
    pos = rng.normal(size=(400, 3)) * 1.5
    vel = rng.normal(size=(400, 3))
    images = []
    for kw in ({}, dict(banded=False), dict(banded=False, key_bits=32)):
        r = render.Renderer(122, 90, supersample=2, box=True, **kw)  # width not a multiple of 4
        try:
            images.append(r.render(pos, vel, 10.0))
        finally:
            r.close()
    cpu, gpu64, gpu32 = images
    np.testing.assert_array_equal(cpu, gpu64)
    assert np.any(cpu != gpu32, axis=-1).mean() < 2e-3


def test_empty_and_non_finite_states(render, renderer):
    img = renderer.render(np.zeros((0, 3)), np.zeros((0, 3)), 10.0)
    assert bg_mask(img, renderer).all()
    rng = np.random.default_rng(4)
    pos, vel = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    pos[3] = np.nan
    vel[5] = [np.inf, 0.0, 0.0]
    vel[6] = 0.0
    img = renderer.render(pos, vel, None)
    assert (~bg_mask(img, renderer)).any()


def test_bad_renderer_settings_are_usage_errors(render, tmp_path):
    from taichi_school.errors import UsageError
    for kwargs, match in (({"width": 8, "height": 8}, "picture size 8x8 is too small"),
                          ({"supersample": 5}, "supersample = 5"),
                          ({"background": (2, 0, 0)}, "background")):
        with pytest.raises(UsageError, match=match):
            render.Renderer(**{"width": 32, "height": 32, **kwargs})
    with pytest.raises(UsageError, match="movie quality 11"):
        render.MovieWriter(tmp_path / "unused.mp4", quality=11)


# --------------------------------------------------------------------------- determinism

SCRIPT = textwrap.dedent("""
    import hashlib, sys
    import numpy as np
    from taichi_school.engine.backend import init_taichi
    init_taichi("cpu", "f64", threads=int(sys.argv[1]))
    from taichi_school.render import Renderer
    rng = np.random.default_rng(11)
    pos = rng.normal(size=(1500, 3)) * 2.0 + 3.0  # dense: many overlaps and depth ties
    pos[:100] = pos[100:200]  # exact duplicates: ties broken by the agent index
    vel = rng.normal(size=(1500, 3))
    r = Renderer(200, 150)
    img = r.render(pos, vel, 10.0, label="t = 1")
    print(hashlib.sha256(img.tobytes()).hexdigest())
""")


def _state_hash(render):
    rng = np.random.default_rng(11)
    pos = rng.normal(size=(1500, 3)) * 2.0 + 3.0
    pos[:100] = pos[100:200]
    vel = rng.normal(size=(1500, 3))
    r = render.Renderer(200, 150)
    try:
        return hashlib.sha256(r.render(pos, vel, 10.0, label="t = 1").tobytes()).hexdigest()
    finally:
        r.close()


def test_same_bytes_for_1_and_2_threads(render):
    env = dict(os.environ)
    procs = [subprocess.Popen([sys.executable, "-c", SCRIPT, str(t)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for t in (1, 2)]
    hashes = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
        hashes.append(out.strip().splitlines()[-1])
    assert hashes[0] == hashes[1]
    assert hashes[0] == _state_hash(render)  # and the same in this process


# --------------------------------------------------------------------------- files

def test_png_written_atomically_reads_back(render, renderer, tmp_path):
    renderer.legend = renderer.axes = True
    img = renderer.render(np.random.default_rng(0).normal(size=(30, 3)),
                          np.random.default_rng(1).normal(size=(30, 3)), 10.0, label="t = 0.0")
    path = tmp_path / "latest.png"
    for _ in range(2):  # the second write replaces the first
        assert render.write_png_atomic(path, img) == path
    np.testing.assert_array_equal(imageio.imread(path)[..., :3], img)
    assert sorted(os.listdir(tmp_path)) == ["latest.png"]  # no temporary left


def test_movie_reads_back(render, tmp_path):
    path = tmp_path / "movie.mp4"
    frames = [np.full((60, 100, 3), 20 * k, np.uint8) for k in range(7)]
    with render.MovieWriter(path, fps=10, quality=6, queue_size=2) as movie:
        for f in frames:
            movie.append(f)
    assert movie.frames == 7 and movie.written == 7
    back = imageio.mimread(path)
    assert len(back) == 7
    assert back[0].shape == (60, 100, 3)  # the frames' size, not padded to macro-blocks
    assert abs(int(back[3][30, 50].mean()) - 60) <= 6


def test_movie_has_exactly_the_requested_size(render, tmp_path):
    """640x360 stays 640x360 (it was 640x368: padded to multiples of 16); frames of odd size
    without a requested size gain one edge row/column; an odd requested size is refused."""
    import imageio.v3 as iio
    path = tmp_path / "wide.mp4"
    with render.MovieWriter(path, fps=10, size=(640, 360)) as movie:
        for k in range(3):
            movie.append(np.full((360, 640, 3), 40 * k, np.uint8))
    assert iio.improps(path).shape[1:] == (360, 640, 3)
    reader = imageio.get_reader(str(path))
    try:
        assert tuple(reader.get_meta_data()["size"]) == (640, 360)
    finally:
        reader.close()
    odd = tmp_path / "odd.mp4"
    with render.MovieWriter(odd, fps=10) as movie:
        movie.append(np.zeros((45, 81, 3), np.uint8))
    assert iio.improps(odd).shape[1:] == (46, 82, 3)
    from taichi_school.errors import UsageError
    with pytest.raises(UsageError, match="movie size 641x360: a movie needs an even width and height"):
        render.MovieWriter(tmp_path / "never.mp4", size=(641, 360))
    assert not (tmp_path / "never.mp4").exists()


def test_movie_is_finalised_on_error_and_parts(render, tmp_path):
    path = tmp_path / "movie.mp4"
    with pytest.raises(KeyboardInterrupt):
        with render.MovieWriter(path, fps=5) as movie:
            movie.append(np.zeros((32, 48, 3), np.uint8))
            movie.append(np.zeros((32, 48, 3), np.uint8))
            raise KeyboardInterrupt
    assert len(imageio.mimread(path)) == 2
    part2 = render.next_movie_path(path)
    assert part2.name == "movie.part2.mp4"
    with render.MovieWriter(part2, fps=5) as movie:
        movie.append(np.zeros((32, 48, 3), np.uint8))
    assert len(imageio.mimread(part2)) == 1
    assert render.next_movie_path(path).name == "movie.part3.mp4"


def test_settings_objects_draw_what_keywords_draw(render, renderer):
    """``Renderer(settings=..., arrows=...)`` is the keyword call grouped: the same
    bytes; a keyword overrides its field; a misspelt keyword is refused."""
    rng = np.random.default_rng(5)
    pos, vel = rng.normal(size=(30, 3)) + 4.0, rng.normal(size=(30, 3))
    by_keywords = render.Renderer(96, 64, legend=False, box=True, arrow_length=0.8, outline=0.0)
    settings = render.RenderSettings(width=96, height=64, legend=False, box=True)
    by_settings = render.Renderer(settings=settings, arrows=render.ArrowSettings(arrow_length=0.8),
                                  outline=0.0)
    try:
        a = by_keywords.render(pos, vel, 10.0)
        b = by_settings.render(pos, vel, 10.0)
        assert np.array_equal(a, b)
        # a different arrow length must change the picture (the comparison can fail)
        by_settings.arrow_length = 1.6
        assert not np.array_equal(a, by_settings.render(pos, vel, 10.0))
    finally:
        by_keywords.close()
        by_settings.close()
    with pytest.raises(TypeError, match="legnd"):
        render.Renderer(96, 64, legnd=False)
