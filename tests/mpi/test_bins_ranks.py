"""Time bins (timestep = 'bins') on several MPI ranks give the one-rank answer.

The bins are a function of the particles alone: the criteria of each particle, the
limiter over its kernel neighbours (the halo carries the neighbours' bins), and the next
tick agreed over the ranks.  So the bins must be the same on any number of ranks and the
states agree to round-off.  Run under `mpirun -np 2` (tools/test.sh) or -np 4.
"""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

BINS = "time.timestep='bins'"
CASES = {
    # 2D Sod, SPH: hydro only
    "sod2d": ("sod2d", (BINS, "time.outputs=0.02", "time.t_end=0.02")),
    # 1D Sod, ASPH with shock tracking: the switch, the tensors, wake-ups at the shock
    "sod1d_asph": ("sod1d_asph", (BINS, "time.outputs=0.05", "time.t_end=0.05")),
    # 1D gas + dark matter with PM gravity and expansion: both species on their own bins
    "gas_dm1d": ("zeldovich_dm1d", (BINS, "physics.hydro='sph'", "physics.viscosity='monaghan'",
                                    "cosmology.omega_b=0.5", "cosmology.omega_dm=0.5", "zeldovich.n_side=64",
                                    "pm.n_mesh=256", "time.outputs=0.04", "time.t_end=0.04")),
    # the small 2D tilted pancake (ASPH + shock tracking + PM + EdS) to a/a_c = 0.5
    "pancake2d": ("pancake2d_tilted", (BINS, "zeldovich.n_side=32", "pm.n_mesh=64",
                                       "time.outputs=0.07142857142857142", "time.t_end=0.07142857142857142")),
}


def final_state(comm: MPI.Comm, name: str, overrides: tuple[str, ...]) -> dict[str, np.ndarray]:
    scene = Scene.read(RUNS / f"{name}.nml", list(overrides))
    run = Run(scene, comm)
    run.evolve(None, progress=False, figure=False)
    gas = run.sim.gas()
    gas_bins, dm_bins = run.sim.time_bins()
    out = {"x": gas.x, "v": gas.v, "u": gas.u, "rho": gas.rho, "gas_bins": gas_bins.astype(float),
           "dm_bins": dm_bins.astype(float), "syncs": np.array([float(run.sim.bins()["syncs"])])}
    run.close()
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_bins_ranks_agree_with_one_rank(case: str) -> None:
    world = MPI.COMM_WORLD
    name, overrides = CASES[case]
    par = final_state(world, name, overrides)
    ser = final_state(MPI.COMM_SELF, name, overrides)
    assert par["syncs"][0] == ser["syncs"][0]
    assert np.array_equal(par["gas_bins"], ser["gas_bins"])
    assert np.array_equal(par["dm_bins"], ser["dm_bins"])
    assert par["gas_bins"].min() >= 0          # every gas particle is on a bin
    worst = {}
    for key in ("x", "v", "u", "rho"):
        a, b = par[key], ser[key]
        diff = np.abs(np.mod(a - b + 0.5, 1.0) - 0.5) if key == "x" else np.abs(a - b)
        worst[key] = float(diff.max() / np.abs(b).max())
    worst_all = world.allreduce(max(worst.values()), op=MPI.MAX)
    assert worst_all <= 1e-12, worst
