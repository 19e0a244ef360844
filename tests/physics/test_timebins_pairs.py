"""The pair list of the time bins (docs/timebins.md, "The pair list"): rebuilt per particle
where its completeness test fails, it must still hold every pair that lies inside a present
kernel.  Judged by brute force over all pairs (numpy), after runs in which partial
rebuilds happened: a 2D Sedov blast (SPH) and the 1D pancake (ASPH, with expansion and
sheet gravity); both periodic, so the re-searched particles take their build positions in
their neighbourhood's frame.  (The check catches a list short of 10 of its pairs: 9 of
them lie inside a kernel.)
"""
from __future__ import annotations

import numpy as np

from asph.driver import Run
from asph.scene import Scene

from conftest import RUNS

BINS = "time.timestep='bins'"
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


def test_sedov_pairs_complete_after_partial_rebuilds():
    scene = Scene.from_text("&scene name='sedov2d', ndim=2, ic='sedov' /\n&box size=1.0, 1.0 /\n"
                            "&time t_end=0.02, cfl=0.15 /\n&sedov n_side=24 /\n").with_override(BINS)
    run = Run(scene)
    run.evolve(None, progress=False, figure=False)
    counts = run.sim.pairs()
    missing, needed = missing_pairs(run, np.array([1.0, 1.0]), scene["box"]["periodic"])
    run.close()
    # measured: 6 partial and 3 whole rebuilds, 0 of 10,988 pairs inside a kernel missing
    assert counts["partial"] > 0
    assert needed > 1000 and missing == 0


def test_pancake1d_asph_pairs_complete_after_partial_rebuilds():
    scene = Scene.read(RUNS / "pancake1d.nml", ASPH + ["zeldovich.n_side=64", BINS])
    run = Run(scene)
    run.evolve(None, progress=False, figure=False)
    counts = run.sim.pairs()
    missing, needed = missing_pairs(run, np.array([scene["box"]["size"][0]]), True)
    run.close()
    # measured: 551 partial and 75 whole rebuilds, 0 of 486 pairs inside a kernel missing
    assert counts["partial"] > 0
    assert needed > 100 and missing == 0
