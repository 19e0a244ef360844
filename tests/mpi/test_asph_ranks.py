"""ASPH on several MPI ranks gives the one-rank answer (run under `mpirun -np 2 python -m
pytest tests/mpi`, as tools/test.sh does).

The per-particle matrices of ASPH's velocity gradient (B and C of sigma = C B^-1, and the
ideal-H moments) are rank-3 arrays (ndim, ndim, n).  In the earlier replicated-data engine
their MPI_Allreduce was once silently skipped, so on two ranks every rank used the gradient
of its own block of pairs: the tensors were 11 % off after 70 steps of the 2D pancake.
Both cases here failed then; with the slab decomposition (each rank sums its own particles'
pairs, halo included) they agree to round-off.
"""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

CASES = {
    # the 2D Sod tube along the diagonal, ASPH with viscosity everywhere, a few steps
    "sod2d_diagonal": ("sod2d_diagonal_asph", ("shocktube.n_lattice=32", "time.outputs=0.01", "time.t_end=0.01")),
    # the small 2D tilted pancake (ASPH + shock tracking + PM + EdS) to a/a_c = 0.5 (70 steps)
    "pancake2d": ("pancake2d_tilted", ("zeldovich.n_side=32", "pm.n_mesh=64", "time.outputs=0.07142857142857142",
                                       "time.t_end=0.07142857142857142")),
}


def final_state(comm: MPI.Comm, name: str, overrides: tuple[str, ...]) -> dict[str, np.ndarray]:
    scene = Scene.read(RUNS / f"{name}.nml", list(overrides))
    run = Run(scene, comm)
    run.evolve(None, progress=False, figure=False)
    gas, t = run.sim.gas(), run.sim.tensors()
    out = {"x": gas.x, "v": gas.v, "u": gas.u, "rho": gas.rho, "H": t["H"], "sigma": t["sigma"],
           "steps": np.array([float(run.sim.steps)])}
    run.close()
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_asph_ranks_agree_with_one_rank(case: str) -> None:
    world = MPI.COMM_WORLD
    name, overrides = CASES[case]
    par = final_state(world, name, overrides)
    ser = final_state(MPI.COMM_SELF, name, overrides)
    worst = {}
    for key in par:
        a, b = par[key], ser[key]
        if key == "x":        # minimum images across the periodic seam
            diff = np.abs(np.mod(a - b + 0.5, 1.0) - 0.5)
        else:
            diff = np.abs(a - b)
        worst[key] = float(diff.max() / np.abs(b).max())
    worst_all = world.allreduce(max(worst.values()), op=MPI.MAX)
    assert par["steps"][0] == ser["steps"][0]
    assert worst_all <= 1e-12, worst     # measured <= 2e-15
