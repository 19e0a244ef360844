"""The 2D tilted, shifted pancake (issue 6; PHYSICS.md §5.5) against independent truth:
the exact Zel'dovich map before the caustic (asph.reference.zeldovich), the stored
high-resolution 1D reference after it (asph.reference.pancake1d, n_gas = 4000, scaled to
lambda_p = L/sqrt 2), an independent numpy PM potential for the Layzer-Irvine check, and
the one-rank answer for the MPI runs.  Metrics: asph.pancake2d (docs/pancake2d.md).

Cost (one core): the paper's resolution is needed after the caustic (at 32 x 32 the shocked
layer has ~6 particles per row and side and the shock sits at 2.3x the reference), so the
tilted scene runs at its full 64 x 64 + 64 x 64, mesh 128 (~50 s, sampled 40 times for
Layzer-Irvine), the aligned scene at its matched 45 x 45, mesh 90 (~16 s), SPH as a
control (~5 s), the (2, 1) scene only up to a/a_c = 0.9 (~8 s); the MPI check uses a small
version (32 x 32, mesh 64: every rank count must agree, the physics need not be resolved).
The post-shock (2, 1) comparison needs 101 x 101 (~2 min); it runs in CI so that its
numbers cannot go stale (they had, while it was opt-in).
"""
from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from asph.analysis import pancake2d as pk
from asph.probes import fold_run, state_energies
from asph.reference.profiles import reference_profile
from asph.analysis import lattice_positions, plane_wave_errors, plane_wave_reference
from asph.driver import Run
from asph.scene import Scene
from asph.snapshot import read_snapshot

from conftest import ROOT, RUNS, asph_cli, asphpm_path, clean_mpi_env

A_C = 1.0 / 7.0
REF = reference_profile(1.5, ROOT / "tests" / "data")


@dataclass
class Evolved:
    scene: Scene
    early: dict          # raw gas/dm arrays at a/a_c = 0.5
    final: pk.Folded     # at a/a_c = 1.5
    arrays: dict         # every gas array at 1.5 (stability)
    samples: list        # (a, K, U, W) for Layzer-Irvine
    steps: int


def evolve(name: str, overrides: tuple[str, ...] = (), samples: int = 0) -> Evolved:
    """Run a scene to a/a_c = 1.5, keeping the state at a/a_c = 0.5 and, if asked, the
    energies at `samples` scale factors evenly spaced from a_i (a/a_c = 0.5 among them)."""
    scene = Scene.read(RUNS / f"{name}.nml", list(overrides))
    run = Run(scene)
    a_i, a_end = scene["time"]["a_start"], 1.5 * A_C
    grid = [0.5 * A_C, a_end]
    if samples:
        grid = sorted(set(np.linspace(a_i, a_end, samples + 1)[1:].tolist()) | {0.5 * A_C})
    energies = [state_energies(scene, run.sim)] if samples else []
    early = {}
    for a in grid:
        run.sim.evolve_to(a)
        if samples:
            energies.append(state_energies(scene, run.sim))
        if a == 0.5 * A_C:
            g, d = run.sim.gas(), run.sim.dm()
            early = {"gas": (g.x, g.v, g.ids), "dm": (d.x, d.v, d.ids)}
    gas = run.sim.gas()
    tensors = run.sim.tensors()
    arrays = {k: getattr(gas, k) for k in ("x", "v", "u", "rho", "h", "pressure", "dudt")}
    arrays["H"], arrays["sigma"] = tensors["H"], tensors["sigma"]
    final = fold_run(scene, run.sim)
    steps = run.sim.steps
    run.close()
    return Evolved(scene, early, final, arrays, energies, steps)


@pytest.fixture(scope="module")
def tilted() -> Evolved:
    return evolve("pancake2d_tilted", samples=40)


@pytest.fixture(scope="module")
def aligned() -> Evolved:
    return evolve("pancake2d_aligned")


