"""The community's readers open asph snapshots with the right numbers (docs/readers.md).

Three small runs (module fixtures, ~10 s together): a 1D Sod tube, the 2D tilted pancake
(gas + dark matter, EdS, stopped at a = 0.04, z = 24) and a 3D Sod tube in a non-cubic box
(2 x 1 x 1).  Each is opened with swiftsimio (``swiftsimio.load``), pynbody
(``pynbody.load`` for 3D; ``asph.readers.pynbody_load`` for 1D/2D, which pynbody's SWIFT
reader refuses) and yt (``asph.readers.yt_load``: yt 4.4's SWIFT frontend cannot convert
SWIFT's one-element attributes under NumPy >= 2.4, its GADGET frontend needs a cubic box).
What each reader reports is compared with the engine's values: the stored code variables
times the code units of the scene's &cosmology (asph.units, the numbers the engine's unit
module computes; 1 in a static box), to 1e-6 relative.  swiftsimio rounds each base unit to
5 significant figures (swiftsimio.metadata.unit.unit_types.find_nearest_base_unit), so in
the EdS run its values agree to that rounding only (measured: time and velocities 8.0e-6,
internal energy 1.6e-5, density 7.5e-7; bound 5e-5; temperatures, in K, exact).
The 3D tube is then projected along z by each reader and compared with its column density
rho L_z (1 left and 0.125 right of the interface, away from the waves), to 2 % (measured,
worst pixel left/right: swiftsimio 0.7 %/0.8 %, pynbody 1.6 %/1.5 %, yt 0.2 %/0.5 %).
"""
from __future__ import annotations

import importlib
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from asph import readers, snapshot
from asph.scene import Scene
from asph.units import code_units

from conftest import RUNS, asph_cli

pytestmark = pytest.mark.filterwarnings("ignore")


def _reader(name: str) -> Any:
    """The reader module, or a skip naming the extra that installs it.

    tools/test.sh (the project's test command) sets ASPH_REQUIRE_READERS=1, so that there a
    missing reader is an error rather than a silent skip."""
    if os.environ.get("ASPH_REQUIRE_READERS") == "1":
        return importlib.import_module(name)
    return pytest.importorskip(name, reason=f"{name} is in the readers extra: pip install -e '.[readers]'")

CASES = {
    "sod1d": ("sod1d.nml", ["shocktube.n_left=200", "time.t_end=0.02", "time.outputs=0.02"]),
    "pancake2d": ("pancake2d_tilted.nml", ["zeldovich.n_side=32", "pm.n_mesh=64", "time.t_end=0.04",
                                           "time.outputs=0.04"]),
    "sod3d": ("sod3d.nml", ["shocktube.n_left=16", "box.size=2.0, 1.0, 1.0", "time.t_end=0.01",
                            "time.outputs=0.01"]),
}
#: and a 3D EdS dark-matter run, which pynbody's own SWIFT reader opens
DM3D = ("zeldovich_dm2d_tilted.nml", ["scene.ndim=3", "zeldovich.n_side=16", "pm.n_mesh=32", "time.t_end=0.04",
                                      "time.outputs=0.04"])
RTOL = 1e-6
#: swiftsimio's 5-significant-figure base units (see the module doc)
SWIFTSIMIO_UNIT_RTOL = 5e-5


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    root = tmp_path_factory.mktemp("readers")
    out: dict[str, dict[str, Any]] = {}
    for name, (scene_file, overrides) in {**CASES, "dm3d": DM3D}.items():
        sets = [arg for item in overrides for arg in ("--set", item)]
        proc = asph_cli("run", str(RUNS / scene_file), "--out", str(root / name), "--no-figure", "--no-progress",
                        *sets)
        assert proc.returncode == 0, proc.stderr
        scene = Scene.read(RUNS / scene_file, overrides)
        path = root / name / "snap_000.h5"
        out[name] = {"path": path, "scene": scene, "truth": engine_values(path, scene)}
    return out


