"""Nothing silent (issue 14): settings the scene checker would have accepted but that give
garbage are refused (exit 2) with the reason, and a run whose state or timestep goes bad
stops (exit 3) with the step, the particle, dt and the criterion, leaving a crash dump.
Part of the stability suite (docs/stability.md)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from asph import FortranError
from asph.analysis import shocktube_l1
from asph.driver import Run
from asph.engine import Simulation
from asph.ic.particles import GasParticles
from asph.scene import Scene
from asph.snapshot import read_snapshot

from conftest import RUNS, asph_cli, scene_from

pytestmark = pytest.mark.stability


def cli_run(tmp_path: Path, scene: str, *sets: str):
    args = [a for s in sets for a in ("--set", s)]
    return asph_cli("run", str(RUNS / scene), "--out", str(tmp_path / "out"), "--no-figure", "--no-progress", *args)


@pytest.mark.parametrize("h_factor", ["0.6", "0.85"])
def test_too_few_neighbours_for_the_gaussian_kernel_is_refused(tmp_path: Path, h_factor: str) -> None:
    # measured (Sod 1D, 900 particles, density L1): h_factor 1.2: 1.7e-3; 0.9: 2.5e-3;
    # 0.8: 7.7e-3; 0.7: 3.1e-2; 0.6: 0.15 (87x); 2D (n_left = 48): 1.5e-2, 2.1e-2, 3.1e-2, 6.0e-2
    proc = cli_run(tmp_path, "sod1d.nml", f"smoothing.h_factor={h_factor}")
    assert proc.returncode == 2, proc.stderr
    assert "h_factor" in proc.stderr and "too few neighbours" in proc.stderr
    assert not (tmp_path / "out").exists()      # refused before anything is written


def test_the_smallest_accepted_h_factor_is_within_its_documented_accuracy() -> None:
    # docs/stability.md: at h_factor = 0.9 (the floor) Sod's errors stay within 1.6x those
    # of the default 1.2 (measured 1.46x density, 1.10x velocity)
    errs = {}
    for hf in (0.9, 1.2):
        scene = Scene.read(RUNS / "sod1d.nml", ["time.outputs=0.2", f"smoothing.h_factor={hf}"])
        run = Run(scene)
        gas = run.evolve(None, progress=False, figure=False).final_gas
        errs[hf] = shocktube_l1(scene, gas.x[:, 0], gas.rho, gas.v[:, 0], gas.pressure, run.sim.time)
        run.close()
    assert errs[0.9].rho < 1.6 * errs[1.2].rho
    assert errs[0.9].velocity < 1.6 * errs[1.2].velocity


@pytest.mark.parametrize("sets,words", [
    (["asph.h_min=0.01", "asph.h_max=0.005"], "exceeds h_max"),       # both given
    (["asph.h_min=0.3"], "exceeds h_max"),                            # above the automatic h_max = 2/8
    (["asph.h_min=1e-7", "asph.h_max=1e-3"], "below the smoothing length at the mean density"),
    (["asph.h_min=0.004"], "pinned at h_min"),
])
def test_asph_limits_that_would_pin_every_kernel_are_refused(tmp_path: Path, sets: list[str], words: str) -> None:
    # Sod 1D: 900 particles in a box of 2, so h at the mean density is 1.2 x 2/900 = 2.67e-3
    proc = cli_run(tmp_path, "sod1d_asph.nml", *sets)
    assert proc.returncode == 2, proc.stderr
    assert words in proc.stderr


def test_most_of_the_gas_at_a_clamp_is_refused(tmp_path: Path) -> None:
    # h_max just above the mean-density h, h_min just below it: the 800 left-state particles
    # (h = 1.5e-3 < h_min) all sit at h_min, the 100 right ones (h = 1.2e-2) at h_max
    proc = cli_run(tmp_path, "sod1d_asph.nml", "asph.h_min=2.6e-3", "asph.h_max=2.7e-3")
    assert proc.returncode == 2, proc.stderr
    assert "sits at a clamp" in proc.stderr and "900 of 900" in proc.stderr


def test_a_timestep_below_its_floor_stops_with_a_crash_dump(tmp_path: Path) -> None:
    # Sod's step is 1.5e-4 = 7.5e-4 of the output interval 0.2: a floor at 1e-2 of it is
    # a collapsed timestep from the first step on
    proc = cli_run(tmp_path, "sod1d.nml", "time.dt_min_fraction=0.01", "time.outputs=0.1, 0.2")
    assert proc.returncode == 3, proc.stderr
    assert "step 1 (t = 0.00000E+000, dt = 1.5025E-004 limited by the courant criterion" in proc.stderr
    assert "fell below its floor" in proc.stderr
    dump = tmp_path / "out" / "snap_crash.h5"
    assert f"crash dump: {dump}" in proc.stderr
    snap = read_snapshot(dump)
    assert snap.code["CrashDump"] == 1 and snap.code["CrashCriterion"] == "courant"
    assert snap.code["CrashStep"] == 1 and snap.steps == 0
    assert not (tmp_path / "out" / "snap_000.h5").exists()


def test_a_crash_dump_never_replaces_a_good_snapshot(tmp_path: Path) -> None:
    # the floor is relative to the interval: with dt_min_fraction = 1e-3 Sod's step 1.5e-4
    # passes the first interval (0.01 long, floor 1e-5) and fails the second (0.49, 4.9e-4)
    proc = cli_run(tmp_path, "sod1d.nml", "time.dt_min_fraction=1e-3", "time.t_end=0.5", "time.outputs=0.01, 0.5")
    assert proc.returncode == 3, proc.stderr
    good = read_snapshot(tmp_path / "out" / "snap_000.h5")
    assert "CrashDump" not in good.code and good.time == 0.01 and good.steps > 10
    crash = read_snapshot(tmp_path / "out" / "snap_crash.h5")
    assert crash.code["CrashDump"] == 1 and crash.steps == good.steps


def isolated_gas(v_lone: float) -> GasParticles:
    """100 particles at rest on [0, 1) and one more at x = 1.005 moving at v_lone, in a
    walled 1D box of length 4."""
    n = 100
    x = np.append((np.arange(n) + 0.5) / n, 1.005)[:, None]
    v = np.zeros_like(x)
    v[-1, 0] = v_lone
    m = np.full(n + 1, 1.0 / n)
    return GasParticles(x=x, v=v, m=m, u=np.full(n + 1, 1.0), h=np.full(n + 1, 1.2 / n),
                        ids=np.arange(1, n + 2, dtype=np.int64))


@pytest.mark.parametrize("timestep", ["global", "bins"])
def test_an_isolated_particle_is_caught_during_the_run(timestep: str) -> None:
    # with time bins too: the check runs on every tick, not only on the global step's path
    scene = scene_from("&scene ndim = 1 / &box size = 4.0 periodic = .false. / "
                       f"&physics hydro = 'sph' viscosity = 'none' / &time t_end = 0.2 timestep = '{timestep}' /")
    sim = Simulation(scene)
    sim.load_gas(isolated_gas(v_lone=5.0))     # sound speed 1.05: it leaves the others (3h = 0.036)
    with pytest.raises(FortranError) as info:
        sim.evolve_to(0.2)
    err = info.value
    assert err.code == 3 and not err.is_input_error
    assert err.particle == 101 and err.quantity == "neighbour share of density"
    assert err.step > 1 and err.dt > 0 and err.criterion in ("courant", "wall", "force")
    assert "too few particles for the kernel" in str(err) and f"step {err.step} " in str(err)
    sim.close()


def test_an_isolated_particle_in_the_initial_conditions_is_bad_input() -> None:
    scene = scene_from("&scene ndim = 1 / &box size = 4.0 periodic = .false. / "
                       "&physics hydro = 'sph' viscosity = 'none' / &time t_end = 0.2 /")
    sim = Simulation(scene)
    gas = isolated_gas(0.0)
    gas.x[-1, 0] = 3.0
    sim.load_gas(gas)
    with pytest.raises(FortranError) as info:
        sim.start()
    assert info.value.code == 2 and "initial conditions: gas particle 101" in str(info.value)
    sim.close()


def test_asphpm_writes_the_same_crash_dump(tmp_path: Path) -> None:
    import subprocess

    from conftest import asphpm_path, clean_mpi_env
    exe = asphpm_path()
    if exe is None:
        pytest.skip("asphpm is not built")
    out = tmp_path / "pm"
    sets = ["--set", "time.dt_min_fraction=0.01"]
    assert asph_cli("ic", str(RUNS / "sod1d.nml"), "--out", str(out), *sets).returncode == 0
    proc = subprocess.run([exe, str(out / "scene.nml"), "--out", str(out)], capture_output=True, text=True,
                          timeout=300, env=clean_mpi_env())
    assert proc.returncode == 3, proc.stderr
    assert "asphpm: error: step 1 (t = 0.00000E+000, dt = 1.5025E-004 limited by the courant" in proc.stderr
    snap = read_snapshot(out / "snap_crash.h5")
    assert snap.code["CrashDump"] == 1 and snap.code["Driver"] == "asphpm"
    assert (snap.code["CrashStep"], snap.code["CrashParticle"], snap.code["CrashCriterion"],
            snap.code["CrashQuantity"]) == (1, 3, "courant", "timestep")
    assert snap.steps == 0


def test_the_neighbour_check_leaves_paper_one_sph_voids_alone() -> None:
    # h_rule = 'pseudo3d' (h ∝ rho^(-1/3) in 1D) spans ever fewer neighbours in the voids by
    # design: at 1.8 a_c a void particle's own kernel centre gives 0.901 of its density.
    # The check skips that rule (and ASPH kernels held at a clamp); the run reaches 2 a_c.
    a_c = 1.0 / 7.0
    scene = Scene.read(RUNS / "pancake1d.nml", [
        "zeldovich.n_side=128", "physics.hydro='sph'",
        "physics.viscosity='monaghan'", "smoothing.h_rule='pseudo3d'", f"time.t_end={2 * a_c!r}",
        f"time.outputs={2 * a_c!r}"])
    run = Run(scene)
    run.sim.evolve_to(2 * a_c)
    assert run.sim.time == pytest.approx(2 * a_c) and run.sim.steps > 300
    run.close()


def test_the_cfl_error_echoes_the_values(tmp_path: Path) -> None:
    proc = cli_run(tmp_path, "sod1d.nml", "time.cfl=1.5")
    assert proc.returncode == 2
    assert "cfl = 1.5000E+000 and force_coeff = 2.5000E-001: both must lie in (0, 1]" in proc.stderr


def test_times_below_1e_99_keep_their_exponent_letter() -> None:
    # Fortran's esw.d edit drops the 'E' of a three-digit exponent (1.0-100); the messages
    # use esw.de3.  One landing step to t = 1e-120 (exempt from the floor), then the next
    # interval's floor (0.9 of it) stops the run at t = 1e-120.
    scene = Scene.read(RUNS / "sod1d.nml", ["time.t_end=0.2", "time.outputs=1e-120, 0.2",
                                            "time.dt_min_fraction=0.9"])
    sim = Simulation(scene)
    from asph import ic
    sim.load_gas(ic.make(scene))
    sim.evolve_to(1e-120)
    assert sim.time == 1e-120 and sim.steps == 1
    with pytest.raises(FortranError) as info:
        sim.evolve_to(0.2)
    assert "(t = 1.00000E-120, dt = " in str(info.value) and info.value.step == 2
    sim.close()


def test_a_negative_switch_sound_is_refused(tmp_path: Path) -> None:
    # &viscosity switch_sound widens the shock-tracking pair net to k h/c (docs/stability.md,
    # Caustics); k < 0 has no meaning
    proc = cli_run(tmp_path, "sod1d.nml", "physics.viscosity='shock_tracking'", "viscosity.switch_sound=-1")
    assert proc.returncode == 2, proc.stderr
    assert "switch_sound >= 0" in proc.stderr
    assert not (tmp_path / "out").exists()
