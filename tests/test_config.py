"""Config validation (taichi_school.config): defaults, every error message, ensembles,
overrides, hashing, shipped configs and round trips. Fast; needs no Taichi kernel."""
import json
import re

import numpy as np
import pytest
import yaml

from taichi_school.config import MAX_INTERACTION_CAPACITY, ConfigError, RunConfig, list_shipped_configs, load_config, shipped_config_text, with_overrides


def bad(data, *patterns, overrides=None):
    """load_config(data) must fail with a ConfigError whose text matches every pattern."""
    with pytest.raises(ConfigError) as info:
        load_config(data, overrides)
    text = str(info.value)
    for pattern in patterns:
        assert re.search(pattern, text), f"{pattern!r} not in:\n{text}"
    return info.value


# ------------------------------------------------------------------ defaults

def test_defaults_are_the_papers_values():
    cfg = load_config({})
    m = cfg.model
    assert (m.N, m.N_u, m.lambda_, m.zeta) == (3000, 3, 9.0, 0.5)
    assert (m.r_e, m.r_a, m.v0, m.v_r, m.v_a, m.tau, m.tau0) == (1.0, 5.0, 1.0, 1.0, 5.0, 0.1, 1.0)
    assert m.r_b == pytest.approx(2.0 / 3.0)
    assert cfg.box.L == [40.0, 40.0, 50.0]
    assert cfg.integrator.dt == 0.005
    assert cfg.integrator.t_end == 3000.0 and cfg.integrator.steps is None
    assert cfg.integrator.n_steps == 600_000
    assert cfg.initial.kind == "sphere" and cfg.initial.heading == [1.0, 0.0, 0.0]
    assert cfg.initial.radius is None and cfg.initial.centre is None and cfg.initial.density == 1.0
    assert (cfg.ensemble.replicas, cfg.ensemble.seed, cfg.ensemble.grid) == (1, 0, None)
    assert (cfg.backend.arch, cfg.backend.precision, cfg.backend.threads) == ("cpu", "f64", None)
    assert cfg.output.observe_every == 1.0 and cfg.output.trajectory_every == 10.0
    assert cfg.output.checkpoint_every == 300.0 and cfg.cluster_link_distance == 5.0
    assert cfg.render.every is None and cfg.render.size == [1280, 720]
    assert (cfg.render.fps, cfg.render.quality, cfg.render.snapshot_times) == (30, 7, [])
    assert cfg.name == "config" and cfg.n_replicas == 1
    assert MAX_INTERACTION_CAPACITY == 16


def test_types_are_canonical():
    cfg = load_config({"model": {"lambda": 9, "N": 3e3}, "box": {"L": [40, 40, 50]}})
    assert isinstance(cfg.model.lambda_, float) and isinstance(cfg.model.N, int)
    assert all(isinstance(x, float) for x in cfg.box.L)


def test_sphere_radius_auto_and_explicit():
    cfg = load_config({})
    r = cfg.initial.sphere_radius(3000, 1.0)
    assert 4 / 3 * np.pi * r**3 == pytest.approx(3000.0)
    assert cfg.initial.sphere_radius(3000, 2.0) == pytest.approx(2 * r)
    dense = load_config({"initial": {"density": 8.0}})
    assert dense.initial.sphere_radius(3000, 1.0) == pytest.approx(r / 2)
    assert load_config({"initial": {"radius": 8}}).initial.sphere_radius(3000) == 8.0
    assert cfg.initial.sphere_centre(cfg.box.L) == [20.0, 20.0, 25.0]
    assert load_config({"initial": {"heading": [0, 0, 2]}}).initial.heading_unit() == [0.0, 0.0, 1.0]


# ------------------------------------------------------------------ error messages

def test_unknown_key_top_level():
    bad({"modle": {}}, r"modle: unknown key", r"allowed keys: name, model, box, integrator")


def test_unknown_key_in_section():
    bad({"model": {"foo": 1}}, r"model\.foo: unknown key", r"allowed keys: N, N_u, lambda, zeta, r_e")
    bad({"backend": {"gpu": True}}, r"backend\.gpu: unknown key", r"arch, precision, threads")


def test_wrong_type():
    bad({"model": {"N": "many"}}, r"model\.N = 'many': must be an integer >= 1")
    bad({"model": {"N": True}}, r"model\.N = true: must be an integer")
    bad({"model": {"N": 2.5}}, r"model\.N = 2\.5: must be an integer")
    bad({"model": {"r_a": "far"}}, r"model\.r_a = 'far': must be a number > 0")
    bad({"model": 5}, r"model = 5: must be a mapping")
    bad({"box": {"L": [40, 40]}}, r"box\.L = \[40, 40\]: must be a list of 3 numbers > 0")
    bad({"model": {"tau": float("nan")}}, r"model\.tau = nan: must be a number > 0")


def test_n_u_bounds():
    bad({"model": {"N_u": 0}},
        r"model\.N_u = 0: must be an integer >= 1 and <= 16 \(the compiled maximum\)")
    bad({"model": {"N_u": MAX_INTERACTION_CAPACITY + 1}},
        rf"model\.N_u = {MAX_INTERACTION_CAPACITY + 1}: must be an integer >= 1 and <= 16")
    assert load_config({"model": {"N_u": 16}}).model.N_u == 16


def test_dt_must_be_positive():
    bad({"integrator": {"dt": -1}}, r"integrator\.dt = -1: must be a number > 0")
    bad({"integrator": {"dt": 0}}, r"integrator\.dt = 0: must be a number > 0")