def engine_values(path: Path, scene: Scene) -> dict[str, Any]:
    """Physical CGS values from the stored code variables and the scene's code units
    (PHYSICS.md §1.6: x_proper = a x, u_pec = p/a, rho = rho~/a^3, e = u~/a^2)."""
    s = snapshot.read_snapshot(path)
    ndim = scene.ndim
    gamma = float(scene["hydro"]["gamma"])
    if scene.comoving:
        cu = code_units(scene)
        a = s.time
        L, V, M, t_unit = cu.length_cm, cu.velocity_cm_s, cu.mass_g, cu.time_s
        time = 2.0 / 3.0 * a**1.5 * t_unit            # EdS cosmic time
        u = s.gas.get("InternalEnergy")
        temperature = cu.temperature_k(u, a, gamma) if u is not None else None
    else:
        a, L, V, M, time = 1.0, 1.0, 1.0, 1.0, s.time
        temperature = (gamma - 1.0) * s.gas["InternalEnergy"]   # mu = 1, m_p/k_B = 1
    g = s.gas
    truth: dict[str, Any] = {
        "ndim": ndim, "a": a, "z": 1.0 / a - 1.0, "time": time, "periodic": bool(scene["box"]["periodic"]),
        "box": np.asarray(scene["box"]["size"][:ndim]) * L * a,
        "n_gas": len(g.get("Masses", [])), "n_dm": len(s.dm.get("Masses", [])),
    }
    if g:
        truth.update({"pos": g["Coordinates"] * L * a, "vel": g["Velocities"] / a * V,
                      "rho": g["Density"] * M / L**3 / a**3, "u": g["InternalEnergy"] * V**2 / a**2,
                      "temp": temperature, "sigma": g["SmoothingLength"] / math.sqrt(2.0) * L * a})
    if s.dm:
        truth["dm_pos"] = s.dm["Coordinates"] * L * a
        truth["dm_vel"] = s.dm["Velocities"] / a * V
        truth["dm_mass"] = s.dm["Masses"] * M
    return truth


def close(got: Any, want: Any, rtol: float = RTOL, what: str = "") -> None:
    got = np.asarray(got, dtype=np.float64)
    want = np.asarray(want, dtype=np.float64)
    assert got.shape == want.shape, f"{what}: shape {got.shape} vs {want.shape}"
    scale = np.abs(want).max() if want.size else 1.0
    assert np.abs(got - want).max() <= rtol * max(scale, 1e-300), f"{what}: max |diff| / max = " \
        f"{np.abs(got - want).max() / max(scale, 1e-300):.3g}"


def pad(x: np.ndarray) -> np.ndarray:
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out


# ------------------------------------------------------------------------------ swiftsimio
@pytest.mark.parametrize("case", list(CASES))
def test_swiftsimio(runs: dict[str, Any], case: str) -> None:
    swiftsimio = _reader("swiftsimio")

    run = runs[case]
    t = run["truth"]
    rtol = SWIFTSIMIO_UNIT_RTOL if run["scene"].comoving else RTOL
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = swiftsimio.load(run["path"])
        md = data.metadata
        ndim = t["ndim"]
        assert md.dimension == ndim
        close(md.boxsize.to_physical().to("cm").value[:ndim], t["box"], rtol, "box")
        assert int(md.parameters["InitialConditions:periodic"]) == int(t["periodic"])
        close(md.t.to("s").value, t["time"], rtol, "time")
        close(md.scale_factor, t["a"], RTOL, "a")
        close(md.z, t["z"] if run["scene"].comoving else 0.0, RTOL, "z")
        assert (md.n_gas, md.n_dark_matter) == (t["n_gas"], t["n_dm"])
        g = data.gas
        close(g.coordinates.to_physical().to("cm").value, pad(t["pos"]), rtol, "positions")
        close(g.velocities.to_physical().to("cm/s").value, pad(t["vel"]), rtol, "velocities")
        close(g.densities.to_physical().to("g/cm**3").value, t["rho"], rtol, "density")
        close(g.internal_energies.to_physical().to("cm**2/s**2").value, t["u"], rtol, "internal energy")
        close(g.temperatures.to_physical().to("K").value, t["temp"], RTOL, "temperature")
        # SWIFT's h = 2 sigma: swiftsimio's kernels (any of them) then have asph's width
        close(g.smoothing_lengths.to_physical().to("cm").value, 2.0 * t["sigma"], rtol, "smoothing length")
        if t["n_dm"]:
            close(data.dark_matter.coordinates.to_physical().to("cm").value, pad(t["dm_pos"]), rtol, "dm positions")
            close(data.dark_matter.velocities.to_physical().to("cm/s").value, pad(t["dm_vel"]), rtol,
                  "dm velocities")


