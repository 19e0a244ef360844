"""Gravity, dark matter and expansion on several MPI ranks give the one-rank answer.

Run under `mpirun -np 2 python -m pytest tests/mpi` (tools/test.sh does; 4 ranks with
--oversubscribe work too): every rank evolves the run on COMM_WORLD (the PM mesh in
FFTW-MPI slabs, the replicated particles handed to it in blocks and routed to the slabs),
then on COMM_SELF, and the forces and final states must agree to 1e-12 relative (the
density sums and FFTW's transforms are grouped differently; measured ~1e-15).
"""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

CASES = {
    # 2D tilted pancake, dark matter only, to a/a_c = 0.5 (70 steps)
    "dm2d": ("zeldovich_dm2d_tilted", ("zeldovich.n_side=32", "pm.n_mesh=64", "time.outputs=0.07142857142857142",
                                       "time.t_end=0.07142857142857142")),
    # 1D gas + dark matter (SPH, Monaghan viscosity), a few steps
    "gas_dm1d": ("zeldovich_dm1d", ("physics.hydro='sph'", "physics.viscosity='monaghan'", "cosmology.omega_b=0.5",
                                    "cosmology.omega_dm=0.5", "zeldovich.n_side=64", "pm.n_mesh=256",
                                    "time.outputs=0.04", "time.t_end=0.04")),
    # 3D linear mode, dark matter only, a few steps
    "dm3d": ("linear_growth2d", ("scene.ndim=3", "box.size=1.0, 1.0, 1.0", "linear_mode.n_side=8", "pm.n_mesh=16",
                                 "linear_mode.wavevector=1, 2, 1", "linear_mode.amplitude=0.05",
                                 "time.outputs=0.03", "time.t_end=0.03")),
}


def final_state(comm: MPI.Comm, name: str, overrides: tuple[str, ...]) -> dict[str, np.ndarray]:
    scene = Scene.read(RUNS / f"{name}.nml", list(overrides))
    run = Run(scene, comm)
    first = {"acc0": run.sim.dm().acc, "gas_acc0": run.sim.gas_gravity()}
    run.evolve(None, progress=False, figure=False)
    dm, gas = run.sim.dm(), run.sim.gas()
    out = {**first, "x": dm.x, "v": dm.v, "acc": dm.acc, "gas_x": gas.x, "gas_v": gas.v, "gas_u": gas.u,
           "gas_acc": run.sim.gas_gravity(), "steps": np.array([run.sim.steps])}
    run.close()
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_gravity_ranks_agree_with_one_rank(case: str) -> None:
    world = MPI.COMM_WORLD
    name, overrides = CASES[case]
    par = final_state(world, name, overrides)
    ser = final_state(MPI.COMM_SELF, name, overrides)
    worst = {}
    for key in par:
        a, b = par[key], ser[key]
        assert a.shape == b.shape, key
        scale = np.abs(b).max() if b.size else 0.0
        worst[key] = float(np.abs(a - b).max() / scale) if b.size and scale > 0 else 0.0
    # agree on the verdict on every rank before asserting (no rank left in a collective)
    worst_all = world.allreduce(max(worst.values()), op=MPI.MAX)
    assert par["steps"][0] == ser["steps"][0]
    assert worst_all <= 1e-12, worst
    # and every rank holds the same state
    sums = world.allgather(float(par["x"].sum() + par["v"].sum()))
    assert max(sums) == min(sums)
