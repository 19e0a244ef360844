"""Individual time bins (timestep = 'bins', docs/timebins.md) against independent truth:
the Sedov-Taylor self-similar solution (asph.reference.sedov), the exact Riemann solution,
conservation of energy, and the global step's answers where both should agree.

The decisive test is the point explosion: the cold background sits on the largest step, so
without the limiter (Saitoh & Makino 2009) the blast runs into gas that does not answer.
"""
from __future__ import annotations

import numpy as np
import pytest

from asph.analysis import blast_shock_radius, shocktube_l1
from asph.driver import Run
from asph.reference.sedov import shock_radius
from asph.scene import Scene

from conftest import RUNS, scene_from

BINS = "time.timestep='bins'"
SEDOV2D = ("&scene name='sedov2d', ndim=2, ic='sedov' / &box size=1.0, 1.0 / &time t_end=0.06, cfl=0.15 / "
           "&sedov n_side=32 /")


def total_energy(gas) -> float:
    v = np.asarray(gas.v).reshape(gas.m.size, -1)
    return float(np.sum(gas.m * (0.5 * np.sum(v * v, axis=1) + gas.u)))


def blast(scene: Scene):
    run = Run(scene)
    e0 = total_energy(run.sim.gas())
    run.evolve(None, progress=False, figure=False)
    gas = run.sim.gas()
    sd = scene["sedov"]
    r_ref = float(shock_radius(scene.ndim, scene["hydro"]["gamma"], sd["energy"], sd["rho0"], run.sim.time))
    out = {"R": blast_shock_radius(scene, gas.x, gas.rho), "R_ref": r_ref, "dE": total_energy(gas) / e0 - 1.0,
           "bins": run.sim.bins()}
    run.close()
    return out


def test_sedov2d_needs_the_limiter() -> None:
    # 32^2 SPH particles, t = 0.06 (self-similar R = 0.2826).  Measured: with the limiter
    # R = 0.270 (-4.5 %, the same as the global step's 0.270: the estimator's bias at this
    # resolution, h = 0.0375), dE/E = +3.0e-4 (global -1.3e-4), 5500 wake-ups; without it
    # R = 0.200 (-29 %) and dE/E = +2.6e-2: the shock runs into cold gas still on its
    # 0.06-long step.  At 48^2: R = 0.2825 with and 0.175 without the limiter.
    on = blast(scene_from(SEDOV2D).with_override(BINS))
    off = blast(scene_from(SEDOV2D).with_override(BINS).with_override("time.bin_limiter=.false."))
    assert on["R"] == pytest.approx(on["R_ref"], rel=0.06)
    assert abs(on["dE"]) < 1e-3
    assert on["bins"]["wakes"] > 0
    assert abs(off["R"] / off["R_ref"] - 1.0) > 0.15 or abs(off["dE"]) > 0.05
    assert abs(off["dE"]) > 10 * abs(on["dE"])
    assert off["bins"]["wakes"] == 0


@pytest.mark.slow
def test_sedov3d_with_the_limiter() -> None:
    # 16^3 SPH particles, h_factor 1.0, t = 0.03 (self-similar R = 0.2833).  Measured:
    # R = 0.290 (+2.4 %, as the global step's), dE/E = -1.0e-4 (global -1.0e-4), 19k wake-ups.
    scene = scene_from("&scene name='sedov3d', ndim=3, ic='sedov' / &box size=1.0, 1.0, 1.0 / "
                       "&smoothing h_factor=1.0 / &time t_end=0.03, cfl=0.15 / &sedov n_side=16 /").with_override(BINS)
    on = blast(scene)
    assert on["R"] == pytest.approx(on["R_ref"], rel=0.06)
    assert abs(on["dE"]) < 1e-3


@pytest.mark.slow
def test_a_cold_particle_on_a_large_bin_is_woken_by_the_arriving_shock() -> None:
    # 64^2, one block [0, 0.06].  A particle at r = 0.25 (8 kernel radii from the centre) is
    # reached by the shock at t = (0.25/xi0)^2 = 0.047 (xi0 = 1.154, 2D, E = 1).  Cold, it
    # starts on bin 0 (one step of 0.06); the limiter then holds it within 2 bins per kernel
    # of its finer neighbours (measured: 4-6 while the shock approaches, the centre on
    # 9-11) and the arriving shock's neighbours wake it onto bin 8.  Without the limiter
    # it stays on bin 0 throughout.
    scene = scene_from(SEDOV2D).with_override(BINS).with_override("time.outputs=0.06")
    scene = scene.with_override("sedov.n_side=64")
    history = {}
    for limiter in (True, False):
        s = scene.with_override(f"time.bin_limiter={'.true.' if limiter else '.false.'}")
        run = Run(s)
        x = run.sim.gas().x
        tag = int(np.argmin(np.abs(np.sqrt(np.sum((x - 0.5) ** 2, axis=1)) - 0.25)))
        r_tag = float(np.sqrt(np.sum((x[tag] - 0.5) ** 2)))
        seen = []
        for t in run.sim.steps_to(0.06, chunk=8):
            gas_bins, _ = run.sim.time_bins()
            seen.append((t, int(gas_bins[tag])))
        history[limiter] = (r_tag, seen)
        run.close()
    r_tag, seen = history[True]
    arrival = (r_tag / 1.1538) ** 2
    at_shock = [k for t, k in seen if 0.9 * arrival < t < 1.1 * arrival]
    assert seen[0][1] == 0                          # cold: on the largest step at first
    assert at_shock and min(at_shock) >= 7          # woken: 128x finer when the shock is there
    assert max(k for _, k in history[False][1]) == 0   # never woken without the limiter


