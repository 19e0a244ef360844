"""Users' own initial conditions: ic = 'file' reads asph's IC files and SWIFT / GADGET-4 IC
files (asph.ic.file), checks them like any IC, and runs them."""
from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from asph import InitialConditionError, SceneError
from asph.ic import make_particles
from asph.scene import Scene
from asph.snapshot import read_snapshot

from conftest import RUNS, asph_cli

SOD = ["shocktube.n_left=200", "time.t_end=0.01", "time.outputs=0.01"]


def sets(items: list[str]) -> list[str]:
    return [arg for item in items for arg in ("--set", item)]


def file_scene(tmp_path: Path, path: Path, extra: str = "", ndim: int = 1, size: str = "2.0") -> Scene:
    text = (f"&scene name = 'mine', ndim = {ndim}, ic = 'file' /\n&ic_file path = '{path}' /\n"
            f"&box size = {size} /\n&time t_end = 0.01, outputs = 0.01 /\n{extra}")
    scene_path = tmp_path / "mine.nml"
    scene_path.write_text(text)
    return Scene.read(scene_path)


def swift_ic(path: Path, x: np.ndarray, v: np.ndarray, m: np.ndarray, u: np.ndarray, h_swift: np.ndarray,
             ids: np.ndarray, box: list[float], ndim: int) -> Path:
    """An IC file as SWIFT's examples write them (makeIC.py): 3 columns, BoxSize of 3,
    Dimension, SWIFT's unit names, one-element header arrays."""
    with h5py.File(path, "w") as f:
        hdr = f.create_group("Header")
        n = len(m)
        hdr.attrs["BoxSize"] = np.asarray(box + [1.0] * (3 - len(box)))
        hdr.attrs["NumPart_Total"] = [n, 0, 0, 0, 0, 0]
        hdr.attrs["NumPart_Total_HighWord"] = [0] * 6
        hdr.attrs["NumPart_ThisFile"] = [n, 0, 0, 0, 0, 0]
        hdr.attrs["Time"] = [0.0]
        hdr.attrs["NumFilesPerSnapshot"] = [1]
        hdr.attrs["MassTable"] = [0.0] * 6
        hdr.attrs["Flag_Entropy_ICs"] = [0]
        hdr.attrs["Dimension"] = [ndim]
        units = f.create_group("Units")
        for key in ("Unit length in cgs (U_L)", "Unit mass in cgs (U_M)", "Unit time in cgs (U_t)",
                    "Unit current in cgs (U_I)", "Unit temperature in cgs (U_T)"):
            units.attrs[key] = [1.0]
        g = f.create_group("PartType0")
        pad = np.zeros((n, 3))
        pad[:, :ndim] = x
        g.create_dataset("Coordinates", data=pad)
        pad = np.zeros((n, 3))
        pad[:, :ndim] = v
        g.create_dataset("Velocities", data=pad, dtype="f")    # SWIFT's examples write float32 too
        g.create_dataset("Masses", data=m)
        g.create_dataset("SmoothingLength", data=h_swift)
        g.create_dataset("InternalEnergy", data=u)
        g.create_dataset("ParticleIDs", data=ids.astype(np.int64))
    return path