@pytest.fixture(scope="module")
def tilted_sph() -> Evolved:
    return evolve("pancake2d_tilted", ("physics.hydro='sph'", "physics.viscosity='monaghan'"))


# ----------------------------------------------------------------------------- before the caustic
def test_set_up_is_the_papers() -> None:
    scene = Scene.read(RUNS / "pancake2d_tilted.nml")
    g = pk.geometry(scene)
    assert g.wavelength == pytest.approx(1 / np.sqrt(2))
    assert (g.wavelength / 2) / (1 / scene["zeldovich"]["n_side"]) == pytest.approx(22.6, abs=0.05)   # Paper I's 22
    c = (g.centre @ np.array([1.0, 1.0]))            # the central line x + y = c
    assert all(abs(c - s) > 0.05 for s in (0.0, 0.5, 1.0))                     # off the box's symmetry lines
    for n in (scene["zeldovich"]["n_side"], scene["pm"]["n_mesh"]):          # and the lattice's and mesh's
        frac = (c * n) % 0.5
        assert 0.05 < frac < 0.45
    # ASPH starts from the lattice deformation H = h0 F (PHYSICS.md §3.3)
    run = Run(scene)
    gas = run.gas0
    ref = plane_wave_reference(scene)
    F = ref.deformation(lattice_positions(scene, gas.ids), scene["time"]["a_start"])
    h0 = scene["smoothing"]["h_factor"] / scene["zeldovich"]["n_side"]
    assert np.abs(gas.H - h0 * F).max() < 1e-15
    assert np.allclose(np.sqrt(np.linalg.det(gas.H)), gas.h, rtol=1e-12)   # the SPH h's volume
    run.close()


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_gas_and_dark_matter_follow_the_zeldovich_map(tilted: Evolved) -> None:
    # at a/a_c = 0.5 (b = 0.5) with the paper's 128 mesh: measured 8.0e-4 of the displacement
    # amplitude for both species; momenta 3.1e-3 and the spectral Jacobian's densities 1.1e-2
    # are limited by the PM force (next test: 4x finer mesh, all three below 1e-3)
    scene = tilted.scene
    a = 0.5 * A_C
    for species in ("gas", "dm"):
        err = plane_wave_errors(scene, *tilted.early[species], a)
        assert err.position < 1e-3, species
        assert err.momentum < 4e-3, species
        assert err.density < 1.5e-2, species
    # the cold gas moves as the dark matter: pressure and (switched-off) viscosity are negligible
    gx, dx = tilted.early["gas"][0], tilted.early["dm"][0]
    assert np.abs(np.mod(gx - dx + 0.5, 1.0) - 0.5).max() < 1e-6
    # negative control: a 0.2 % error in the growth factor is visible (b/|k| off by 2e-3)
    wrong = scene.with_override(f"zeldovich.a_c={A_C * 1.002!r}")
    assert plane_wave_errors(wrong, *tilted.early["dm"], a).position > 1e-3


def test_zeldovich_errors_are_the_mesh() -> None:
    # the same to a/a_c = 0.5 on a 512 mesh: measured 2.0e-4 / 9.2e-4 / 4.6e-4
    scene = Scene.read(RUNS / "pancake2d_tilted.nml", ["pm.n_mesh=512"])
    run = Run(scene)
    run.sim.evolve_to(0.5 * A_C)
    for part in (run.sim.gas(), run.sim.dm()):
        err = plane_wave_errors(scene, part.x, part.v, part.ids, 0.5 * A_C)
        assert max(err.position, err.momentum, err.density) < 1e-3
    run.close()


