"""Tests of the snapshot layout (docs/snapshot-format.md): the h5py writer asph.snapshot and
the HDF5 Fortran writer of the standalone program asphpm (src/fortran/io/asph_snapshot.f90).

The Fortran tests run ``asphpm`` (where conftest.asphpm_path finds it: beside Python, on
PATH, or in a build directory) on a tiny 1D shock tube for a few steps and compare its
snapshot, object by object, with one the h5py writer makes from the same arrays.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
pytest.importorskip("f90nml")

from asph import __version__, snapshot  # noqa: E402

REPO = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------------------ fixtures
def shocktube_gas(n_left: int = 160, n_right: int = 40, gamma: float = 5.0 / 3.0) -> dict[str, np.ndarray]:
    """200 equal-mass particles on a periodic lattice in [0, 2): the density steps from 1 to
    n_right/n_left at x = 1 by spacing alone; pressure 1 | 0.1 (a Sod-like tube)."""
    x = np.concatenate([(np.arange(n_left) + 0.5) / n_left, 1.0 + (np.arange(n_right) + 0.5) / n_right])
    m = np.full(x.size, 1.0 / n_left)
    rho = np.where(x < 1.0, 1.0, n_right / n_left)
    p = np.where(x < 1.0, 1.0, 0.1)
    return {"Coordinates": x[:, None], "Velocities": np.zeros((x.size, 1)), "Masses": m,
            "ParticleIDs": np.arange(1, x.size + 1, dtype=np.int64), "InternalEnergy": p / ((gamma - 1.0) * rho),
            "SmoothingLength": 1.2 * m / rho, "Density": rho}


SCENE = """\
&scene
  name = 'tube', ndim = 1, ic = 'shocktube'
/
&box
  size = 2.0
  periodic = .true.
/
&physics
  hydro = 'sph', viscosity = 'monaghan', gravity = 'none', expansion = 'none', dark_matter = .false.
/
&time
  t_end = 0.01
  outputs = 0.01