def test_model_lengths():
    bad({"model": {"r_b": 0.9, "r_e": 0.6, "r_a": 0.5}, "box": {"L": [4, 4, 4]}},
        r"model\.r_b = 0\.9 must be <= model\.r_e = 0\.6", r"model\.r_e = 0\.6 must be < model\.r_a = 0\.5")


def test_box_too_small_for_three_cells():
    bad({"model": {"r_e": 2.0, "r_b": 1.0, "r_a": 2.5}, "box": {"L": [5, 40, 40]}, "initial": {"radius": 2}},
        r"box\.L = \[5\.0, 40\.0, 40\.0\]: must hold at least 3 cells of size model\.r_e = 2", r">= 6")


def test_attraction_range_must_respect_minimum_image():
    bad({"box": {"L": [9, 40, 40]}, "initial": {"radius": 3}},
        r"box\.L = \[9\.0, 40\.0, 40\.0\]: min\(box\.L\)/2 = 4\.5 must be >= model\.r_a = 5",
        "minimum-image")


def test_sphere_must_fit_in_the_box():
    bad({"initial": {"radius": 25}}, r"initial\.radius: radius 25 does not fit in box\.L")


def test_both_t_end_and_steps():
    bad({"integrator": {"t_end": 10, "steps": 100}},
        r"integrator\.t_end = 10 and integrator\.steps = 100 are both set")


def test_t_end_must_be_whole_steps():
    bad({"integrator": {"t_end": 1.0001}}, r"integrator\.t_end = 1\.0001: must be a whole number")
    cfg = load_config({"integrator": {"steps": 7}})
    assert cfg.integrator.n_steps == 7 and cfg.integrator.t_end is None
    assert load_config({"integrator": {"t_end": 60, "dt": 0.01}}).integrator.n_steps == 6000


def test_bad_arch_and_precision():
    err = bad({"backend": {"arch": "gpu", "precision": "f16"}},
              r"backend\.arch = 'gpu': must be one of 'cpu', 'cuda', 'vulkan', 'metal'",
              r"backend\.precision = 'f16': must be one of 'f64', 'f32'")
    assert len(err.problems) == 2


def test_every_error_is_reported_once_per_line():
    err = bad({"model": {"N_u": 0, "foo": 1}, "integrator": {"dt": -1}},
              r"3 problems", r"model\.N_u = 0", r"model\.foo: unknown key", r"integrator\.dt = -1")
    assert len(err.problems) == 3


def test_missing_state_file(tmp_path):
    missing = str(tmp_path / "x.npz")
    bad({"initial": {"kind": "file", "path": missing}}, rf"initial\.path = '{re.escape(missing)}': no such file")
    bad({"initial": {"kind": "file"}}, r"initial\.path: required when initial\.kind = 'file'")


def test_state_file_shapes(tmp_path):
    path = tmp_path / "state.npz"
    np.savez(path, positions=np.zeros((10, 3)), velocities=np.zeros((10, 3)))
    base = {"model": {"N": 10}, "initial": {"kind": "file", "path": str(path)}}
    assert load_config(base).initial.path == str(path)
    bad({**base, "model": {"N": 12}}, r"initial\.path = .*positions array has shape \(10, 3\)",
        r"needs \(12, 3\) or \(1, 12, 3\)")
    stacked = tmp_path / "stacked.npz"
    np.savez(stacked, positions=np.zeros((2, 10, 3)), velocities=np.zeros((2, 10, 3)))
    ok = {"model": {"N": 10}, "ensemble": {"replicas": 2}, "initial": {"kind": "file", "path": str(stacked)}}
    assert load_config(ok).n_replicas == 2
    bad({**ok, "ensemble": {"replicas": 3}}, r"has shape \(2, 10, 3\)", r"\(3, 10, 3\)")
    nopos = tmp_path / "nopos.npz"
    np.savez(nopos, velocities=np.zeros((10, 3)))
    bad({**base, "initial": {"kind": "file", "path": str(nopos)}}, r"has no 'positions' array")
    novel = tmp_path / "novel.npz"
    np.savez(novel, positions=np.zeros((10, 3)))
    bad({**base, "initial": {"kind": "file", "path": str(novel)}},
        r"has no 'velocities' array \(a state file needs positions and velocities; it holds: positions\)")


def test_options_of_another_initial_kind():
    bad({"initial": {"kind": "random", "radius": 3}},
        r"initial\.radius: only used with initial\.kind = 'sphere' \(here initial\.kind = 'random'\)")
    bad({"initial": {"kind": "sphere", "path": "a.npz"}}, r"initial\.path: only used with initial\.kind = 'file'")
    bad({"initial": {"kind": "spiral"}}, r"initial\.kind = 'spiral': must be one of 'sphere', 'random', 'file'")
    bad({"initial": {"heading": [0, 0, 0]}}, r"initial\.heading = \[0, 0, 0\]: .*not all zero")
    assert load_config({"initial": {"kind": "random"}}).to_dict()["initial"] == {"kind": "random"}


def test_per_replica_list_length_mismatch():
    bad({"model": {"zeta": [0.1, 0.5]}, "ensemble": {"replicas": 3}},
        r"model\.zeta = \[0\.1, 0\.5\]: a per-replica list needs one value per replica \(ensemble\.replicas = 3\), got 2")
    bad({"model": {"zeta": [0.1]}, "ensemble": {"grid": {"zeta": [0.1, 0.2]}}},
        r"model\.zeta = \[0\.1\]: a per-replica list cannot be combined with ensemble\.grid\.zeta")
    bad({"model": {"N_u": [1, 17]}, "ensemble": {"replicas": 2}}, r"model\.N_u = \[1, 17\]: must be an integer")


