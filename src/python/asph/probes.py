"""Measurements of a running engine: read a Simulation's state and hand the arrays to
asph.analysis (which never touches the engine itself)."""
from __future__ import annotations

from typing import Any

import numpy as np

from .analysis.pancake2d import Folded, energies, fold_state
from .scene import Scene


def fold_run(scene: Scene, sim: Any) -> Folded:
    """The current state of a 2D pancake's Simulation, folded onto its normal
    (asph.analysis.pancake2d.fold_state)."""
    gas = sim.gas()
    H = sim.tensors()["H"] if scene["physics"]["hydro"] == "asph" else None
    dm = sim.dm() if scene["physics"]["dark_matter"] else None
    return fold_state(scene, sim.time, gas.x, gas.v, gas.ids, gas.rho, gas.u, gas.h, H, gas.viscosity_on,
                      None if dm is None else dm.x, None if dm is None else dm.v)


def state_energies(scene: Scene, sim: Any, n_mesh: int | None = None) -> tuple[float, float, float, float]:
    """(a, K, U, W) of a Simulation's state (gas + dark matter; asph.analysis.pancake2d.energies)."""
    gas, dm = sim.gas(), sim.dm()
    x = np.concatenate([gas.x, dm.x])
    p = np.concatenate([gas.v, dm.v])
    m = np.concatenate([gas.m, dm.m])
    a = sim.time
    K, U, W = energies(x, p, m, gas.m, gas.u, a, n_mesh or int(scene["pm"]["n_mesh"]))
    return a, K, U, W