/
"""


def write_tube(path: Path, **overrides: Any) -> Path:
    kwargs: dict[str, Any] = dict(ndim=1, box_size=[2.0], periodic=True, time=0.0, gas=shocktube_gas(),
                                  dm=None, scene_text=SCENE, scene_attrs=None, code={"Version": __version__})
    kwargs.update(overrides)
    return snapshot.write_snapshot(path, **kwargs)


# ------------------------------------------------------------------------------ h5py writer
def test_round_trip_1d(tmp_path: Path) -> None:
    gas = shocktube_gas()
    path = write_tube(tmp_path / "snap.h5", time=0.25, code={"Timer_forces": 1.5, "GitRevision": "abc"})
    s = snapshot.read_snapshot(path)
    assert s.ndim == 1 and s.time == 0.25 and s.periodic
    np.testing.assert_array_equal(s.box_size, [2.0])
    assert set(s.gas) == set(gas) | {"SmoothingLengths", "Temperatures"}   # the two derived datasets
    for name, arr in gas.items():
        np.testing.assert_array_equal(s.gas[name], arr, err_msg=name)
    # SWIFT's h = 2 sigma per axis = sqrt(2) h_Gauss; T = mu (gamma - 1) u with mu = 1, static box
    np.testing.assert_allclose(s.gas["SmoothingLengths"], np.sqrt(2.0) * gas["SmoothingLength"], rtol=1e-15)
    np.testing.assert_allclose(s.gas["Temperatures"], (2.0 / 3.0) * gas["InternalEnergy"], rtol=1e-15)
    assert s.gas["Coordinates"].shape == (200, 1)
    assert s.gas["ParticleIDs"].dtype == np.uint64
    assert s.dm == {} and s.cosmology is None
    assert s.scene_text == SCENE
    assert s.scene["physics.hydro"] == "sph" and s.scene["box.periodic"] is True
    assert s.scene["time.outputs"] == 0.01 and s.scene["scene.ndim"] == 1
    assert s.code["Version"] == __version__ and s.code["GitRevision"] == "abc"
    assert s.code["Driver"] == "python"
    assert s.code["ActivePhysics"] == "hydro=sph viscosity=monaghan gravity=none expansion=none dark_matter=no"
    assert s.timers == {"forces": 1.5}
    h = s.header
    np.testing.assert_array_equal(h["NumPart_ThisFile"], [200, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(h["NumPart_Total"], [200, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(h["NumPart_Total_HighWord"], np.zeros(6))
    np.testing.assert_array_equal(h["MassTable"], np.zeros(6))
    assert (h["Redshift"], h["Omega0"], h["OmegaLambda"], h["HubbleParam"]) == (0.0, 0.0, 0.0, 1.0)
    assert h["NumFilesPerSnapshot"] == 1 and h["Flag_DoublePrecision"] == 1 and h["Flag_Sfr"] == 0
    assert all(s.units[k] == 1.0 for k in snapshot.UNIT_KEYS)
    assert s.parameters["ComovingIntegrationOn"] == 0


def test_stored_shapes_and_types(tmp_path: Path) -> None:
    path = write_tube(tmp_path / "snap.h5")
    with h5py.File(path, "r") as f:
        hdr = f["Header"].attrs
        assert hdr["BoxSize"].dtype == np.float64 and hdr["BoxSize"].shape == (3,)
        np.testing.assert_array_equal(hdr["BoxSize"], [2.0, 1.0, 1.0])
        for key in ("NumPart_ThisFile", "NumPart_Total", "NumPart_Total_HighWord"):
            assert hdr[key].dtype == np.uint32 and hdr[key].shape == (6,)
        for key in ("Periodic", "Flag_Entropy_ICs", "Flag_Cooling", "Flag_Sfr", "Flag_Feedback",
                    "Flag_DoublePrecision"):
            assert hdr[key].dtype == np.int32 and hdr[key].shape == ()
        for key in ("Dimension", "NumFilesPerSnapshot"):     # SWIFT's one-element arrays
            assert hdr[key].dtype == np.int32 and hdr[key].shape == (1,)
        for key in ("Time", "Scale-factor", "Redshift"):
            assert hdr[key].dtype == np.float64 and hdr[key].shape == (1,)
        assert sorted(f["Units"].attrs) == sorted(snapshot.SWIFT_UNIT_KEYS.values())
        assert f["Cosmology"].attrs["Cosmological run"].tolist() == [0]
        gas = f["PartType0"]
        assert gas["Coordinates"].shape == (200, 3) and gas["Velocities"].shape == (200, 3)
        assert not np.any(gas["Coordinates"][:, 1:])
        assert gas["ParticleIDs"].dtype == np.uint64
        aliases = {f.alias: k for k, f in snapshot.GAS_FIELDS.items() if f.alias}
        for name, dset in gas.items():
            assert dset.dtype in (np.float64, np.uint64), name
            assert dset.attrs["a-scale exponent"].shape == (1,)
            assert dset.attrs["a-scale exponent"] == 0.0 and dset.attrs["h-scale exponent"] == 0.0
            assert dset.attrs[snapshot.CGS_KEY] == 1.0
            spec = snapshot.GAS_FIELDS[aliases.get(name, name)]
            assert dset.attrs["Description"].decode() == spec.description
        assert gas["Densities"] == gas["Density"] and gas["InternalEnergies"] == gas["InternalEnergy"]  # links
        assert gas["Density"].attrs["U_L exponent"] == -3.0 and gas["Density"].attrs["U_M exponent"] == 1.0
        assert f["Scene"].attrs["box.periodic"].dtype == np.bool_
        assert f["Scene"].attrs["scene.name"].dtype.kind == "S"


def test_round_trip_2d_with_dark_matter_units_and_cosmology(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    n, ndm = 16, 9
    gas = {"Coordinates": rng.random((n, 2)), "Velocities": rng.normal(size=(n, 2)), "Masses": np.full(n, 0.5),
           "ParticleIDs": np.arange(n, dtype=np.uint64), "InternalEnergy": rng.random(n) + 1,
           "SmoothingLength": np.full(n, 0.1), "Density": rng.random(n) + 1, "Pressure": rng.random(n),
           "ViscosityOn": (rng.random(n) > 0.5).astype(float), "SmoothingTensor": rng.random((n, 2, 2))}
    dm = {"Coordinates": rng.random((ndm, 2)), "Velocities": rng.normal(size=(ndm, 2)), "Masses": np.ones(ndm),
          "ParticleIDs": np.arange(n, n + ndm)}
    units = {"UnitLength_in_cm": 3.0857e24, "UnitMass_in_g": 1.989e43, "UnitVelocity_in_cm_per_s": 1e5}
    cosmo = {"Omega0": 1.0, "OmegaLambda": 0.0, "HubbleParam": 0.5}
    path = snapshot.write_snapshot(tmp_path / "c.h5", ndim=2, box_size=[1.0, 1.0], periodic=True, time=0.5,
                                   gas=gas, dm=dm, scene_text="&hydro gamma = 1.4 /\n", units=units,
                                   cosmology=cosmo, code={})
    s = snapshot.read_snapshot(path)
    for name, arr in gas.items():
        np.testing.assert_array_equal(s.gas[name], arr, err_msg=name)
    # 1/a^2 of the comoving u~ (no temperature unit given: 1 K per code unit)
    np.testing.assert_allclose(s.gas["Temperatures"], 0.4 * gas["InternalEnergy"] / 0.25, rtol=1e-15)
    for name, arr in dm.items():
        np.testing.assert_array_equal(s.dm[name], arr, err_msg=name)
    np.testing.assert_array_equal(s.header["NumPart_ThisFile"], [n, ndm, 0, 0, 0, 0])
    assert s.header["Redshift"] == pytest.approx(1.0) and s.header["HubbleParam"] == 0.5
    assert s.header["Scale-factor"] == 0.5 and s.header["Time"] == pytest.approx(2.0 / 3.0 * 0.5**1.5, rel=1e-15)
    assert s.parameters["ComovingIntegrationOn"] == 1
    assert s.cosmology["Omega_m"] == 1.0 and s.cosmology["Scale-factor"] == 0.5
    assert s.units["UnitTime_in_s"] == pytest.approx(3.0857e19)
    with h5py.File(path, "r") as f:
        g = f["PartType0"]
        assert g["Coordinates"].attrs["a-scale exponent"] == 1.0
        assert g["Velocities"].attrs["a-scale exponent"] == -1.0
        assert g["Pressure"].attrs["a-scale exponent"] == pytest.approx(-3 * 1.4)
        assert g["Density"].attrs[snapshot.CGS_KEY] == pytest.approx(1.989e43 / 3.0857e24**3)
        assert g["SmoothingTensor"].shape == (n, 2, 2)
        assert f["PartType1"]["Coordinates"].shape == (ndm, 3)


def test_refuses_bad_input(tmp_path: Path) -> None:
    gas = shocktube_gas()
    with pytest.raises(ValueError, match="unknown dataset"):
        write_tube(tmp_path / "a.h5", gas={**gas, "Temperature": gas["Masses"]})
    with pytest.raises(ValueError, match="missing"):
        write_tube(tmp_path / "a.h5", gas={k: v for k, v in gas.items() if k != "Masses"})
    with pytest.raises(ValueError, match="shape"):
        write_tube(tmp_path / "a.h5", gas={**gas, "Masses": gas["Masses"][:-1]})
    with pytest.raises(ValueError, match="negative"):
        write_tube(tmp_path / "a.h5", gas={**gas, "ParticleIDs": -gas["ParticleIDs"]})
    assert not list(tmp_path.iterdir())


def test_tmp_then_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "snap.h5"
    write_tube(path, time=1.0)
    assert [p.name for p in tmp_path.iterdir()] == ["snap.h5"]

    # The old file stays under the real name until the new one is complete.
    seen = {}
    real_replace = os.replace

    def replace(src: Any, dst: Any) -> None:
        seen["src"] = Path(src)
        seen["old_time"] = snapshot.read_snapshot(dst).time
        seen["new_time"] = snapshot.read_snapshot(src).time
        real_replace(src, dst)

    monkeypatch.setattr(snapshot.os, "replace", replace)
    write_tube(path, time=2.0)
    assert seen == {"src": tmp_path / "snap.h5.tmp", "old_time": 1.0, "new_time": 2.0}
    assert snapshot.read_snapshot(path).time == 2.0
    monkeypatch.undo()

    # A failure in the middle of writing leaves the old file and no temporary behind.
    with pytest.raises(TypeError):
        write_tube(path, time=3.0, scene_attrs={"bad.value": object()})
    assert [p.name for p in tmp_path.iterdir()] == ["snap.h5"]
    assert snapshot.read_snapshot(path).time == 2.0


def test_scene_attributes_rule() -> None:
    text = """! a comment