def test_grid_errors():
    bad({"ensemble": {"grid": {"zeta": [], "eta": [1]}}},
        r"ensemble\.grid\.eta: unknown key; allowed keys: N_u, lambda, zeta",
        r"ensemble\.grid\.zeta = \[\]: must be a non-empty list of numbers >= 0")
    bad({"ensemble": {"grid": {"N_u": [1, 20]}}}, r"ensemble\.grid\.N_u = \[1, 20\]: .*integers >= 1 and <= 16")
    bad({"ensemble": {"grid": [1, 2]}}, r"ensemble\.grid = \[1, 2\]: must be a mapping")


def test_output_intervals_are_multiples_of_dt():
    bad({"output": {"observe_every": 0.0033}},
        r"output\.observe_every = 0\.0033: must be a positive multiple of integrator\.dt = 0\.005")
    bad({"output": {"trajectory_every": 0.0125}}, r"output\.trajectory_every = 0\.0125: must be a positive multiple")
    bad({"render": {"every": 0.001}}, r"render\.every = 0\.001: must be a positive multiple")
    bad({"render": {"quality": 11}}, r"render\.quality = 11: must be an integer >= 1 and <= 10")
    cfg = load_config({"output": {"trajectory_every": None, "observe_every": 0.5}, "render": {"every": 0.05}})
    assert cfg.trajectory_stride is None and cfg.observe_stride == 100 and cfg.render_stride == 10


def test_missing_config_file_lists_shipped_names(tmp_path):
    bad(str(tmp_path / "nope.yaml"), r"no such config file: '.*nope\.yaml'", r"shipped configs: .*quickstart")


