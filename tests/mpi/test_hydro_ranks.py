"""Hydro on several MPI ranks gives the one-rank answer.

Run under `mpirun -np 2 python -m pytest tests/mpi` (tools/test.sh does): every rank
evolves the run on COMM_WORLD, then on COMM_SELF, and the states must agree.  The pair
sums of a rank's own particles take some neighbours from its halo, so the order of additions
differs: agreement is to round-off (1e-12 relative), not bit for bit.  On one rank the
two runs are the same computation and the test only checks that the path runs.
"""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS


def final_state(comm: MPI.Comm, name: str, *overrides: str):
    scene = Scene.read(RUNS / f"{name}.nml", list(overrides))
    run = Run(scene, comm)
    result = run.evolve(None, progress=False, figure=False)
    gas, steps = result.final_gas, result.steps
    run.close()
    return gas, steps


@pytest.mark.parametrize("name,overrides", [
    ("sod1d", ("time.outputs=0.05", "time.t_end=0.05")),
    ("sod2d", ("time.outputs=0.02", "time.t_end=0.02")),
    ("sod1d_asph", ("time.outputs=0.05", "time.t_end=0.05")),
    ("sod2d_diagonal_asph", ("time.outputs=0.01", "time.t_end=0.01", "shocktube.n_lattice=32")),
])
def test_ranks_agree_with_one_rank(name: str, overrides: tuple[str, ...]) -> None:
    world = MPI.COMM_WORLD
    par, steps_par = final_state(world, name, *overrides)
    ser, steps_ser = final_state(MPI.COMM_SELF, name, *overrides)
    assert steps_par == steps_ser
    for field in ("x", "v", "u", "rho", "h"):
        a, b = getattr(par, field), getattr(ser, field)
        scale = np.abs(b).max()
        assert np.abs(a - b).max() <= 1e-12 * scale, field
    # and every rank holds the same state
    gathered = world.allgather(par.u.sum())
    assert max(gathered) - min(gathered) <= 1e-14 * abs(gathered[0])
