"""The slab decomposition: each rank owns the particles of its slab, gas keeps a halo from
the neighbouring slabs, and the work and memory per rank shrink with the rank count.

Run under `mpirun -np 2 python -m pytest tests/mpi` (tools/test.sh does).  The truth here
is geometric: a particle belongs to the rank whose slab holds its coordinate along the
slab axis (the last one), up to the distance it can drift between two rebuilds of the
pair list (gas) or within one step (dark matter, which migrates every step it must).
"""
from __future__ import annotations

import numpy as np
import pytest
from mpi4py import MPI

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

CASES = {
    # hydro only, walls (slabs are equal cuts of y)
    "sod2d": ("sod2d", ("time.outputs=0.02", "time.t_end=0.02")),
    # ASPH + PM + dark matter: the slabs are the PM's planes
    "pancake2d": ("pancake2d_tilted", ("zeldovich.n_side=32", "pm.n_mesh=64", "time.outputs=0.09",
                                       "time.t_end=0.09")),
    # dark matter only, PM
    "zeldovich2d": ("zeldovich_dm2d_tilted", ("zeldovich.n_side=32", "pm.n_mesh=64", "time.outputs=0.1",
                                               "time.t_end=0.1")),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_each_rank_owns_its_slab(case: str) -> None:
    world = MPI.COMM_WORLD
    name, overrides = CASES[case]
    scene = Scene.read(RUNS / f"{name}.nml", list(overrides))
    run = Run(scene, world)
    run.evolve(None, progress=False, figure=False)
    mine = run.sim.decomposition()
    total_gas, total_dm, _ = run.sim.ext.asph_api.api_counts()
    parts = world.allgather(mine)
    run.close()
    ndim = scene.ndim
    assert mine["axis"] == ndim - 1                              # the last coordinate
    assert sum(p["gas"] for p in parts) == total_gas             # each particle once
    assert sum(p["dm"] for p in parts) == total_dm
    edges = sorted({p["slab_lo"] for p in parts} | {p["slab_hi"] for p in parts})
    assert edges[0] == 0.0 and len(edges) == world.size + 1      # the slabs tile the box
    # gas drifts out of its slab by less than the pair list's skin between rebuilds; dark
    # matter migrates after every drift that takes it out
    bound = 0.01 * scene["box"]["size"][ndim - 1] if total_gas else 0.0
    assert mine["outside"] <= bound
    if world.size > 1:
        n_own = mine["gas"] + mine["dm"]
        assert n_own < 0.75 * (total_gas + total_dm)             # the work is shared out
        if total_gas:                                             # copies of others' gas, each once
            assert 0 < mine["halo"] <= total_gas - mine["gas"]
    else:
        assert mine["halo"] == 0


def test_ranks_that_load_different_particles_are_refused() -> None:
    # the engine shares out what every rank loaded, so the ranks must agree on it: a
    # fingerprint mismatch is a clear input error on every rank, before any step
    from asph import FortranError, ic as ic_makers
    from asph.engine import Simulation
    world = MPI.COMM_WORLD
    scene = Scene.read(RUNS / "sod2d.nml", ["time.outputs=0.02", "time.t_end=0.02"])
    gas = ic_makers.make_particles(scene).gas
    if world.rank == world.size - 1 and world.size > 1:
        gas.x = gas.x.copy()
        gas.x[0, 0] += 1e-6 * scene["box"]["size"][0]     # one particle moved a little
    sim = Simulation(scene, world)
    sim.load_gas(gas)
    if world.size == 1:
        sim.start()                              # one rank: nothing to disagree with
    else:
        with pytest.raises(FortranError, match="loaded different particles") as err:
            sim.start()
        assert err.value.code == 2
    sim.close()
