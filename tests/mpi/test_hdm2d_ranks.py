"""The small HDM universe (runs/hdm2d_small.nml) on several MPI ranks gives the one-rank
answer (run under `mpirun -np 2 python -m pytest tests/mpi`, as tools/test.sh does): the
Gaussian-field ICs are made in Python on every rank from the same per-mode draws, so every
rank starts from the same particles, and the slab-decomposed engine must then agree with
one rank to round-off: to z = 9 (a = 0.1: 46 steps, the gas still cold and unshocked), and
to z = 0 (610 steps, same step sequence; after shell crossing the round-off grows
chaotically: measured 2.6e-8 relative in rho, 3e-11 in the DM)."""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

OVERRIDES = ["time.outputs=0.1", "time.t_end=0.1"]


def final_state(comm: MPI.Comm, overrides: list[str] | None = None) -> dict[str, np.ndarray]:
    scene = Scene.read(RUNS / "hdm2d_small.nml", OVERRIDES if overrides is None else overrides)
    run = Run(scene, comm)
    run.evolve(None, progress=False, figure=False)
    gas, dm, t = run.sim.gas(), run.sim.dm(), run.sim.tensors()
    out = {"x": gas.x, "v": gas.v, "u": gas.u, "rho": gas.rho, "H": t["H"], "dm_x": dm.x, "dm_v": dm.v,
           "steps": np.array([float(run.sim.steps)])}
    run.close()
    return out


@pytest.mark.parametrize("case,overrides,tol", [("z9", OVERRIDES, 1e-10),      # measured 8.8e-15
                                                 pytest.param("z0", [], 1e-6, marks=pytest.mark.slow)])  # 2.6e-8
def test_hdm2d_small_ranks_agree_with_one_rank(case: str, overrides: list[str], tol: float) -> None:
    world = MPI.COMM_WORLD
    par = final_state(world, overrides)
    ser = final_state(MPI.COMM_SELF, overrides)
    worst = {}
    for key in par:
        a, b = par[key], ser[key]
        diff = np.abs(np.mod(a - b + 0.5, 1.0) - 0.5) if key in ("x", "dm_x") else np.abs(a - b)
        worst[key] = float(diff.max() / np.abs(b).max())
    worst_all = world.allreduce(max(worst.values()), op=MPI.MAX)
    assert par["steps"][0] == ser["steps"][0]
    assert worst_all <= tol, worst
