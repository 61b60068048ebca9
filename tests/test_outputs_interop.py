"""The run's files as the field's tools read them: observables.h5 and analysis.h5 through
xarray (named dimensions, coordinates, units), trajectory GSD through gsd, freud and OVITO
(headings, body size, P and M), and the centre of mass of both in one frame."""
from __future__ import annotations

import os
import shutil
import stat

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
xr = pytest.importorskip("xarray")
pytest.importorskip("h5netcdf")
gsd_hoomd = pytest.importorskip("gsd.hoomd")

import taichi_school as ts  # noqa: E402
from taichi_school import run as run_mod  # noqa: E402
from taichi_school.engine.geometry import periodic_centre_of_mass  # noqa: E402
from taichi_school.files import usual_mode  # noqa: E402
from taichi_school.writers.observables_h5 import ObservablesWriter  # noqa: E402
from taichi_school.writers.trajectory_gsd import BODY_LENGTH, heading_quaternions  # noqa: E402
from conftest import tiny_config  # noqa: E402

L = np.array([12.0, 12.0, 12.0])  # > 2 link distances: freud's AABB query needs it
CFG = tiny_config("interop", N=40, t_end=0.5, replicas=2, box={"L": [12, 12, 12]},
                  model={"N_u": [3, 2], "zeta": [0.5, 1.5]},
                  analysis={"start": 0.0, "msd_every": 0.05, "density_every": 0.1, "swirl_every": 0.1,
                            "density_bins": [8, 6], "density_x_range": [-4, 4],
                            "density_z_range": [-3, 3]})


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("interop") / "run"
    result = run_mod.run(ts.load_config(CFG), folder, progress="none", log_result=False)
    assert result.status == "completed", result.message
    return folder


def open_xr(path, group=None):
    return xr.open_dataset(path, engine="h5netcdf", group=group)


def assert_labelled(ds, where):
    """No phony dimension; units and a description on every variable and coordinate."""
    assert not [d for d in ds.dims if str(d).startswith("phony_dim")], (where, dict(ds.sizes))
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert var.attrs.get("units"), (where, name)
        assert var.attrs.get("description"), (where, name)


def assert_every_dataset_described(path):
    """Every HDF5 dataset (also the replicas' table and the dimensions) has units and a
    description."""
    missing = []
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and not (obj.attrs.get("units")
                                                       and obj.attrs.get("description")):
                missing.append(name)
        f.visititems(visit)
    assert not missing, (path.name, missing)


def rotate_ex(q):
    """R(q) e_x for unit quaternions q = (w, x, y, z), (N, 4) -> (N, 3)."""
    w, x, y, z = (q[:, k].astype(np.float64) for k in range(4))
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=1)


# --------------------------------------------------------------------------- HDF5 via xarray

def test_observables_h5_opens_as_a_labelled_dataset(run_folder):
    cfg = ts.load_config(CFG)
    path = run_folder / "observables.h5"
    with open_xr(path) as ds, h5py.File(path, "r") as f:
        T, R = f["t"].shape[0], 2
        assert dict(ds.sizes) == {"t": T, "replica": R, "component": 3, "axis": 3}
        assert_labelled(ds, "observables.h5")
        assert "t" in ds.indexes and np.array_equal(ds["t"].values, f["t"][()])
        assert ds["t"].attrs["units"] == "tau0"
        assert ds["step"].dims == ("t",) and "step" in ds.coords
        assert np.array_equal(ds["replica"].values, np.arange(R))
        for key, values in cfg.replica_parameters().items():
            assert key in ds.coords and ds[key].dims == ("replica",), key
            assert np.array_equal(ds[key].values, values), key
        assert np.array_equal(ds["seed"].values, cfg.replica_seeds())
        assert ds["P"].dims == ("t", "replica", "component")
        assert ds["axes"].dims == ("t", "replica", "axis", "component")
        assert ds["P_abs"].dims == ("t", "replica") and ds["R_o"].attrs["units"] == "r_e"
        assert np.array_equal(ds["P_abs"].values, f["P_abs"][()])
        assert "frame" in ds["centre_of_mass"].attrs and "L/2" in ds["centre_of_mass"].attrs["frame"]
        table = ds[["P_abs", "M_abs"]].to_dataframe()  # pandas, one row per (t, replica)
        assert len(table) == T * R and list(table.index.names) == ["t", "replica"]
    assert_every_dataset_described(path)
    with open_xr(path, "replicas") as reps:
        assert_labelled(reps, "replicas")
        assert set(reps.coords) == set(cfg.replica_parameters()) | {"seed"}