&a  s = 'x y  ', q = "it""s", n = 3, r = 1.5, e = 1e-3, d = 2.5d0, b = .true., t = T,
    arr = 1.0, 2*-1.0, ints = 1, 2, mixed = 1, 2.5, bools = T, F, strs = 'a', 'bcd' /
&B Key = 'v' /
"""
    attrs = snapshot.scene_attributes(text)
    assert attrs["a.s"] == "x y" and attrs["a.q"] == 'it"s'
    assert attrs["a.n"] == 3 and isinstance(attrs["a.n"], int)
    assert attrs["a.r"] == 1.5 and attrs["a.e"] == 1e-3 and attrs["a.d"] == 2.5
    assert attrs["a.b"] is True and attrs["a.t"] is True
    np.testing.assert_array_equal(attrs["a.arr"], [1.0, -1.0, -1.0])
    assert attrs["a.ints"].dtype == np.int64 and attrs["a.mixed"].dtype == np.float64
    assert attrs["a.bools"].dtype == np.bool_ and attrs["a.strs"] == ["a", "bcd"]
    assert attrs["b.key"] == "v"


def test_summarise(tmp_path: Path) -> None:
    path = write_tube(tmp_path / "snap.h5", time=0.5)
    text = snapshot.summarise(path)
    for piece in ("tube", "1D", "periodic", "gas 200", "hydro=sph", "density", "internal energy",
                  "smoothing length", "total mass", "1.25", "momentum", "kinetic 0", "thermal"):
        assert piece in text, piece


# ------------------------------------------------------------------------------ asphpm
def find_asphpm() -> Path | None:
    from conftest import asphpm_path    # beside this Python, on PATH, or a development build
    found = asphpm_path()
    return Path(found) if found else None


def child_env() -> dict[str, str]:
    """The environment for asphpm: without the MPI singleton variables a process that
    imported mpi4py carries (BUILD-NOTES.md), and allowed to run as root."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PMIX_", "OMPI_MCA_ess", "OMPI_MCA_orte"))}
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    return env


