"""The small HDM universe (runs/hdm2d_small.nml) on several MPI ranks gives the one-rank
answer (run under `mpirun -np 2 python -m pytest tests/mpi`, as tools/test.sh does): the
Gaussian-field ICs are made in Python on every rank from the same per-mode draws, so every
rank starts from the same particles, and the slab-decomposed engine must then agree with
one rank to round-off.  The run goes to z = 9 (a = 0.1: ~50 steps, the gas still cold and
unshocked; beyond shell crossing round-off grows chaotically)."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

OVERRIDES = ["time.outputs=0.1", "time.t_end=0.1"]


def final_state(comm: MPI.Comm) -> dict[str, np.ndarray]:
    scene = Scene.read(RUNS / "hdm2d_small.nml", OVERRIDES)
    run = Run(scene, comm)
    run.evolve(None, progress=False, figure=False)
    gas, dm, t = run.sim.gas(), run.sim.dm(), run.sim.tensors()
    out = {"x": gas.x, "v": gas.v, "u": gas.u, "rho": gas.rho, "H": t["H"], "dm_x": dm.x, "dm_v": dm.v,
           "steps": np.array([float(run.sim.steps)])}
    run.close()
    return out


def test_hdm2d_small_ranks_agree_with_one_rank() -> None:
    world = MPI.COMM_WORLD
    par = final_state(world)
    ser = final_state(MPI.COMM_SELF)
    worst = {}
    for key in par:
        a, b = par[key], ser[key]
        diff = np.abs(np.mod(a - b + 0.5, 1.0) - 0.5) if key in ("x", "dm_x") else np.abs(a - b)
        worst[key] = float(diff.max() / np.abs(b).max())
    worst_all = world.allreduce(max(worst.values()), op=MPI.MAX)
    assert par["steps"][0] == ser["steps"][0]
    assert worst_all <= 1e-10, worst