def test_analysis_h5_groups_open_as_labelled_datasets(run_folder):
    path = run_folder / "analysis.h5"
    assert_every_dataset_described(path)
    with open_xr(path) as root:
        assert_labelled(root, "analysis.h5")
        assert np.array_equal(root["replica"].values, [0, 1]) and "zeta" in root.coords
    with open_xr(path, "msd") as msd:
        assert_labelled(msd, "msd")
        assert msd["msd"].dims == ("replica", "lags") and "lags" in msd.indexes
        assert msd["lags"].attrs["units"] == "tau0" and msd["msd"].attrs["units"] == "r_e^2"
    with open_xr(path, "density") as dens:
        assert_labelled(dens, "density")
        assert dens["f"].dims == ("replica", "x_P", "z") and dens.sizes["x_P"] == 8
        edges = dens["x_edges"].values
        assert np.allclose(dens["x_P"].values, 0.5 * (edges[1:] + edges[:-1]))
        assert dens["n_snapshots"].dims == ("replica",) and dens["f"].attrs["units"] == "r_e^-2"
    with open_xr(path, "swirl") as swirl, h5py.File(path, "r") as f:
        assert_labelled(swirl, "swirl")
        assert swirl["w"].dims == ("t", "replica") and "t" in swirl.indexes and "step" in swirl.coords
        assert np.array_equal(swirl["w"].values, f["swirl/w"][()])


def test_dimension_scales_survive_the_resume_cut(run_folder, tmp_path):
    """The resume path (reopen, cut every series back) keeps the scales and coordinates."""
    cfg = ts.load_config(CFG)
    shutil.copy(run_folder / "observables.h5", tmp_path / "observables.h5")
    writer = ObservablesWriter(cfg, tmp_path)
    writer.open(None, 4)
    writer.close()
    with open_xr(tmp_path / "observables.h5") as ds, open_xr(run_folder / "observables.h5") as ref:
        assert dict(ds.sizes) == {"t": 4, "replica": 2, "component": 3, "axis": 3}
        assert_labelled(ds, "resumed")
        assert np.array_equal(ds["P"].values, ref["P"].values[:4])
        assert np.array_equal(ds["zeta"].values, ref["zeta"].values)


# --------------------------------------------------------------------------- GSD

