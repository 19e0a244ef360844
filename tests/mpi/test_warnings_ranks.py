"""The warnings (asph_warnings, docs/stability.md) are raised from quantities every rank
agrees on: on 2 ranks every rank holds the one-rank record (count and lines), for the
pace check (global clock) and the sampling check (a pair loop with reductions).

Run under `mpirun -np 2 python -m pytest tests/mpi` (tools/test.sh does).
"""
from __future__ import annotations

from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene
from asph.stability import static_lattice

from conftest import RUNS


def noh_wall_warnings(comm: MPI.Comm) -> tuple[int, list[str]]:
    scene = Scene.read(RUNS / "noh1d_wall.nml", ["noh.n_side=100", "time.slow_factor=2"])
    run = Run(scene, comm)
    run.sim.on_warning = lambda line: None
    run.sim.evolve_to(0.6)
    out = run.sim.warnings()
    run.close()
    return out


def test_the_pace_warnings_agree_across_ranks() -> None:
    par = noh_wall_warnings(MPI.COMM_WORLD)
    ser = noh_wall_warnings(MPI.COMM_SELF)
    assert par == ser and par[0] > 0 and par[1][0].startswith("slow run: ")
    assert len({str(w) for w in MPI.COMM_WORLD.allgather(par)}) == 1


def test_the_sampling_warnings_agree_across_ranks() -> None:
    # the 4:1 static lattice at h_factor 1.2: every particle under-sampled (0.550)
    par = static_lattice(1.2, 4, times=(0.1,), comm=MPI.COMM_WORLD)[0]["warnings"]
    ser = static_lattice(1.2, 4, times=(0.1,), comm=MPI.COMM_SELF)[0]["warnings"]
    assert par == ser and par[0] >= 2 and "2304 of 2304" in par[1][0]
    assert len({str(w) for w in MPI.COMM_WORLD.allgather(par)}) == 1