# ------------------------------------------------------------------------------ pynbody
def check_pynbody(sim: Any, t: dict[str, Any], smooth: np.ndarray) -> None:
    assert (len(sim.gas), len(sim.dm)) == (t["n_gas"], t["n_dm"])
    close(sim.properties["time"].in_units("s"), t["time"], RTOL, "time")
    close(sim.gas["pos"].in_units("cm"), pad(t["pos"]), RTOL, "positions")
    close(sim.gas["vel"].in_units("cm s**-1"), pad(t["vel"]), RTOL, "velocities")
    close(sim.gas["rho"].in_units("g cm**-3"), t["rho"], RTOL, "density")
    close(sim.gas["u"].in_units("cm**2 s**-2"), t["u"], RTOL, "internal energy")
    close(sim.gas["temp"].in_units("K"), t["temp"], RTOL, "temperature")
    close(sim.gas["smooth"].in_units("cm"), smooth, RTOL, "smoothing length")


def test_pynbody_reads_a_3d_cosmological_snapshot(runs: dict[str, Any]) -> None:
    pynbody = _reader("pynbody")

    t = runs["dm3d"]["truth"]
    sim = pynbody.load(str(runs["dm3d"]["path"]))
    assert len(sim.dm) == t["n_dm"] and len(sim.gas) == 0
    close(sim.properties["a"], t["a"], RTOL, "a")
    assert (sim.properties["omegaM0"], sim.properties["omegaL0"], sim.properties["h"]) == (1.0, 0.0, 0.5)
    close(sim.properties["boxsize"].in_units("cm", a=t["a"]), t["box"][0], RTOL, "box")
    close(sim.properties["time"].in_units("s"), t["time"], RTOL, "time")
    close(sim.dm["pos"].in_units("cm"), t["dm_pos"], RTOL, "positions")          # proper
    close(sim.dm["vel"].in_units("cm s**-1"), t["dm_vel"], RTOL, "velocities")   # peculiar
    close(sim.dm["mass"].in_units("g"), t["dm_mass"], RTOL, "masses")


def test_swiftsimio_reads_a_3d_cosmological_snapshot(runs: dict[str, Any]) -> None:
    swiftsimio = _reader("swiftsimio")

    t = runs["dm3d"]["truth"]
    data = swiftsimio.load(runs["dm3d"]["path"])
    assert data.metadata.n_dark_matter == t["n_dm"] and data.metadata.n_gas == 0
    close(data.metadata.z, t["z"], RTOL, "z")
    dm = data.dark_matter
    close(dm.coordinates.to_physical().to("cm").value, t["dm_pos"], SWIFTSIMIO_UNIT_RTOL, "positions")
    close(dm.velocities.to_physical().to("cm/s").value, t["dm_vel"], SWIFTSIMIO_UNIT_RTOL, "velocities")
    close(dm.masses.to("g").value, t["dm_mass"], SWIFTSIMIO_UNIT_RTOL, "masses")


def test_pynbody_reads_3d_snapshots(runs: dict[str, Any]) -> None:
    pynbody = _reader("pynbody")

    t = runs["sod3d"]["truth"]
    sim = pynbody.load(str(runs["sod3d"]["path"]))
    # pynbody's SWIFT reader takes SmoothingLengths as its cubic spline's h (support 2h)
    check_pynbody(sim, t, 2.0 * t["sigma"])