def test_heading_quaternions_rotate_ex_onto_the_heading():
    rng = np.random.default_rng(5)
    v = rng.normal(size=(200, 3))
    v[0] = (-2.0, 0.0, 0.0)                  # exactly antiparallel to e_x
    v[1] = (-1.0, 1e-9, -2e-9)              # nearly antiparallel
    v[2] = (3.0, 0.0, 0.0)                  # along e_x
    v[3] = 0.0                              # no heading
    q = heading_quaternions(v)
    assert q.shape == (200, 4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    heading = v[4:] / np.linalg.norm(v[4:], axis=1, keepdims=True)
    assert np.allclose(rotate_ex(q[4:]), heading, atol=1e-13)
    assert np.allclose(rotate_ex(q[:3]), [[-1, 0, 0], v[1] / np.linalg.norm(v[1]), [1, 0, 0]], atol=1e-13)
    assert np.array_equal(q[2], [1, 0, 0, 0]) and np.array_equal(q[3], [1, 0, 0, 0])


def test_gsd_frames_carry_headings_body_length_and_order(run_folder):
    with h5py.File(run_folder / "observables.h5", "r") as f:
        steps = list(f["step"][()])
        P, M, P_abs = f["P"][()], f["M"][()], f["P_abs"][()]
    for r in range(2):
        path = run_folder / f"trajectory-r{r:03d}.gsd"
        assert stat.S_IMODE(os.stat(path).st_mode) == usual_mode()
        with gsd_hoomd.open(str(path), "r") as traj:
            assert len(traj) == 3
            for frame in traj:
                v = frame.particles.velocity.astype(np.float64)
                q = frame.particles.orientation
                assert q.dtype == np.float32 and q.shape == (40, 4)
                heading = v / np.linalg.norm(v, axis=1, keepdims=True)
                assert np.max(np.abs(rotate_ex(q) - heading)) < 1e-6
                assert np.allclose(frame.particles.diameter, BODY_LENGTH)
                k = steps.index(frame.configuration.step)
                np.testing.assert_allclose(frame.log["taichi_school/P"], P[k, r], rtol=0, atol=1e-14)
                np.testing.assert_allclose(frame.log["taichi_school/M"], M[k, r], rtol=0, atol=1e-14)
                np.testing.assert_allclose(frame.log["taichi_school/P_abs"], [P_abs[k, r]], rtol=0,
                                           atol=1e-14)


def test_centre_of_mass_agrees_with_the_gsd_frame(run_folder):
    """observables.h5's r_G is in the [0, L) frame; the GSD frame's (position + image L) is
    shifted by -L/2: the two agree at every frame's step, images included."""
    with h5py.File(run_folder / "observables.h5", "r") as f:
        steps, com = list(f["step"][()]), f["centre_of_mass"][()]
    for r in range(2):
        with gsd_hoomd.open(str(run_folder / f"trajectory-r{r:03d}.gsd"), "r") as traj:
            for frame in traj:
                box = np.asarray(frame.configuration.box[:3], dtype=np.float64)
                unwrapped = (frame.particles.position.astype(np.float64)
                             + frame.particles.image.astype(np.float64) * box)
                k = steps.index(frame.configuration.step)
                gsd_com = periodic_centre_of_mass(unwrapped, L)
                np.testing.assert_allclose(gsd_com, com[k, r] - L / 2, atol=1e-5)


def test_freud_reads_box_images_and_clusters(run_folder):
    freud = pytest.importorskip("freud")
    with h5py.File(run_folder / "observables.h5", "r") as f:
        steps, n_clusters = list(f["step"][()]), f["n_clusters"][()]
        link = float(f.attrs["cluster_link_distance"])
    with gsd_hoomd.open(str(run_folder / "trajectory-r001.gsd"), "r") as traj:
        frame = traj[-1]
    box = freud.box.Box.from_box(frame.configuration.box)
    assert np.allclose([box.Lx, box.Ly, box.Lz], L) and not box.is2D
    points = frame.particles.position
    assert np.all(box.get_images(points) == 0)  # wrapped into freud's [-L/2, L/2)
    unwrapped = box.unwrap(points, frame.particles.image)
    assert np.allclose(unwrapped, points + frame.particles.image * L, atol=1e-5)
    cl = freud.cluster.Cluster().compute((box, points), neighbors={"r_max": link})
    assert cl.num_clusters == n_clusters[steps.index(frame.configuration.step), 1]


def test_ovito_reads_orientations_radii_and_the_log(run_folder):
    ovito_io = pytest.importorskip("ovito.io", reason="OVITO's Python module (pip install ovito) "
                                                      "is not installed")
    path = run_folder / "trajectory-r000.gsd"
    pipeline = ovito_io.import_file(str(path))
    assert pipeline.source.num_frames == 3
    data = pipeline.compute(2)
    with gsd_hoomd.open(str(path), "r") as traj:
        frame = traj[2]
    xyzw = np.asarray(data.particles["Orientation"])  # OVITO's order: (x, y, z, w)
    np.testing.assert_allclose(xyzw[:, [3, 0, 1, 2]], frame.particles.orientation, atol=1e-7)
    np.testing.assert_allclose(np.asarray(data.particles["Radius"]), BODY_LENGTH / 2, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(data.particles["Position"]), frame.particles.position, atol=1e-6)
    assert data.attributes["taichi_school/P_abs"] == pytest.approx(float(frame.log["taichi_school/P_abs"][0]))