def test_yaml_problems(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text("model:\n  zeta: 0.1\n  zeta: 0.2\n")
    bad(str(path), r"dup\.yaml", r"duplicate key 'zeta'")
    path.write_text("- 1\n- 2\n")
    bad(str(path), r"must hold a mapping of sections")
    path.write_text("model:\n  zeta: 1e-4\n")  # PyYAML alone would read a string
    assert load_config(str(path)).model.zeta == 1e-4


def test_error_names_the_file(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("model:\n  N_u: 0\n")
    bad(path, r"run\.yaml: model\.N_u = 0")


# ------------------------------------------------------------------ overrides

def test_override_with_unknown_key():
    bad({}, r"override model\.foo: unknown key; allowed keys in model: N, N_u, lambda",
        overrides={"model.foo": 1})
    bad({}, r"override modle\.zeta: unknown key; allowed keys: name, model", overrides={"modle.zeta": 1})
    bad({}, r"override model\.N\.x: model\.N is a value, not a section", overrides={"model.N.x": 1})
    bad({}, r"override ensemble\.grid\.eta: unknown key", overrides={"ensemble.grid.eta": [1]})


def test_override_string_values_are_parsed_as_yaml():
    cfg = load_config("quickstart", {"model.zeta": "0.25", "box.L": "[30, 30, 30]", "model.N_u": "2",
                                      "integrator.dt": "1e-3", "output.trajectory_every": "null",
                                      "name": "123", "backend.arch": "cpu"})
    assert cfg.model.zeta == 0.25 and cfg.model.N_u == 2 and cfg.box.L == [30.0, 30.0, 30.0]
    assert cfg.integrator.dt == 1e-3 and cfg.output.trajectory_every is None and cfg.name == "123"
    bad("quickstart", r"model\.zeta = 'abc': must be a number >= 0", overrides={"model.zeta": "abc"})
    bad("quickstart", r"model\.N_u = 0: must be an integer >= 1", overrides={"model.N_u": "0"})


def test_override_replaces_what_sets_the_same_quantity():
    # quickstart sets t_end: an override of steps takes its place instead of clashing
    cfg = load_config("quickstart", {"integrator.steps": 10})
    assert cfg.integrator.steps == 10 and cfg.integrator.t_end is None
    bad("quickstart", r"both set", overrides={"integrator.steps": 10, "integrator.t_end": 60})
    # quickstart sets a sphere radius: switching kind drops it
    assert load_config("quickstart", {"initial.kind": "random"}).initial.radius is None
    grid = load_config({"ensemble": {"grid": {"zeta": [0.1, 0.2]}}}, {"model.zeta": 1.0})
    assert grid.ensemble.grid is None and grid.n_replicas == 1
    # a whole section given as a mapping merges key by key
    merged = load_config("quickstart", {"model": "{zeta: 0.1}"})
    assert merged.model.zeta == 0.1 and merged.model.N == 300
    bad("quickstart", r"override model\.eta: unknown key", overrides={"model": {"eta": 1}})


# ------------------------------------------------------------------ ensembles

def test_grid_expansion_order_and_replica_parameters():
    cfg = load_config({"model": {"zeta": [0.0, 0.1]},  # per replica
                       "ensemble": {"replicas": 2, "grid": {"lambda": [5, 9], "N_u": [1, 2, 3]}}})
    assert cfg.n_replicas == 2 * 2 * 3
    p = cfg.replica_parameters()
    assert p["N_u"].dtype == np.int32 and p["lambda"].dtype == np.float64 and p["zeta"].dtype == np.float64
    expected = [(nu, lam, z) for nu in (1, 2, 3) for lam in (5.0, 9.0) for z in (0.0, 0.1)]
    assert list(zip(p["N_u"].tolist(), p["lambda"].tolist(), p["zeta"].tolist())) == expected
    assert cfg.ensemble.grid == {"N_u": [1, 2, 3], "lambda": [5.0, 9.0]}


def test_grid_points_repeat_replicas_consecutively():
    cfg = load_config({"ensemble": {"replicas": 3, "grid": {"zeta": [0.1, 1.0]}}, "model": {"N_u": 1}})
    p = cfg.replica_parameters()
    assert p["zeta"].tolist() == [0.1, 0.1, 0.1, 1.0, 1.0, 1.0]
    assert p["N_u"].tolist() == [1] * 6 and p["lambda"].tolist() == [9.0] * 6


def test_replica_seeds():
    cfg = load_config({"ensemble": {"replicas": 4, "seed": 7}})
    seeds = cfg.replica_seeds()
    assert len(seeds) == 4 and len(set(seeds)) == 4 and all(isinstance(s, int) for s in seeds)
    assert seeds[2] == int(np.random.SeedSequence([7, 2]).generate_state(1)[0])
    assert load_config({"ensemble": {"replicas": 2, "seed": 7}}).replica_seeds() == seeds[:2]
    assert load_config({"ensemble": {"replicas": 2, "seed": 8}}).replica_seeds() != seeds[:2]


# ------------------------------------------------------------------ hashing and round trips

def test_hash8_stable_across_key_order_and_sensitive_to_values():
    a = load_config({"model": {"zeta": 1.0, "N": 300}, "box": {"L": [20, 20, 20]}})
    b = load_config({"box": {"L": [20.0, 20.0, 20.0]}, "model": {"N": 300, "zeta": 1}})
    assert a.canonical_json() == b.canonical_json() and a.hash8() == b.hash8()
    assert re.fullmatch(r"[0-9a-f]{8}", a.hash8())
    assert load_config({"model": {"zeta": 1.0000001, "N": 300}, "box": {"L": [20, 20, 20]}}).hash8() != a.hash8()
    assert json.loads(a.canonical_json())["model"]["lambda"] == 9.0
    assert " " not in a.canonical_json()


@pytest.mark.parametrize("name", list_shipped_configs())
def test_every_shipped_config_loads_and_round_trips(name):
    cfg = load_config(name)
    assert load_config(name + ".yaml") == cfg
    assert load_config(cfg.to_dict()) == cfg
    assert load_config(yaml.safe_load(cfg.to_yaml())) == cfg
    assert cfg.name == name.split("/")[-1]
    text = shipped_config_text(name)
    assert text.startswith("#")


def test_shipped_configs():
    names = list_shipped_configs()
    assert "quickstart" in names
    paper = [n for n in names if n.startswith("paper/")]
    assert sorted(paper) == sorted(f"paper/nu{nu}_lambda9_zeta{z}" for nu in (1, 3)
                                   for z in ("0.1", "0.5", "1.0", "2.0"))
    for n in paper:
        cfg = load_config(n)
        nu, zeta = re.match(r"paper/nu(\d)_lambda9_zeta([\d.]+)", n).groups()
        assert (cfg.model.N, cfg.model.N_u, cfg.model.lambda_, cfg.model.zeta) == (3000, int(nu), 9.0, float(zeta))
        assert cfg.box.L == [40.0, 40.0, 50.0] and cfg.integrator.dt == 0.005 and cfg.integrator.n_steps == 600_000
        assert cfg.initial.kind == "sphere" and cfg.initial.radius is not None
    q = load_config("quickstart")
    assert (q.model.N, q.box.L, q.integrator.t_end, q.render.size) == (300, [20.0] * 3, 60.0, [640, 360])


def test_round_trip_of_a_rich_config(tmp_path):
    state = tmp_path / "s.npz"
    np.savez(state, positions=np.zeros((50, 3)), velocities=np.zeros((50, 3)))
    cfgs = [
        load_config({"name": "rich", "model": {"N": 50, "N_u": [1, 2], "lambda": [5, 9]},
                     "ensemble": {"replicas": 2, "seed": 3, "grid": {"zeta": [0.0, 2.0]}},
                     "integrator": {"steps": 100}, "initial": {"centre": [1, 2, 3], "density": 2},
                     "backend": {"threads": 2, "precision": "f32"}, "render": {"snapshot_times": [0.1, 0.5]},
                     "output": {"cluster_link_distance": 2.5}}),
        load_config({"model": {"N": 50}, "initial": {"kind": "file", "path": str(state)}}),
        load_config({"initial": {"kind": "random"}}),
    ]
    for cfg in cfgs:
        assert load_config(cfg.to_dict()) == cfg
        assert load_config(cfg.to_dict()).hash8() == cfg.hash8()
        path = tmp_path / f"{cfg.name}.yaml"
        path.write_text(cfg.to_yaml())
        assert load_config(path) == cfg
    assert cfgs[0].n_replicas == 4 and cfgs[0].cluster_link_distance == 2.5
    assert with_overrides(cfgs[0], {"model.N": 60}).model.N == 60


def test_name_defaults_to_file_stem(tmp_path):
    path = tmp_path / "my_run.yaml"
    path.write_text("# a run\nmodel:\n  N: 100\n")
    assert load_config(path).name == "my_run"
    path.write_text("name: other\n")
    assert load_config(str(path)).name == "other"
    bad({"name": "a/b"}, r"name = 'a/b': must be a non-empty string")


def test_runconfig_is_immutable_and_direct_construction_raises_configerror():
    cfg = load_config({})
    with pytest.raises(Exception):
        cfg.model.N = 5
    with pytest.raises(ConfigError, match=r"model\.N_u = 0"):
        RunConfig(model={"N_u": 0})
    with pytest.raises(ConfigError, match=r"foo: unknown key"):
        RunConfig.model_validate({"foo": 1})


# ------------------------------------------------------------------ analysis section (online measurements)

def test_analysis_section_defaults_are_off_and_left_out_of_the_hash():
    cfg = load_config({})
    a = cfg.analysis
    assert (a.start, a.msd_every, a.msd_levels, a.msd_per_level) == (0.0, None, None, 16)
    assert (a.density_every, a.density_bins, a.density_x_range, a.density_z_range) == (
        None, [60, 60], [-15.0, 15.0], [-15.0, 15.0])
    assert a.swirl_every is None and not a.enabled
    assert "analysis" not in cfg.to_dict() and "analysis" not in cfg.canonical_json()
    # spelling the defaults out changes nothing, so older run folders keep their hash
    spelled = load_config({"analysis": {"msd_per_level": 16, "density_bins": 60}})
    assert spelled == cfg and spelled.hash8() == cfg.hash8()


def test_analysis_section_round_trip_overrides_and_strides():
    cfg = load_config({"analysis": {"msd_every": 0.01, "density_every": 1, "density_bins": [40, 30],
                                    "start": 2500}})
    assert cfg.analysis.enabled and cfg.to_dict()["analysis"]["density_bins"] == [40, 30]
    assert load_config(cfg.to_dict()) == cfg and load_config(yaml.safe_load(cfg.to_yaml())) == cfg
    # a recording setting: the same physics, the same hash (a run keeps its settings)
    assert cfg.hash8() == load_config({}).hash8() and cfg.to_dict() != load_config({}).to_dict()
    assert (cfg.analysis_stride("msd_every"), cfg.analysis_stride("density_every"),
            cfg.analysis_stride("swirl_every")) == (2, 200, None)
    over = load_config({}, {"analysis.swirl_every": "0.5", "analysis.density_x_range": "[-10, 10]"})
    assert over.analysis.swirl_every == 0.5 and over.analysis.density_x_range == [-10.0, 10.0]


def test_analysis_section_errors():
    bad({"analysis": {"msd_every": 0.0123}},
        r"analysis\.msd_every = 0\.0123: must be a positive multiple of integrator\.dt = 0\.005")
    bad({"analysis": {"msd_per_level": 6.5}}, r"analysis\.msd_per_level = 6\.5: must be an even integer >= 4")
    bad({"analysis": {"msd_levels": 0}}, r"analysis\.msd_levels = 0: must be an integer >= 1 or null")
    bad({"analysis": {"density_bins": [10]}}, r"analysis\.density_bins = \[10\]: must be an integer >= 1 or "
                                             r"a list of 2")
    bad({"analysis": {"density_z_range": [2, 2]}}, r"analysis\.density_z_range = \[2, 2\]: must be a list "
                                                  r"\[low, high\]")
    bad({"analysis": {"start": -1}}, r"analysis\.start = -1: must be a number >= 0")
    bad({"analysis": {"msd": 1}}, r"analysis\.msd: unknown key; allowed keys: start, msd_every")


# ------------------------------------------------------------------ render.replicas

def test_render_replicas_default_is_left_out_of_the_hash():
    cfg = load_config({"ensemble": {"replicas": 3}})
    assert cfg.render.replicas == "first" and cfg.render_replicas == [0]
    assert "replicas" not in cfg.to_dict()["render"]
    spelled = load_config({"ensemble": {"replicas": 3}, "render": {"replicas": "first"}})
    assert spelled == cfg and spelled.hash8() == cfg.hash8()
    every = load_config({"ensemble": {"replicas": 3}, "render": {"replicas": "all"}})
    assert every.render_replicas == [0, 1, 2] and every.hash8() == cfg.hash8()  # not physics
    some = load_config({"ensemble": {"replicas": 3}, "render": {"replicas": [2, 0, 2]}})
    assert some.render.replicas == [0, 2] and some.render_replicas == [0, 2]
    assert load_config(some.to_dict()) == some
    assert load_config("quickstart", {"render.replicas": "all"}).render_replicas == [0]


def test_render_replicas_mistakes():
    bad({"render": {"replicas": "some"}}, r"render\.replicas = 'some': must be 'first', 'all' or")
    bad({"render": {"replicas": []}}, r"render\.replicas = \[\]: must be")
    bad({"render": {"replicas": [-1]}}, r"render\.replicas = \[-1\]: must be")
    bad({"render": {"replicas": [0, 2]}, "ensemble": {"replicas": 2}},
        r"render\.replicas = \[0, 2\]: replica indices must be < the number of replicas \(2\)")


# ------------------------------------------------------------------ the config package's tables

def _leaf_keys(schema, node=None, prefix=()):
    """Dotted key parts of every value (non-section) field of the JSON schema."""
    from taichi_school.config import messages
    defs = schema["$defs"]
    section = messages._section(node or schema, defs)
    out = []
    for key, sub in section["properties"].items():
        inner = messages._section(sub, defs)
        if inner is not None and "expected" not in messages._resolve(sub, defs):
            out.extend(_leaf_keys(schema, sub, prefix + (key,)))
        else:
            out.append(prefix + (key,))
    return out


HOSTILE = [None, True, "x", "", -1, 0, 2.5, 17, 3e30, float("nan"), float("inf"), [], [0], [-1, "a"], [0, 0, 0],
           [1, 2, 3, 4], [2, 1], {}, {"a": 1}, {"zeta": []}, {"eta": 1}, [1.5] * 1000, "first", "x" * 1000]


def test_messages_table_covers_every_error_the_schema_raises():
    from pydantic import BaseModel, ValidationError

    from taichi_school.config import messages
    schema = RunConfig.model_json_schema(by_alias=True)
    leaves = _leaf_keys(schema)
    assert ("model", "N_u") in leaves and ("ensemble", "grid") in leaves and ("render", "size") in leaves
    seen = set()
    for parts in leaves:
        for value in HOSTILE:
            data = {parts[0]: value} if len(parts) == 1 else {parts[0]: {parts[1]: value}}
            try:  # pydantic's own errors (RunConfig.__init__ would turn them into a ConfigError)
                BaseModel.__init__(RunConfig.model_construct(), **data)
            except ValidationError as exc:
                kinds = {e["type"] for e in exc.errors()}
                assert kinds <= set(messages.MESSAGES), (parts, value, kinds - set(messages.MESSAGES))
                seen |= kinds
                lines = messages.problem_lines(exc, data, RunConfig)
                assert lines and all(len(line) < 400 for line in lines), lines
                assert all("valid value" not in line for line in lines), lines
    assert {"int_type", "int_from_float", "float_type", "finite_number", "greater_than", "greater_than_equal",
            "less_than_equal", "literal_error", "too_short", "too_long", "list_type", "extra_forbidden",
            "multiple_of", "all_zero", "not_increasing", "run_name"} <= seen


def test_field_descriptions_come_from_the_declared_constraints():
    from taichi_school.config import messages
    schema = RunConfig.model_json_schema(by_alias=True)
    defs = schema["$defs"]

    def text(section, key, kinds=()):
        return messages.describe(defs[section]["properties"][key], defs, frozenset(kinds))
    assert text("ModelConfig", "N") == "an integer >= 1"
    assert text("ModelConfig", "N_u") == ("an integer >= 1 and <= 16 (the compiled maximum) "
                                          "or a list of them (one per replica)")
    assert text("ModelConfig", "zeta", {"too_short"}) == "a number >= 0 or a non-empty list of them (one per replica)"
    assert text("IntegratorConfig", "t_end") == "a number > 0 or null"
    assert text("BoxConfig", "L") == "a list of 3 numbers > 0"
    assert text("InitialConfig", "heading") == "a list of 3 numbers, not all zero"
    assert text("BackendConfig", "arch") == "one of 'cpu', 'cuda', 'vulkan', 'metal'"
    assert text("AnalysisConfig", "density_bins") == "an integer >= 1 or a list of 2 integers >= 1 ([n_x, n_z])"
    assert text("AnalysisConfig", "msd_per_level").startswith("an even integer >= 4 (values kept per level")


def test_hostile_values_give_short_messages_quickly():
    import time
    start = time.perf_counter()
    huge = list(range(10**6))
    deep = [1]
    for _ in range(100):
        deep = [deep]
    for data in ({"box": {"L": huge}}, {"model": {"zeta": ["x"] * 10**6}}, {"name": "n/" * 10**6},
                 {"model": {"N": deep}}, {"ensemble": {"grid": {"zeta": huge[:10**5] + ["x"]}}},
                 {"model": {"N_u": 10**10000}}):
        err = bad(data)
        assert all(len(line) < 300 for line in err.problems), err.problems
    assert time.perf_counter() - start < 5.0


def test_a_new_per_replica_parameter_needs_only_its_field_type():
    """What typing model.v_a as ``PerReplica[...]`` in config/schema.py would give."""
    from pydantic import Field

    from taichi_school.config import EnsembleConfig, ModelConfig, ensemble
    from taichi_school.config.ensemble import PerReplica
    from taichi_school.config.fields import PosFloat

    class ModelWithVa(ModelConfig):
        v_a: PerReplica[PosFloat] = 5.0          # the one edit (here in a subclass)

    class EnsembleWithVa(EnsembleConfig):        # what EnsembleConfig derives from ModelConfig
        grid: ensemble.grid_field_type(ModelWithVa) = None

    class RunWithVa(RunConfig):
        model: ModelWithVa = Field(default_factory=ModelWithVa)
        ensemble: EnsembleWithVa = Field(default_factory=EnsembleWithVa)

    assert [p.key for p in ensemble.control_parameters(ModelConfig)] == ["N_u", "lambda", "zeta"]
    assert [(p.key, p.dtype) for p in ensemble.control_parameters(ModelWithVa)] == [
        ("N_u", np.int32), ("lambda", np.float64), ("zeta", np.float64), ("v_a", np.float64)]
    # a scalar keeps the canonical JSON (and so every hash)
    assert RunWithVa.model_validate({"name": "x"}).canonical_json() == load_config({"name": "x"}).canonical_json()
    cfg = RunWithVa.model_validate({"model": {"v_a": [4, 6]}, "ensemble": {"replicas": 2, "grid": {"zeta": [0.1, 1]}}})
    p = cfg.replica_parameters()
    assert list(p) == ["N_u", "lambda", "zeta", "v_a"] and p["v_a"].dtype == np.float64
    assert p["v_a"].tolist() == [4.0, 6.0, 4.0, 6.0] and p["zeta"].tolist() == [0.1, 0.1, 1.0, 1.0]
    grid = RunWithVa.model_validate({"ensemble": {"grid": {"v_a": [3, 4], "N_u": [1, 2]}}})
    assert grid.n_replicas == 4 and grid.replica_parameters()["v_a"].tolist() == [3.0, 4.0, 3.0, 4.0]
    with pytest.raises(ConfigError) as info:
        RunWithVa.model_validate({"model": {"v_a": [4, -1], "zeta": [1, 2]}, "ensemble": {"grid": {"eta": [1]}}})
    assert info.value.problems == [
        "model.v_a = [4, -1]: must be a number > 0 or a list of them (one per replica)",
        "ensemble.grid.eta: unknown key; allowed keys: N_u, lambda, zeta, v_a"]
    with pytest.raises(ConfigError, match=r"model\.v_a = \[4\.0, 6\.0\]: a per-replica list cannot be combined "
                                          r"with ensemble\.grid\.v_a"):
        RunWithVa.model_validate({"model": {"v_a": [4, 6]}, "ensemble": {"replicas": 2, "grid": {"v_a": [1]}}})


# ------------------------------------------------------------------ hostile or mistaken input (issue 9)

@pytest.mark.parametrize("text", ["", "# only a comment\n", "null\n", "---\n...\n", "~\n", "{}\n"])
def test_an_empty_config_file_is_refused(tmp_path, text):
    """An empty file used to run the paper's defaults (N = 3000, t_end = 3000) silently."""
    path = tmp_path / "empty.yaml"
    path.write_text(text)
    err = bad(str(path), r"^.*empty\.yaml: the config is empty: give at least one key",
              r"N = 3000 agents for t_end = 3000", r"write `model: \{\}`")
    assert err.problems == [err.problems[0]] and "\n" not in err.problems[0]
    path.write_text("model: {}\n")  # the defaults, asked for
    assert load_config(path).canonical_json() == load_config({"name": "empty"}).canonical_json()
    assert load_config({}).model.N == 3000  # a dict {} still means the defaults


def test_an_empty_config_file_is_one_line_and_exit_2_on_the_command_line(tmp_path, monkeypatch, capsys):
    from taichi_school import cli
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty.yaml").write_text("# nothing yet\n")
    assert cli.main(["run", "empty.yaml"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "empty.yaml: the config is empty" in err, err
    assert not (tmp_path / "renders").exists()


def test_an_oversized_config_file_is_refused_before_it_is_parsed(tmp_path, monkeypatch):
    import time

    from taichi_school.config import yamlfile as load

    def no_parsing(*args, **kwargs):
        raise AssertionError("the file was parsed")

    path = tmp_path / "big.yaml"
    path.write_text("model:\n  zeta: [" + ",".join(["0.5"] * 499_999) + "]\n")  # 2 MB of valid YAML
    size = path.stat().st_size
    assert size > 2_000_000
    monkeypatch.setattr(load._Loader, "__init__", no_parsing)
    start = time.perf_counter()
    bad(str(path), rf"big\.yaml: the file is 2\.0 MB \({size} bytes\), over the limit of 1 MB "
                   r"\(1000000 bytes\) for a config file")
    assert time.perf_counter() - start < 1.0
    monkeypatch.undo()
    # just under the limit is read
    path.write_text("# padding\n" * 99_990 + "model: {N: 10}\n")
    assert path.stat().st_size <= 1_000_000 and load_config(path).model.N == 10
    # an override's text has the same limit
    bad({}, r"override model\.zeta: the value is 1000001 characters long, over the limit of 1000000",
        overrides={"model.zeta": " " * 1_000_001})


def _sequence_bomb(levels: int) -> str:
    """9^levels values in a few hundred bytes of YAML."""
    nested = "&a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"
    for i in range(1, levels):
        nested = f"&a{i} [{nested}, " + ", ".join([f"*a{i - 1}"] * 8) + "]"
    return nested


def _mapping_bomb(levels: int) -> str:
    nested = "&a0 {" + ", ".join(f"k{j}: 1" for j in range(9)) + "}"
    for i in range(1, levels):
        nested = f"&a{i} {{k0: {nested}, " + ", ".join(f"k{j}: *a{i - 1}" for j in range(1, 9)) + "}"
    return nested


def test_a_yaml_alias_bomb_is_refused_before_it_is_built(tmp_path):
    """A few hundred bytes of aliases stand for 9^9 = 387 million values: the render.camera
    one took 14 s and 900 MB before this check, and the issue saw 44 s for model.N."""
    import time
    path = tmp_path / "bomb.yaml"
    cases = [("model:\n  N: " + _sequence_bomb(9), r"model\.N\[[][0-9\[]*: YAML aliases expand"),
             ("render:\n  camera: " + _mapping_bomb(9), r"render\.camera\.k0[.k0-9]*: YAML aliases expand"),
             ("render:\n  snapshot_times: " + _sequence_bomb(9), r"render\.snapshot_times\["),
             ("\n".join(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}" if i else "1"] * 9) + "]" for i in range(9)),
              r"a4\[0\]: YAML aliases expand")]
    for text, where in cases:
        path.write_text(text + "\n")
        start = time.perf_counter()
        err = bad(str(path), r"bomb\.yaml: ", where,
                  r"YAML aliases expand the config by more than 10000 values \(an alias bomb\?\)")
        assert time.perf_counter() - start < 1.0 and len(err.problems) == 1 and len(str(err)) < 300
    # ... and in an override's value
    bad({}, r"override render\.camera\.k0[.k0-9]*: YAML aliases expand the config by more than 10000",
        overrides={"render.camera": _mapping_bomb(9)})
    # a few aliases are fine
    path.write_text("analysis:\n  density_x_range: &r [-10, 10]\n  density_z_range: *r\n")
    assert load_config(path).analysis.density_z_range == [-10.0, 10.0]


def test_recursive_deep_and_unhashable_yaml_is_one_line(tmp_path):
    path = tmp_path / "odd.yaml"
    for text, pattern in (("model: &m {N: *m}\n", r"odd\.yaml: model\.N: a value that contains itself"),
                          ("model:\n  N: " + "[" * 40 + "]" * 40 + "\n",
                           r"model\.N(\[0\]){30}: lists and mappings nested more than 32 levels deep"),
                          ("model:\n  N: " + "[" * 100_000 + "]" * 100_000 + "\n", r"odd\.yaml: not valid YAML"),
                          ("? [1]\n: 2\n", r"odd\.yaml: not valid YAML: a list cannot be a key")):
        path.write_text(text)
        err = bad(str(path), pattern)
        assert len(err.problems) == 1 and len(str(err)) < 400, str(err)


def test_dict_configs_that_contain_themselves_or_share_a_bomb_are_one_line():
    import time
    loop: dict = {}
    loop["model"] = loop
    bad(loop, r"^model: a value that contains itself$")
    bomb = [1] * 9
    for _ in range(9):
        bomb = [bomb] * 9   # 9^10 values, all shared
    start = time.perf_counter()
    bad({"model": {"N": bomb}}, r"model\.N[\[\]0-9]*: shared objects expand the config by more than 10000")
    bad({"render": {"camera": bomb}}, r"render\.camera[\[\]0-9]*: shared objects expand")
    bad({}, r"override render\.camera[\[\]0-9]*: shared objects expand", overrides={"render.camera": bomb})
    assert time.perf_counter() - start < 1.0


def test_format_value_renders_only_what_it_shows():
    from taichi_school.config.messages import format_value
    rendered = []

    class Leaf:
        def __repr__(self):
            rendered.append(self)
            return "leaf"

    for value in ({Leaf() for _ in range(10**5)}, frozenset(Leaf() for _ in range(10**5)),
                  [[Leaf() for _ in range(10**5)]] * 10, {"a": {Leaf(): Leaf() for _ in range(10**5)}}):
        rendered.clear()
        text = format_value(value)
        assert len(text) <= 80 and len(rendered) < 40, (text, len(rendered))
    assert format_value({1}) == "{1}" and format_value(frozenset()) == "{}"
    assert format_value(b"x" * 10**7) == "b'" + "x" * 75 + "..."
    rendered.clear()
    bad({"model": {"N": {Leaf() for _ in range(10**5)}}}, r"model\.N = \{leaf, leaf, .*: must be an integer")
    assert len(rendered) < 40


def test_dt_must_keep_the_attraction_period():
    """dt = 0.5 > tau = 0.1 was accepted (the run blew up at t = 0.5); the timer rule holds an
    agent on for round(tau/dt), at least 1, steps (docs/model.md §2.2)."""
    err = bad({"integrator": {"dt": 0.5}},
              r"^integrator\.dt = 0\.5 is longer than model\.tau = 0\.1: an attraction period must last at "
              r"least one step, so integrator\.dt must be <= model\.tau \(the timer rule holds an agent on for "
              r"round\(tau/dt\), at least 1, steps per period \(docs/model\.md §2\.2\): here 1 step = 0\.5, "
              r"not model\.tau = 0\.1\)$")
    assert len(err.problems) == 1
    bad({"model": {"tau": 0.001}}, r"integrator\.dt = 0\.005 is longer than model\.tau = 0\.001")
    bad({"integrator": {"dt": 0.2, "steps": 5}, "output": {"observe_every": 0.2, "trajectory_every": None}},
        r"integrator\.dt = 0\.2 is longer than model\.tau = 0\.1")
    bad({}, r"integrator\.dt = 0\.5 is longer than model\.tau = 0\.1", overrides={"integrator.dt": "0.5"})
    # too coarse: tau/dt not a whole number, so every period would be round(tau/dt) steps
    err = bad({"integrator": {"dt": 0.03, "steps": 10}, "output": {"observe_every": 0.3, "trajectory_every": None}},
              r"^model\.tau = 0\.1: must be a whole number of steps of integrator\.dt = 0\.03 "
              r"\(tau/dt = 3\.333333333; the timer rule .*: here 3 steps = 0\.09, not model\.tau = 0\.1\)$")
    assert len(err.problems) == 1
    bad({"integrator": {"dt": 0.07, "steps": 10}, "output": {"observe_every": 0.7, "trajectory_every": None}},
        r"model\.tau = 0\.1: must be a whole number of steps of integrator\.dt = 0\.07 \(tau/dt = 1\.428571429; "
        r".*here 1 step = 0\.07")
    # whole numbers of steps, one step included, are fine
    for dt, tau in ((0.1, 0.1), (0.005, 0.1), (0.01, 0.1), (0.02, 0.1), (1e-3, 0.1), (0.005, 0.05), (0.05, 0.15)):
        steps = {"integrator": {"dt": dt, "steps": 3}, "output": {"observe_every": dt, "trajectory_every": None}}
        assert load_config({**steps, "model": {"tau": tau}}).model.tau == tau