@pytest.mark.parametrize("case", list(CASES))
def test_asph_readers_pynbody_load(runs: dict[str, Any], case: str) -> None:
    _reader("pynbody")
    run = runs[case]
    t = run["truth"]
    sim = readers.pynbody_load(run["path"])
    check_pynbody(sim, t, 0.5 * readers.CUBIC_SUPPORT_PER_SIGMA * t["sigma"])   # support = 2 smooth
    assert sim.properties["asph_dimension"] == t["ndim"]
    close(sim.properties["asph_box"][: t["ndim"]], t["box"], RTOL, "box")
    close(sim.properties["a"], t["a"], RTOL, "a")
    if run["scene"].comoving:
        close(sim.properties["z"], t["z"], RTOL, "z")
        assert sim.properties["omegaM0"] == 1.0 and sim.properties["omegaL0"] == 0.0
        assert sim.properties["h"] == run["scene"]["cosmology"]["hubble_h"]
        close(sim.dm["pos"].in_units("cm"), pad(t["dm_pos"]), RTOL, "dm positions")
        close(sim.dm["vel"].in_units("cm s**-1"), pad(t["dm_vel"]), RTOL, "dm velocities")


# ------------------------------------------------------------------------------ yt
@pytest.mark.parametrize("case", list(CASES))
def test_asph_readers_yt_load(runs: dict[str, Any], case: str) -> None:
    yt = _reader("yt")

    yt.set_log_level(40)
    run = runs[case]
    t = run["truth"]
    ds = readers.yt_load(run["path"])
    ndim = t["ndim"]
    close(ds.domain_right_edge.to("cm").value[:ndim], t["box"], RTOL, "box")
    assert tuple(ds.periodicity[:ndim]) == (t["periodic"],) * ndim
    close(ds.current_time.to("s").value, t["time"], RTOL, "time")
    assert ds.parameters["asph_dimension"] == ndim
    close(ds.parameters["asph_scale_factor"], t["a"], RTOL, "a")
    if run["scene"].comoving:
        assert ds.cosmological_simulation == 1
        close(ds.current_redshift, t["z"], RTOL, "z")
        assert (ds.omega_matter, ds.omega_lambda) == (1.0, 0.0)
    ad = ds.all_data()
    assert ad["PartType0", "particle_mass"].size == t["n_gas"]
    assert (ad["PartType1", "particle_mass"].size if t["n_dm"] else 0) == t["n_dm"]
    order = np.argsort(ad["PartType0", "particle_index"].value)   # yt may reorder particles
    pos = np.stack([ad["PartType0", f"particle_position_{k}"].to("cm").value for k in "xyz"], axis=1)
    vel = np.stack([ad["PartType0", f"particle_velocity_{k}"].to("cm/s").value for k in "xyz"], axis=1)
    close(pos[order], pad(t["pos"]), RTOL, "positions")
    close(vel[order], pad(t["vel"]), RTOL, "velocities")
    close(ad["PartType0", "density"].to("g/cm**3").value[order], t["rho"], RTOL, "density")
    close(ad["PartType0", "specific_thermal_energy"].to("erg/g").value[order], t["u"], RTOL, "internal energy")
    close(ad["PartType0", "temperature"].to("K").value[order], t["temp"], RTOL, "temperature")
    # yt's cubic spline ends at its smoothing length: sqrt(40/3) sigma has asph's width
    close(ad["PartType0", "smoothing_length"].to("cm").value[order], readers.CUBIC_SUPPORT_PER_SIGMA * t["sigma"],
          RTOL, "smoothing length")


# ------------------------------------------------------------------------------ projections
#: square regions (x0, x1, y0, y1) of the 3D tube left and right of the interface x = 1,
#: away from it and from the mirrored interface at x = 0 (waves travel < 0.02 by t = 0.01)
#: by more than a kernel support on the right (0.34): there the smaller h of the particles
#: next to the interface, with the readers' wider kernels, moves column density around
#: (measured with swiftsimio: -6 % at x = 1.2 and 1.8, symmetric about the block's centre).
#: Each reader draws the region widened by MARGIN on every side (48 x 48 pixels) and the
#: inner 32 x 32 pixels are checked: at an image's edge swiftsimio drops the kernels of
#: particles outside it (measured: 4.3 % low there).
REGIONS = {"left": ((0.375, 0.625, 0.375, 0.625), 1.0), "right": ((1.375, 1.625, 0.375, 0.625), 0.125)}
MARGIN, PIXELS, INNER = 0.125, 48, slice(8, 40)
COLUMN_RTOL = 0.02


