"""The pair list of the time bins (docs/timebins.md, "The pair list"): rebuilt per particle
where its completeness test fails, it must still hold every pair that lies inside a present
kernel.  Judged by brute force over all pairs (numpy), after runs in which partial
rebuilds happened: a 2D Sedov blast (SPH) and the 1D pancake (ASPH, with expansion and
sheet gravity); both periodic, so the re-searched particles take their build positions in
their neighbourhood's frame.  The global step uses the same test and partial rebuild (one
rank), so the first two tests run with both timesteps.  (The check catches a list short of 10 of its pairs: 9 of
them lie inside a kernel.)
"""
from __future__ import annotations

import numpy as np
import pytest

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

BINS = "time.timestep='bins'"
GLOBAL = "time.timestep='global'"
ASPH = ["physics.hydro='asph'", "physics.viscosity='shock_tracking'", "smoothing.h_rule='density'"]


def missing_pairs(run: Run, box: np.ndarray, periodic: bool) -> tuple[int, int]:
    """Pairs closer than 3 max(h_i, h_j) (the support of either kernel; ASPH in 1D: its
    h) that the engine's list lacks, and the number of such pairs."""
    gas = run.sim.gas()
    x = np.asarray(gas.x).reshape(gas.m.size, -1)
    pos = {int(k): n for n, k in enumerate(gas.ids)}
    pi, pj = run.sim.pair_list()
    listed = set()
    for a, b in zip(pi, pj):
        a, b = pos[int(a)], pos[int(b)]
        listed.add((min(a, b), max(a, b)))
    dx = x[:, None, :] - x[None, :, :]
    if periodic:
        dx -= box * np.round(dx / box)
    r = np.sqrt(np.sum(dx * dx, axis=2))
    reach = 3.0 * np.maximum(gas.h[:, None], gas.h[None, :]) * (1.0 - 1e-9)
    i, j = np.nonzero(np.triu(r < reach, k=1))
    need = set(zip(i.tolist(), j.tolist()))
    return len(need - listed), len(need)


@pytest.mark.parametrize("timestep", [BINS, GLOBAL])
def test_sedov_pairs_complete_after_partial_rebuilds(timestep):
    scene = Scene.from_text("&scene name='sedov2d', ndim=2, ic='sedov' /\n&box size=1.0, 1.0 /\n"
                            "&time t_end=0.02, cfl=0.15 /\n&sedov n_side=24 /\n").with_override(timestep)
    run = Run(scene)
    run.evolve(None, progress=False, figure=False)
    counts = run.sim.pairs()
    missing, needed = missing_pairs(run, np.array([1.0, 1.0]), scene["box"]["periodic"])
    run.close()
    # measured: bins 6 partial and 3 whole rebuilds, global 8 and 2, 0 of 10,988 pairs
    # inside a kernel missing
    assert counts["partial"] > 0
    assert needed > 1000 and missing == 0


@pytest.mark.parametrize("timestep", [BINS, GLOBAL])
def test_pancake1d_asph_pairs_complete_after_partial_rebuilds(timestep):
    scene = Scene.read(RUNS / "pancake1d.nml", ASPH + ["zeldovich.n_side=64", timestep])
    run = Run(scene)
    run.evolve(None, progress=False, figure=False)
    counts = run.sim.pairs()
    missing, needed = missing_pairs(run, np.array([scene["box"]["size"][0]]), True)
    run.close()
    # measured: bins 551 partial and 75 whole rebuilds, 0 of 486 pairs inside a kernel
    # missing; global 549 and 57, 0 of 490
    assert counts["partial"] > 0
    assert needed > 100 and missing == 0


def test_sedov_global_pairs_complete_every_step():
    """The global step: after every step of a 2D Sedov blast (SPH, a thin skin and no
    forced rebuilds, so that the list ages and is rebuilt per particle), every pair inside
    either kernel is listed."""
    scene = Scene.from_text("&scene name='sedov2d', ndim=2, ic='sedov' /\n&box size=1.0, 1.0 /\n"
                            "&time t_end=0.02, cfl=0.15 /\n&sedov n_side=24 /\n"
                            "&neighbours skin=0.05, max_reuse=100000 /\n").with_override(GLOBAL)
    run = Run(scene)
    worst, needed = 0, 0
    for _ in run.sim.steps_to(0.02, chunk=1):
        missing, need = missing_pairs(run, np.array([1.0, 1.0]), True)
        worst = max(worst, missing)
        needed += need
    counts = run.sim.pairs()
    run.close()
    # measured: 49 steps, 522,088 needed pairs over them, 29 partial rebuilds and 1 whole
    # (the first), none missing
    assert needed > 100000 and worst == 0
    assert counts["partial"] > 10