def run_sod(*overrides: str):
    scene = Scene.read(RUNS / "sod1d.nml", ["time.outputs=0.1", "time.t_end=0.1", *overrides])
    run = Run(scene)
    e0 = total_energy(run.sim.gas())
    result = run.evolve(None, progress=False, figure=False)
    gas = result.final_gas
    err = shocktube_l1(scene, gas.x[:, 0], gas.rho, gas.v[:, 0], gas.pressure, run.sim.time)
    out = {"L1": err.rho, "dE": total_energy(gas) / e0 - 1.0, "bins": run.sim.bins(), "steps": result.steps}
    run.close()
    return out


@pytest.mark.parametrize("method", [(), ("physics.hydro='asph'", "physics.viscosity='shock_tracking'",
                                         "viscosity.switch_time=5.0")], ids=["sph", "asph"])
def test_sod1d_bins_match_the_global_step(method: tuple[str, ...]) -> None:
    # runs/sod1d.nml to t = 0.1.  Measured density L1 against the exact solution: SPH global
    # 1.702e-3, bins 1.695e-3; ASPH global 1.659e-3, bins 1.653e-3; |dE/E| < 6e-6 both.
    # Bins give nothing here (the steps are nearly uniform): 1024 steps of the smallest bin
    # against 643 global steps, 868 updates per particle, because each particle's step is
    # rounded down to a power of two of the block.
    glob = run_sod(*method)
    bins = run_sod(*method, BINS)
    assert bins["L1"] == pytest.approx(glob["L1"], rel=0.05)
    assert abs(bins["dE"]) < 1e-3
    assert bins["bins"]["syncs"] > 0


def pancake(*extra: str):
    from asph.analysis import pancake_errors
    from asph.reference.pancake1d import Profile
    from asph.study import method_overrides
    from conftest import ROOT
    a = 1.5 / 7.0
    scene = Scene.read(RUNS / "pancake1d.nml", method_overrides("asph", 1) + list(extra) + [
        "zeldovich.n_side=64", f"time.outputs={a!r}", f"time.t_end={a!r}"])
    run = Run(scene)
    run.evolve(None, progress=False, figure=False)
    gas, bins, steps = run.sim.gas(), run.sim.bins(), run.sim.steps
    run.close()
    ref = Profile.load(ROOT / "tests" / "data" / "pancake1d_reference_a1.5.npz")
    err = pancake_errors(scene, gas.x[:, 0], gas.v[:, 0], gas.ids, gas.rho, gas.u, gas.h, ref)
    return err, bins, steps, gas.m.size


def test_pancake1d_bins_match_the_global_step() -> None:
    # Paper I's 1D pancake, ASPH, N = 64, to a/a_c = 1.5 (gas and dark matter on their own
    # bins, exact sheet gravity, EdS in tau).  Measured: L1(log T) shocked 0.0849 global,
    # 0.0806 bins; L1(log rho) 0.0753 / 0.0750; shock x 0.02559 / 0.02579 (0.03 h apart);
    # no preheating in either; 1212 global steps, 1668 steps of the smallest bin, 568 gas
    # and 262 dark-matter updates per particle.
    glob, _, steps, n = pancake()
    bins, counters, syncs, _ = pancake(BINS)
    assert bins.l1_logT_shocked < 1.05 * glob.l1_logT_shocked
    assert bins.l1_logrho_shocked < 1.05 * glob.l1_logrho_shocked
    h_shock = bins.shock_error / bins.shock_error_h
    assert abs(bins.shock_x - glob.shock_x) < 0.2 * h_shock
    assert bins.preheated == glob.preheated
    assert counters["gas_updates"] < 0.6 * steps * n      # fewer particle updates than the global step
    assert counters["dm_updates"] < 0.4 * steps * n
