"""The long-range force on its own step (`&time timestep = 'bins'`, `long_range = 'step'`,
docs/timebins.md): the PM is solved only at the ends of the long-range step and kicked as
its own KDK around the hydro bins (GADGET-2's split).  Judged against independent truth
(linear growth D = a, the exact Zel'dovich map, the Layzer-Irvine integral, momentum) and
against the every-tick solve (`long_range = 'tick'`) on the same ICs.
"""
from __future__ import annotations

import numpy as np
import pytest

from asph.analysis import pancake2d as pk
from asph.driver import Run
from asph.probes import state_energies
from asph.scene import Scene

from conftest import RUNS, scene_from

BINS = "time.timestep='bins'"
TICK = "time.long_range='tick'"


def _lattice(n: int) -> np.ndarray:
    axis = (np.arange(n) + 0.5) / n
    return np.stack([g.ravel() for g in np.meshgrid(axis, axis, indexing="ij")], axis=1)


def _mode(x: np.ndarray, ids: np.ndarray, n: int, k: np.ndarray, phase: float, vel: np.ndarray | None = None
          ) -> float:
    """The mode's amplitude in the displacement (or, given vel, in the momentum)."""
    q = _lattice(n)[(ids - 1) % n**2]
    khat = k / np.linalg.norm(k)
    field = vel if vel is not None else np.mod(x - q + 0.5, 1.0) - 0.5
    return -2.0 * float(np.mean((field @ khat) * np.sin(q @ k + phase)))


def test_linear_growth_on_the_long_range_step() -> None:
    """runs/linear_growth2d.nml (a single mode, 64^2 DM, PM 128^2) on bins: D(a) = a and
    p ∝ a^(3/2) from a = 0.02 to 0.2 within 1 % (measured +0.36 % / +0.30 %, as the global
    step's +0.36 %), with 1 PM solve per long-range step."""
    scene = Scene.read(RUNS / "linear_growth2d.nml", [BINS])
    g = scene["linear_mode"]
    k = 2 * np.pi * np.asarray(g["wavevector"][:2])
    run = Run(scene)
    dm0 = run.sim.dm()
    a0, amp0 = run.sim.time, _mode(dm0.x, dm0.ids, g["n_side"], k, g["phase"])
    worst = 0.0
    for a in scene.output_times()[1:]:
        run.sim.evolve_to(a)
        dm = run.sim.dm()
        worst = max(worst, abs(_mode(dm.x, dm.ids, g["n_side"], k, g["phase"]) / amp0 / (a / a0) - 1.0))
    p_amp = _mode(dm.x, dm.ids, g["n_side"], k, g["phase"], vel=dm.v)
    p0 = _mode(dm0.x, dm0.ids, g["n_side"], k, g["phase"], vel=dm0.v)
    bins = run.sim.bins()
    run.close()
    assert worst < 0.01, worst
    assert abs(p_amp / p0 / (a / a0) ** 1.5 - 1.0) < 0.01
    assert len(np.nonzero(bins["dm_hist"])[0]) == 1      # all dark matter on the long-range step


def test_dark_matter_momentum_is_conserved_on_the_long_range_step() -> None:
    """Random dark matter with random velocities on bins: every particle is kicked by g~ with
    the same factors, so the total momentum stays what it was (PHYSICS.md §9.2) to round-off
    (measured 3e-17 of sum m|v|)."""
    scene = scene_from("&scene ndim=2, ic='linear_mode' / &box size=1.0, 1.0 / "
                       "&physics hydro='none', gravity='pm', expansion='eds', dark_matter=.true. / "
                       f"&pm n_mesh=32 / &time a_start=0.1, t_end=0.3, timestep='bins' / &linear_mode n_side=2 /")
    from asph.engine import Simulation
    from asph.ic.particles import DMParticles
    rng = np.random.default_rng(5)
    n = 400
    m = rng.uniform(0.5, 1.5, n)
    m /= m.sum()
    v = rng.normal(0, 0.05, (n, 2))
    sim = Simulation(scene)
    sim.load_dm(DMParticles(x=rng.random((n, 2)), v=v, m=m, ids=np.arange(1, n + 1)))
    sim.start()
    p_start = (sim.dm().m[:, None] * sim.dm().v).sum(axis=0)
    sim.evolve_to(0.3)
    dm = sim.dm()
    scale = float((dm.m * np.linalg.norm(dm.v, axis=1)).sum())
    drift = np.abs((dm.m[:, None] * dm.v).sum(axis=0) - p_start).max()
    assert sim.bins()["syncs"] > 10
    sim.close()
    assert drift < 1e-13 * scale, drift / scale