def test_tensors_follow_the_collapse_at_26_degrees() -> None:
    # wave vector (2, 1): the lattice has no mirror symmetry about the normal, so nothing
    # but ASPH's evolution keeps H's short axis on it.  Before shell crossing (a/a_c = 0.8,
    # 0.9) every compressed particle (J = 1 - b cos phase < 0.9) has its short axis within
    # 0.3 degrees of the normal (measured max 0.22, median 0.05) and the aspect ratio 1/J
    # of the Lagrangian deformation to 15 % (measured 6.6 % at 0.8, 13 % at 0.9 in the
    # densest rows, where the density-set volume and the PM force errors enter)
    scene = Scene.read(RUNS / "pancake2d_21.nml")
    run = Run(scene)
    ref = plane_wave_reference(scene)
    g = pk.geometry(scene)
    for b, tol in ((0.8, 0.08), (0.9, 0.15)):
        run.sim.evolve_to(b * A_C)
        gas, t = run.sim.gas(), run.sim.tensors()
        J = 1.0 - b * np.cos(ref.phase(lattice_positions(scene, gas.ids)))
        lam, vec = np.linalg.eigh(t["H"])
        ang = np.degrees(np.arccos(np.clip(np.abs(vec[:, :, 0] @ g.normal), 0.0, 1.0)))
        comp = J < 0.9
        assert comp.sum() > 1000
        assert ang[comp].max() < 0.3, b
        assert np.abs(lam[comp, 1] / lam[comp, 0] * J[comp] - 1.0).max() < tol, b
        assert not t["viscosity_on"].any()           # no shock yet: the switch stays off
    run.close()


# ----------------------------------------------------------------------------- after the caustic
@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_profile_along_the_normal_against_the_1d_reference(tilted: Evolved) -> None:
    e = pk.errors(tilted.final, REF)
    # measured 0.180 (T) and 0.122 (rho) in Lagrangian coordinate over the shocked gas
    # outside |s| < 1e-3 lambda_p.  The 1D code at the same resolution per wavelength
    # (N = 45 or 64 sheets, runs/pancake1d.nml) gives 0.067/0.076: on the 45-degree lattice
    # alternate rows of shocked gas differ in entropy by up to 2.4x (docs/pancake2d.md),
    # which doubles the particle-level L1; the aligned scene (below) has 0.061/0.093
    assert e.shocked > 1000
    # (with the symmetric split of viscous heat, heating = 'shared': 0.151 / 0.143, and the
    # thermal precursor of test_no_preheating_ahead_of_the_shock)
    assert e.l1_logT_shocked < 0.2
    assert e.l1_logrho_shocked < 0.14
    # SPH (h ∝ rho^-1/2, viscosity always on) is worse in both (measured 0.192, 0.191)
    # -- see test_sph_is_worse


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_sph_is_worse(tilted: Evolved, tilted_sph: Evolved) -> None:
    asph, sph = pk.errors(tilted.final, REF), pk.errors(tilted_sph.final, REF)
    assert sph.l1_logT_shocked > 1.04 * asph.l1_logT_shocked      # measured 0.192 vs 0.180
    assert sph.l1_logrho_shocked > 1.4 * asph.l1_logrho_shocked   # 0.191 vs 0.122


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_shock_position_within_one_smoothing_length(tilted: Evolved) -> None:
    e = pk.errors(tilted.final, REF)
    # measured x_s = 0.0247 lambda_p against 0.0196, +0.46 h_n (h_n = 0.0109 lambda_p, the
    # post-shock smoothing length along the normal); the 1D code at N = 45 has 0.0248
    assert abs(e.shock_error) < e.h_shock
    assert e.h_shock < 0.02            # a smoothed-out shock would not pass with a huge h


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_no_preheating_ahead_of_the_shock(tilted: Evolved, tilted_sph: Evolved) -> None:
    e = pk.errors(tilted.final, REF)
    # Unshocked gas against its adiabat (the reference at its q): beyond 2 h_n of the shock
    # every particle is within 10 % (measured: at most 1.007x; the last one above 1.1x sits
    # 1.09 h_n ahead).  With heating = 'shared' two rows between 2 and 2.5 h_n reach 1.39x:
    # entropy from pairs of a pre-shock and a shocked particle (docs/pancake2d.md).
    assert e.preshock > 1000
    assert e.preheated == 0
    assert e.preheat_max < 1.1
    assert e.precursor_h < 2.0
    # control: SPH with viscosity everywhere preheats the same gas up to 6.6x
    s = pk.errors(tilted_sph.final, REF)
    assert s.preheat_max > 3.0


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_orientation_independence(tilted: Evolved, aligned: Evolved) -> None:
    e45, e0 = pk.errors(tilted.final, REF), pk.errors(aligned.final, REF)
    # same resolution per wavelength; the shock positions agree to 0.0006 lambda_p
    # (0.0247 and 0.0241: 0.05 h_n) and both are within one h_n of the reference
    assert abs(e45.shock_x - e0.shock_x) < 0.25 * e45.h_shock
    assert abs(e0.shock_error) < e0.h_shock
    # row-averaged Lagrangian profiles (6 bins over 0.02 < q/lambda < 0.25, mean log10):
    # measured 0.078 dex in T and 0.082 in rho -- no larger than either run's own deviation
    # from the 1D reference (0.06-0.34 dex per bin); particle by particle the 0-degree run is
    # closer to the reference (L1 0.036/0.076 against 0.179/0.120: no odd-even rows)
    d = pk.orientation_difference(tilted.final, aligned.final, nbins=6)
    assert d["dlogT"] < 0.09
    assert d["dlogrho"] < 0.12
    assert e0.l1_logT_shocked < 0.05 and e0.l1_logrho_shocked < 0.1


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_shocked_tensors_are_squashed_along_the_normal(tilted: Evolved, aligned: Evolved) -> None:
    for run in (tilted, aligned):
        g = pk.geometry(run.scene)
        f = run.final
        shocked = np.abs(f.q) < REF.shock_q
        al = pk.tensor_alignment(f, g.normal, shocked)
        # the lattices at 0 and 45 degrees are mirror symmetric about the normal, so the
        # short axis is on it to round-off (measured 1e-6 degrees) -- if the tensor update
        # or the gradient estimate broke that symmetry this fails; aspect median 17-19
        assert al["max"] < 1e-3
        assert al["aspect_median"] > 10


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_run_is_stable(tilted: Evolved) -> None:
    st = pk.stability(tilted.arrays["H"], tilted.arrays, tilted.scene["asph"]["aspect_max"])
    assert st["finite"]
    assert st["symmetric"] < 1e-14
    assert st["min_eigenvalue"] > 0.0
    assert st["aspect_max"] < st["aspect_limit"]      # measured 207 in the core, limit 1000
    assert np.all(tilted.arrays["u"] > 0) and np.all(tilted.arrays["rho"] > 0)