def widened(region: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    x0, x1, y0, y1 = region
    return x0 - MARGIN, x1 + MARGIN, y0 - MARGIN, y1 + MARGIN


def column_ok(image: np.ndarray, want: float) -> float:
    assert image.shape == (PIXELS, PIXELS)
    worst = float(np.abs(image[INNER, INNER] / want - 1.0).max())
    print(f"column density: worst pixel {worst:.4f}")
    assert worst <= COLUMN_RTOL, f"column density off by {worst:.3g}"
    return worst


@pytest.mark.parametrize("side", list(REGIONS))
def test_projected_column_density_swiftsimio(runs: dict[str, Any], side: str) -> None:
    swiftsimio = _reader("swiftsimio")
    from swiftsimio.visualisation.projection import project_gas

    (x0, x1, y0, y1), rho = widened(REGIONS[side][0]), REGIONS[side][1]
    data = swiftsimio.load(runs["sod3d"]["path"])
    region = swiftsimio.cosmo_array([x0, x1, y0, y1], data.metadata.boxsize.units, comoving=True,
                                    scale_factor=data.metadata.scale_factor, scale_exponent=1)
    image = project_gas(data, resolution=PIXELS, project="masses", region=region, parallel=False)
    column_ok(image.to_physical().to("g/cm**2").value, rho * 1.0)   # L_z = 1


@pytest.mark.parametrize("side", list(REGIONS))
def test_projected_column_density_pynbody(runs: dict[str, Any], side: str) -> None:
    pynbody = _reader("pynbody")

    (x0, x1, y0, y1), rho = widened(REGIONS[side][0]), REGIONS[side][1]
    sim = pynbody.load(str(runs["sod3d"]["path"]))
    sim["pos"] -= np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.5])   # pynbody's image is centred on 0
    image = pynbody.plot.sph.image(sim.gas, qty="rho", width=x1 - x0, resolution=PIXELS, units="g cm**-2",
                                   noplot=True, log=False)
    column_ok(np.asarray(image), rho * 1.0)


@pytest.mark.parametrize("side", list(REGIONS))
def test_projected_column_density_yt(runs: dict[str, Any], side: str) -> None:
    yt = _reader("yt")

    (x0, x1, y0, y1), rho = widened(REGIONS[side][0]), REGIONS[side][1]
    ds = readers.yt_load(runs["sod3d"]["path"])
    proj = ds.proj(("gas", "density"), "z")
    frb = proj.to_frb(width=(x1 - x0, "cm"), resolution=PIXELS, center=[(x0 + x1) / 2, (y0 + y1) / 2, 0.5])
    column_ok(frb["gas", "density"].to("g/cm**2").value, rho * 1.0)


# ------------------------------------------------------------------------------ plain numpy
@pytest.mark.parametrize("case", list(CASES))
def test_asph_snapshot_read_gives_physical_cgs_arrays(runs: dict[str, Any], case: str) -> None:
    run = runs[case]
    t = run["truth"]
    snap = snapshot.read(run["path"])
    assert snap.ndim == t["ndim"] and snap.periodic == t["periodic"]
    assert snap.counts == {"gas": t["n_gas"], "dm": t["n_dm"]}
    assert snap.dimensionless is not run["scene"].comoving
    close(snap.box_size, t["box"], RTOL, "box")
    close(snap.time, t["time"], RTOL, "time")
    close(snap.scale_factor, t["a"], RTOL, "a")
    close(snap.redshift, t["z"] if run["scene"].comoving else 0.0, RTOL, "z")
    g = snap.gas
    for name, key in (("Coordinates", "pos"), ("Velocities", "vel"), ("Density", "rho"), ("InternalEnergy", "u"),
                      ("Temperatures", "temp")):
        close(g[name], t[key], RTOL, name)
    close(g["SmoothingLengths"], 2.0 * t["sigma"], RTOL, "SmoothingLengths")
    assert snap.units["Density"] == "g cm^-3" and snap.units["Velocities"] == "cm s^-1"
    assert snap.units["Temperatures"] == "K" and snap.units["InternalEnergy"] == "cm^2 s^-2"
    if t["n_dm"]:
        close(snap.dm["Coordinates"], t["dm_pos"], RTOL, "dm positions")
        close(snap.dm["Velocities"], t["dm_vel"], RTOL, "dm velocities")