def test_asph_ic_round_trips_through_the_file(tmp_path: Path) -> None:
    # `asph ic` writes the generator's particles; ic = 'file' reads them back exactly, and the
    # run from the file is the run from the generator, bit for bit
    gen = tmp_path / "gen"
    proc = asph_cli("ic", str(RUNS / "sod1d.nml"), "--out", str(gen), *sets(SOD))
    assert proc.returncode == 0, proc.stderr
    scene = file_scene(tmp_path, gen / "ic.h5")
    got = make_particles(scene).gas
    want = make_particles(Scene.read(RUNS / "sod1d.nml", SOD)).gas
    for name in ("x", "v", "m", "u", "h", "ids"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    direct = tmp_path / "direct"
    proc = asph_cli("run", str(RUNS / "sod1d.nml"), "--out", str(direct), "--no-figure", "--no-progress", *sets(SOD))
    assert proc.returncode == 0, proc.stderr
    mine = tmp_path / "mine"
    proc = asph_cli("run", str(tmp_path / "mine.nml"), "--out", str(mine), "--no-figure", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    a, b = read_snapshot(direct / "snap_000.h5"), read_snapshot(mine / "snap_000.h5")
    assert a.time == b.time == 0.01
    for name in a.gas:
        np.testing.assert_array_equal(a.gas[name], b.gas[name], err_msg=name)


def test_a_cosmological_ic_with_dark_matter_and_tensors_round_trips(tmp_path: Path) -> None:
    overrides = ["zeldovich.n_side=16", "pm.n_mesh=32"]
    gen = tmp_path / "gen"
    proc = asph_cli("ic", str(RUNS / "pancake2d_tilted.nml"), "--out", str(gen), *sets(overrides))
    assert proc.returncode == 0, proc.stderr
    import f90nml
    nml = f90nml.read(str(gen / "scene.nml"))        # the resolved scene, its generator swapped for the file
    del nml["zeldovich"]
    nml["scene"]["ic"] = "file"
    nml["ic_file"] = {"path": str(gen / "ic.h5")}
    nml.write(str(tmp_path / "mine.nml"))
    scene = Scene.read(tmp_path / "mine.nml")
    got, want = make_particles(scene), make_particles(Scene.read(RUNS / "pancake2d_tilted.nml", overrides))
    for name in ("x", "v", "m", "u", "h", "ids", "H"):
        np.testing.assert_array_equal(getattr(got.gas, name), getattr(want.gas, name), err_msg=name)
    for name in ("x", "v", "m", "ids"):
        np.testing.assert_array_equal(getattr(got.dm, name), getattr(want.dm, name), err_msg=name)


def test_a_swift_ic_file_runs(tmp_path: Path) -> None:
    # the generator's 1D Sod tube written in SWIFT's own layout (h_SWIFT = sqrt(2) h): asph
    # reads h back as h_SWIFT / sqrt(2) and runs the same tube (to round-off in h)
    sod = Scene.read(RUNS / "sod1d.nml", SOD)
    g = make_particles(sod).gas
    path = swift_ic(tmp_path / "sodShock.hdf5", g.x, g.v, g.m, g.u, g.h * math.sqrt(2.0), g.ids, [2.0], 1)
    scene = file_scene(tmp_path, path)
    got = make_particles(scene).gas
    np.testing.assert_allclose(got.h, g.h, rtol=2e-16 * 4)
    np.testing.assert_array_equal(got.x, g.x)
    out = tmp_path / "out"
    proc = asph_cli("run", str(tmp_path / "mine.nml"), "--out", str(out), "--no-figure", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    direct = tmp_path / "direct"
    proc = asph_cli("run", str(RUNS / "sod1d.nml"), "--out", str(direct), "--no-figure", "--no-progress", *sets(SOD))
    assert proc.returncode == 0, proc.stderr
    a, b = read_snapshot(direct / "snap_000.h5"), read_snapshot(out / "snap_000.h5")
    for name in ("Coordinates", "Velocities", "Density", "InternalEnergy"):
        scale = np.abs(a.gas[name]).max()
        assert np.abs(a.gas[name] - b.gas[name]).max() <= 1e-10 * scale, name


def test_a_gadget4_ic_file_with_a_mass_table_and_no_smoothing_length(tmp_path: Path) -> None:
    n_side, rng = 6, np.random.default_rng(3)
    q = (np.stack(np.meshgrid(*[np.arange(n_side) + 0.5] * 3, indexing="ij"), -1).reshape(-1, 3)) / n_side
    n = len(q)
    path = tmp_path / "gadget_ic.hdf5"
    with h5py.File(path, "w") as f:
        hdr = f.create_group("Header")
        hdr.attrs["BoxSize"] = 1.0
        hdr.attrs["NumPart_ThisFile"] = np.array([n, 0, 0, 0, 0, 0], dtype=np.uint32)
        hdr.attrs["NumPart_Total"] = np.array([n, 0, 0, 0, 0, 0], dtype=np.uint32)
        hdr.attrs["MassTable"] = [1.0 / n, 0, 0, 0, 0, 0]
        hdr.attrs["Time"] = 0.0
        g = f.create_group("PartType0")
        g["Coordinates"] = q.astype(np.float32)
        g["Velocities"] = rng.normal(scale=1e-3, size=(n, 3)).astype(np.float32)
        g["ParticleIDs"] = np.arange(1, n + 1, dtype=np.uint32)
        g["InternalEnergy"] = np.full(n, 1.5, dtype=np.float32)
    scene = file_scene(tmp_path, path, ndim=3, size="1.0, 1.0, 1.0")
    gas = make_particles(scene).gas
    np.testing.assert_array_equal(gas.m, np.full(n, 1.0 / n))
    np.testing.assert_allclose(gas.x, q, rtol=1e-7)
    np.testing.assert_allclose(gas.h, 1.2 / n_side, rtol=1e-15)     # h_factor x the mean spacing


@pytest.mark.parametrize("change,needle", [
    (lambda f: f["PartType0/InternalEnergy"].__setitem__(slice(3, 4), np.nan), "u is not finite"),
    (lambda f: f["PartType0/Coordinates"].__setitem__((7, 0), 2.5), "lies outside the box"),
    (lambda f: f["PartType0/Masses"].__setitem__(slice(0, 1), -1.0), "m = -1 is not positive"),
    (lambda f: f["PartType0"].__delitem__("InternalEnergy"), "/PartType0/InternalEnergy is missing"),
    (lambda f: f["Header"].attrs.__setitem__("BoxSize", [3.0, 1.0, 1.0]), "differs from the scene's &box size"),
    (lambda f: f["Header"].attrs.__setitem__("Dimension", [2]), "is 2D"),
    (lambda f: f["Header"].attrs.__setitem__("NumPart_ThisFile", [0, 0, 0, 0, 0, 0]), "has no gas particles"),
    (lambda f: f["PartType0/ParticleIDs"].__setitem__(slice(1, 2), 1), "ids are not unique"),
])
def test_bad_ic_files_are_refused_naming_the_problem(tmp_path: Path, change, needle: str) -> None:
    g = make_particles(Scene.read(RUNS / "sod1d.nml", SOD)).gas
    path = swift_ic(tmp_path / "ic.hdf5", g.x, g.v, g.m, g.u, g.h * math.sqrt(2.0), g.ids, [2.0], 1)
    with h5py.File(path, "r+") as f:
        change(f)
    with pytest.raises(InitialConditionError) as err:
        make_particles(file_scene(tmp_path, path))
    assert needle in str(err.value) and str(path) in str(err.value)


def test_ic_file_needs_a_path_and_an_hdf5_file(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="needs &ic_file path"):
        Scene.from_text("&scene ic = 'file' /")
    text_file = tmp_path / "notes.txt"
    text_file.write_text("not HDF5")
    with pytest.raises(InitialConditionError, match="not an HDF5 file"):
        make_particles(file_scene(tmp_path, text_file))
    with pytest.raises(InitialConditionError, match="does not exist"):
        make_particles(file_scene(tmp_path, tmp_path / "missing.h5"))
    # on the command line: exit 2, one line, nothing written
    out = tmp_path / "out"
    proc = asph_cli("run", str(tmp_path / "mine.nml"), "--out", str(out))
    assert proc.returncode == 2 and proc.stderr.startswith("asph: error: ") and "does not exist" in proc.stderr
    assert not out.exists()