@pytest.mark.slow   # uses the module's evolved pancakes (tilted ~50 s, aligned ~25 s)
def test_layzer_irvine(tilted: Evolved) -> None:
    # |C(a)|/(a|W|) over 40 samples to a/a_c = 1.5, W from an independent numpy PM on the
    # same mesh: measured at most 6.6e-3 (single-sample spikes: the lattice moving through
    # the mesh changes the CIC potential energy, which the 4-point force does not conserve
    # exactly), 6.6e-4 at the end.  PHYSICS.md §8.1: ~1e-2 is typical for PM.
    li = pk.layzer_irvine(tilted.samples)
    assert li.max() < 1e-2
    assert li[-1] < 2e-3
    # negative control: a 2 % error in W (e.g. in 4 pi G) fails
    wrong = [(a, K, U, 1.02 * W) for a, K, U, W in tilted.samples]
    assert pk.layzer_irvine(wrong).max() > 1e-2


@pytest.mark.slow
def test_third_angle_after_the_caustic(tilted: Evolved) -> None:
    third = evolve("pancake2d_21")
    e = pk.errors(third.final, REF)
    e45 = pk.errors(tilted.final, REF)
    # measured: shock 0.0333 lambda_p, +1.15 h_n from the reference (45 degrees: 0.0221-0.0247
    # depending on the step sequence, +0.4 h_n); L1 0.179 / 0.250 (rows of five); no unshocked
    # gas above 1.1x its adiabat beyond 2 h_n (at most 1.004x); H short axis median 1.3, p90
    # 5.6, max 8.9 degrees off the normal (this lattice has no mirror symmetry about the
    # normal: each row's tensor is sheared coherently)
    assert abs(e.shock_error) < 1.5 * e.h_shock
    assert abs(e.shock_x - e45.shock_x) < 1.25 * e45.h_shock
    assert e.l1_logT_shocked < 0.21 and e.l1_logrho_shocked < 0.28
    assert e.preheated == 0
    d = pk.orientation_difference(tilted.final, third.final, nbins=6)
    assert d["dlogT"] < 0.08 and d["dlogrho"] < 0.14                       # measured 0.051, 0.112
    al = pk.tensor_alignment(third.final, pk.geometry(third.scene).normal, np.abs(third.final.q) < REF.shock_q)
    assert al["median"] < 2.0 and al["p90"] < 8.0