def run_asphpm(exe: Path, *args: str | Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(exe), *map(str, args)], cwd=cwd, env=child_env(), capture_output=True,
                          text=True, timeout=120)


@pytest.fixture(scope="module")
def asphpm() -> Path:
    exe = find_asphpm()
    if exe is None:
        pytest.skip("asphpm not found (beside Python, on PATH, builddir/ or build/cp311/)")
    return exe


@pytest.fixture(scope="module")
def fortran_run(asphpm: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 1D shock tube run by asphpm for a handful of steps, from an IC file of write_ic."""
    root = tmp_path_factory.mktemp("asphpm")
    (root / "tube.nml").write_text(SCENE)
    out = root / "run"
    out.mkdir()
    gas = shocktube_gas()
    snapshot.write_ic(out / "ic.h5", ndim=1, box_size=[2.0], periodic=True, time=0.0, gas=gas, dm=None,
                      scene_text=SCENE, scene_attrs=None, code={})
    proc = run_asphpm(asphpm, "tube.nml", "--out", out, cwd=root)
    assert proc.returncode == 0, proc.stderr
    return {"root": root, "out": out, "gas": gas, "proc": proc, "snap": out / "snap_000.h5"}


#: Attribute values that differ between the two writers for good reasons; their names,
#: types' classes and shapes must still agree.
ALLOWED_TO_DIFFER = {
    "/Code:GitRevision": "asphpm has its build's revision; the test gives the Python writer its own",
    "/Code:Driver": "'asphpm' vs 'python': which driver wrote the file",
    "/Code:Timer_*": "wall-clock seconds of each phase (the test gives the Python writer zeros)",
}


def allowed(key: str) -> bool:
    return key in ALLOWED_TO_DIFFER or any(k.endswith("*") and key.startswith(k[:-1]) for k in ALLOWED_TO_DIFFER)


def describe(path: Path) -> dict[str, Any]:
    """Every group, dataset and attribute: type (h5py TypeID), shape and value."""
    out: dict[str, Any] = {}
    with h5py.File(path, "r") as f:
        def visit(name: str, obj: Any) -> None:
            key = "/" + name
            if isinstance(obj, h5py.Dataset):
                out[key] = ("dataset", obj.id.get_type(), obj.shape, obj[()])
            else:
                out[key] = ("group",)
            for attr in obj.attrs:
                aid = obj.attrs.get_id(attr)
                out[f"{key}:{attr}"] = ("attribute", aid.get_type(), aid.shape, obj.attrs[attr])
        visit("", f)
        f.visititems(visit)
    return out


def test_asphpm_layout_equals_h5py_writer(fortran_run: dict[str, Any]) -> None:
    fortran = fortran_run["snap"]
    s = snapshot.read_snapshot(fortran)
    try:
        from asph._build_info import GIT_REVISION as revision
    except ImportError:
        revision = "unknown"
    python = fortran.with_name("python_000.h5")
    # The same arrays, header and scene text (the engine's resolved scene, which asphpm
    # stores); the scene attributes and the active physics are derived by the Python side.
    snapshot.write_snapshot(python, ndim=s.ndim, box_size=s.box_size, periodic=s.periodic, time=s.time,
                            gas=s.gas, dm=None, scene_text=s.scene_text, scene_attrs=None, steps=s.steps,
                            code={"Version": __version__, "GitRevision": revision,
                                  "timers": {k: 0.0 for k in s.timers},
                                  "NeighbourListBuilds": s.code["NeighbourListBuilds"],
                                  "NeighbourListReuses": s.code["NeighbourListReuses"],
                                  "WarningCount": s.code["WarningCount"], "Warnings": s.code["Warnings"]})
    a, b = describe(fortran), describe(python)
    assert sorted(a) == sorted(b), (sorted(set(a) - set(b)), sorted(set(b) - set(a)))
    for key in sorted(a):
        fa, fb = a[key], b[key]
        assert fa[0] == fb[0], key
        if fa[0] == "group":
            continue
        assert fa[2] == fb[2], f"{key}: shape {fa[2]} vs {fb[2]}"
        if allowed(key):
            assert fa[1].get_class() == fb[1].get_class(), key
            continue
        assert fa[1] == fb[1], f"{key}: type {fa[1].dtype} vs {fb[1].dtype}"
        assert np.array_equal(np.asarray(fa[3]), np.asarray(fb[3])), f"{key}: {fa[3]!r} vs {fb[3]!r}"


EDS_SCENE = """\
&scene
  name = 'eds', ndim = 1, ic = 'zeldovich'
/
&box
  size = 1.0
/
&physics
  hydro = 'sph', viscosity = 'monaghan', gravity = 'pm', expansion = 'eds', dark_matter = .true.
/
&pm
  n_mesh = 128
/
&cosmology
  box_mpc = 8.0, hubble_h = 0.7, omega_b = 0.5, omega_dm = 0.5
/
&time
  a_start = 0.05, t_end = 0.052, outputs = 0.052
/
&zeldovich
  a_c = 0.2, n_side = 64
/
"""


def test_asphpm_layout_equals_python_driver_in_an_eds_run(asphpm: Path, tmp_path: Path) -> None:
    """A comoving run (gas + dark matter, PM gravity, EdS) through both drivers: the same
    groups, datasets and attributes, values equal (one rank: bit for bit), and the
    cosmological header: Time = a, Redshift = 1/a - 1, /Cosmology, /Units of PHYSICS.md §1.6."""
    from conftest import asph_cli
    scene = tmp_path / "eds.nml"
    scene.write_text(EDS_SCENE)
    py, pm = tmp_path / "py", tmp_path / "pm"
    proc = asph_cli("run", str(scene), "--out", str(py), "--no-figure", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    proc = asph_cli("ic", str(scene), "--out", str(pm))
    assert proc.returncode == 0, proc.stderr
    proc = run_asphpm(asphpm, pm / "scene.nml", "--out", pm, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    a, b = describe(pm / "snap_000.h5"), describe(py / "snap_000.h5")
    assert sorted(a) == sorted(b), (sorted(set(a) - set(b)), sorted(set(b) - set(a)))
    for key in sorted(a):
        fa, fb = a[key], b[key]
        assert fa[0] == fb[0], key
        if fa[0] == "group":
            continue
        assert fa[2] == fb[2], f"{key}: shape {fa[2]} vs {fb[2]}"
        if allowed(key) or key == "/Code:GitRevision":
            assert fa[1].get_class() == fb[1].get_class(), key
            continue
        assert fa[1] == fb[1], f"{key}: type {fa[1].dtype} vs {fb[1].dtype}"
        assert np.array_equal(np.asarray(fa[3]), np.asarray(fb[3])), f"{key}: {fa[3]!r} vs {fb[3]!r}"
    s = snapshot.read_snapshot(pm / "snap_000.h5")
    assert s.time == 0.052 and s.header["Redshift"] == 1.0 / 0.052 - 1.0
    assert s.header["Omega0"] == 1.0 and s.header["HubbleParam"] == 0.7
    assert s.parameters["ComovingIntegrationOn"] == 1 and s.parameters["OmegaBaryon"] == 0.5
    assert s.cosmology["Scale-factor"] == 0.052 and s.cosmology["Omega_dm"] == 0.5
    assert s.cosmology["Box size [Mpc]"] == 8.0 and s.cosmology["h"] == 0.7
    mpc = 3.0856775814913673e24
    assert s.units["UnitLength_in_cm"] == pytest.approx(8.0 * mpc, rel=1e-15)
    assert s.units["UnitVelocity_in_cm_per_s"] == pytest.approx(8.0 * 70.0 * 1e5, rel=1e-15)
    assert s.units["UnitTime_in_s"] == pytest.approx(mpc / 70e5, rel=1e-14)        # 1/H0
    rho_crit = 3.0 * (70e5 / mpc) ** 2 / (8.0 * np.pi * 6.6743e-8)
    assert s.units["UnitMass_in_g"] == pytest.approx(rho_crit * (8.0 * mpc) ** 3, rel=1e-13)
    assert set(s.dm) == {"Coordinates", "Velocities", "Masses", "ParticleIDs"} and len(s.dm["Masses"]) == 64
    assert len(s.gas["Masses"]) == 64 and s.gas["Masses"].sum() == pytest.approx(0.5)
    with h5py.File(pm / "snap_000.h5", "r") as f:
        for part in ("PartType0", "PartType1"):
            g = f[part]
            assert g["Coordinates"].attrs["a-scale exponent"] == 1.0
            assert g["Velocities"].attrs["a-scale exponent"] == -1.0
            assert g["Velocities"].attrs[snapshot.CGS_KEY] == pytest.approx(8.0 * 70.0 * 1e5, rel=1e-14)
        assert f["PartType0/InternalEnergy"].attrs["a-scale exponent"] == -2.0
        assert f["PartType0/Density"].attrs["a-scale exponent"] == -3.0
    ic = snapshot.read_snapshot(pm / "ic.h5")
    assert ic.time == 0.05 and ic.cosmology is not None and len(ic.dm["Masses"]) == 64


def test_asphpm_evolved_the_ic(fortran_run: dict[str, Any]) -> None:
    s = snapshot.read_snapshot(fortran_run["snap"])
    gas = fortran_run["gas"]
    assert s.time == 0.01 and s.ndim == 1 and s.code["Driver"] == "asphpm"
    assert s.code["Version"] == __version__, "asphpm's version (meson project) differs from the package's"
    np.testing.assert_array_equal(s.gas["ParticleIDs"], gas["ParticleIDs"])
    np.testing.assert_array_equal(s.gas["Masses"], gas["Masses"])
    assert not np.array_equal(s.gas["Coordinates"], gas["Coordinates"])  # it moved
    assert set(s.gas) == {"Coordinates", "Velocities", "Masses", "ParticleIDs", "InternalEnergy", "Density",
                          "SmoothingLength", "SmoothingLengths", "Temperatures", "Pressure"}
    assert abs((s.gas["Masses"][:, None] * s.gas["Velocities"]).sum()) < 1e-12
    assert set(s.timers) >= {"neighbours", "density", "forces"} and s.timers["density"] > 0
    assert s.scene["scene.name"] == "tube" and s.scene["time.t_end"] == 0.01
    flat = snapshot.scene_attributes(s.scene_text)
    assert sorted(s.scene) == sorted(flat)
    assert all(np.array_equal(np.asarray(s.scene[k]), np.asarray(flat[k])) for k in flat)
    log = fortran_run["proc"].stdout
    assert "snap_000.h5" in log and "steps" in log and "density" in log
    assert not list(fortran_run["out"].glob("*.tmp")) and not list(fortran_run["out"].glob(".*"))


def test_asphpm_never_overwrites_without_force(asphpm: Path, fortran_run: dict[str, Any]) -> None:
    root, out, snap = fortran_run["root"], fortran_run["out"], fortran_run["snap"]
    before = snap.stat().st_mtime_ns
    proc = run_asphpm(asphpm, "tube.nml", f"--out={out}", cwd=root)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("asphpm: error: ")
    assert "--force" in proc.stderr and snap.stat().st_mtime_ns == before
    proc = run_asphpm(asphpm, "tube.nml", "--out", out, "--force", cwd=root)
    assert proc.returncode == 0, proc.stderr
    assert snapshot.read_snapshot(snap).time == 0.01


@pytest.mark.parametrize(("args", "code", "words"), [
    (["--help"], 0, "usage: "),
    ([], 2, "no SCENE"),
    (["tube.nml", "--bogus"], 2, "unknown option"),
    (["missing.nml"], 6, "cannot open scene"),
    (["tube.nml", "--out", "nowhere"], 6, "does not exist"),
])
def test_asphpm_arguments_and_errors(asphpm: Path, fortran_run: dict[str, Any], args: list[str], code: int,
                                     words: str) -> None:
    proc = run_asphpm(asphpm, *args, cwd=fortran_run["root"])
    assert proc.returncode == code, proc.stderr
    if code == 0:
        assert words in proc.stdout
    else:
        assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("asphpm: error: ") and words in proc.stderr


def test_asphpm_refuses_an_ic_for_another_box(asphpm: Path, tmp_path: Path) -> None:
    (tmp_path / "tube.nml").write_text(SCENE)
    out = tmp_path / "out" / "tube"   # the default output directory, out/<scene name>
    out.mkdir(parents=True)
    snapshot.write_ic(out / "ic.h5", ndim=1, box_size=[3.0], periodic=True, time=0.0, gas=shocktube_gas(),
                      dm=None, scene_text=SCENE, code={})
    proc = run_asphpm(asphpm, "tube.nml", cwd=tmp_path)
    assert proc.returncode == 2 and "BoxSize" in proc.stderr and proc.stderr.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == ["ic.h5"]
