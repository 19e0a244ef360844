"""Sod shock tubes against the exact Riemann solution (PHYSICS.md §8.3, gamma = 5/3).

The errors are mean absolute differences over the particles with |x - x0| <= 0.5, where
the periodic box's second interface cannot reach by t = 0.2.
"""
from __future__ import annotations

import numpy as np
import pytest

from asph.analysis import shocktube_l1
from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS


def run_sod(name: str, *overrides: str):
    scene = Scene.read(RUNS / f"{name}.nml", ["time.outputs=0.2", *overrides])
    run = Run(scene)
    result = run.evolve(None, progress=False, figure=False)
    gas = result.final_gas
    err = shocktube_l1(scene, gas.x[:, 0], gas.rho, gas.v[:, 0], gas.pressure, run.sim.time)
    run.close()
    return err, gas


def test_sod1d_matches_the_exact_solution() -> None:
    err, gas = run_sod("sod1d")
    # The target for 900 particles is a density L1 of 2.6e-3; the engine gives
    # 1.7e-3 (velocity 4.3e-3, pressure 1.8e-3). The bounds leave ~20% for compiler and
    # platform round-off, and fail for any change that visibly smears the shock or contact.
    assert err.rho < 2.1e-3
    assert err.velocity < 5.2e-3
    assert err.pressure < 2.2e-3
    # the post-shock plateau (between contact and shock) at the exact density 0.2298
    x = gas.x[:, 0]
    plateau = (x > 1.0 + 0.2 * 0.85) & (x < 1.0 + 0.2 * 1.78)
    assert np.median(gas.rho[plateau]) == pytest.approx(0.22981, rel=0.02)


def test_sod1d_error_falls_with_resolution() -> None:
    coarse, _ = run_sod("sod1d", "shocktube.n_left=400")
    fine, _ = run_sod("sod1d")
    # SPH converges at first order at discontinuities: doubling N should cut L1 by ~1.6-2
    assert fine.rho < 0.7 * coarse.rho
    assert fine.velocity < 0.7 * coarse.velocity


def test_sod2d_matches_and_converges() -> None:
    # 2D needs a strip wide enough for the low-density kernel: 0.625 at n_left = 48
    coarse, _ = run_sod("sod2d", "shocktube.n_left=48", "box.size=2.0, 0.625")
    fine, gas = run_sod("sod2d")
    # measured: 1.50e-2 and 7.5e-3 (density); 2.9e-2 and 1.36e-2 (velocity)
    assert fine.rho < 9e-3
    assert fine.velocity < 1.6e-2
    assert fine.rho < 0.65 * coarse.rho
    # the profile must not depend on y: the rms spread of density across y at fixed x
    # in the left plateau stays at round-off level of the lattice
    x = gas.x[:, 0]
    left = (x > 0.55) & (x < 0.7)
    assert np.std(gas.rho[left]) < 1e-3