# ----------------------------------------------------------------------------- MPI
SMALL = ["--set", "zeldovich.n_side=32", "--set", "pm.n_mesh=64"]


@pytest.mark.slow   # ~90 s: both drivers, one and two ranks
def test_ranks_and_drivers_agree(tmp_path: Path) -> None:
    # the small tilted pancake (ASPH + shock tracking + PM + EdS, 1024 + 1024 particles,
    # ~320 steps to a/a_c = 1.5): the Python driver and asphpm on 1 rank bit for bit;
    # asphpm on 2 and 4 ranks and the Python driver under mpirun -np 2 to round-off.  The
    # hydro sums visit halo copies and the PM its slabs in another order,
    # so the last bits differ: measured 2e-15 at a/a_c = 0.5 and <= 3e-12 (relative to each
    # field's largest value) at 1.5, after the shocks have amplified it over ~250 steps;
    # the bound 1e-9 leaves room for that growth and is still far below any physics (the
    # rank-3 reduction that was once missing gave 11 % in H and 93 % in u)
    exe = asphpm_path()
    if exe is None:
        pytest.skip("asphpm is not built")
    env = clean_mpi_env()
    scene = str(RUNS / "pancake2d_tilted.nml")
    py1 = tmp_path / "py1"
    proc = asph_cli("run", scene, "--out", str(py1), "--no-figure", "--no-progress", *SMALL)
    assert proc.returncode == 0, proc.stderr
    outs = {}
    for ranks in (1, 2, 4):
        out = tmp_path / f"pm{ranks}"
        proc = asph_cli("ic", scene, "--out", str(out), *SMALL)
        assert proc.returncode == 0, proc.stderr
        cmd = [exe, str(out / "scene.nml"), "--out", str(out)]
        if ranks > 1:
            cmd = ["mpirun", "-np", str(ranks), "--oversubscribe", *cmd]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stderr + proc.stdout
        outs[f"asphpm -np {ranks}"] = out
    py2 = tmp_path / "py2"
    import sys
    proc = subprocess.run(["mpirun", "-np", "2", sys.executable, "-m", "asph", "run", scene, "--out", str(py2),
                           "--no-figure", "--no-progress", *SMALL], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    outs["python -np 2"] = py2
    for label, out in outs.items():
        tol = 0.0 if label == "asphpm -np 1" else 1e-9
        for k in (0, 1):
            a, b = read_snapshot(py1 / f"snap_{k:03d}.h5"), read_snapshot(out / f"snap_{k:03d}.h5")
            assert a.time == b.time
            for part_a, part_b in ((a.gas, b.gas), (a.dm, b.dm)):
                assert set(part_a) == set(part_b)
                for name in part_a:
                    x, y = np.asarray(part_a[name], float), np.asarray(part_b[name], float)
                    if name == "Coordinates":     # the periodic seam: compare minimum images
                        diff = np.abs(np.mod(x - y + 0.5, 1.0) - 0.5)
                    else:
                        diff = np.abs(x - y)
                    scale = np.abs(x).max()
                    assert diff.max() <= tol * scale, (label, k, name, diff.max() / scale)