def missing_active_pairs(run: Run, box: np.ndarray) -> tuple[int, int, int]:
    """After a tick: the pairs with a member active at that tick and closer than
    3 max(h_i, h_j) (inside either kernel; ASPH in 1D: its h) that the list lacks, the
    number of such pairs, and the number of active particles.  These are the pairs the
    tick's sums used: the completeness test is taken only for the particles they need."""
    gas = run.sim.gas()
    x = np.asarray(gas.x).reshape(gas.m.size, -1)
    pos = {int(k): n for n, k in enumerate(gas.ids)}
    ids, active_own = run.sim.last_active()
    active = np.zeros(gas.m.size, dtype=bool)
    active[[pos[int(k)] for k in ids[active_own]]] = True
    pi, pj = run.sim.pair_list()
    listed = {(min(pos[int(a)], pos[int(b)]), max(pos[int(a)], pos[int(b)])) for a, b in zip(pi, pj)}
    dx = x[:, None, :] - x[None, :, :]
    dx -= box * np.round(dx / box)
    r = np.sqrt(np.sum(dx * dx, axis=2))
    reach = 3.0 * np.maximum(gas.h[:, None], gas.h[None, :]) * (1.0 - 1e-9)
    close = np.triu(r < reach, k=1) & (active[:, None] | active[None, :])
    need = set(zip(*(a.tolist() for a in np.nonzero(close))))
    return len(need - listed), len(need), int(active.sum())


def test_sedov_active_pairs_complete_every_tick():
    """Mid-block only some particles are active, and only the particles whose kernels can
    hold a pair with an active member are tested (the others may lack pairs among
    themselves): after every tick of a 2D Sedov blast (SPH, a thin skin and no forced
    rebuilds, so that the list ages), every pair with an active member inside either
    kernel is listed."""
    scene = Scene.from_text("&scene name='sedov2d', ndim=2, ic='sedov' /\n&box size=1.0, 1.0 /\n"
                            "&time t_end=0.02, cfl=0.15 /\n&sedov n_side=24 /\n"
                            "&neighbours skin=0.05, max_reuse=100000 /\n").with_override(BINS)
    run = Run(scene)
    worst, needed, partly = 0, 0, 0
    for _ in run.sim.steps_to(0.02, chunk=1):
        missing, need, n_active = missing_active_pairs(run, np.array([1.0, 1.0]))
        worst = max(worst, missing)
        needed += need
        partly += 0 < n_active < 576
    partial = run.sim.pairs()["partial"]
    run.close()
    # measured: 64 ticks, 63 with only part of the gas active, 134,936 needed pairs over
    # them, 31 partial rebuilds, none missing.  With no particle tested mid-block 400 are
    # missing; with the active particles alone tested (not their neighbours) none are
    # here either: this run does not isolate that part of the rule, which the proof needs
    assert needed > 10000 and worst == 0
    assert partly > 50 and partial > 10


def test_pancake1d_asph_active_pairs_complete_every_tick():
    """The same after every tick of the late 1D pancake (ASPH: the ellipsoid form of the
    test; shock, core, partial rebuilds)."""
    scene = Scene.read(RUNS / "pancake1d.nml", ASPH + ["zeldovich.n_side=64", BINS, "time.t_end=0.16", "neighbours.max_reuse=100000",
                                                       "time.outputs=0.16"])
    run = Run(scene)
    sim = run.sim
    sim.evolve_to(0.15)                 # past the shock's formation (a_c = 0.143)
    box = np.array([scene["box"]["size"][0]])
    partial0 = sim.pairs()["partial"]
    worst, needed, partly = 0, 0, 0
    for _ in sim.steps_to(0.16, chunk=1):
        missing, need, n_active = missing_active_pairs(run, box)
        worst = max(worst, missing)
        needed += need
        partly += 0 < n_active < 64
    partial = sim.pairs()["partial"] - partial0
    run.close()
    # measured: 221 ticks with only part of the gas active, 50,047 needed pairs over them,
    # 81 partial rebuilds, none missing (none either when no particle is tested mid-block:
    # in 1D this window does not age the list enough; the Sedov test above does)
    assert needed > 1000 and worst == 0
    assert partly > 100 and partial > 10