@pytest.mark.slow   # two runs of the 32^2 + 32^2 tilted pancake (PM 64^2) to a/a_c = 1.5 (~6-10 s each)
def test_tilted_pancake_after_the_caustic_as_the_every_tick_solve() -> None:
    """runs/pancake2d_tilted.nml at 32^2 + 32^2, PM 64^2 (the MPI check's size) to a/a_c = 1.5
    on bins, gas on finer bins than the long-range step (measured: gas on bins 9-10, the
    dark matter on bin 9): the shocked gas's L1 of log T and log rho against the 1D
    reference and the shock position equal the every-tick solve's (measured L1 log T 0.5064
    against 0.5048, log rho 0.3449 against 0.3430, shock -0.00148 against -0.00146
    lambda_p, h = 0.011: this size does not resolve the pancake, only the comparison counts)."""
    from asph.probes import fold_run
    from asph.reference.profiles import reference_profile
    from conftest import ROOT
    ref = reference_profile(1.5, ROOT / "tests" / "data")

    def errors(*extra: str):
        scene = Scene.read(RUNS / "pancake2d_tilted.nml", [BINS, "zeldovich.n_side=32", "pm.n_mesh=64", *extra])
        run = Run(scene)
        run.sim.evolve_to(1.5 / 7.0)
        folded, bins = fold_run(scene, run.sim), run.sim.bins()
        run.close()
        return pk.errors(folded, ref), bins

    step, bins = errors()
    tick, _ = errors(TICK)
    assert np.nonzero(bins["gas_hist"])[0].max() > np.nonzero(bins["dm_hist"])[0].max()   # finer gas bins
    assert abs(step.l1_logT_shocked / tick.l1_logT_shocked - 1) < 0.02, (step, tick)
    assert abs(step.l1_logrho_shocked / tick.l1_logrho_shocked - 1) < 0.02, (step, tick)
    assert abs(step.shock_error - tick.shock_error) < 0.1 * tick.h_shock, (step, tick)


@pytest.mark.slow   # the small universe to z = 0 on bins (~15 s), and to z = 4 with the every-tick PM
def test_small_universe_on_the_long_range_step() -> None:
    """runs/hdm2d_small.nml on bins with the long-range step: the Layzer-Irvine residual
    (PHYSICS.md §8.1, W from the independent numpy PM) below 1 % at 40 samples to z = 0
    (measured max 0.54 %, as the every-tick solve's 0.54 %), and at z = 4 the dark matter's
    positions within 1e-3 of the box (rms; measured 2e-5) of the every-tick solve's."""
    def run_to(a_end: float, *extra: str, samples: int = 0):
        scene = Scene.read(RUNS / "hdm2d_small.nml", [BINS, *extra])
        run = Run(scene)
        energies = [state_energies(scene, run.sim)] if samples else []
        grid = np.geomspace(scene["time"]["a_start"], a_end, samples + 1)[1:] if samples else [a_end]
        for a in sorted(set(np.round(grid, 12)) | {t for t in np.round(scene.output_times(), 12) if t <= a_end}):
            run.sim.evolve_to(float(a))
            if samples:
                energies.append(state_energies(scene, run.sim))
            if abs(a - 0.2) < 1e-12:
                dm = run.sim.dm()
                at_z4 = (dm.x[np.argsort(dm.ids)], run.sim.bins())
        run.close()
        return energies, at_z4
    energies, (x_step, _) = run_to(1.0, samples=40)
    _, (x_tick, _) = run_to(0.2, TICK)
    li = pk.layzer_irvine(energies)
    d = np.mod(x_step - x_tick + 0.5, 1.0) - 0.5
    assert li.max() < 0.01, li.max()
    assert np.sqrt((d**2).sum(axis=1).mean()) < 1e-3
