"""Conservation laws: momentum to round-off (antisymmetric pair forces), energy of the
KDK integrator (PHYSICS.md §2.3)."""
from __future__ import annotations

import numpy as np
import pytest

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS


def evolve_with_random_velocities(name: str, t_end: float, *overrides: str):
    scene = Scene.read(RUNS / f"{name}.nml", [f"time.outputs={t_end}", f"time.t_end={t_end}", *overrides])
    run = Run(scene)
    rng = np.random.default_rng(1)
    run.gas0.v = run.gas0.v + rng.normal(0.0, 0.3, run.gas0.v.shape)  # a net momentum, random shear
    run.sim.load_gas(run.gas0)
    run.sim.start()
    before = run.sim.gas().totals()
    result = run.evolve(None, progress=False, figure=False)
    after = result.final_gas.totals()
    run.close()
    return before, after, result


@pytest.mark.parametrize("name,extra", [("sod1d", ()), ("sod2d", ("shocktube.n_left=48", "box.size=2.0, 0.625"))])
def test_momentum_conserved_to_round_off(name: str, extra: tuple[str, ...]) -> None:
    before, after, result = evolve_with_random_velocities(name, 0.05, *extra)
    scale = before["mass"] * 0.3  # total mass times the velocity scale
    drift = np.abs(after["momentum"] - before["momentum"]).max()
    assert result.steps > 20
    assert drift < 1e-13 * scale * result.steps


def test_energy_conserved_in_sod() -> None:
    scene = Scene.read(RUNS / "sod1d.nml", ["time.outputs=0.2"])
    run = Run(scene)
    e0 = run.sim.gas().totals()["energy"]
    result = run.evolve(None, progress=False, figure=False)
    e1 = result.final_gas.totals()["energy"]
    run.close()
    # KDK with predicted velocities conserves energy to O(dt^2); measured 1.5e-6
    assert abs(e1 - e0) / e0 < 2e-5
